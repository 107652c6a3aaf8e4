"""The MJX world (docs/architecture.md, "The simulated world"): scene assembly, wrist-camera rendering, sensor model,
scripted mocap paths, geometric grasping, the closed-loop rollout and its metrics.

Entry points: ``scene.build_world``, ``scene.make_scene`` / ``episode.load_scenario`` (one scene of a family),
``rollout.make_rollout``, ``validate.validate_scenes``.
"""
