"""ariojax: a reactive grasping planner for a wheeled mobile manipulator, in JAX.

After Wu, Lin, Wang, Fu, "Grasping the Object with Collision Avoidance of Wheeled Mobile
Manipulator in Dynamic Environments". See ``ariojax.planner.step.plan_step``.
"""

__version__ = "0.1.0"
