"""The on-robot loop: the jitted ``plan_step`` run single-step against a :class:`~ariojax.hw.driver.RobotDriver`.

Schedule (driver clock, from the session start t0): planner ticks at ``t0 + k dt_plan`` (10 Hz by
default) and execution ticks at ``t0 + m dt_exec`` (about 8.3 Hz by default; the paper's preset
re-plans about every 0.25 s and executes each motion about every 0.3 s). A planner tick reads the newest frame,
joints and odometry, runs perception and ``plan_step`` and stores the command; an execution tick
sends the newest stored command to the actuators, which hold it until the next execution tick. When
both fall on the same instant the planner goes first. Ticks missed because the loop ran late are
skipped (and counted), never bunched up.

Before the robot moves, ``plan_step`` is jitted (``ariojax.planner.packed.single_step``: the session's
configuration bound, inputs and outputs packed) and compiled by a warm-up call on an observation of
the session's exact shapes and dtypes (:func:`compile_step`), and the robot is stopped.

Watchdog (:mod:`ariojax.hw.watchdog`): a stale frame, a frozen camera, a non-finite value in the inputs or
the command, a driver exception, a boundary-check failure (shape / dtype / unit ``ValueError``),
a missed deadline beyond its bound, Ctrl-C (SIGINT, and SIGTERM while the loop runs in the main
thread) each call ``driver.stop()`` (zero base and arm velocity), log the reason and end the loop
with a :class:`LoopResult`. A frame that simply did not arrive (dropped) holds the previous command
for that tick, until it becomes stale. A command that is ready later than
``WatchdogConfig.command_deadline_periods`` after its tick is dropped (logged as a
``command_dropped`` event): the next execution sends zero velocity instead, until a command
arrives in time.

The stop path cannot be skipped: whatever ends the session (a fault, an exception, a failing log,
Ctrl-C), ``driver.stop()`` comes first, then the stop is logged where the log still works (each
write guarded; what cannot be written goes to stderr), then the log and the driver are closed
(``driver.close()`` always runs). A log that fails mid-session is itself a fault (``log error``).
Independent of all that, the driver's deadman (``RobotDriver.set_command_timeout``, armed before
the first tick with ``LoopConfig.deadman_periods`` execution periods) zeroes the actuators when no
fresh command arrives, also while the loop is blocked inside a driver call.

Planner time: ``obs.t = frame.t_depth - t0`` (float32 seconds since the session start; absolute
clock values would lose precision in float32).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from ariojax.params import CameraParams, PlannerParams, RobotParams
from ariojax.planner.packed import single_step
from ariojax.planner.step import init_state
from ariojax.planner.types import Command, Mode, Observation, StepInfo, TargetObs
from ariojax.hw import log as hwlog
from ariojax.hw import watchdog as wd
from ariojax.hw.driver import EndOfStream, RobotDriver, check_frame, check_joints, check_odometry
from ariojax.hw.perceive import Perception, not_found
from ariojax.hw.pext_server import PextServer, validate_pose


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Loop settings. dt_plan / dt_exec None: the PlannerParams' values (the planner assumes them).

    duration: session length on the driver clock, s; stop_after_grasp_s: end this long after the
    gripper first closes (None: run to ``duration``); color_every: log the colour image every N
    planner cycles (0 never, 1 every cycle: needed to replay CamShift); fsync: fsync the log each cycle;
    deadman_periods: the driver's command timeout in execution periods (``dt_exec``). Bad values
    raise ValueError naming the field.
    """

    dt_plan: float | None = None
    dt_exec: float | None = None
    duration: float = 30.0
    stop_after_grasp_s: float | None = None
    color_every: int = 0
    fsync: bool = True
    watchdog: wd.WatchdogConfig = wd.WatchdogConfig()
    deadman_periods: float = 2.0

    def __post_init__(self):
        for name, lo, optional in (("dt_plan", 0.0, True), ("dt_exec", 0.0, True), ("duration", 0.0, False),
                                   ("stop_after_grasp_s", None, True), ("deadman_periods", 0.0, False)):
            v = getattr(self, name)
            if v is None and optional:
                continue
            ok = not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating)) and \
                math.isfinite(float(v)) and (float(v) > lo if lo is not None else float(v) >= 0.0)
            if not ok:
                raise ValueError(f"LoopConfig.{name}: expected a finite number "
                                 f"{'> 0' if lo is not None else '>= 0'}, got {v!r}")
        if isinstance(self.color_every, bool) or not isinstance(self.color_every, (int, np.integer)) \
                or self.color_every < 0:
            raise ValueError(f"LoopConfig.color_every: expected an integer >= 0, got {self.color_every!r}")


@dataclasses.dataclass(frozen=True)
class LoopResult:
    """How a session ended.

    status 'done' | 'fault' | 'interrupted'; reason (a watchdog reason, 'duration', 'grasped',
    'end of recording'); cycles planner ticks handled, planned those that ran plan_step, skipped
    ticks missed by running late; timings (n, 5) ms per planned cycle (TIMING_NAMES: driver
    reads, perception, plan_step, total = from the inputs in hand to the command ready, log
    write); compile_s; log_path or None; grasped (the driver's verdict when it has one, else None); last_mode.
    """

    status: str
    reason: str
    cycles: int
    planned: int
    skipped: int
    timings: np.ndarray
    compile_s: float
    log_path: Path | None
    grasped: bool | None
    last_mode: int


TIMING_NAMES = ("read_ms", "perception_ms", "plan_ms", "total_ms", "log_ms")


# ----------------------------------------------------------------------------- the jitted step

def make_observation_np(depth: np.ndarray, target: TargetObs, q, t: float, p_ext) -> Observation:
    """Observation of NumPy arrays with the exact dtypes the step is compiled for."""
    has = p_ext is not None
    return Observation(depth=np.asarray(depth, np.float32), target=target, q=np.asarray(q, np.float32),
                       t=np.float32(t), p_ext=np.zeros(6, np.float32) if p_ext is None else np.asarray(p_ext, np.float32),
                       has_p_ext=np.bool_(has))


def _config_key(params: PlannerParams, robot: RobotParams, camera: CameraParams) -> tuple:
    """A hashable digest of a session's configuration: the tree structures and every leaf's bytes."""
    key = []
    for tree in (params, robot, camera):
        leaves, treedef = jax.tree.flatten(tree)
        key.append(str(treedef))
        key.extend((np.asarray(x).dtype.str, np.shape(x), np.asarray(x).tobytes()) for x in leaves)
    return tuple(key)


_SESSION_STEPS: dict[tuple, Callable] = {}   # per process: sessions of one configuration share a compiled step


def session_step(params: PlannerParams, robot: RobotParams, camera: CameraParams) -> Callable:
    """``ariojax.planner.packed.single_step`` for this configuration (the robot's call of plan_step: the
    configuration bound, the I/O packed); one per configuration and process, so that sessions of the same
    configuration share its compilation (and JAX's persistent cache, when enabled, across processes)."""
    key = _config_key(params, robot, camera)
    if key not in _SESSION_STEPS:
        _SESSION_STEPS[key] = single_step(params, robot, camera)
    return _SESSION_STEPS[key]


def compile_step(params: PlannerParams, robot: RobotParams, camera: CameraParams
                 ) -> tuple[Callable, float]:
    """The session's step ``(state, obs) -> (state, Command, StepInfo)`` (NumPy leaves), compiled by warm-up
    calls on an observation of the session's exact shapes and dtypes -> (step, seconds the warm-up took)."""
    step = session_step(params, robot, camera)
    obs = make_observation_np(np.zeros((camera.height, camera.width), np.float32), not_found(camera),
                              np.asarray(robot.q_home, np.float64), 0.0, None)
    t = time.perf_counter()
    step(init_state(robot), obs)
    obs = dataclasses.replace(obs, has_p_ext=np.bool_(True))
    step(init_state(robot), obs)
    return step, time.perf_counter() - t


def compiled_variants() -> int:
    """How many compiled variants the process's session steps hold (tests: a session adds none)."""
    return sum(step.jitted._cache_size() for step in _SESSION_STEPS.values())


def command_np(cmd: Command) -> dict:
    """Command pytree -> dict of NumPy values (qdot (6,), wheels (2,), v_base (2,) float32, gripper, mode)."""
    return {"qdot": np.asarray(cmd.qdot, np.float32), "wheels": np.asarray(cmd.wheels, np.float32),
            "v_base": np.asarray(cmd.v_base, np.float32), "gripper": bool(np.asarray(cmd.gripper)),
            "mode": int(np.asarray(cmd.mode))}


def zero_command() -> dict:
    """The stopped command (gripper open)."""
    return {"qdot": np.zeros(6, np.float32), "wheels": np.zeros(2, np.float32), "v_base": np.zeros(2, np.float32),
            "gripper": False, "mode": int(Mode.SEARCH)}


def info_np(info: StepInfo) -> dict:
    """StepInfo pytree -> dict of NumPy values."""
    return {f.name: np.asarray(getattr(info, f.name)) for f in dataclasses.fields(info)}


def target_dict(t: TargetObs) -> dict:
    """TargetObs without its mask (the mask goes to its own image channel)."""
    return {"found": bool(t.found), "uv": t.uv, "d": t.d, "wh": t.wh, "phi": t.phi, "theta": t.theta}


# ----------------------------------------------------------------------------- signals

class _Signals:
    """What :func:`_interrupts_as_keyboard` received; ``deferred``: record only, raise nothing (the stop path)."""

    def __init__(self):
        self.received: list[str] = []
        self.deferred = False

    @contextlib.contextmanager
    def hold(self):
        """Defer signals while the body runs (a log write must not be cut in half); one that arrived
        meanwhile is raised as KeyboardInterrupt once the body has finished."""
        if self.deferred:
            yield
            return
        n = len(self.received)
        self.deferred = True
        try:
            yield
        finally:
            self.deferred = False
        if len(self.received) > n:
            raise KeyboardInterrupt(self.received[-1])


@contextlib.contextmanager
def _interrupts_as_keyboard():
    """SIGINT and SIGTERM -> KeyboardInterrupt while the loop runs, and remembered: yields a
    :class:`_Signals` whose ``received`` the loop checks every iteration, so a KeyboardInterrupt that
    some code swallows (a broad ``except``, or a finaliser, where CPython drops exceptions) still stops
    the robot at the next tick; once ``deferred`` (the stop path) a signal is recorded only. Main
    thread only (elsewhere: nothing is installed, Python's own handling)."""
    sig = _Signals()
    if threading.current_thread() is not threading.main_thread():
        yield sig
        return

    def handler(signum, frame):
        sig.received.append("SIGINT (Ctrl-C)" if signum == signal.SIGINT else f"signal {signum}")
        if not sig.deferred:
            raise KeyboardInterrupt(sig.received[-1])
    old = {s_: signal.signal(s_, handler) for s_ in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield sig
    finally:
        for s_, h in old.items():
            signal.signal(s_, h)


# ----------------------------------------------------------------------------- the log, guarded

class _LogFailed(Exception):
    """The session log failed: the loop stops the robot (``log error``)."""


class _DriverFault(Exception):
    """A driver call outside a tick failed (the set-up stop, the clock, the deadman)."""


class _SessionLog:
    """The loop's view of the session writer (None: no log). The first failure is kept in
    :attr:`error`; after it nothing more is written. :meth:`write` / :meth:`flush` raise
    :class:`_LogFailed` (the loop's fault); :meth:`try_write` and :meth:`close` never raise (the stop path)."""

    def __init__(self, writer: hwlog.SessionWriter | hwlog.LivePublisher | None = None):
        self.writer = writer
        self.error: str | None = None
        self.hold = contextlib.nullcontext   # the loop's _Signals.hold: no signal cuts a write in half

    def _call(self, fn, *args) -> None:
        if self.writer is None:
            return
        if self.error is not None:
            raise _LogFailed(self.error)
        with self.hold():
            try:
                fn(*args)
            except Exception as e:  # noqa: BLE001 - whatever the writer raises ends the session the same way
                self.error = f"{type(e).__name__}: {e}"
                raise _LogFailed(self.error) from e

    def write(self, topic: str, t: float, payload) -> None:
        self._call(lambda: self.writer.write(topic, t, payload))

    def flush(self) -> None:
        self._call(lambda: self.writer.flush())

    def try_write(self, topic: str, t: float, payload: dict) -> bool:
        """Write and flush one message; False (nothing raised) when it could not be written."""
        try:
            self.write(topic, t, payload)
            self.flush()
            return self.writer is not None
        except Exception:  # noqa: BLE001
            return False

    def close(self) -> str | None:
        """Close the writer (after a failure: as it is, readable up to its last commit); the error or None."""
        if self.writer is None:
            return None
        try:
            if self.error is None:
                self.writer.close()
            else:
                self.writer.abort()
        except Exception as e:  # noqa: BLE001
            return f"{type(e).__name__}: {e}"
        return None


def _stderr(lines: list[str]) -> None:
    """The last resort for what the log could not keep (never raises)."""
    try:
        sys.stderr.write("".join(f"hw.loop: {line}\n" for line in lines))
        sys.stderr.flush()
    except Exception:  # noqa: BLE001
        pass


def _shutdown(driver, log: _SessionLog, t: float, cycle: int, status: str, reason: str) -> None:
    """The stop path: ``driver.stop()`` (up to 3 tries) before anything else, then the zero command and
    the stop event logged (guarded), the log closed, ``driver.close()``; what could not be logged, and
    any failure of these steps, on stderr. Never raises."""
    stop_error = None
    for _ in range(3):
        try:
            driver.stop()
            stop_error = None
            break
        except BaseException as e:  # noqa: BLE001 - a KeyboardInterrupt in the stop path must not skip it
            stop_error = f"{type(e).__name__}: {e}"
    t = t if math.isfinite(t) else 0.0
    z = zero_command()
    logged = log.try_write(hwlog.TOPIC_EXEC, t, {"t": t, "cycle": cycle, "qdot": z["qdot"], "wheels": z["wheels"],
                                                 "gripper": z["gripper"], "stop": True})
    try:
        trips = getattr(driver, "deadman_trips", None)
        trips = None if trips is None else int(trips)
    except Exception:  # noqa: BLE001 - a report, never a reason to skip the rest of the stop path
        trips = None
    logged &= log.try_write(hwlog.TOPIC_EVENT, t, {"t": t, "kind": "stop", "detail": reason, "data": {
        "status": status, "stop_error": stop_error, "deadman_trips": trips}})
    close_error = log.close()
    driver_error = None
    try:
        driver.close()
    except BaseException as e:  # noqa: BLE001
        driver_error = f"{type(e).__name__}: {e}"
    if (log.writer is not None and (not logged or log.error or close_error)) or stop_error or driver_error:
        lines = [f"session {status}: {reason}"]
        lines += [f"the session log failed: {log.error}"] if log.error else []
        lines += ["the stop was not logged"] if log.writer is not None and not logged else []
        lines += [f"closing the session log failed: {close_error}"] if close_error else []
        lines += [f"driver.stop() failed: {stop_error}"] if stop_error else ["the robot was stopped (driver.stop())"]
        lines += [f"driver.close() failed: {driver_error}"] if driver_error else []
        _stderr(lines)


# ----------------------------------------------------------------------------- the loop

@dataclasses.dataclass(frozen=True)
class _Tick:
    """One planner tick's outcome: the cycle record, images to log, a stop reason or None, and whether the
    command was dropped for being late (``dropped``: the reason)."""

    record: dict
    depth: np.ndarray | None
    color: np.ndarray | None
    mask: np.ndarray | None
    reason: str | None
    planned: bool
    dropped: str | None = None


@dataclasses.dataclass(frozen=True)
class TickState:
    """What one planner tick hands the next: the planner's state (PlannerState), the watchdog's
    (``watchdog.WatchdogState``) and the perception stage's (``Perception.state`` and on)."""

    planner: Any
    watchdog: wd.WatchdogState
    perception: Any


@dataclasses.dataclass(frozen=True)
class TickInputs:
    """One planner tick's inputs besides the driver's readings: the cycle ``k``, its time ``t_tick`` (driver
    clock), the command executing (``latest``: the frozen-camera rule asks whether the robot moves) and the
    P_ext ``pose`` (the socket's newest, else the fixed one, else None)."""

    k: int
    t_tick: float
    latest: dict
    pose: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class TickContext:
    """What stays fixed over a session's ticks: the driver, camera, perception stage, loop config, the
    compiled ``step(state, obs)``, the planner period, the session's start ``t0`` and, for a replay,
    ``p_ext_fn`` (the recorded P_ext, read after the tick's frame)."""

    driver: Any
    camera: CameraParams
    perception: Perception
    cfg: LoopConfig
    step: Callable
    dt_plan: float
    t0: float
    p_ext_fn: Callable[[], np.ndarray | None] | None = None


def planner_tick(ctx: TickContext, state: TickState, inp: TickInputs) -> tuple[TickState, _Tick]:
    """One planner tick (reads, checks, perception, plan_step) -> (the next TickState, the tick's outcome).

    The planner's state advances only on a planned cycle with a finite command; the watchdog's and the
    perception's as far as the tick got. No exception escapes but KeyboardInterrupt and EndOfStream."""
    rec = {"cycle": inp.k, "t_tick": inp.t_tick, "now": None, "t": None, "planned": False, "frame": None, "q": None,
           "odom": None, "target": None, "p_ext": None, "has_p_ext": False, "command": None, "info": None,
           "timing": {}, "reason": None}
    r0 = time.perf_counter()
    try:
        frame = ctx.driver.read_frame()
        js = ctx.driver.read_joints()
        od = ctx.driver.read_odometry()
        now = float(ctx.driver.now())
        truth = getattr(ctx.driver, "ground_truth", None)
        if callable(truth):  # simulator truth, logged for analysis only
            rec["sim"] = truth()
    except (KeyboardInterrupt, EndOfStream):
        raise
    except Exception as e:
        rec["reason"] = f"driver exception: {type(e).__name__}: {e}"
        rec["driver_error"] = f"{type(e).__name__}: {e}"
        return state, _Tick(rec, None, None, None, rec["reason"], False)
    c0 = time.perf_counter()
    rec["timing"] = {"read_ms": 1e3 * (c0 - r0)}
    rec["now"] = now
    rec["q"] = None if js is None else np.asarray(js.q)
    rec["odom"] = None if od is None else [od.x, od.y, od.yaw]
    if frame is not None:
        rec["frame"] = {"seq": int(frame.seq), "t_color": float(frame.t_color), "t_depth": float(frame.t_depth)}

    depth = None if frame is None else frame.depth
    color = None if frame is None else frame.color
    wstate, pstate = state.watchdog, state.perception

    def stop_tick(r):   # the state as far as this tick got (watchdog, perception)
        rec["reason"] = r
        return TickState(state.planner, wstate, pstate), _Tick(
            rec, depth if isinstance(depth, np.ndarray) else None, color if isinstance(color, np.ndarray) else None,
            None, r, False)

    try:
        check_joints(js)
        check_odometry(od)
        if frame is not None:
            check_frame(frame, ctx.camera)
    except ValueError as e:
        return stop_tick(f"invalid input: {e}")
    wstate, r = wd.check_deadline(wstate, now, inp.t_tick, ctx.dt_plan, ctx.cfg.watchdog)
    if r:
        return stop_tick(r)
    moving = bool(np.any(inp.latest["qdot"] != 0) or np.any(inp.latest["wheels"] != 0))
    wstate, r = wd.check_frame(wstate, frame, now, ctx.dt_plan, ctx.cfg.watchdog, moving)
    if r:
        return stop_tick(r)
    r = wd.check_finite(**{"frame.depth": depth, "joints.q": js.q, "odometry": rec["odom"]})
    if r:
        return stop_tick(r)
    if frame is None:
        rec["timing"]["total_ms"] = 1e3 * (time.perf_counter() - c0)
        return TickState(state.planner, wstate, pstate), _Tick(rec, None, None, None, None, False)

    c1 = time.perf_counter()
    try:
        pstate, target = ctx.perception.fn(pstate, frame, ctx.camera)
    except ValueError as e:
        return stop_tick(f"invalid input: {e}")
    c2 = time.perf_counter()
    rec["target"] = target_dict(target)
    r = wd.check_finite(**{f"target.{n}": getattr(target, n) for n in ("uv", "d", "wh", "phi", "theta")})
    if r:
        return stop_tick(r)
    pose = ctx.p_ext_fn() if ctx.p_ext_fn is not None else inp.pose
    t_rel = float(frame.t_depth) - ctx.t0
    rec.update(t=float(np.float32(t_rel)), p_ext=None if pose is None else np.asarray(pose, np.float32),
               has_p_ext=pose is not None)
    obs = make_observation_np(frame.depth, target, js.q, t_rel, pose)
    new_state, cmd, info = ctx.step(state.planner, obs)
    cmd, info = command_np(cmd), info_np(info)
    c3 = time.perf_counter()
    rec.update(planned=True, command=cmd, info=info)
    rec["timing"].update(perception_ms=1e3 * (c2 - c1), plan_ms=1e3 * (c3 - c2), total_ms=1e3 * (c3 - c0))
    r = wd.check_finite(**{"command.qdot": cmd["qdot"], "command.wheels": cmd["wheels"],
                           "command.v_base": cmd["v_base"]})
    if r:
        return TickState(state.planner, wstate, pstate), _Tick(rec, frame.depth, color, target.mask, r, True)
    state = TickState(new_state, wstate, pstate)
    try:
        t_ready = float(ctx.driver.now())
    except (KeyboardInterrupt, EndOfStream):
        raise
    except Exception as e:
        rec["reason"] = f"driver exception: {type(e).__name__}: {e}"
        return state, _Tick(rec, frame.depth, color, target.mask, rec["reason"], True)
    rec["t_ready"] = t_ready
    dropped = wd.check_command_deadline(t_ready, inp.t_tick, ctx.dt_plan, ctx.cfg.watchdog)
    rec["dropped"] = dropped
    return state, _Tick(rec, frame.depth, color, target.mask, None, True, dropped)


def _session_record(driver_name: str, scenario, cfg: LoopConfig, params: PlannerParams, robot: RobotParams,
                    camera: CameraParams, perception: Perception, t0: float, dt_plan: float, dt_exec: float,
                    extra: dict | None) -> dict:
    fields = lambda obj: {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}  # noqa: E731
    return {"driver": driver_name, "scenario": None if scenario is None else str(scenario),
            "config": {**dataclasses.asdict(cfg), "dt_plan": dt_plan, "dt_exec": dt_exec, "t0": t0},
            "params": fields(params), "robot": {k: np.asarray(v) for k, v in fields(robot).items()},
            "camera": fields(camera), "perception": {"name": perception.name, **perception.info},
            "started_unix": time.time(), **(extra or {})}


def run_loop(driver: RobotDriver, params: PlannerParams, robot: RobotParams, camera: CameraParams,
             perception: Perception, cfg: LoopConfig = LoopConfig(), *, log_dir: str | Path | None = None,
             p_ext: np.ndarray | None = None, pext_server: PextServer | None = None,
             p_ext_fn: Callable[[], np.ndarray | None] | None = None, scenario=None,
             driver_name: str = "", session_extra: dict | None = None,
             on_cycle: Callable[[int, dict], None] | None = None, live=None) -> LoopResult:
    """Run the loop until the duration, the grasp hold, the end of a recording, a fault or Ctrl-C.

    P_ext per cycle: ``p_ext_fn()`` when given (replay), else the newest pose accepted by
    ``pext_server``, else ``p_ext`` (scenario file / ``--p-ext``; checked by
    ``ariojax.hw.pext_server.validate_pose`` like the socket's), else none (the planner's home pose).
    ``on_cycle(k, record)`` is called after each logged planner tick (tests, progress). ``live``: an
    ``ariojax.viz.LiveServer`` (``ariojax.hw.log.live_server``) that gets every message of the session as the
    log does (with or without ``log_dir``), for Foxglove's WebSocket clients.

    The loop owns the driver from the call on: it ends with the stop path (module docstring) and
    ``driver.close()`` whatever happens. Errors before the first tick (a bad P_ext, a driver without
    a deadman, a log directory that cannot be written, a compile error) are raised after the stop
    path; everything after ends in the returned LoopResult.
    """
    log = _SessionLog()
    shut_down = False
    try:
        dt_plan = float(params.dt_plan if cfg.dt_plan is None else cfg.dt_plan)
        dt_exec = float(params.dt_exec if cfg.dt_exec is None else cfg.dt_exec)
        if not (math.isfinite(dt_plan) and math.isfinite(dt_exec) and dt_plan > 0 and dt_exec > 0):
            raise ValueError(f"LoopConfig: dt_plan and dt_exec must be finite and positive, got {dt_plan}, {dt_exec}")
        if p_ext is not None:
            p_ext = validate_pose(p_ext, robot, "p_ext")
        if not callable(getattr(driver, "set_command_timeout", None)):
            raise ValueError(f"driver {type(driver).__name__}: no set_command_timeout (the deadman every "
                             "RobotDriver must have; docs/robot.md, 'Writing a driver')")
        deadman_s = float(cfg.deadman_periods * dt_exec)
        step, compile_s = compile_step(params, robot, camera)
        if perception.warm_up is not None:
            perception.warm_up(camera)
        visuals = None
        if log_dir is not None or live is not None:
            visuals = hwlog.CycleVisuals(robot, camera, params, color=cfg.color_every > 0)
            visuals.warm_up()
        if log_dir is not None:
            kw = {} if live is None else {"channels": live.channels}
            log = _SessionLog(hwlog.SessionWriter(log_dir, fsync=cfg.fsync, **kw))
        elif live is not None:
            log = _SessionLog(hwlog.LivePublisher(live.channels))
        with _interrupts_as_keyboard() as sig:
            result = _run(driver, params, robot, camera, perception, cfg, log, dt_plan, dt_exec, deadman_s, step,
                          compile_s, p_ext, pext_server, p_ext_fn, scenario, driver_name, session_extra, on_cycle,
                          sig, visuals)
            shut_down = True   # _run ended with the stop path
        return result
    finally:
        if not shut_down:
            err = sys.exc_info()[1]
            _shutdown(driver, log, _now_or(driver, 0.0), 0, "fault",
                      f"set-up error: {type(err).__name__}: {err}" if err is not None else "set-up error")


def _run(driver, params, robot, camera, perception, cfg, log: _SessionLog, dt_plan, dt_exec, deadman_s, step,
         compile_s, p_ext, pext_server, p_ext_fn, scenario, driver_name, session_extra, on_cycle,
         sig: _Signals, visuals: hwlog.CycleVisuals | None = None) -> LoopResult:
    """The session proper, from the first ``driver.stop()`` to the stop path (:func:`run_loop`)."""
    log.hold = sig.hold
    scene_objects = getattr(driver, "scene_objects", None)   # a simulator's bodies, for the 3D view
    scene_objects = scene_objects if callable(scene_objects) else None

    def event(t, kind, detail=None, data=None):
        log.write(hwlog.TOPIC_EVENT, t, {"t": t, "kind": kind, "detail": detail, "data": data})

    def send(t, cycle, command):
        """Send a command to the actuators, log it."""
        driver.send_joint_rates(command["qdot"].astype(np.float64))
        driver.send_wheels(command["wheels"].astype(np.float64))
        driver.send_gripper(command["gripper"])
        log.write(hwlog.TOPIC_EXEC, t, {"t": t, "cycle": cycle, "qdot": command["qdot"], "wheels": command["wheels"],
                                        "gripper": command["gripper"], "stop": False})

    planner0 = init_state(robot)
    socket_pose: np.ndarray | None = None
    latest = zero_command()
    latest_cycle = -1               # the cycle whose command ``latest`` is (-1: none yet)
    timings: list[list[float]] = []
    status, reason = "done", "duration"
    k = m = 0
    cycles = planned = skipped = 0
    t_grasp = None
    t0 = float("nan")
    late_bound = cfg.watchdog.command_deadline_periods * dt_plan

    try:
        try:
            driver.stop()
            t0 = float(driver.now())
            driver.set_command_timeout(deadman_s)
        except (KeyboardInterrupt, EndOfStream):
            raise
        except Exception as e:
            raise _DriverFault(f"driver exception: {type(e).__name__}: {e}") from e
        tick_state = TickState(planner=planner0, watchdog=wd.WatchdogState(t_start=t0), perception=perception.state)
        ctx = TickContext(driver, camera, perception, cfg, step, dt_plan, t0, p_ext_fn)
        log.write(hwlog.TOPIC_SESSION, t0, _session_record(driver_name, scenario, cfg, params, robot, camera,
                                                           perception, t0, dt_plan, dt_exec, session_extra))
        event(t0, "start", f"plan_step compiled in {compile_s:.2f} s",
              {"compile_s": compile_s, "deadman_s": deadman_s, "command_deadline_s": late_bound})
        log.flush()
        while True:
            if sig.received:   # an interrupt that was caught and dropped on its way up
                raise KeyboardInterrupt(sig.received[0])
            t_plan, t_exec = t0 + k * dt_plan, t0 + m * dt_exec
            t_next = min(t_plan, t_exec)
            if t_next > t0 + cfg.duration + 1e-9:
                status, reason = "done", "duration"
                break
            if t_grasp is not None and cfg.stop_after_grasp_s is not None and \
                    t_next >= t_grasp + cfg.stop_after_grasp_s:
                status, reason = "done", "grasped"
                break
            driver.wait_until(t_next)
            if t_plan <= t_exec + 1e-9:          # the same instant up to rounding: the planner first
                if pext_server is not None:
                    events = pext_server.poll()
                    last = max((i for i, ev in enumerate(events) if ev.kind in ("accepted", "cleared")), default=None)
                    for i, ev in enumerate(events):   # the newest pose of the tick wins
                        if i == last:
                            socket_pose = ev.pose if ev.kind == "accepted" else None
                        event(t_plan, f"p_ext_{ev.kind}", ev.error,
                              {"pose": ev.pose, "peer": ev.peer, "applied": i == last})
                tick_state, res = planner_tick(ctx, tick_state, TickInputs(
                    k, t_plan, latest, socket_pose if socket_pose is not None else p_ext))
                cycles += 1
                l0 = time.perf_counter()
                if res.depth is not None:
                    log.write(hwlog.TOPIC_DEPTH, t_plan, hwlog.raw_image(res.depth, "32FC1", t_plan))
                if res.mask is not None:
                    log.write(hwlog.TOPIC_MASK, t_plan, hwlog.raw_image(res.mask.astype(np.uint8) * 255,
                                                                        "mono8", t_plan))
                if res.color is not None and cfg.color_every > 0 and k % cfg.color_every == 0:
                    log.write(hwlog.TOPIC_COLOR, t_plan, hwlog.raw_image(res.color, "bgr8", t_plan))
                if not res.planned and res.reason is None:
                    event(t_plan, "frame_dropped", "no new frame: previous command held")
                if res.dropped is not None:
                    event(t_plan, "command_dropped", res.dropped, {"cycle": k, "t_ready": res.record["t_ready"]})
                log.write(hwlog.TOPIC_CYCLE, t_plan, res.record)
                if visuals is not None and res.planned and log.writer is not None:
                    objects = scene_objects() if scene_objects is not None else None
                    for topic, msg in visuals.messages(t_plan, res.record, objects):
                        log.write(topic, t_plan, msg)
                res.record["timing"]["log_ms"] = 1e3 * (time.perf_counter() - l0)
                if res.planned:
                    planned += 1
                    tm = res.record["timing"]
                    timings.append([tm[n] for n in TIMING_NAMES])
                if on_cycle is not None:
                    on_cycle(k, res.record)
                if res.reason is not None:
                    status, reason = "fault", res.reason
                    break
                if res.planned and res.dropped is None:
                    latest, latest_cycle = res.record["command"], k
                    if latest["gripper"] and t_grasp is None:
                        t_grasp = t_plan
                elif res.dropped is not None:   # too late to execute: hold still (gripper as it is)
                    latest = dict(latest, qdot=np.zeros(6, np.float32), wheels=np.zeros(2, np.float32),
                                  v_base=np.zeros(2, np.float32))
                    latest_cycle = k
                log.flush()
                k += 1
                # ticks already past when this cycle's command was ready (else when it read its inputs)
                now = res.record.get("t_ready", res.record["now"])
                while now is not None and t0 + k * dt_plan < now - 1e-9:
                    k += 1
                    skipped += 1
            else:
                try:
                    send(t_exec, latest_cycle, latest)
                except (KeyboardInterrupt, EndOfStream, _LogFailed):
                    raise
                except Exception as e:
                    status, reason = "fault", f"driver exception: {type(e).__name__}: {e}"
                    break
                log.flush()
                m += 1
                now_e = _now_or(driver, t_exec)
                while t0 + m * dt_exec < now_e - 1e-9:  # late: skip, never bunch executions up
                    m += 1
    except KeyboardInterrupt as e:
        status, reason = "interrupted", f"interrupt: {e or 'SIGINT (Ctrl-C)'}"
    except EndOfStream:
        status, reason = "done", "end of recording"
    except _DriverFault as e:
        status, reason = "fault", str(e)
    except _LogFailed as e:
        status, reason = "fault", f"log error: {e}"
    except Exception as e:  # a bug in the loop itself: stop the robot, keep the traceback
        status, reason = "fault", f"loop error: {type(e).__name__}: {e}"
        log.try_write(hwlog.TOPIC_EVENT, _now_or(driver, t0), {"t": _now_or(driver, t0), "kind": "error",
                                                               "detail": traceback.format_exc(), "data": None})
    sig.deferred = True
    _shutdown(driver, log, _now_or(driver, t0), k, status, reason)
    grasped = getattr(driver, "grasped", None)
    return LoopResult(status=status, reason=reason, cycles=cycles, planned=planned, skipped=skipped,
                      timings=np.asarray(timings, np.float64).reshape(-1, len(TIMING_NAMES)), compile_s=compile_s,
                      log_path=None if log.writer is None else log.writer.path,
                      grasped=None if grasped is None else bool(grasped), last_mode=int(latest["mode"]))


def _now_or(driver: RobotDriver, default: float) -> float:
    """driver.now(), or ``default`` when the driver cannot tell."""
    try:
        return float(driver.now())
    except Exception:
        return default


# ----------------------------------------------------------------------------- statistics

def latency_stats(timings: np.ndarray) -> dict:
    """Median and p99 (ms) of each timing column: {name: {"median": .., "p99": .., "max": ..}}."""
    out = {}
    for i, name in enumerate(TIMING_NAMES):
        col = timings[:, i] if len(timings) else np.zeros(0)
        out[name] = {"median": float(np.median(col)) if col.size else float("nan"),
                     "p99": float(np.percentile(col, 99)) if col.size else float("nan"),
                     "max": float(np.max(col)) if col.size else float("nan")}
    return out


def format_latency(timings: np.ndarray) -> str:
    """A small table of per-cycle latency statistics."""
    stats = latency_stats(timings)
    lines = [f"per-cycle latency over {len(timings)} planned cycles (ms)",
             f"{'stage':<14}{'median':>10}{'p99':>10}{'max':>10}"]
    for name in TIMING_NAMES:
        s = stats[name]
        lines.append(f"{name[:-3]:<14}{s['median']:>10.3f}{s['p99']:>10.3f}{s['max']:>10.3f}")
    return "\n".join(lines)
