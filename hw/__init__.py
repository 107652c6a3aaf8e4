"""Robot side of ariojax: the driver protocol, its backends, the on-robot loop, its watchdog and logs.

Modules: :mod:`ariojax.hw.driver` (RobotDriver protocol, Frame / JointState / Odometry, host-side boundary
checks), :mod:`ariojax.hw.mujoco_driver` (the driver adapter of the MuJoCo C simulator
``ariojax.sim.mujoco_c``), :mod:`ariojax.hw.replay` (plays a recorded session), :mod:`ariojax.hw.realsense`
(Intel RealSense camera through ``pyrealsense2``), :mod:`ariojax.hw.loop` (the single-step loop around the
jitted ``plan_step``), :mod:`ariojax.hw.watchdog`, :mod:`ariojax.hw.log` (MCAP session logs),
:mod:`ariojax.hw.pext_server` (the owner-only P_ext command socket), :mod:`ariojax.hw.faults` (fault
injection: a faulty driver, a failing log, a synthetic camera). See ``docs/robot.md``.
"""
