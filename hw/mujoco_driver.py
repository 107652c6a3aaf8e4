"""MujocoDriver: the MuJoCo C simulator (``ariojax.sim.mujoco_c``) behind the RobotDriver protocol.

The simulation itself (model, physics substeps, grasping, the wrist camera) is ``MujocoSim``'s; this
adapter adds what a robot driver has around it:

- clock: simulated time. ``realtime=False`` (fast): ``now()`` is the simulation time and physics
  advances only in ``wait_until``, so the loop's computation takes no simulated time.
  ``realtime=True``: ``now()`` is the wall-clock time since its first call (the loop's start, after
  compiling), and the simulation catches up to it (stepping the held command) whenever the loop
  reads or waits, so computation costs real (simulated) time, as on the robot.
- commands are held until the next one: arm velocity servos track qdot[1:] (qdot[0], the base yaw
  rate, is realised by the wheels), wheel speeds drive the base (differential drive), the gripper
  opens or closes.
- deadman (:meth:`MujocoDriver.set_command_timeout`) in simulated time: the physics executes a
  velocity command until ``timeout`` seconds of simulated time after it was sent, then zero (as
  :meth:`MujocoDriver.stop`), so a caller that blocks (or a real-time session whose loop hangs)
  leaves the simulated robot moving for at most the bound (:attr:`MujocoDriver.deadman_trips`
  counts the expiries, :attr:`MujocoDriver.commanded` is what the actuators execute).
- frames: the simulator's colour (as BGR), its depth through the scenario's sensor model, and the
  ground-truth target mask at depth resolution as ``Frame.segmentation``.
"""

from __future__ import annotations

import time

import numpy as np

from ariojax.params import CameraParams
from ariojax.sim.mujoco_c import MujocoSim
from ariojax.sim.scene import Scene, World
from ariojax.hw.driver import Frame, JointState, Odometry, check_timeout


class MujocoDriver:
    """ARIO + a scene in MuJoCo C, stepped in real time or faster (module docstring); ``sim`` the MujocoSim."""

    def __init__(self, world: World, scene: Scene, camera: CameraParams, *, realtime: bool = False,
                 seed: int = 0, sleep=time.sleep, wall=time.monotonic):
        self.sim = MujocoSim(world, scene, camera, seed=seed)
        self.scene = scene
        self.realtime = bool(realtime)
        self._sleep, self._wall = sleep, wall
        self._qdot = np.zeros(6)
        self._v = self._w = 0.0
        self._close = False
        self._timeout: float | None = None   # deadman bound (s of simulated time), None = not armed
        self._t_command = 0.0                 # simulated time of the last velocity command
        self.deadman_trips = 0
        self._seq = -1
        self._wall0: float | None = None  # realtime: the clock starts at the first now() (the loop's start)
        self.steps = 0

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """Simulated time (fast) or wall time since the first call (realtime), s."""
        if not self.realtime:
            return self.sim.time
        if self._wall0 is None:
            self._wall0 = self._wall() - self.sim.time
        return float(self._wall() - self._wall0)

    def _advance_to(self, t: float) -> None:
        """Physics substeps until the simulated time reaches t (the held command is executed)."""
        dt = self.sim.timestep
        while self.sim.time < t - 0.5 * dt:
            self._substep()

    def wait_until(self, t: float) -> None:
        if self.realtime:
            ahead = t - self.now()
            if ahead > 0:
                self._sleep(ahead)
        self._advance_to(t)

    def _catch_up(self) -> None:
        if self.realtime:
            self._advance_to(self.now())

    def _substep(self) -> None:
        """The deadman check, then one simulator substep executing the held command."""
        if self._timeout is not None and self.sim.time >= self._t_command + self._timeout - 1e-9 and \
                (self._qdot.any() or self._v != 0.0 or self._w != 0.0):   # the deadman expires
            self._qdot = np.zeros(6)
            self._v = self._w = 0.0
            self.deadman_trips += 1
        self.sim.substep(self._qdot, self._v, self._w, self._close)
        self.steps += 1

    # ------------------------------------------------------------------ sensors
    def read_frame(self) -> Frame:
        """Render the wrist camera now (colour at color_scale x the depth resolution, depth in m)."""
        self._catch_up()
        fr = self.sim.render()
        depth = self.sim.measure(fr.depth)
        self._seq += 1
        t = self.sim.time
        return Frame(color=np.ascontiguousarray(fr.rgb[..., ::-1]), depth=depth, t_color=t, t_depth=t, seq=self._seq,
                     segmentation=fr.seg == self.sim.world.target_geom)

    def read_joints(self) -> JointState:
        self._catch_up()
        return JointState(q=self.sim.joints(), t=self.sim.time)

    def read_odometry(self) -> Odometry:
        self._catch_up()
        x, y, yaw = self.sim.base_pose()
        return Odometry(x=x, y=y, yaw=yaw, t=self.sim.time)

    # ------------------------------------------------------------------ actuators
    def send_joint_rates(self, qdot) -> None:
        self._catch_up()
        self._qdot = np.asarray(qdot, np.float64).reshape(6).copy()
        self._t_command = self.sim.time

    def send_wheels(self, wheels) -> None:
        self._catch_up()
        self._v, self._w = self.sim.twist(wheels)
        self._t_command = self.sim.time

    def set_command_timeout(self, timeout_s: float) -> None:
        """Arm the deadman: a velocity command runs for at most ``timeout_s`` s of simulated time."""
        self._timeout = check_timeout(timeout_s)
        self._t_command = self.sim.time

    def send_gripper(self, close: bool) -> None:
        self._catch_up()
        self._close = bool(close)

    def stop(self) -> None:
        """Zero base and arm velocity (the gripper keeps its state: a held object is not dropped)."""
        self._catch_up()
        self._qdot = np.zeros(6)
        self._v = self._w = 0.0

    def close(self) -> None:
        self.stop()

    # ------------------------------------------------------------------ ground truth
    @property
    def attached(self) -> bool:
        """The target is attached to the gripper."""
        return self.sim.attached

    @property
    def grasped(self) -> bool:
        """The target has been attached and lifted >= the scene's lift_height (latched: the batched sim's
        success metric); :attr:`t_grasp` is when."""
        return self.sim.grasped

    @property
    def t_grasp(self) -> float | None:
        return self.sim.t_grasp

    @property
    def commanded(self) -> tuple[np.ndarray, float, float]:
        """The executing command: (qdot (6,), forward speed m/s, yaw rate rad/s)."""
        return self._qdot.copy(), self._v, self._w

    def ground_truth(self) -> dict:
        """Simulator truth for the log: target and gripper centre (world), base pose, attached, grasped."""
        return self.sim.ground_truth()

    def scene_objects(self) -> list:
        """Table, target and active obstacles as they are now, for the session's 3D view."""
        return self.sim.scene_objects()

    def target_position(self) -> np.ndarray:
        """The target's world position (3,)."""
        return self.sim.target_position()

    def grip_position(self) -> np.ndarray:
        """The gripper centre E in the world (3,)."""
        return self.sim.grip_position()
