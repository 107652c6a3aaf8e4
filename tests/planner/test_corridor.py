"""ariojax.planner.corridor: the support surface and the gripper's corridor (the lm_test = 1 local minimum).

Oracles: the geometry of synthetic scenes (a horizontal table top at a known height, boxes in B0 ray-cast
from the wrist camera at the home pose, ``scenes``), hand-placed 3-D points, and the NumPy reference
``ariojax.reference.corridor``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.params import PlannerParams, camera_params, replace
from ariojax.planner import corridor as cor
from ariojax.planner.types import TargetObs
from ariojax.reference import corridor as ref

import scenes  # tests/planner is on sys.path

CAM = camera_params(80, 60)
PARAMS = PlannerParams()
TABLE_Z = 0.70
F32 = jnp.float32

support_jit = jax.jit(cor.support_height)
support_mask_jit = jax.jit(cor.support_mask, static_argnames="stride")
area_jit = jax.jit(cor.corridor_area)
points_jit = jax.jit(cor.points_in_corridor)


def _scene(home, *extra, camera=CAM):
    """Depth, target (perceived) and support of a small box on the table, seen from the home pose."""
    robot, kin = home
    boxes = [scenes.box((0.72, 0.0, TABLE_Z + 0.02), (0.04, 0.04, 0.04)), scenes.table(TABLE_Z), *extra]
    depth, mask = scenes.render(boxes, kin.p_cam, kin.r_cam, camera)
    target = scenes.perceive(depth, mask, camera)
    assert target.found
    return depth, jax.tree.map(jnp.asarray, target), target


def _jx(kin):
    return jnp.asarray(kin.r_cam, F32), jnp.asarray(kin.p_cam, F32)


@pytest.mark.parametrize("camera", [CAM, camera_params(320, 240)], ids=["80x60", "320x240"])
def test_support_height_is_the_table_under_the_target(home, camera):
    """The most populated height bin below the target is the table top's (within half a bin); its mask holds
    every table pixel and none of the target's upper part; a target not found has no support."""
    robot, kin = home
    depth, target, np_target = _scene(home, camera=camera)
    r, p = _jx(kin)
    z_s, found = support_jit(jnp.asarray(depth), target, r, p, camera)
    assert bool(found) and abs(float(z_s) - TABLE_Z) <= cor.SUPPORT_BIN / 2 + 1e-5
    z_ref, f_ref = ref.support_height(depth, np_target, kin.r_cam, kin.p_cam, camera)
    assert f_ref and float(z_s) == pytest.approx(z_ref, abs=1e-5)
    sup = np.asarray(support_mask_jit(jnp.asarray(depth), z_s, found, r, p, camera))
    table_only, _ = scenes.render([scenes.table(TABLE_Z)], kin.p_cam, kin.r_cam, camera, target=None)
    seen_table = (table_only > 0) & ~np.asarray(np_target.mask)
    assert seen_table.sum() > 100 and np.all(sup[seen_table])
    heights = ref.pixel_heights(depth, kin.r_cam, kin.p_cam, camera)
    upper = np.asarray(np_target.mask) & (heights > TABLE_Z + 2 * cor.SUPPORT_TOL)
    assert upper.sum() > 3 and not np.any(sup[upper])
    np.testing.assert_array_equal(sup, ref.support_mask(depth, z_ref, f_ref, kin.r_cam, kin.p_cam, camera))
    _, lost = support_jit(jnp.asarray(depth), replace(target, found=jnp.asarray(False)), r, p, camera)
    assert not bool(lost)


def _area(depth, target, np_target, kin, robot, exclude_support=True):
    r, p = _jx(kin)
    z_s, found = support_jit(jnp.asarray(depth), target, r, p, CAM)
    sup = support_mask_jit(jnp.asarray(depth), z_s, found & exclude_support, r, p, CAM)
    area, nearest = area_jit(jnp.asarray(depth), target, jnp.asarray(robot.e_cam, F32), sup, PARAMS, CAM)
    z_ref, f_ref = ref.support_height(depth, np_target, kin.r_cam, kin.p_cam, CAM)
    sup_ref = ref.support_mask(depth, z_ref, f_ref and exclude_support, kin.r_cam, kin.p_cam, CAM)
    a_ref, n_ref = ref.corridor_area(depth, np_target, robot.e_cam, sup_ref, PARAMS, CAM)
    assert float(area) == pytest.approx(a_ref, rel=1e-4, abs=1e-9) and float(nearest) == pytest.approx(n_ref, rel=1e-5)
    return float(area), float(nearest)


def test_corridor_is_blocked_by_a_post_and_not_by_the_supporting_table(home):
    """The target's corridor grazes the table it stands on: with the support left out nothing blocks it
    (without that exclusion the table would, by more than lm_min_area); a thin post between E and the target
    blocks it, at the post's depth."""
    robot, kin = home
    depth, target, np_target = _scene(home)
    area, nearest = _area(depth, target, np_target, kin, robot)
    assert area == 0.0 and nearest == CAM.d_max
    area_table, _ = _area(depth, target, np_target, kin, robot, exclude_support=False)
    assert area_table > 5 * PARAMS.lm_min_area
    post = scenes.box((0.62, 0.0, TABLE_Z + 0.07), (0.01, 0.015, 0.06))
    depth, target, np_target = _scene(home, post)
    area, nearest = _area(depth, target, np_target, kin, robot)
    assert area >= PARAMS.lm_min_area
    post_only, _ = scenes.render([post], kin.p_cam, kin.r_cam, CAM, target=None)
    assert post_only[post_only > 0].min() - 1e-6 <= nearest <= post_only.max() + 1e-6     # a pixel of the post


def _axis_target(d):
    """A target on the optical axis at depth d (80x60, a 5x5 mask)."""
    mask = np.zeros((CAM.height, CAM.width), bool)
    mask[28:33, 38:43] = True
    return TargetObs(found=jnp.asarray(True), uv=jnp.asarray([CAM.cx, CAM.cy], F32), d=jnp.asarray(d, F32),
                     wh=jnp.asarray([5.0, 5.0], F32), phi=jnp.asarray(0.0, F32), theta=jnp.asarray(0.0, F32),
                     mask=jnp.asarray(mask))


def test_points_in_corridor_by_hand():
    """E at 0.1 m on the optical axis, the target at 0.4 m: the corridor is the box |x| <= c_gx, |y| <= c_gy,
    0.1 <= z <= 0.4, and with the palm behind E (up to PALM_BACK) 0 <= z; a goal point replaces the target."""
    e = jnp.asarray([0.0, 0.0, 0.1], F32)
    gx, gy = PARAMS.c_gx, PARAMS.c_gy
    pts = np.array([[gx - 0.005, 0.0, 0.2], [gx + 0.005, 0.0, 0.2], [0.0, gy - 0.005, 0.3], [0.0, gy + 0.005, 0.3],
                    [0.0, 0.0, 0.05], [0.0, 0.0, 0.005], [0.0, 0.0, -0.01], [0.0, 0.0, 0.39], [0.0, 0.0, 0.41],
                    [0.0, 0.0, 0.25]])
    want = [True, False, True, False, True, True, False, True, False, True]
    ok = np.ones(len(pts), bool)
    ok[-1] = False                                     # not remembered: never counts
    want[-1] = False
    target = _axis_target(0.4)
    got = np.asarray(points_jit(jnp.asarray(pts, F32), jnp.asarray(ok), target, e, PARAMS, CAM))
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, ref.points_in_corridor(pts, ok, jax.tree.map(np.asarray, target), e, PARAMS,
                                                              CAM))
    # a nearer goal (the grasp point at 0.3 m): the point at 0.39 m is beyond it
    short = np.asarray(points_jit(jnp.asarray(pts, F32), jnp.asarray(ok), target, e, PARAMS, CAM,
                                  goal=jnp.asarray([0.0, 0.0, 0.3], F32)))
    assert not short[7] and short[0]
    lost = points_jit(jnp.asarray(pts, F32), jnp.asarray(ok), replace(target, found=jnp.asarray(False)), e, PARAMS,
                      CAM)
    assert not np.any(np.asarray(lost))


def test_corridor_area_counts_a_pixel_in_front_of_the_palm():
    """With E deeper than the nearest valid depth (e_z = 0.25 m), a pixel nearer than E inside the footprint
    about the optical axis counts (something between the camera and E); one outside the footprint does not.
    Each counts its metric area (d / fx)(d / fy)."""
    e = jnp.asarray([0.0, 0.0, 0.25], F32)
    target = _axis_target(0.6)
    depth = np.zeros((CAM.height, CAM.width), np.float32)
    depth[30, 46] = 0.2                               # x = 0.2 * 6.5 / fx: inside the footprint (not the mask)
    depth[30, 79] = 0.2                               # x ~ 0.15 m: outside
    none = jnp.zeros((CAM.height, CAM.width), bool)
    area, nearest = area_jit(jnp.asarray(depth), target, e, none, PARAMS, CAM)
    assert float(area) == pytest.approx(0.2 * 0.2 / (CAM.fx * CAM.fy), rel=1e-5)
    assert float(nearest) == pytest.approx(0.2)
    a_ref, n_ref = ref.corridor_area(depth, jax.tree.map(np.asarray, target), np.asarray(e), np.zeros((60, 80), bool),
                                     PARAMS, CAM)
    assert a_ref == pytest.approx(float(area), rel=1e-5) and n_ref == pytest.approx(0.2)


@pytest.mark.parametrize("seed", range(3))
def test_corridor_area_matches_the_reference_on_random_images(seed):
    """Random depths (invalid pixels included), a random target and E, a random support mask."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.1, 1.1, (CAM.height, CAM.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = np.nan
    mask = np.zeros(depth.shape, bool)
    mask[20:35, 30:50] = True
    target = TargetObs(found=jnp.asarray(True), uv=jnp.asarray(rng.uniform([20, 15], [60, 45]), F32),
                       d=jnp.asarray(rng.uniform(0.4, 0.9), F32), wh=jnp.asarray([20.0, 15.0], F32),
                       phi=jnp.asarray(0.0, F32), theta=jnp.asarray(0.0, F32), mask=jnp.asarray(mask))
    e = rng.uniform([-0.02, -0.02, 0.05], [0.02, 0.02, 0.15]).astype(np.float32)
    sup = rng.random(depth.shape) < 0.3
    area, nearest = area_jit(jnp.asarray(depth), target, jnp.asarray(e), jnp.asarray(sup), PARAMS, CAM)
    a_ref, n_ref = ref.corridor_area(depth, jax.tree.map(np.asarray, target), e, sup, PARAMS, CAM)
    assert a_ref > PARAMS.lm_min_area
    assert float(area) == pytest.approx(a_ref, rel=1e-4) and float(nearest) == pytest.approx(n_ref, rel=1e-5)
