"""Crash-safe MCAP files written through the Foxglove SDK (``foxglove-sdk``), and their reader.

The robot's session logs (``ariojax.hw.log``) and the simulator's episode files (``ariojax.sim.episode``)
are written by :class:`McapWriter`. Chunks are small (``CHUNK_BYTES`` of messages before compression),
and the writer closes the chunk in progress and commits it at every :meth:`McapWriter.flush`: the SDK's
MCAP writer writes into :class:`_CommittedFile`, which holds the bytes until a commit; one positioned
write puts the new chunks on disk followed by a provisional end of file (DataEnd, a Footer without
summary, the closing magic), then the file is fsynced; the next commit writes over that provisional
end. So a writer killed between two commits (SIGKILL, power loss after the fsync) leaves a well-formed
MCAP file without a summary, which the ``mcap`` library's own readers (``make_reader(f).iter_messages()``,
``NonSeekingReader``) read to its end: every message up to the last commit. Only a kill during a
commit's write can leave a damaged tail; then readers get every chunk before it.
:meth:`McapWriter.close` writes the summary over the provisional end. :func:`read_mcap` reads any of
these files (complete = a summary was written), and truncated ones: every complete record before the
damage, each decoded by its schema.
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from ariojax import viz
from ariojax.viz import raw_image

CHUNK_BYTES = 64 * 1024   # a chunk is closed once its messages exceed this (before compression)


# ----------------------------------------------------------------------------- writer

def _provisional_end() -> bytes:
    """DataEnd, a Footer without summary (summary_start 0) and the closing magic: a well-formed end of file."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return b.end() + MCAP0_MAGIC


_END = _provisional_end()


class _CommittedFile:
    """The stream the SDK's MCAP writer writes into: bytes are held in memory until :meth:`commit`, which
    writes them at the end of the committed data, followed by the provisional end (or, for the
    final commit, nothing: the writer's own summary and footer are in the data), in one positioned
    write, then truncates any stale bytes and fsyncs. After :meth:`discard` writes are dropped."""

    def __init__(self, path: Path, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending = bytearray()
        self._committed = 0
        self._end_len = 0        # bytes of provisional end on disk after the committed data
        self._fsync = fsync
        self._discard = False

    def write(self, data) -> int:
        if not self._discard:
            self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._committed + len(self._pending)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        """Only where the stream already is (the SDK's writer with ``disable_seeking`` asks just that)."""
        here = self.tell()
        if (whence == io.SEEK_CUR and offset == 0) or (whence == io.SEEK_SET and offset == here):
            return here
        raise io.UnsupportedOperation(f"mcap log: seek to {offset} (whence {whence}) from {here}")

    def flush(self) -> None:   # the MCAP writer's flush: commits are explicit
        pass

    def discard(self) -> None:
        self._discard = True
        self._pending.clear()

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


class McapWriter:
    """Writes one MCAP file ``directory/filename`` through the Foxglove SDK; every :meth:`flush` commits
    what was written (crash-safe, module docstring).

    ``channels``: the :class:`ariojax.viz.SessionChannels` to log (a live server's: the file then records
    what the WebSocket clients get); default: channels of ``schemas`` in a context of the writer's own. A failed
    flush puts the file back to its last commit, so it stays readable; the writer is then
    :attr:`broken` and every later call raises. :meth:`abort` closes the file without a summary.
    """

    def __init__(self, directory: str | Path, filename: str, fsync: bool = True, chunk_bytes: int = CHUNK_BYTES,
                 channels: viz.SessionChannels | None = None, schemas: Mapping[str, dict] | None = None):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions
        self.path = Path(directory) / filename
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._own_channels = channels is None
        if channels is None and schemas is None:
            raise ValueError("McapWriter: give the channels to log or their JSON schemas")
        self.channels = viz.SessionChannels(schemas) if channels is None else channels
        self._file = _CommittedFile(self.path, fsync)
        self._writer = None
        self._closed = False
        self.broken: str | None = None
        try:
            opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=int(chunk_bytes), profile="",
                                    disable_seeking=True, compression_threads=0)
            self._writer = foxglove.open_mcap(self._file, context=self.channels.context, writer_options=opts)
            self.flush()
        except BaseException:
            self.abort()
            raise

    def _check(self) -> None:
        if self.broken is not None:
            raise OSError(f"log {self.path} failed earlier: {self.broken}")

    def write(self, topic: str, t: float, payload) -> None:
        """One message on ``topic`` at driver time ``t`` (s): a dict (JSON channels) or a foxglove message."""
        self._check()
        self.channels.log(topic, t, payload)

    def image(self, topic: str, t: float, image: np.ndarray, encoding: str) -> None:
        """One foxglove RawImage on ``topic``."""
        self.write(topic, t, raw_image(image, encoding, t))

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
            self._writer.close()
            self._file.commit(final=True)
        except BaseException as e:
            self._fail(e)
            self.abort()
            raise
        self._file.close()
        self._closed = True
        if self._own_channels:
            self.channels.close()

    def abort(self) -> None:
        """Close the file as it is: no summary, readable up to the last commit (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._file.discard()
        try:
            if self._writer is not None:
                self._writer.close()   # detaches the sink from the channels; what it writes is dropped
        except Exception:  # noqa: BLE001 - the file is closed as it is whatever the writer says
            pass
        try:
            self._file.close()
        except OSError:
            pass
        if self._own_channels:
            self.channels.close()


# ----------------------------------------------------------------------------- reader

@dataclasses.dataclass(frozen=True)
class LogMessage:
    """A decoded message: topic, log time (ns), sequence (the channel's count), schema name, payload
    (a dict for JSON channels, the decoded Protobuf message for the foxglove schemas)."""

    topic: str
    log_time: int
    sequence: int
    payload: Any
    schema: str = ""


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


def read_mcap(path: str | Path) -> LogContents:
    """Every complete message of an MCAP file, each decoded by its schema (``ariojax.viz.decoder_factories``),
    also when the writer crashed mid-file."""
    factories = viz.decoder_factories()
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[str, Any, str]] = {}
    out: list[LogMessage] = []
    complete, error = False, None
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    schema = schemas.get(rec.schema_id)
                    decode = next((d for d in (fac.decoder_for(rec.message_encoding, schema) for fac in factories)
                                   if d is not None), None)
                    if decode is None:
                        raise ValueError(f"channel {rec.topic}: no decoder for message encoding "
                                         f"{rec.message_encoding!r}")
                    channels[rec.id] = (rec.topic, decode, schema.name if schema is not None else "")
                elif isinstance(rec, Message):
                    topic, decode, name = channels[rec.channel_id]
                    out.append(LogMessage(topic, rec.log_time, rec.sequence, decode(rec.data), name))
                elif isinstance(rec, Footer):
                    complete = rec.summary_start != 0
        except Exception as e:  # truncated or damaged tail: keep what came before
            error = f"{type(e).__name__}: {e}"
    return LogContents(tuple(out), complete, error)
