"""Robot side of ariojax: the driver protocol, its backends, the on-robot loop, its watchdog and logs.

Modules: :mod:`hw.driver` (RobotDriver protocol, Frame / JointState / Odometry, host-side boundary
checks), :mod:`hw.mujoco_driver` (MuJoCo C simulator of ``scenarios/ario.xml``), :mod:`hw.replay`
(plays a recorded session), :mod:`hw.realsense` (Intel RealSense camera through ``pyrealsense2``),
:mod:`hw.loop` (the single-step loop around the jitted ``plan_step``), :mod:`hw.watchdog`,
:mod:`hw.log` (MCAP session logs), :mod:`hw.pext_server` (the owner-only P_ext command socket),
:mod:`hw.faults` (fault injection: a faulty driver, a failing log, a synthetic camera). See ``docs/robot.md``.
"""
