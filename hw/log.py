"""Session logs: MCAP written through the Foxglove SDK (``foxglove-sdk``), crash-safe, and the same
channels live on Foxglove's WebSocket protocol.

Layout of one session file ``<dir>/session.mcap`` (log_time = driver time in ns). The project's own
records are JSON channels (message encoding ``json``, schema encoding ``jsonschema``, :data:`SCHEMAS`);
images, calibration, transforms, the target, markers and the planner's mode are the SDK's typed
channels (Protobuf, the ``foxglove.*`` schemas; topics and frames in ``ariojax.viz``):

=============================  ==========================  =================================================
topic                          schema                      content
=============================  ==========================  =================================================
``/ariojax/session``           ariojax.Session (JSON)      once, first: loop config, PlannerParams,
                                                           RobotParams, CameraParams, driver, scenario
``/ariojax/cycle``             ariojax.Cycle (JSON)        every planner tick: frame stamps, q, odometry,
                                                           target obs (without mask), p_ext, StepInfo,
                                                           Command, timings, watchdog outcome
``/ariojax/exec``              ariojax.Exec (JSON)         every command sent to the actuators (and stops)
``/ariojax/event``             ariojax.Event (JSON)        P_ext accepted/rejected, dropped frames, the stop
``/camera/depth``              foxglove.RawImage           every planned cycle: 32FC1 metres (bit-exact)
``/camera/color``              foxglove.RawImage           bgr8, every ``color_every`` cycles (0 = never)
``/perception/target_mask``    foxglove.RawImage           mono8 (0 / 255), every planned cycle
``/camera/calibration``        foxglove.CameraCalibration  depth intrinsics, every planned cycle
``/camera/color/calibration``  foxglove.CameraCalibration  colour intrinsics (when colour is logged)
``/tf``                        foxglove.FrameTransforms    world, B0, the arm's bodies, gripper, camera
``/target/pose``               foxglove.PoseInFrame        the perceived target in the camera frame
``/planner/markers``           foxglove.SceneUpdate        ellipsoid C around E; arrows V_att, V_rep, V_p
``/sim/scene``                 foxglove.SceneUpdate        table, target, obstacles (simulator drivers)
``/planner/log``               foxglove.Log                mode and escape action, on each change
=============================  ==========================  =================================================

A planner cycle's messages share its log time (the tick's time): the images, the visuals and the
cycle record of one tick are joined on it (:func:`hw.replay.load_session`).

Crash safety. Chunks are small (``CHUNK_BYTES`` of messages before compression), and the writer
closes the chunk in progress and commits it at every :meth:`SessionWriter.flush` (the loop flushes
after every cycle and every command sent): the SDK's MCAP writer writes into :class:`_CommittedFile`,
which holds the bytes until a commit; one positioned write puts the new chunks on disk followed by a
provisional end of file (DataEnd, a Footer without summary, the closing magic), then the file is
fsynced; the next commit writes over that provisional end. So a session killed between two commits
(SIGKILL, power loss after the fsync) leaves a well-formed MCAP file without a summary, which the
``mcap`` library's own readers (``make_reader(f).iter_messages()``, ``NonSeekingReader``) read to its
end: every message up to the last commit. Only a kill during a commit's write can leave a damaged
tail; then readers get every chunk before it. :meth:`SessionWriter.close` writes the summary over the
provisional end. :func:`read_log` reads any of these files (complete = a summary was written), and
truncated ones: every complete record before the damage, each decoded by its schema.
Non-finite floats in JSON records are written as ``null`` (strict JSON) and their field paths listed
under ``"nonfinite"`` in the same message.

Live: :class:`LivePublisher` (no file) or a SessionWriter given a :class:`ariojax.viz.LiveServer`'s
channels logs every message to the WebSocket clients as well (``ariojax robot --live``).
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from ariojax import viz
from ariojax.viz import as_dict, decode_image, encode_json, raw_image, time_ns  # noqa: F401 (the log's API)

SESSION_FILE = "session.mcap"
CHUNK_BYTES = 64 * 1024   # a chunk is closed once its messages exceed this (before compression)

TOPIC_SESSION = "/ariojax/session"
TOPIC_CYCLE = "/ariojax/cycle"
TOPIC_EXEC = "/ariojax/exec"
TOPIC_EVENT = "/ariojax/event"
TOPIC_DEPTH = viz.TOPIC_DEPTH
TOPIC_COLOR = viz.TOPIC_COLOR
TOPIC_MASK = viz.TOPIC_MASK
TOPIC_CALIBRATION = viz.TOPIC_CALIBRATION
TOPIC_COLOR_CALIBRATION = viz.TOPIC_COLOR_CALIBRATION
TOPIC_TF = viz.TOPIC_TF
TOPIC_TARGET = viz.TOPIC_TARGET
TOPIC_MARKERS = viz.TOPIC_MARKERS
TOPIC_SCENE = viz.TOPIC_SCENE
TOPIC_PLANNER_LOG = viz.TOPIC_PLANNER_LOG

_VEC = {"type": "array", "items": {"type": ["number", "null"]}}


def _obj(title: str, description: str, **props) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props}


SCHEMAS: dict[str, dict] = {   # the JSON channels (the foxglove.* ones come with the SDK)
    TOPIC_SESSION: _obj("ariojax.Session", "Session header: configuration of the on-robot loop",
                        driver={"type": "string"}, scenario={"type": ["string", "null"]},
                        config={"type": "object"}, params={"type": "object"}, robot={"type": "object"},
                        camera={"type": "object"}, perception={"type": "object"}, started_unix={"type": "number"}),
    TOPIC_CYCLE: _obj("ariojax.Cycle", "One planner tick: inputs, StepInfo, Command, timings",
                      cycle={"type": "integer"}, t_tick={"type": "number"}, now={"type": ["number", "null"]},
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
}


def live_server(host: str = "127.0.0.1", port: int = 8765) -> viz.LiveServer:
    """A Foxglove WebSocket server with a session's channels (pass to ``hw.loop.run_loop(live=...)``)."""
    return viz.LiveServer(SCHEMAS, host=host, port=port)


class CycleVisuals:
    """The Foxglove view of one planned cycle: calibration, transforms, the target, the markers (C, V_att,
    V_rep, V_p), the simulator's bodies and, when it changed, the planner's mode and escape action."""

    def __init__(self, robot, camera, params, color: bool):
        self.robot, self.camera, self.params, self.color = robot, camera, params, bool(color)
        self._e_cam = np.asarray(robot.e_cam, np.float64)
        self._last: tuple[int, int] | None = None

    def warm_up(self) -> None:
        """Compile the kinematic chain (before the robot moves)."""
        viz.link_frames(np.asarray(self.robot.q_home, np.float32), self.robot)

    def messages(self, t: float, record: dict, objects=None) -> list[tuple[str, Any]]:
        """(topic, message) of a planned cycle record (hw.loop's), ``objects``: ``viz.scene_objects`` or None."""
        out: list[tuple[str, Any]] = [(TOPIC_CALIBRATION, viz.calibration(self.camera, t))]
        if self.color:
            out.append((TOPIC_COLOR_CALIBRATION, viz.calibration(self.camera, t, color=True)))
        q = np.asarray(record["q"], np.float64)
        frames = viz.link_frames(q, self.robot)
        out.append((TOPIC_TF, viz.frame_transforms(t, record["odom"][:2], q, self.robot, frames)))
        tp = viz.target_in_camera(record.get("target"), self.camera)
        if tp is not None:
            out.append((TOPIC_TARGET, viz.pose_in_frame(t, viz.FRAME_CAMERA, *tp)))
        info = record["info"]
        out.append((TOPIC_MARKERS, viz.planner_markers(t, self.params, self._e_cam, frames[0][6],
                                                       info["v_att"], info["v_rep"], info["v_p"])))
        if objects is not None:
            out.append((TOPIC_SCENE, viz.scene_update(t, objects)))
        key = (int(record["command"]["mode"]), int(np.asarray(info["escape_action"])))
        if key != self._last:
            out.append((TOPIC_PLANNER_LOG, viz.mode_log(t, *key)))
            self._last = key
        return out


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
        raise io.UnsupportedOperation(f"session log: seek to {offset} (whence {whence}) from {here}")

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


class LivePublisher:
    """A session writer without a file: every message goes to a :class:`ariojax.viz.LiveServer`'s channels
    only (``ariojax robot --live`` without ``--log``); the same calls as :class:`SessionWriter`."""

    path = None

    def __init__(self, channels: viz.SessionChannels):
        self.channels = channels

    def write(self, topic: str, t: float, payload) -> None:
        self.channels.log(topic, t, payload)

    def image(self, topic: str, t: float, image: np.ndarray, encoding: str) -> None:
        self.write(topic, t, raw_image(image, encoding, t))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def abort(self) -> None:
        pass


class SessionWriter:
    """Writes one session's MCAP file through the Foxglove SDK; every :meth:`flush` commits what was
    written (crash-safe, module docstring).

    ``channels``: a live server's :class:`ariojax.viz.SessionChannels` to log to (the file then records
    what the WebSocket clients get; also another set of JSON channels, as ``ariojax run``'s episodes
    use); default: the session's channels in a context of the writer's own. A failed
    flush puts the file back to its last commit, so it stays readable; the writer is then
    :attr:`broken` and every later call raises. :meth:`abort` closes the file without a summary.
    """

    def __init__(self, directory: str | Path, fsync: bool = True, chunk_bytes: int = CHUNK_BYTES,
                 channels: viz.SessionChannels | None = None, filename: str = SESSION_FILE):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions
        self.path = Path(directory) / filename
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._own_channels = channels is None
        self.channels = viz.SessionChannels(SCHEMAS) if channels is None else channels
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
            raise OSError(f"session log {self.path} failed earlier: {self.broken}")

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


def log_path(path: str | Path) -> Path:
    """The session file of a log directory (or the file itself)."""
    path = Path(path)
    return path / SESSION_FILE if path.is_dir() else path


def read_log(path: str | Path) -> LogContents:
    """Every complete message of a session file, each decoded by its schema (``ariojax.viz.decoder_factories``),
    also when the writer crashed mid-file."""
    path = log_path(path)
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
