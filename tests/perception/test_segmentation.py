"""ariojax.perception.segmentation: the simulator's seam (rgb, depth, seg) -> TargetObs."""

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.params import camera_params
from ariojax.perception import segmentation as ps
from ariojax.perception.target import target_from_mask

CAM = camera_params(80, 60)


def test_segmentation_seam():
    seg = np.full((60, 80), 3, np.int32)
    seg[10:20, 10:20] = 7
    depth = jnp.full((60, 80), 0.5, jnp.float32)
    t = ps.target_from_segmentation(None, depth, jnp.asarray(seg), 7, CAM)
    assert bool(t.found) and np.array_equal(np.asarray(t.mask), seg == 7)
    np.testing.assert_allclose(t.uv, [14.5, 14.5])
    assert float(t.d) == 0.5 and float(t.phi) == 0.0           # a square: isotropic
    # the perception function of the rollout: jittable, the same values as the measurement of the mask
    perceive = jax.jit(ps.segmentation_perception(7, CAM, min_px=3))
    u = perceive(jnp.zeros((60, 80, 3), jnp.uint8), depth, jnp.asarray(seg))
    want = target_from_mask(seg == 7, depth, CAM, 3)
    for a, b in zip(jax.tree.leaves(u), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_min_px_and_fit_theta():
    seg = np.zeros((60, 80), np.int32)
    seg[30, 40:42] = 5                                           # 2 pixels
    depth = jnp.full((60, 80), 0.5, jnp.float32)
    assert not bool(ps.target_from_segmentation(None, depth, seg, 5, CAM, min_px=3).found)
    assert bool(ps.target_from_segmentation(None, depth, seg, 5, CAM, min_px=2).found)
    seg[20:40, 30:50] = 5
    u, _ = np.meshgrid(np.arange(80.0), np.arange(60.0))
    tilted = jnp.asarray(0.5 + 0.002 * (u - CAM.cx), jnp.float32)
    assert abs(float(ps.target_from_segmentation(None, tilted, seg, 5, CAM).theta)) > 0.1
    assert float(ps.target_from_segmentation(None, tilted, seg, 5, CAM, fit_theta=False).theta) == 0.0


def test_the_jax_detectors_and_the_planner_import_no_opencv_simulator_or_robot_code():
    """The colour and segmentation detectors, the rollout and plan_step load without OpenCV; the
    detectors and the planner without MuJoCo, ``sim`` or ``hw``."""
    import subprocess
    import sys

    code = ("import sys; import ariojax.perception.segmentation, ariojax.perception.color, ariojax.planner.step; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('cv2', 'mujoco') "
            "or m.startswith(('ariojax.sim', 'ariojax.hw'))]; assert not bad, bad; "
            "import ariojax.sim.rollout; assert 'cv2' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
