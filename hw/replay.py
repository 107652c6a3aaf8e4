"""ReplayDriver: plays a recorded session (``ariojax.hw.log``) back through the loop.

Each planner tick of the recording becomes one :meth:`ReplayDriver.read_frame`: the recorded frame
(depth bit-exact; colour where it was logged, else black), joint state, odometry and clock reading
(``now``). A tick on which the driver raised raises again (``RuntimeError`` with the recorded
message), a tick without a frame returns None, and the end of the recording raises
:class:`~ariojax.hw.driver.EndOfStream`. The recorded target (:meth:`recorded_target`, for
``ariojax.hw.perceive.logged_perception``) and P_ext (:meth:`recorded_p_ext`) of the current tick are
available, so the loop sees exactly the recorded inputs and, with the recorded PlannerParams,
RobotParams and CameraParams (:func:`load_session`), reproduces the recorded commands bit for bit.
Commands the loop sends are kept in :attr:`ReplayDriver.sent`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ariojax.params import CameraParams, PlannerParams, RobotParams
from ariojax.planner.types import TargetObs
from ariojax.hw import log as hwlog
from ariojax.hw.driver import EndOfStream, Frame, JointState, Odometry, check_timeout, color_shape


@dataclasses.dataclass(frozen=True)
class RecordedCycle:
    """One recorded planner tick: its cycle record dict and the images logged with it (or None)."""

    record: dict
    depth: np.ndarray | None
    color: np.ndarray | None
    mask: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class Session:
    """A read-back session: header dict, cycles, exec messages, events, and whether the file was finished."""

    header: dict
    cycles: tuple[RecordedCycle, ...]
    execs: tuple[dict, ...]
    events: tuple[dict, ...]
    complete: bool
    error: str | None


def load_session(path: str | Path) -> Session:
    """Read a session log (also an unfinished one) into cycles with their images."""
    contents = hwlog.read_log(path)
    headers = contents.topic(hwlog.TOPIC_SESSION)
    if not headers:
        raise ValueError(f"{hwlog.log_path(path)}: no session header: not an ariojax session log")
    # a tick's images share its cycle record's log time (the tick's time)
    images = {t: {m.log_time: hwlog.decode_image(m.payload) for m in contents.topic(t)}
              for t in (hwlog.TOPIC_DEPTH, hwlog.TOPIC_COLOR, hwlog.TOPIC_MASK)}
    cycles = tuple(RecordedCycle(m.payload, images[hwlog.TOPIC_DEPTH].get(m.log_time),
                                 images[hwlog.TOPIC_COLOR].get(m.log_time),
                                 images[hwlog.TOPIC_MASK].get(m.log_time))
                   for m in contents.topic(hwlog.TOPIC_CYCLE))
    return Session(headers[0].payload, cycles, tuple(m.payload for m in contents.topic(hwlog.TOPIC_EXEC)),
                   tuple(m.payload for m in contents.topic(hwlog.TOPIC_EVENT)), contents.complete, contents.error)


def session_params(header: dict) -> tuple[PlannerParams, RobotParams, CameraParams]:
    """The recorded PlannerParams, RobotParams (float32 leaves) and CameraParams of a session header."""
    params = PlannerParams(**header["params"])
    robot_fields = {f.name for f in dataclasses.fields(RobotParams)}
    robot = RobotParams(**{k: jnp.asarray(np.asarray(v, np.float32)) for k, v in header["robot"].items()
                           if k in robot_fields})
    camera = CameraParams(**header["camera"])
    return params, robot, camera


def _f32(x) -> np.ndarray:
    return np.asarray(x, np.float32)


class ReplayDriver:
    """A RobotDriver over a recorded :class:`Session` (see the module docstring)."""

    def __init__(self, session: Session, camera: CameraParams):
        self.session = session
        self.camera = camera
        self.sent: list[dict] = []
        self.command_timeout: float | None = None
        self._cursor = -1
        self._clock = float(session.header["config"]["t0"])

    # clock
    def now(self) -> float:
        return self._clock

    def wait_until(self, t: float) -> None:
        self._clock = max(self._clock, float(t))

    # sensors
    def _current(self) -> RecordedCycle:
        if self._cursor < 0:
            raise RuntimeError("ReplayDriver: no tick read yet")
        return self.session.cycles[self._cursor]

    def read_frame(self) -> Frame | None:
        self._cursor += 1
        if self._cursor >= len(self.session.cycles):
            raise EndOfStream(f"recording ends after {len(self.session.cycles)} ticks")
        cyc = self.session.cycles[self._cursor]
        rec = cyc.record
        if rec.get("driver_error"):
            raise RuntimeError(f"replayed driver error: {rec['driver_error']}")
        if rec.get("now") is not None:
            self._clock = float(rec["now"])
        f = rec.get("frame")
        if f is None or cyc.depth is None:
            return None
        color = cyc.color if cyc.color is not None else np.zeros(color_shape(self.camera), np.uint8)
        return Frame(color=color, depth=cyc.depth, t_color=float(f["t_color"]), t_depth=float(f["t_depth"]),
                     seq=int(f["seq"]))

    def read_joints(self) -> JointState:
        rec = self._current().record
        q = rec["q"]
        return JointState(q=np.asarray([np.nan if v is None else v for v in q], np.float64), t=self._clock)

    def read_odometry(self) -> Odometry:
        od = self._current().record["odom"]
        x, y, yaw = (np.nan if v is None else float(v) for v in od)
        return Odometry(x=x, y=y, yaw=yaw, t=self._clock)

    def recorded_target(self) -> TargetObs:
        """The target recorded at the current tick (mask from the mask channel)."""
        cyc = self._current()
        t = cyc.record["target"]
        if t is None:
            raise ValueError("target: the recording has no target at this tick")
        nan = lambda v: np.nan if v is None else v  # noqa: E731
        mask = cyc.mask > 0 if cyc.mask is not None else np.zeros((self.camera.height, self.camera.width), bool)
        return TargetObs(found=np.bool_(t["found"]), uv=_f32([nan(v) for v in t["uv"]]), d=np.float32(nan(t["d"])),
                         wh=_f32([nan(v) for v in t["wh"]]), phi=np.float32(nan(t["phi"])),
                         theta=np.float32(nan(t["theta"])), mask=mask)

    def recorded_p_ext(self) -> np.ndarray | None:
        """The P_ext the recorded loop used at the current tick (None: none)."""
        rec = self._current().record
        return None if not rec.get("has_p_ext") else _f32(rec["p_ext"])

    # actuators
    def send_joint_rates(self, qdot) -> None:
        self.sent.append({"t": self._clock, "qdot": np.asarray(qdot, np.float32)})

    def send_wheels(self, wheels) -> None:
        self.sent.append({"t": self._clock, "wheels": np.asarray(wheels, np.float32)})

    def send_gripper(self, close: bool) -> None:
        self.sent.append({"t": self._clock, "gripper": bool(close)})

    def stop(self) -> None:
        self.sent.append({"t": self._clock, "stop": True})

    def set_command_timeout(self, timeout_s: float) -> None:
        """A recording has no actuators to time out: the bound is kept (:attr:`command_timeout`) only."""
        self.command_timeout = check_timeout(timeout_s)

    def close(self) -> None:
        pass


def loop_config(header: dict):
    """The recorded LoopConfig (periods, duration, watchdog bounds) of a session header."""
    from ariojax.hw.loop import LoopConfig
    from ariojax.hw.watchdog import WatchdogConfig
    c = dict(header["config"])
    c.pop("t0")
    c["watchdog"] = WatchdogConfig(**c["watchdog"])
    return LoopConfig(**c)


def prepare_replay(path: str | Path, perception: str = "logged"):
    """A recorded session, ready to rerun -> (ReplayDriver, Session, PlannerParams, RobotParams,
    CameraParams, the perception stage, LoopConfig): everything from the recording (see :func:`replay`)."""
    from ariojax.hw.perceive import camshift_perception, color_model_from_info, logged_perception
    session = load_session(path)
    params, robot, camera = session_params(session.header)
    driver = ReplayDriver(session, camera)
    if perception == "logged":
        stage = logged_perception(driver.recorded_target)
    elif perception == "camshift":
        info = session.header["perception"]
        if info.get("name") != "camshift" or int(session.header["config"]["color_every"]) != 1:
            raise ValueError("perception: 'camshift' replay needs a CamShift session that logged colour every cycle "
                             "(color_every = 1); use 'logged'")
        stage = camshift_perception(*color_model_from_info(info))
    else:
        raise ValueError(f"perception: expected 'logged' or 'camshift', got {perception!r}")
    return driver, session, params, robot, camera, stage, loop_config(session.header)


def replay(path: str | Path, perception: str = "logged", log_dir: str | Path | None = None, live=None):
    """Replay a recorded session through the loop -> (LoopResult, ReplayDriver, Session, replayed cycle records).

    perception 'logged' feeds the recorded targets; 'camshift' re-runs the recorded CamShift
    tracker on the recorded colour images (the session must have logged colour every cycle).
    ``live``: an ``ariojax.viz.LiveServer`` that serves the replayed session (``ariojax.hw.loop.run_loop``).
    """
    from ariojax.hw.loop import run_loop
    driver, session, params, robot, camera, stage, cfg = prepare_replay(path, perception)
    records: list[dict] = []
    result = run_loop(driver, params, robot, camera, stage, cfg, log_dir=log_dir,
                      p_ext_fn=driver.recorded_p_ext, scenario=session.header.get("scenario"),
                      driver_name="replay", session_extra={"replay_of": str(hwlog.log_path(path))},
                      on_cycle=lambda k, rec: records.append(rec), live=live)
    return result, driver, session, records


def command_bits(cmd: dict | None) -> bytes | None:
    """A command's exact bits: qdot, wheels, v_base as float32 bytes, gripper, mode (None stays None)."""
    if cmd is None:
        return None
    f32 = lambda x: np.asarray([np.nan if v is None else v for v in np.asarray(x, object).tolist()],  # noqa: E731
                               np.float32).tobytes()
    return f32(cmd["qdot"]) + f32(cmd["wheels"]) + f32(cmd["v_base"]) + bytes([bool(cmd["gripper"]),
                                                                                 int(cmd["mode"]) & 0xFF])


def compare_commands(session: Session, replayed: list[dict]) -> dict:
    """Bitwise comparison of the recorded cycles' commands with a replay's -> {compared, equal, first_mismatch}."""
    rec = [command_bits(c.record.get("command")) for c in session.cycles]
    rep = [command_bits(r.get("command")) for r in replayed]
    n = max(len(rec), len(rep))
    equal = sum(1 for a, b in zip(rec, rep) if a == b)
    first = next((i for i in range(n) if i >= len(rec) or i >= len(rep) or rec[i] != rep[i]), None)
    return {"compared": n, "equal": equal, "first_mismatch": first}  # a missing cycle counts as a mismatch
