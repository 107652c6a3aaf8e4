"""ariojax.planner.memory: obstacle points the camera can no longer show (the blind zone, the view left).

Oracles: synthetic scenes ray-cast from a camera that moves (``scenes``: a wall behind an obstacle block,
the camera looking along B0 z), hand-derived positions, and the NumPy reference ``ariojax.reference.memory``.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import memory as mem
from ariojax.reference import memory as ref
from ariojax.reference.corridor import valid

import scenes  # tests/planner is on sys.path

CAM = camera_params(80, 60)
PARAMS = PlannerParams()
F32 = jnp.float32
EYE = np.eye(3)
WALL = scenes.box((0.0, 0.0, 0.95), (3.0, 3.0, 0.1))          # its face at z = 0.9
BLOCK = scenes.box((0.04, 0.0, 0.31), (0.04, 0.04, 0.02))     # its face at z = 0.30, right of the axis

update_jit = jax.jit(mem.update)
hidden_jit = jax.jit(mem.hidden)


def _frame(boxes, p_cam, r=EYE):
    depth, _ = scenes.render(boxes, p_cam, r, CAM, target=None)
    return depth, valid(depth, CAM)


def _step(m, boxes, p_cam, t, params=PARAMS, live=True, shift=np.zeros(3), support_z=-np.inf, r=EYE):
    """One memory update on the JAX memory and the reference's, compared; returns (JAX, reference, hidden)."""
    jm, rm = m
    depth, obstacle = _frame(boxes, p_cam, r)
    args = (depth, obstacle, support_z, r, np.asarray(p_cam, float), t, live, shift)
    jm = update_jit(jm, *(jnp.asarray(a, F32) if np.ndim(a) or isinstance(a, float) else a for a in args[:2]),
                    jnp.asarray(support_z, F32), jnp.asarray(r, F32), jnp.asarray(p_cam, F32), jnp.asarray(t, F32),
                    jnp.asarray(live), jnp.asarray(shift, F32), params, CAM)
    rm = ref.update(rm, *args, params, CAM)
    ok = np.asarray(jm.ok)
    np.testing.assert_array_equal(ok, rm.ok)
    np.testing.assert_allclose(np.asarray(jm.p)[ok], rm.p[ok], atol=1e-5)
    np.testing.assert_allclose(np.asarray(jm.t)[ok], rm.t[ok], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(jm.sup)[ok], rm.sup[ok])
    pts = (np.asarray(jm.p, float) - np.asarray(p_cam, float)) @ r
    hid = np.asarray(hidden_jit(jm, jnp.asarray(pts, F32), jnp.asarray(depth), CAM))
    np.testing.assert_array_equal(hid, ref.hidden(rm, pts, depth, CAM))
    return (jm, rm), hid


def _empty():
    return mem.empty_memory(), ref.empty_memory()


def test_memory_keeps_a_point_that_went_into_the_blind_zone():
    """The camera sees a block 0.30 m ahead, then moves 0.2 m toward it: the block is now nearer than d_min
    (invalid pixels), the remembered point stays where it was in B0 and is hidden (the frame cannot show it)."""
    m, _ = _step(_empty(), [WALL, BLOCK], [0.0, 0.0, 0.0], 1.0)
    held = np.asarray(m[0].ok) & (np.abs(np.asarray(m[0].p)[:, 2] - 0.30) < 1e-4)
    assert held.sum() >= 1
    first = np.asarray(m[0].p)[held]
    assert np.all(np.abs(first[:, 0] - 0.04) <= 0.02 + 1e-6) and np.all(np.abs(first[:, 1]) <= 0.02 + 1e-6)
    m, hid = _step(m, [WALL, BLOCK], [0.0, 0.0, 0.2], 1.1)
    kept = np.asarray(m[0].ok) & (np.abs(np.asarray(m[0].p)[:, 2] - 0.30) < 1e-4)
    np.testing.assert_array_equal(kept, held)
    np.testing.assert_allclose(np.asarray(m[0].p)[kept], first, atol=1e-6)
    np.testing.assert_allclose(np.asarray(m[0].t)[kept], 1.0)     # seen then, kept since
    assert np.all(hid[kept])
    # (the only other hidden points: wall points behind the block, which now covers them with invalid pixels)
    others = hid & ~kept
    assert np.allclose(np.asarray(m[0].p)[others, 2], 0.9, atol=1e-4) and np.all(np.asarray(m[0].t)[others] == 1.0)
    # mem_hold_s later it is dropped (the slot takes what its cell shows)
    m, _ = _step(m, [WALL, BLOCK], [0.0, 0.0, 0.2], 1.0 + PARAMS.mem_hold_s + 0.05)
    assert not np.any(np.asarray(m[0].ok) & (np.abs(np.asarray(m[0].p)[:, 2] - 0.30) < 1e-4))


def test_memory_drops_a_point_the_camera_sees_free_space_behind():
    """The block leaves: where its remembered point projects the camera sees the wall, deeper by more than
    MEM_TOL, so the point is dropped and its slot takes the cell's nearest pixel (the wall)."""
    m, _ = _step(_empty(), [WALL, BLOCK], [0.0, 0.0, 0.0], 1.0)
    assert np.any(np.abs(np.asarray(m[0].p)[:, 2] - 0.30) < 1e-4)
    m, hid = _step(m, [WALL], [0.0, 0.0, 0.0], 1.1)
    z = np.asarray(m[0].p)[np.asarray(m[0].ok), 2]
    assert z.size == mem.memory_grid_size() and np.allclose(z, 0.9, atol=1e-4)
    assert not np.any(hid)


def test_memory_follows_the_base_and_freezes_when_not_live():
    """The base's commanded motion shifts the remembered points (B0 moves with the base); a frame that is not
    live (the target held) changes nothing else, even one that would contradict them."""
    m, _ = _step(_empty(), [WALL, BLOCK], [0.0, 0.0, 0.0], 1.0)
    before = np.asarray(m[0].p).copy()
    ok = np.asarray(m[0].ok).copy()
    shift = np.array([0.01, -0.02, 0.0])
    m, hid = _step(m, [WALL], [0.0, 0.0, 0.0], 1.1, live=False, shift=shift)
    np.testing.assert_array_equal(np.asarray(m[0].ok), ok)
    np.testing.assert_allclose(np.asarray(m[0].p)[ok], before[ok] - shift, atol=1e-6)


def test_memory_marks_support_points_and_is_empty_when_off():
    """Points at or below the support height + SUPPORT_TOL are marked as support; mem_on = 0 (the paper)
    remembers nothing."""
    m, _ = _step(_empty(), [WALL, BLOCK], [0.0, 0.0, 0.0], 1.0, support_z=0.85)
    z = np.asarray(m[0].p)[:, 2]
    ok = np.asarray(m[0].ok)
    np.testing.assert_array_equal(np.asarray(m[0].sup)[ok], z[ok] <= 0.85 + 0.02)
    assert np.any(np.asarray(m[0].sup)[ok]) and not np.all(np.asarray(m[0].sup)[ok])
    m, _ = _step(_empty(), [WALL, BLOCK], [0.0, 0.0, 0.0], 1.0, params=paper_params())
    assert not np.any(np.asarray(m[0].ok))


def test_memory_matches_the_reference_over_a_moving_camera():
    """Eight frames from a camera that turns and advances among blocks (some leaving the view or coming
    nearer than d_min), the base moving, one frame not live: the same slots, points, times and flags."""
    rng = np.random.default_rng(2)
    blocks = [scenes.box(rng.uniform([-0.2, -0.15, 0.3], [0.2, 0.15, 0.6]), rng.uniform(0.03, 0.1, 3))
              for _ in range(5)]
    m = _empty()
    params = replace(PARAMS, mem_hold_s=0.45)
    p = np.zeros(3)
    seen_hidden = 0
    for k in range(8):
        yaw = 0.08 * k
        r = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        p = p + np.array([0.0, 0.0, 0.04])
        shift = np.array([0.005, 0.0, 0.0]) * (k % 2)
        blocks = scenes.shift(blocks, shift[:2])
        m, hid = _step(m, [WALL, *blocks], p, 0.1 * k, params=params, live=k != 5, shift=shift, support_z=0.2, r=r)
        seen_hidden += int(hid.sum())
    assert seen_hidden > 0
