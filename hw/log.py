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
cycle record of one tick are joined on it (:func:`ariojax.hw.replay.load_session`).

Crash safety (:mod:`ariojax.mcaplog`): the loop flushes after every cycle and every command sent, and
each :meth:`SessionWriter.flush` commits what was written, so a session killed between two commits
leaves a well-formed MCAP file (without a summary) that the ``mcap`` library's own readers read to its
last commit; :func:`read_log` also reads a damaged tail's file up to the damage.
Non-finite floats in JSON records are written as ``null`` (strict JSON) and their field paths listed
under ``"nonfinite"`` in the same message.

Live: :class:`LivePublisher` (no file) or a SessionWriter given a :class:`ariojax.viz.LiveServer`'s
channels logs every message to the WebSocket clients as well (``ariojax robot --live``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ariojax import viz
from ariojax.mcaplog import CHUNK_BYTES, LogContents, LogMessage, McapWriter, read_mcap  # noqa: F401 (the log's API)
from ariojax.viz import as_dict, decode_image, encode_json, raw_image, time_ns  # noqa: F401 (the log's API)

SESSION_FILE = "session.mcap"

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
    """A Foxglove WebSocket server with a session's channels (pass to ``ariojax.hw.loop.run_loop(live=...)``)."""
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
        """(topic, message) of a planned cycle record (ariojax.hw.loop's), ``objects``: ``viz.scene_objects`` or None."""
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


class SessionWriter(McapWriter):
    """Writes one session's MCAP file ``<directory>/session.mcap`` (:class:`ariojax.mcaplog.McapWriter`:
    every :meth:`flush` commits what was written, crash-safe).

    ``channels``: a live server's :class:`ariojax.viz.SessionChannels` to log to (the file then records
    what the WebSocket clients get); default: the session's channels (:data:`SCHEMAS`) in a context of
    the writer's own. A failed flush puts the file back to its last commit, so it stays readable; the
    writer is then :attr:`broken` and every later call raises. :meth:`abort` closes the file without a
    summary.
    """

    def __init__(self, directory: str | Path, fsync: bool = True, chunk_bytes: int = CHUNK_BYTES,
                 channels: viz.SessionChannels | None = None, filename: str = SESSION_FILE):
        super().__init__(directory, filename, fsync=fsync, chunk_bytes=chunk_bytes, channels=channels,
                         schemas=SCHEMAS)


def log_path(path: str | Path) -> Path:
    """The session file of a log directory (or the file itself)."""
    path = Path(path)
    return path / SESSION_FILE if path.is_dir() else path


def read_log(path: str | Path) -> LogContents:
    """Every complete message of a session file (a log directory or the file), each decoded by its schema,
    also when the writer crashed mid-file (:func:`ariojax.mcaplog.read_mcap`)."""
    return read_mcap(log_path(path))
