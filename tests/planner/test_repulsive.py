"""ariojax.planner.repulsive against the NumPy reference and hand-derived values (Sec. III-B)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ariojax.kinematics import forward_kinematics
from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import repulsive as rep
from ariojax.planner.types import NO_OBSTACLE_DIST, PivotState
from ariojax.reference import repulsive as ref
from ariojax.robot import load_robot_params

from scenes import PARAM_SETS  # tests/planner is on sys.path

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


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
@pytest.mark.parametrize("seed", range(4))
def test_random_images_match_reference(seed, pname):
    rng = np.random.default_rng(seed)
    depth, mask, e = _random_scene(rng, CAM_RAND)
    params = replace(PARAM_SETS[pname], gamma=float(rng.uniform(1.0, 10.0)), v_max=float(rng.uniform(0.1, 0.5)))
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
    grid = rep.tile_grid(camera.height, camera.width)
    fractions = []
    for n_blobs, pname in zip((0, 1, 2, 3, 6, 40, 3, 40), ["default"] * 6 + ["paper"] * 2):
        params = PARAM_SETS[pname]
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
    params = PlannerParams()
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
    straight ahead: eq (5)'s magnitude comes from the closest point (Euclidean: the paper's reading), and
    differs between the two, so the tile loop must keep the nearer one whichever tile it visits first."""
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
    v, d_min, n = _run(depth, none, paper_params(), cam, e)
    v_ref, d_ref, n_ref = ref.repulsive_vector(depth, none, paper_params(), cam, e)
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


# ------------------------------------------------------- the closest point's metric, point sets, links

def _lateral_and_ahead():
    """A 41x31 image with two obstacle pixels: one beside E at E's depth, near C's edge (Euclidean-close,
    q ~ 0.93), one straight ahead (farther, q = 0.25); E on the axis 15 cm ahead (E_LAT). Returns (depth,
    r_lateral, r_ahead) with r = o - e."""
    cam = CAM_ODD
    depth = np.zeros((cam.height, cam.width), np.float32)
    depth[15, 34] = 0.15
    depth[15, 20] = 0.25
    r_lat = np.array([np.float32(14 * np.float32(0.15) / cam.fx), 0.0, 0.0])
    r_ahead = np.array([0.0, 0.0, 0.10])
    return depth, r_lat, r_ahead


E_LAT = np.array([0.0, 0.0, 0.15], np.float32)


def _eq5(r, params):
    """Eq (5) by hand for o - e = r: V_m / (1 + exp((2 |r| / C(O) - 1) gamma)), C(O) the radius along r."""
    a = np.array([params.c_ax, params.c_ay, params.c_az])
    c_o = np.linalg.norm(r) / math.sqrt(np.sum((r / a) ** 2))
    return params.v_max / (1 + math.exp((2 * np.linalg.norm(r) / c_o - 1) * params.gamma))


def test_c_normalised_closest_point_takes_the_nearest_in_q():
    """rep_closest_q = 0 (the paper): the Euclidean-closest point, the lateral one at C's edge, sets eq (6)'s
    magnitude, and it is almost nothing; rep_closest_q = 1: the point nearest in q (ahead) sets it, the
    magnitude of that point. The direction (the sum of both eq (4) vectors) and n are the same."""
    depth, r_lat, r_ahead = _lateral_and_ahead()
    none = np.zeros(depth.shape, bool)
    paper, shipped = paper_params(), PlannerParams()
    assert np.sum((r_lat / [0.08, 0.08, 0.2]) ** 2) > 0.9 and np.linalg.norm(r_lat) < np.linalg.norm(r_ahead)
    v_e, d_e, n_e = _run(depth, none, paper, CAM_ODD, E_LAT)
    v_q, d_q, n_q = _run(depth, none, shipped, CAM_ODD, E_LAT)
    assert n_e == n_q == 2
    assert np.linalg.norm(v_e) == pytest.approx(_eq5(r_lat, paper), rel=1e-4)
    assert np.linalg.norm(v_q) == pytest.approx(_eq5(r_ahead, shipped), rel=1e-4)
    assert np.linalg.norm(v_e) < 0.1 * np.linalg.norm(v_q)
    assert d_e == pytest.approx(np.linalg.norm(r_lat), rel=1e-5) and d_q == pytest.approx(0.10, rel=1e-5)
    np.testing.assert_allclose(v_e / np.linalg.norm(v_e), v_q / np.linalg.norm(v_q), atol=1e-6)
    for params, v in ((paper, v_e), (shipped, v_q)):
        np.testing.assert_allclose(v, ref.repulsive_vector(depth, none, params, CAM_ODD, E_LAT)[0], rtol=1e-5)


point_terms_jit = jax.jit(rep.point_terms)
finish_jit = jax.jit(lambda px, pts, params: rep.finish(rep.combine(px, pts), params))
terms_jit = jax.jit(rep.repulsive_terms)


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
def test_point_terms_and_combine_equal_the_union(pname):
    """Remembered 3-D points (some nearer than E: the occlusion rule) added to a frame's pixels: the Terms of
    the union give the reference's eq (6) over all the points (pixels then points; ties: the pixels')."""
    params = PARAM_SETS[pname]
    rng = np.random.default_rng(3)
    depth, mask, e = _random_scene(rng, CAM_RAND)
    pts = e + rng.normal(scale=[0.05, 0.05, 0.1], size=(48, 3))
    ok = rng.random(48) < 0.7
    px = terms_jit(jnp.asarray(depth), jnp.asarray(mask), params, CAM_RAND, jnp.asarray(e))
    pt = point_terms_jit(jnp.asarray(pts, jnp.float32), jnp.asarray(ok), params, jnp.asarray(e))
    v, d_min, n = finish_jit(px, pt, params)
    r_px = ref.repulsive_terms(depth, mask, params, CAM_RAND, e)
    r_pt = ref.point_terms(pts, ok, params, e)
    assert int(pt.n) == r_pt.n > 5 and int(n) == r_px.n + r_pt.n
    v_ref, d_ref, _ = ref.finish(ref.combine(r_px, r_pt), params)
    np.testing.assert_allclose(np.asarray(v), v_ref, rtol=1e-4, atol=1e-7)
    assert float(d_min) == pytest.approx(d_ref, rel=1e-5)
    occluded = np.array(pts)
    occluded[:, 2] = np.maximum(occluded[:, 2], e[2])
    np.testing.assert_allclose(np.asarray(pt.total), ref.terms_of_points(occluded[ok], params, e).total, rtol=1e-4,
                               atol=1e-7)
    # points alone: nothing from the pixels, the same rules
    empty = terms_jit(jnp.zeros_like(jnp.asarray(depth)), jnp.asarray(mask), params, CAM_RAND, jnp.asarray(e))
    v_pts, _, n_pts = finish_jit(empty, pt, params)
    assert int(n_pts) == r_pt.n
    np.testing.assert_allclose(np.asarray(v_pts), ref.finish(r_pt, params)[0], rtol=1e-4, atol=1e-7)


link_jit = jax.jit(rep.link_repulsion)


@pytest.fixture(scope="module")
def links():
    """The arm's link segments (upper arm, forearm, wrist) at the home pose, B0: (starts (3, 3), ends (3, 3))."""
    robot = load_robot_params()
    joints = np.asarray(forward_kinematics(robot.q_home, robot).p_joints, float)
    return joints[2:5], joints[3:6]


def test_link_repulsion_pushes_the_forearm_away_from_a_point(links):
    """A remembered point 2 cm (clearance) beside the forearm's middle, off its vertical plane: the push is
    along the segment's normal from the point toward the arm, arm_rep x eq (5)'s profile over c / arm_margin;
    one beyond arm_margin adds nothing; arm_rep = 0 (the paper) is off."""
    starts, ends = links
    params = PlannerParams()
    mid = 0.5 * (starts[1] + ends[1])
    side = np.array([0.0, 1.0, 0.0])                   # the arm lies in the x-z plane at the home pose
    assert abs(np.dot(ends[1] - starts[1], side)) < 1e-9
    c = 0.02
    pts = np.zeros((48, 3))
    ok = np.zeros(48, bool)
    pts[5], ok[5] = mid + side * (params.arm_radius + c), True
    pts[9], ok[9] = mid - side * (params.arm_radius + params.arm_margin + 0.01), True     # beyond the margin
    v = np.asarray(link_jit(jnp.asarray(pts, jnp.float32), jnp.asarray(ok), jnp.asarray(starts, jnp.float32),
                            jnp.asarray(ends, jnp.float32), params))
    mag = params.v_max / (1 + math.exp((2 * c / params.arm_margin - 1) * params.gamma))
    np.testing.assert_allclose(v, -side * mag * params.arm_rep, atol=1e-5)
    np.testing.assert_allclose(v, ref.link_repulsion(pts, ok, starts, ends, params), atol=1e-6)
    off = np.asarray(link_jit(jnp.asarray(pts, jnp.float32), jnp.asarray(ok), jnp.asarray(starts, jnp.float32),
                              jnp.asarray(ends, jnp.float32), paper_params()))
    np.testing.assert_array_equal(off, 0.0)


def test_link_repulsion_matches_the_reference_on_random_points(links):
    starts, ends = links
    rng = np.random.default_rng(8)
    params = replace(PlannerParams(), arm_rep=1.0, arm_margin=0.08)
    for _ in range(5):
        k = rng.integers(0, 3, 48)
        s = rng.uniform(-0.1, 1.1, 48)
        pts = starts[k] + s[:, None] * (ends[k] - starts[k]) + rng.normal(scale=0.06, size=(48, 3))
        ok = rng.random(48) < 0.6
        v = link_jit(jnp.asarray(pts, jnp.float32), jnp.asarray(ok), jnp.asarray(starts, jnp.float32),
                     jnp.asarray(ends, jnp.float32), params)
        want = ref.link_repulsion(pts, ok, starts, ends, params)
        assert np.linalg.norm(want) > 0.01
        np.testing.assert_allclose(np.asarray(v), want, rtol=1e-4, atol=1e-6)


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
