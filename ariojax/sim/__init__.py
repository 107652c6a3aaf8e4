"""The simulated world (docs/architecture.md, "The simulated world"): scene assembly, wrist-camera rendering,
sensor model, scripted mocap paths, geometric grasping, one physics substep's world logic (``step``), the MJX
closed-loop rollout and its metrics, and the same world in MuJoCo's C simulator (``mujoco_c``).

Entry points: ``scene.build_world``, ``scene.make_scene`` / ``episode.load_scenario`` (one scene of a family),
``rollout.make_rollout``, ``mujoco_c.MujocoSim``, ``validate.validate_scenes``.
"""
