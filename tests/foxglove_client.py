"""A Foxglove WebSocket client for the tests (``websockets``' sync client): it reads the advertised
channels, subscribes to every one and collects the messages, each decoded with its advertised schema."""

import base64
import json
import threading
import time

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client (websockets' sync client): reads the advertised channels, subscribes to
    every one, then collects (topic, log_time, decoded message) until stopped."""

    def __init__(self, url: str, topics: set[str]):
        super().__init__(daemon=True)
        self.url, self.topics = url, topics
        self.channels: dict[int, dict] = {}
        self.received: list[tuple[str, int, object]] = []
        self.subprotocol = None
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def _decoder(self, ch: dict):
        if ch["encoding"] == "json":
            return json.loads
        schema = Schema(id=ch["id"], name=ch["schemaName"], encoding=ch["schemaEncoding"],
                        data=base64.b64decode(ch["schema"]))
        return DecoderFactory().decoder_for(ch["encoding"], schema)

    def run(self):
        from websockets.sync.client import connect
        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10) as ws:
                self.subprotocol = ws.subprotocol
                deadline = time.monotonic() + 20
                while {c["topic"] for c in self.channels.values()} != self.topics and time.monotonic() < deadline:
                    msg = json.loads(ws.recv(timeout=20))
                    if msg["op"] == "advertise":
                        self.channels.update({c["id"]: c for c in msg["channels"]})
                decoders = {cid: self._decoder(c) for cid, c in self.channels.items()}
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": cid, "channelId": cid} for cid in self.channels]}))
                self.subscribed.set()
                while not self.stop.is_set():
                    try:
                        data = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    if isinstance(data, bytes) and data[0] == 1:     # message data: op, subscription, log time
                        sub = int.from_bytes(data[1:5], "little")
                        log_time = int.from_bytes(data[5:13], "little")
                        self.received.append((self.channels[sub]["topic"], log_time, decoders[sub](data[13:])))
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e
            self.subscribed.set()


def wait_subscribed(channels, timeout: float = 10.0) -> bool:
    """Wait until the server has every channel's subscription (``SessionChannels.subscribed``)."""
    deadline = time.monotonic() + timeout
    while not channels.subscribed() and time.monotonic() < deadline:
        time.sleep(0.02)
    return channels.subscribed()


def wait_received(client, expect=None, count: int = 0, timeout: float = 10.0) -> None:
    """Wait until the client has a message on every topic of ``expect`` (default: every channel) and at
    least ``count`` messages, or the timeout, then stop it."""
    expect = client.topics if expect is None else set(expect)
    deadline = time.monotonic() + timeout
    while not (expect <= {t for t, _, _ in client.received} and len(client.received) >= count) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    client.stop.set()
    client.join(10)
