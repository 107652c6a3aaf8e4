"""Session logs in MCAP with JSON-schema channels (viewable in Foxglove), crash-safe.

Layout of one session file ``<dir>/session.mcap`` (message encoding ``json``, schema encoding
``jsonschema``; log_time = driver time in ns; a message's ``sequence`` = the planner cycle index):

==========================  ==================  =================================================
topic                       schema              content
==========================  ==================  =================================================
``/ariojax/session``        ariojax.Session     once, first: loop config, PlannerParams (TOML),
                                                CameraParams, driver name, scenario path
``/ariojax/cycle``          ariojax.Cycle       every planner tick: frame stamps, q, odometry,
                                                target obs (without mask), p_ext, StepInfo,
                                                Command, timings, watchdog outcome
``/ariojax/exec``           ariojax.Exec        every command sent to the actuators (and stops)
``/ariojax/event``          ariojax.Event       P_ext accepted/rejected, dropped frames, the stop
``/camera/depth``           foxglove.RawImage   every planned cycle: 32FC1 little-endian, base64
                                                (bit-exact round trip)
``/camera/color``           foxglove.RawImage   bgr8, every ``color_every`` cycles (0 = never)
``/perception/target_mask`` foxglove.RawImage   mono8 (0 / 255), every planned cycle
==========================  ==================  =================================================

Crash safety. Chunks are small (``CHUNK_BYTES`` of messages before compression), and the writer
closes the chunk in progress and commits it at every :meth:`SessionWriter.flush` (the loop flushes
after every cycle and every command sent): one positioned write puts the new chunks on disk
followed by a provisional end of file (DataEnd, a Footer without summary, the closing magic), then
the file is fsynced; the next commit writes over that provisional end. So a session killed between
two commits (SIGKILL, power loss after the fsync) leaves a well-formed MCAP file without a summary,
which the ``mcap`` library's own readers (``make_reader(f).iter_messages()``, ``NonSeekingReader``)
read to its end: every message up to the last commit. Only a kill during a commit's write can
leave a damaged tail; then readers get every chunk before it. :meth:`SessionWriter.close` writes
the summary over the provisional end. :func:`read_log` reads any of these files (complete = a
summary was written), and truncated ones: every complete record before the damage.
Non-finite floats are written as ``null`` (strict JSON) and their field paths listed under
``"nonfinite"`` in the same message.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

SESSION_FILE = "session.mcap"
CHUNK_BYTES = 64 * 1024   # a chunk is closed once its messages exceed this (before compression)

TOPIC_SESSION = "/ariojax/session"
TOPIC_CYCLE = "/ariojax/cycle"
TOPIC_EXEC = "/ariojax/exec"
TOPIC_EVENT = "/ariojax/event"
TOPIC_DEPTH = "/camera/depth"
TOPIC_COLOR = "/camera/color"
TOPIC_MASK = "/perception/target_mask"

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}}
_VEC = {"type": "array", "items": {"type": ["number", "null"]}}

RAW_IMAGE_SCHEMA = {
    "title": "foxglove.RawImage", "description": "A raw image", "$comment": "Foxglove schema, JSON encoding",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "width": {"type": "integer", "minimum": 0},
        "height": {"type": "integer", "minimum": 0},
        "encoding": {"type": "string"},
        "step": {"type": "integer", "minimum": 0},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}


def _obj(title: str, description: str, **props) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props}


SCHEMAS: dict[str, dict] = {
    TOPIC_SESSION: _obj("ariojax.Session", "Session header: configuration of the on-robot loop",
                        driver={"type": "string"}, scenario={"type": ["string", "null"]},
                        config={"type": "object"}, params_toml={"type": "string"},
                        camera={"type": "object"}, started_unix={"type": "number"}),
    TOPIC_CYCLE: _obj("ariojax.Cycle", "One planner tick: inputs, StepInfo, Command, timings",
                      cycle={"type": "integer"}, t_tick={"type": "number"}, now={"type": "number"},
                      t={"type": ["number", "null"]}, planned={"type": "boolean"},
                      frame={"type": ["object", "null"]}, q=_VEC, odom=_VEC,
                      target={"type": ["object", "null"]}, p_ext=_VEC, has_p_ext={"type": "boolean"},
                      command={"type": ["object", "null"]}, info={"type": ["object", "null"]},
                      timing={"type": "object"}, reason={"type": ["string", "null"]},
                      t_ready={"type": "number", "description": "driver time when the command was ready"},
                      dropped={"type": ["string", "null"], "description": "why the command was not executed"},
                      sim={"type": "object", "description": "simulator ground truth (sim driver only)"},
                      nonfinite={"type": "array", "items": {"type": "string"}}),
    TOPIC_EXEC: _obj("ariojax.Exec", "A command sent to the actuators",
                     t={"type": "number"}, cycle={"type": "integer"}, qdot=_VEC, wheels=_VEC,
                     gripper={"type": "boolean"}, stop={"type": "boolean"}),
    TOPIC_EVENT: _obj("ariojax.Event", "Something the loop noticed: P_ext, dropped frame, stop",
                      t={"type": "number"}, kind={"type": "string"}, detail={"type": ["string", "null"]},
                      data={"type": ["object", "null"]}),
    TOPIC_DEPTH: RAW_IMAGE_SCHEMA, TOPIC_COLOR: RAW_IMAGE_SCHEMA, TOPIC_MASK: RAW_IMAGE_SCHEMA,
}

_ENCODINGS = {"32FC1": (np.dtype("<f4"), 1), "bgr8": (np.dtype(np.uint8), 3), "mono8": (np.dtype(np.uint8), 1)}


# ----------------------------------------------------------------------------- JSON helpers

def _jsonable(x: Any, path: str, bad: list[str]) -> Any:
    """Plain-JSON copy of ``x``: arrays -> lists, numpy scalars -> Python, non-finite -> None."""
    if isinstance(x, dict):
        return {k: _jsonable(v, f"{path}.{k}" if path else k, bad) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v, f"{path}[{i}]", bad) for i, v in enumerate(x)]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist(), path, bad)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        if not math.isfinite(f):
            bad.append(path)
            return None
        return f
    return x


def encode_json(payload: dict) -> bytes:
    """Strict-JSON bytes of a payload; non-finite numbers become null and are listed in ``nonfinite``."""
    bad: list[str] = []
    clean = _jsonable(payload, "", bad)
    if bad:
        clean["nonfinite"] = sorted(set(clean.get("nonfinite", [])) | set(bad))
    return json.dumps(clean, allow_nan=False, separators=(",", ":")).encode()


def time_ns(t: float) -> int:
    """Driver time in s -> MCAP log time in ns (clamped at 0)."""
    return max(0, int(round(float(t) * 1e9)))


def raw_image(image: np.ndarray, encoding: str, t: float, frame_id: str = "wrist_cam") -> dict:
    """A foxglove.RawImage message dict of an (H, W) or (H, W, C) array."""
    dtype, channels = _ENCODINGS[encoding]
    a = np.ascontiguousarray(image, dtype=dtype)
    h, w = a.shape[:2]
    if a.size != h * w * channels:
        raise ValueError(f"raw_image: {encoding} expects {channels} channel(s), got shape {a.shape}")
    ns = time_ns(t)
    return {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": frame_id,
            "width": w, "height": h, "encoding": encoding, "step": w * channels * dtype.itemsize,
            "data": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_image(msg: dict) -> np.ndarray:
    """foxglove.RawImage dict -> array (H, W) or (H, W, 3), bit-exact."""
    dtype, channels = _ENCODINGS[msg["encoding"]]
    a = np.frombuffer(base64.b64decode(msg["data"]), dtype=dtype)
    shape = (msg["height"], msg["width"]) if channels == 1 else (msg["height"], msg["width"], channels)
    return a.reshape(shape).astype(dtype.newbyteorder("="), copy=True)


# ----------------------------------------------------------------------------- writer

def _provisional_end() -> bytes:
    """DataEnd, a Footer without summary (summary_start 0) and the closing magic: a well-formed end of file."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return b.end() + MCAP0_MAGIC


_END = _provisional_end()


class _CommittedFile:
    """The stream the MCAP writer writes into: bytes are held in memory until :meth:`commit`, which
    writes them at the end of the committed data, followed by the provisional end (or, for the
    final commit, nothing: the writer's own summary and footer are in the data), in one positioned
    write, then truncates any stale bytes and fsyncs."""

    def __init__(self, path: Path, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending = bytearray()
        self._committed = 0
        self._end_len = 0        # bytes of provisional end on disk after the committed data
        self._fsync = fsync

    def write(self, data) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._committed + len(self._pending)

    def flush(self) -> None:   # the MCAP writer's flush: commits are explicit
        pass

    def _pwrite(self, data: bytes, offset: int) -> None:
        view = memoryview(data)
        while view:
            n = os.pwrite(self._fd, view, offset)
            view, offset = view[n:], offset + n

    def commit(self, final: bool = False) -> None:
        end = b"" if final else _END
        self._pwrite(bytes(self._pending) + end, self._committed)
        self._committed += len(self._pending)
        self._pending.clear()
        if final or len(end) < self._end_len:
            os.ftruncate(self._fd, self._committed + len(end))
        self._end_len = len(end)
        if self._fsync:
            os.fsync(self._fd)

    def restore(self) -> None:
        """After a failed commit: drop what was not committed, put the provisional end back (best effort)."""
        self._pending.clear()
        os.ftruncate(self._fd, self._committed)
        self._pwrite(_END, self._committed)
        self._end_len = len(_END)
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


class SessionWriter:
    """Writes one session's MCAP file; every :meth:`flush` commits what was written (crash-safe, module docstring).

    A failed flush puts the file back to its last commit, so it stays readable; the writer is then
    :attr:`broken` and every later call raises. :meth:`abort` closes the file without a summary.
    """

    def __init__(self, directory: str | Path, fsync: bool = True, chunk_bytes: int = CHUNK_BYTES):
        self.path = Path(directory) / SESSION_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _CommittedFile(self.path, fsync)
        self._channels: dict[str, int] = {}
        self._closed = False
        self.broken: str | None = None
        try:
            self._writer = Writer(self._file, chunk_size=int(chunk_bytes), compression=CompressionType.ZSTD)
            self._writer.start(profile="", library="ariojax.hw")
            self.flush()
        except BaseException:
            self.abort()
            raise

    def _check(self) -> None:
        if self.broken is not None:
            raise OSError(f"session log {self.path} failed earlier: {self.broken}")

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            schema = SCHEMAS[topic]
            sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        return self._channels[topic]

    def write(self, topic: str, t: float, payload: dict, seq: int = 0) -> None:
        """One JSON message on ``topic`` at driver time ``t`` (s), sequence ``seq``."""
        self._check()
        ns = time_ns(t)
        self._writer.add_message(self._channel(topic), log_time=ns, publish_time=ns,
                                 data=encode_json(payload), sequence=int(seq))

    def image(self, topic: str, t: float, image: np.ndarray, encoding: str, seq: int = 0) -> None:
        """One foxglove.RawImage on ``topic``."""
        self.write(topic, t, raw_image(image, encoding, t), seq)

    def flush(self) -> None:
        """Close the current chunk and commit everything written so far (fsynced when enabled)."""
        if self._closed:
            return
        self._check()
        try:
            self._writer.flush()
            self._file.commit()
        except BaseException as e:
            self._fail(e)
            raise

    def _fail(self, e: BaseException) -> None:
        self.broken = f"{type(e).__name__}: {e}"
        try:
            self._file.restore()
        except OSError:
            pass

    def close(self) -> None:
        """Write the MCAP summary and close the file (idempotent)."""
        if self._closed:
            return
        self._check()
        try:
            self._writer.finish()
            self._file.commit(final=True)
        except BaseException as e:
            self._fail(e)
            self.abort()
            raise
        self._file.close()
        self._closed = True

    def abort(self) -> None:
        """Close the file as it is: no summary, readable up to the last commit (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass


# ----------------------------------------------------------------------------- reader

@dataclasses.dataclass(frozen=True)
class LogMessage:
    """A decoded message: topic, log time (ns), sequence, payload dict."""

    topic: str
    log_time: int
    sequence: int
    payload: dict


@dataclasses.dataclass(frozen=True)
class LogContents:
    """All messages of a session file in file order; complete = the writer finished (a footer with a
    summary: a file that ends at a commit's provisional footer is not complete)."""

    messages: tuple[LogMessage, ...]
    complete: bool
    error: str | None

    def topic(self, name: str) -> list[LogMessage]:
        """Messages of one topic, in file order."""
        return [m for m in self.messages if m.topic == name]


def log_path(path: str | Path) -> Path:
    """The session file of a log directory (or the file itself)."""
    path = Path(path)
    return path / SESSION_FILE if path.is_dir() else path


def read_log(path: str | Path) -> LogContents:
    """Every complete message of a session file, also when the writer crashed mid-file."""
    path = log_path(path)
    channels: dict[int, str] = {}
    out: list[LogMessage] = []
    complete, error = False, None
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append(LogMessage(channels[rec.channel_id], rec.log_time, rec.sequence,
                                          json.loads(rec.data)))
                elif isinstance(rec, Footer):
                    complete = rec.summary_start != 0
                elif isinstance(rec, Schema):
                    pass
        except Exception as e:  # truncated or damaged tail: keep what came before
            error = f"{type(e).__name__}: {e}"
    return LogContents(tuple(out), complete, error)
