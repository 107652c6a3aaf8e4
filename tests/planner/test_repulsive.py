"""ariojax.planner.repulsive against the NumPy reference and hand-derived values (Sec. III-B)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ariojax.params import PlannerParams, camera_params, replace
from ariojax.planner import repulsive as rep
from ariojax.planner.types import NO_OBSTACLE_DIST, PivotState
from ariojax.reference import repulsive as ref

E_AXIS = np.array([0.0, 0.0, 0.12], np.float32)      # E on the optical axis, 12 cm ahead
CAM_ODD = camera_params(41, 31)                       # odd size: pixel (20, 15) lies on the axis
CAM_SMALL = camera_params(16, 12)
CAM_RAND = camera_params(80, 60)

repulsive_jit = jax.jit(rep.repulsive_vector)
pivot_jit = jax.jit(rep.pivot)


def _run(depth, mask, params, camera, e):
    v, d_min, n = repulsive_jit(jnp.asarray(depth, jnp.float32), jnp.asarray(mask, bool), params, camera,
                                jnp.asarray(e, jnp.float32))
    return np.asarray(v), float(d_min), int(n)


def _random_scene(rng, camera):
    """Depth with a near blob, far background, and NaN/inf/0/negative/out-of-range pixels."""
    h, w = camera.height, camera.width
    depth = rng.uniform(0.1, 1.2, (h, w))
    v0, u0 = rng.integers(0, h - 10), rng.integers(0, w - 10)
    depth[v0:v0 + 10, u0:u0 + 10] = rng.uniform(0.12, 0.3, (10, 10))
    bad = rng.random((h, w))
    depth[bad < 0.04] = np.nan
    depth[(bad >= 0.04) & (bad < 0.06)] = np.inf
    depth[(bad >= 0.06) & (bad < 0.08)] = 0.0
    depth[(bad >= 0.08) & (bad < 0.10)] = -0.3
    mask = np.zeros((h, w), bool)
    mv, mu = rng.integers(0, h - 8), rng.integers(0, w - 8)
    mask[mv:mv + 8, mu:mu + 8] = True
    e = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.0, 0.2)], np.float32)
    return depth.astype(np.float32), mask, e


@pytest.mark.parametrize("seed", range(6))
def test_random_images_match_reference(seed):
    rng = np.random.default_rng(seed)
    depth, mask, e = _random_scene(rng, CAM_RAND)
    params = replace(PlannerParams(), gamma=float(rng.uniform(1.0, 10.0)), v_max=float(rng.uniform(0.1, 0.5)))
    v, d_min, n = _run(depth, mask, params, CAM_RAND, e)
    v_ref, d_ref, n_ref = ref.repulsive_vector(depth, mask, params, CAM_RAND, e)
    assert n_ref > 20                                  # the scene really has obstacle points in C
    assert n == n_ref
    np.testing.assert_allclose(v, v_ref, rtol=1e-5, atol=2e-6 * np.linalg.norm(v_ref))
    assert d_min == pytest.approx(d_ref, rel=1e-5)


def test_wall_ahead_magnitude_is_eq5_and_direction_minus_z():
    z_wall = 0.25
    depth = np.full((CAM_ODD.height, CAM_ODD.width), z_wall, np.float32)
    params = PlannerParams()
    v, d_min, n = _run(depth, np.zeros_like(depth, bool), params, CAM_ODD, E_AXIS)
    dist = z_wall - 0.12                               # the closest point is the on-axis pixel
    c_o = 0.20                                         # C's radius along +z is c_az
    mag = 0.25 / (1.0 + math.exp((dist * 2.0 / c_o - 1.0) * 4.0))
    assert d_min == pytest.approx(dist, abs=1e-6)
    assert np.linalg.norm(v) == pytest.approx(mag, rel=1e-5)
    np.testing.assert_allclose(v / np.linalg.norm(v), [0.0, 0.0, -1.0], atol=1e-6)
    assert n > 1


def test_obstacle_on_the_left_pushes_right():
    depth = np.zeros((CAM_ODD.height, CAM_ODD.width), np.float32)      # nothing seen ...
    depth[10:21, 6:17] = 0.16                                          # ... but a block left of E
    v, d_min, n = _run(depth, np.zeros_like(depth, bool), PlannerParams(), CAM_ODD, E_AXIS)
    assert n > 0
    assert v[0] > 0.0
    assert v[0] > abs(v[1])
    v_ref = ref.repulsive_vector(depth, np.zeros_like(depth, bool), PlannerParams(), CAM_ODD, E_AXIS)[0]
    np.testing.assert_allclose(v, v_ref, rtol=1e-5, atol=1e-6 * np.linalg.norm(v_ref))


def test_target_mask_covering_the_only_object_gives_zero():
    depth = np.full((CAM_ODD.height, CAM_ODD.width), 0.9, np.float32)  # background beyond C
    depth[12:19, 17:24] = 0.2                                          # the target, inside C
    mask = np.zeros_like(depth, bool)
    mask[12:19, 17:24] = True
    v_open, _, n_open = _run(depth, np.zeros_like(mask), PlannerParams(), CAM_ODD, E_AXIS)
    assert n_open == 49 and np.linalg.norm(v_open) > 0.01             # Fig. 6(b): seen as obstacle
    v, d_min, n = _run(depth, mask, PlannerParams(), CAM_ODD, E_AXIS)  # Fig. 6(c): excluded
    assert n == 0 and d_min == NO_OBSTACLE_DIST
    assert np.array_equal(v, np.zeros(3))


@pytest.mark.parametrize("fill", [0.0, np.nan, np.inf, -np.inf, -0.5, 5.0, 0.05])
def test_empty_or_invalid_image_gives_exact_zero(fill):
    depth = np.full((CAM_ODD.height, CAM_ODD.width), fill, np.float32)
    v, d_min, n = _run(depth, np.zeros_like(depth, bool), PlannerParams(), CAM_ODD, E_AXIS)
    assert np.array_equal(v, np.zeros(3)) and n == 0 and d_min == NO_OBSTACLE_DIST


def test_occlusion_moves_near_pixels_to_e_depth():
    e = np.array([0.0, 0.0, 0.25], np.float32)
    depth = np.zeros((CAM_ODD.height, CAM_ODD.width), np.float32)
    depth[15, 23] = 0.16                                # valid, nearer than E: taken at z = 0.25
    _, d_min, n = _run(depth, np.zeros_like(depth, bool), PlannerParams(), CAM_ODD, e)
    assert n == 1
    assert d_min == pytest.approx(3.0 * 0.25 / CAM_ODD.fx, rel=1e-5)   # |x| at E's depth, y = z = 0


def test_magnitude_and_radius_helpers_by_hand():
    p = replace(PlannerParams(), c_ax=0.05, c_ay=0.08, c_az=0.2, gamma=4.0, v_max=0.25)
    assert float(rep.magnitude(0.05, 0.1, p)) == pytest.approx(0.125, rel=1e-6)        # |D| = C/2
    assert float(rep.magnitude(0.0, 0.1, p)) == pytest.approx(0.25 / (1 + math.exp(-4.0)), rel=1e-6)
    assert float(rep.magnitude(0.1, 0.1, p)) == pytest.approx(0.25 / (1 + math.exp(4.0)), rel=1e-6)
    radii = rep.ellipsoid_radius(jnp.array([[1.0, 0, 0], [0, -2.0, 0], [0, 0, 0.3], [1.0, 0, 1.0]]), p)
    diag = 1.0 / math.sqrt(0.5 / 0.05 ** 2 + 0.5 / 0.2 ** 2)
    np.testing.assert_allclose(np.asarray(radii), [0.05, 0.08, 0.2, diag], rtol=1e-6)
    assert float(rep.ellipsoid_radius(jnp.zeros(3), p)) == 0.0
    np.testing.assert_allclose(np.asarray(radii), ref.ellipsoid_radius(
        np.array([[1.0, 0, 0], [0, -2.0, 0], [0, 0, 0.3], [1.0, 0, 1.0]]) /
        np.linalg.norm([[1.0, 0, 0], [0, -2.0, 0], [0, 0, 0.3], [1.0, 0, 1.0]], axis=1, keepdims=True), p),
        rtol=1e-6)


def test_vmap_over_images_and_over_gamma():
    rng = np.random.default_rng(7)
    scenes = [_random_scene(rng, CAM_RAND) for _ in range(8)]
    depths = jnp.asarray(np.stack([s[0] for s in scenes]))
    masks = jnp.asarray(np.stack([s[1] for s in scenes]))
    e = jnp.asarray(scenes[0][2])
    params = PlannerParams()
    batched = jax.jit(jax.vmap(rep.repulsive_vector, in_axes=(0, 0, None, None, None)))(
        depths, masks, params, CAM_RAND, e)
    for i in range(8):
        single = _run(depths[i], masks[i], params, CAM_RAND, e)
        np.testing.assert_allclose(np.asarray(batched[0][i]), single[0], rtol=1e-5,
                                   atol=1e-6 * np.linalg.norm(single[0]))
        assert float(batched[1][i]) == pytest.approx(single[1], rel=1e-6)
        assert int(batched[2][i]) == single[2]
    gammas = jnp.array([0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 50.0], jnp.float32)
    params_b = replace(params, gamma=gammas)
    axes = jax.tree.map(lambda _: None, params)
    axes = replace(axes, gamma=0)
    by_gamma = jax.jit(jax.vmap(rep.repulsive_vector, in_axes=(None, None, axes, None, None)))(
        depths[0], masks[0], params_b, CAM_RAND, e)
    mags = np.linalg.norm(np.asarray(by_gamma[0]), axis=1)
    assert mags.max() - mags.min() > 0.05              # gamma really changes the result
    for i, g in enumerate(np.asarray(gammas)):
        single = _run(depths[0], masks[0], replace(params, gamma=float(g)), CAM_RAND, e)
        np.testing.assert_allclose(np.asarray(by_gamma[0][i]), single[0], rtol=1e-5,
                                   atol=1e-6 * np.linalg.norm(single[0]))
        assert int(by_gamma[2][i]) == single[2]


# ------------------------------------------------------------------- the culled pass (one call)

CAM_VGA_Q = camera_params(320, 240)
dense_jit = jax.jit(rep.repulsive_vector_dense)


def _sparse_scene(rng, camera, n_blobs):
    """Far background (0.6-1.2 m, out of C), n_blobs near blobs, invalid pixels, a target mask."""
    h, w = camera.height, camera.width
    depth = rng.uniform(0.6, 1.2, (h, w))
    for _ in range(n_blobs):
        bh, bw = rng.integers(1, max(2, h // 5)), rng.integers(1, max(2, w // 5))
        v0, u0 = rng.integers(0, h - bh + 1), rng.integers(0, w - bw + 1)
        depth[v0:v0 + bh, u0:u0 + bw] = rng.uniform(0.1, 0.32, (bh, bw))
    bad = rng.random((h, w))
    depth[bad < 0.03] = np.nan
    depth[(bad >= 0.03) & (bad < 0.05)] = 0.0
    depth[(bad >= 0.05) & (bad < 0.06)] = -np.inf
    mask = np.zeros((h, w), bool)
    mask[rng.integers(0, h // 2):, rng.integers(0, w // 2):rng.integers(w // 2, w)] = rng.random() < 0.5
    e = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.0, 0.15)], np.float32)
    return depth.astype(np.float32), mask, e


@pytest.mark.parametrize("camera", [CAM_ODD, CAM_RAND, CAM_VGA_Q], ids=["41x31", "80x60", "320x240"])
def test_culled_pass_equals_the_dense_pass_and_the_reference(camera):
    """One call skips the tiles with no pixel nearer than e_z + c_az; nothing in C may be lost: the
    pixel count must equal the dense pass's and the reference's exactly, for few near tiles (the tile
    loop, overhanging last tiles on 41x31) and for many (the single dense pass it falls back to)."""
    rng = np.random.default_rng(11)
    params = PlannerParams()
    grid = rep.tile_grid(camera.height, camera.width)
    fractions = []
    for n_blobs in (0, 1, 2, 3, 6, 40):
        depth, mask, e = _sparse_scene(rng, camera, n_blobs)
        active = rep.near_tiles(jnp.asarray(depth), jnp.asarray(mask), params, camera, jnp.asarray(e), grid)
        fractions.append(float(np.mean(np.asarray(active))))
        v, d_min, n = _run(depth, mask, params, camera, e)
        v_d, d_d, n_d = (np.asarray(x) for x in dense_jit(jnp.asarray(depth), jnp.asarray(mask), params, camera,
                                                           jnp.asarray(e)))
        v_ref, d_ref, n_ref = ref.repulsive_vector(depth, mask, params, camera, e)
        assert n == int(n_d) == n_ref
        np.testing.assert_allclose(v, v_d, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(v, v_ref, rtol=1e-4, atol=1e-6 * max(np.linalg.norm(v_ref), 1e-3))
        assert d_min == pytest.approx(float(d_d), rel=1e-6) and d_min == pytest.approx(d_ref, rel=1e-5)
    if camera is CAM_ODD:   # a blob over the bottom-right corner, where the last tiles overhang
        depth = np.full((camera.height, camera.width), 0.9, np.float32)
        depth[18:, 24:] = 0.16
        e = np.array([0.04, 0.04, 0.15], np.float32)      # E toward that corner: the overlap is in C
        none = np.zeros_like(depth, bool)
        v, d_min, n = _run(depth, none, params, camera, e)
        v_ref, d_ref, n_ref = ref.repulsive_vector(depth, none, params, camera, e)
        assert n == n_ref > 0
        np.testing.assert_allclose(v, v_ref, rtol=1e-4, atol=1e-7)
    assert min(fractions) == 0.0                       # no near tile at all
    assert any(0 < f <= rep.MAX_TILE_FRACTION for f in fractions)   # the tile loop ran
    assert max(fractions) > rep.MAX_TILE_FRACTION     # and the dense fallback


@pytest.mark.parametrize("later_nearer_by", [0.004, -0.004])
def test_culled_pass_takes_the_closest_point_of_all_tiles(later_nearer_by):
    """Two obstacle points in different tile columns at nearly the same distance, one beside E and one
    straight ahead: eq (5)'s magnitude comes from the closest point, and differs between the two, so
    the tile loop must keep the nearer one whichever tile it visits first."""
    cam = CAM_RAND
    grid = rep.tile_grid(cam.height, cam.width)
    depth = np.full((cam.height, cam.width), 0.9, np.float32)
    e = np.array([0.0, 0.0, 0.2], np.float32)
    u_side, u_ahead, v_mid = 24, 40, 30
    d_side = np.float32(0.22)
    depth[v_mid, u_side] = d_side
    r_side = np.array([d_side * (u_side - cam.cx) / cam.fx, d_side * (v_mid - cam.cy) / cam.fy, d_side - e[2]])
    depth[v_mid, u_ahead] = np.float32(e[2] + np.linalg.norm(r_side) - later_nearer_by)
    assert u_side // grid[1] != u_ahead // grid[1]
    none = np.zeros_like(depth, bool)
    v, d_min, n = _run(depth, none, PlannerParams(), cam, e)
    v_ref, d_ref, n_ref = ref.repulsive_vector(depth, none, PlannerParams(), cam, e)
    assert n == n_ref == 2
    np.testing.assert_allclose(v, v_ref, rtol=1e-4)
    assert d_min == pytest.approx(d_ref, rel=1e-5)
    by_side = ref.magnitude(np.linalg.norm(r_side), ref.ellipsoid_radius(r_side / np.linalg.norm(r_side),
                                                                          PlannerParams()), PlannerParams())
    assert (abs(np.linalg.norm(v) - by_side) < 1e-6) == (later_nearer_by < 0)   # magnitudes really differ


def test_vmap_takes_the_dense_pass_and_one_call_the_culled_one():
    """A batched call (the simulator) must not run the per-image tile loop; a single call (the robot
    loop) must."""
    depth = jnp.full((CAM_RAND.height, CAM_RAND.width), 0.5, jnp.float32)
    mask = jnp.zeros(depth.shape, bool)
    e = jnp.asarray(E_AXIS)
    one = str(jax.make_jaxpr(rep.repulsive_vector)(depth, mask, PlannerParams(), CAM_RAND, e))
    many = str(jax.make_jaxpr(jax.vmap(rep.repulsive_vector, in_axes=(0, 0, None, None, None)))(
        depth[None], mask[None], PlannerParams(), CAM_RAND, e))
    assert "while" in one
    assert "while" not in many and "custom_vmap" not in many


@pytest.mark.parametrize("camera", [CAM_RAND], ids=["80x60"])
def test_found_gates_the_target_mask(camera):
    """``found`` False: the mask is not excluded (a lost target's stale mask must not hide obstacles);
    True: it is. The one call (culled) and the vmapped call (dense) both, against the reference."""
    rng = np.random.default_rng(5)
    params = PlannerParams()
    h, w = camera.height, camera.width
    depth = rng.uniform(0.6, 1.2, (h, w)).astype(np.float32)
    depth[h // 4:3 * h // 4, w // 4:3 * w // 4] = 0.2                # a near block in front of E
    depth[rng.random((h, w)) < 0.03] = np.nan
    e = np.array([0.0, 0.0, 0.15], np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[h // 4:h // 2, w // 4:3 * w // 4] = True                    # the block's upper half under the mask
    for found, ref_mask in ((True, mask), (False, np.zeros_like(mask))):
        v_ref, d_ref, n_ref = ref.repulsive_vector(depth, ref_mask, params, camera, e)
        one = jax.jit(rep.repulsive_vector)(jnp.asarray(depth), jnp.asarray(mask), params, camera, jnp.asarray(e),
                                            jnp.asarray(found))
        many = jax.jit(jax.vmap(rep.repulsive_vector, in_axes=(0, 0, None, None, None, 0)))(
            jnp.asarray(depth)[None], jnp.asarray(mask)[None], params, camera, jnp.asarray(e), jnp.asarray([found]))
        for v, d_min, n in (one, tuple(x[0] for x in many)):
            assert int(n) == n_ref
            np.testing.assert_allclose(np.asarray(v), v_ref, rtol=1e-4, atol=1e-6 * max(np.linalg.norm(v_ref), 1e-3))
            assert float(d_min) == pytest.approx(d_ref, rel=1e-5)
    assert ref.repulsive_vector(depth, mask, params, camera, e)[2] < n_ref      # the mask did hide points


# ------------------------------------------------------------------------------------------ pivot

def _state(v_prev, t_prev=0.0, valid=True):
    return PivotState(v_rep_r=jnp.asarray(v_prev, jnp.float32), t=jnp.float32(t_prev), valid=jnp.asarray(valid))


def _angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))


RECEDING = ([0.0, 0.02, -0.2], [0.05, 0.0, -0.1])     # (previous, current): shrinking, sideways


def test_pivot_turns_a_receding_obstacle_to_the_orthogonal_plane():
    v_prev, v = np.array(RECEDING[0]), np.array(RECEDING[1])
    dv = v - v_prev
    assert _angle(v, dv) > math.pi / 2                 # the obstacle is leaving
    out, new_state = pivot_jit(jnp.asarray(v, jnp.float32), 0.25, _state(v_prev), PlannerParams())
    out = np.asarray(out)
    assert _angle(out, dv) == pytest.approx(math.pi / 2, abs=1e-5)
    assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(v), rel=1e-6)
    assert abs(np.dot(np.cross(v, dv), out)) < 1e-8  # stays in the plane of V and dV
    np.testing.assert_allclose(np.asarray(new_state.v_rep_r), v, rtol=1e-7)
    assert float(new_state.t) == 0.25 and bool(new_state.valid)
    expected, _ = ref.pivot(v, 0.25, PivotState(v_rep_r=v_prev, t=0.0, valid=True), PlannerParams())
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-8)


def test_pivot_half_blend_turns_half_way():
    v_prev, v = np.array(RECEDING[0]), np.array(RECEDING[1])
    dv = v - v_prev
    beta = _angle(v, dv)
    out, _ = pivot_jit(jnp.asarray(v, jnp.float32), 0.25, _state(v_prev), replace(PlannerParams(), pivot_blend=0.5))
    assert _angle(np.asarray(out), dv) == pytest.approx(beta - 0.5 * (beta - math.pi / 2), abs=1e-5)


@pytest.mark.parametrize("case", ["approaching", "blend0", "no_previous", "zero_v", "dt0", "stale", "antiparallel",
                                  "static"])
def test_pivot_leaves_the_vector_unchanged(case):
    v_prev, v = np.array(RECEDING[0]), np.array(RECEDING[1])
    params, t, valid = PlannerParams(), 0.25, True
    if case == "approaching":
        v_prev, v = v, v_prev                        # growing: angle to dV below pi/2
        assert _angle(v, v - v_prev) < math.pi / 2
    elif case == "blend0":
        params = replace(params, pivot_blend=0.0)
    elif case == "no_previous":
        valid = False
    elif case == "zero_v":
        v = np.zeros(3)
    elif case == "dt0":
        t = 0.0
    elif case == "stale":
        t = 5 * params.dt_plan
    elif case == "antiparallel":
        v_prev, v = np.array([0.0, 0.0, -0.2]), np.array([0.0, 0.0, -0.1])
    elif case == "static":
        v_prev = v
    out, _ = pivot_jit(jnp.asarray(v, jnp.float32), t, _state(v_prev, 0.0, valid), params)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(v, np.float32))
    expected, _ = ref.pivot(v, t, PivotState(v_rep_r=v_prev, t=0.0, valid=valid), params)
    np.testing.assert_allclose(np.asarray(out), expected, rtol=1e-6)


# ------------------------------------------------------------------------------------- properties

def _range(name):
    f = PlannerParams.__dataclass_fields__[name].metadata
    return f["lo"], f["hi"]


_special = st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, -1.0, 1e-30, 0.15, 1.0, 1e30])
_depth_value = st.one_of(_special, st.floats(-2.0, 3.0, allow_nan=False, width=32))


@settings(max_examples=60, deadline=None)
@given(values=st.lists(_depth_value, min_size=16 * 12, max_size=16 * 12),
       mask_bits=st.lists(st.booleans(), min_size=16 * 12, max_size=16 * 12),
       gamma=st.floats(*_range("gamma")), v_max=st.floats(*_range("v_max")),
       c_ax=st.floats(*_range("c_ax")), c_ay=st.floats(*_range("c_ay")), c_az=st.floats(*_range("c_az")),
       e=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(0.0, 0.5)))
def test_property_any_depth_and_params_give_finite_bounded_output(values, mask_bits, gamma, v_max, c_ax, c_ay,
                                                                  c_az, e):
    depth = np.asarray(values, np.float32).reshape(12, 16)
    mask = np.asarray(mask_bits).reshape(12, 16)
    params = replace(PlannerParams(), gamma=gamma, v_max=v_max, c_ax=c_ax, c_ay=c_ay, c_az=c_az)
    v, d_min, n = _run(depth, mask, params, CAM_SMALL, np.asarray(e, np.float32))
    assert np.all(np.isfinite(v)) and math.isfinite(d_min)
    assert np.linalg.norm(v) <= v_max * (1 + 1e-5)
    valid = np.isfinite(depth) & (depth > 0) & (depth >= CAM_SMALL.d_min) & (depth <= CAM_SMALL.d_max) & ~mask
    assert 0 <= n <= int(valid.sum())
    if n == 0:
        assert np.array_equal(v, np.zeros(3)) and d_min == NO_OBSTACLE_DIST
    else:                                              # a point of C is within its longest semi-axis
        assert 0.0 <= d_min <= max(c_ax, c_ay, c_az) * (1 + 1e-5)


@settings(max_examples=60, deadline=None)
@given(v=st.tuples(*[st.floats(-1, 1)] * 3), v_prev=st.tuples(*[st.floats(-1, 1)] * 3),
       blend=st.floats(0.0, 1.0), dt=st.floats(-1.0, 2.0))
def test_property_pivot_keeps_norm_and_stays_finite(v, v_prev, blend, dt):
    v = np.asarray(v, np.float32)
    out, _ = pivot_jit(jnp.asarray(v), dt, _state(v_prev), replace(PlannerParams(), pivot_blend=blend))
    out = np.asarray(out)
    assert np.all(np.isfinite(out))
    assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(v), rel=1e-5, abs=1e-7)


# -------------------------------------------------------------------------------------- gradients

def _rep_loss(depth, gamma, c_ax, e):
    v, d_min, _ = rep.repulsive_vector(depth, jnp.zeros(depth.shape, bool),
                                       replace(PlannerParams(), gamma=gamma, c_ax=c_ax), CAM_ODD, e)
    return jnp.sum(v) + d_min


_rep_grad = jax.jit(jax.grad(_rep_loss, argnums=(0, 1, 2, 3)))


@pytest.mark.parametrize("fill", [0.25, 0.0, np.nan, np.inf, -np.inf])
def test_gradients_stay_finite(fill):
    depth = jnp.full((CAM_ODD.height, CAM_ODD.width), fill, jnp.float32).at[3, 4].set(0.2)
    for e in (E_AXIS, np.array([0.0, 0.0, 0.2], np.float32)):
        grads = _rep_grad(depth, 4.0, 0.08, jnp.asarray(e))
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    at_e = jnp.zeros_like(depth).at[15, 20].set(0.2)   # a point exactly at E = [0, 0, 0.2]
    grads = _rep_grad(at_e, 4.0, 0.08, jnp.array([0.0, 0.0, 0.2]))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)


@pytest.mark.parametrize("fill", [np.nan, 0.25])
def test_gradients_wrt_the_camera_stay_finite(fill):
    """No obstacle found and NaN at the pixel the empty argmin points to: the camera's gradient too."""
    depth = jnp.full((CAM_ODD.height, CAM_ODD.width), fill, jnp.float32)

    def loss(fx, cx):
        cam = replace(CAM_ODD, fx=fx, cx=cx)
        v, d_min, _ = rep.repulsive_vector(depth, jnp.zeros(depth.shape, bool), PlannerParams(), cam,
                                           jnp.asarray(E_AXIS))
        return jnp.sum(v) + d_min
    grads = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.float32(CAM_ODD.fx), jnp.float32(CAM_ODD.cx))
    assert all(bool(jnp.isfinite(g)) for g in grads)


def _pivot_loss(v, v_prev, t):
    return jnp.sum(rep.pivot(v, t, _state(v_prev), PlannerParams())[0])


@pytest.mark.parametrize("v, v_prev", [(RECEDING[1], RECEDING[0]), ([0.0] * 3, [0.0] * 3),
                                       ([0, 0, -0.1], [0, 0, -0.2]), ([0.1, 0, 0], [0.1, 0, 0])])
def test_pivot_gradients_stay_finite(v, v_prev):
    grad = jax.jit(jax.grad(_pivot_loss, argnums=(0, 1)))
    for t in (0.25, 0.0):
        grads = grad(jnp.asarray(v, jnp.float32), jnp.asarray(v_prev, jnp.float32), t)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
