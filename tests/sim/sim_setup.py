"""The sim tests' shared world and camera sizes (the session fixtures of conftest.py build them)."""

from ariojax.sim.scene import SceneSpec

SPEC = SceneSpec(target_shape="capsule", obstacle_shapes=("box", "box"))
WIDTH, HEIGHT = 40, 30
HORIZON_S = 2.5
