"""Sec. III-C / Table I: local-minimum test, gap analysis, escape action.

Oracles: the OpenCV/NumPy reference (ariojax.reference.escape: connectedComponentsWithStats,
findContours + moments by Green's formula, cv2.filter2D gradients of the walls), cv2.moments of the filled
region, cv2.connectedComponents, and hand values from the constructed scenes (gap angle and width, edge
distances, Table I vectors). The paper's reading (lm_test = 0) first, then the shipped one (lm_test = 1):
the corridor test on ray-cast scenes, the gap from its walls, the footprint rule, the displacement table.
"""

import math

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import escape as esc
from ariojax.planner.types import EscapeAction, TargetObs
from ariojax.reference import escape as ref
from ariojax.reference.corridor import target_centre

import scenes  # tests/planner is on sys.path

F32 = jnp.float32
PARAMS = paper_params()          # the paper reading (lm_test = 0); the shipped one: SHIPPED
SHIPPED = PlannerParams()
CAM = camera_params(160, 120)          # coarse labelling block 4
E_CAM = np.array([0.0, 0.0, 0.10])     # gripper centre on the optical axis, as in ario.xml
Z_T = 0.7                               # target depth behind the obstacles

_gap = jax.jit(esc.gap_analysis, static_argnums=(2, 3))
_escape = jax.jit(esc.escape)
_cc = jax.jit(esc.connected_components, static_argnums=1)


def _rot(axis, angle):
    """Rodrigues rotation matrix (3, 3)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


R_TILT = _rot([0.3, -0.5, 0.8], 1.1)


def _pixels(cam):
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    return u, v


def _angle_diff_deg(a, b):
    """Difference of two axis orientations (mod 180 degrees), degrees."""
    d = (math.degrees(a) - math.degrees(b) + 90.0) % 180.0 - 90.0
    return abs(d)


def _target(cam, mask, d=Z_T, uv=None, found=True):
    uv = [cam.cx, cam.cy] if uv is None else uv
    return TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, F32), d=jnp.asarray(d, F32),
                     wh=jnp.asarray([10.0, 10.0], F32), phi=jnp.asarray(0.0, F32), theta=jnp.asarray(0.0, F32),
                     mask=jnp.asarray(mask))


def _np_target(t):
    return jax.tree.map(np.asarray, t)


def two_bars(cam, theta_deg, w_px, thick=45.0, length=None, z_obs=0.3):
    """Two parallel bars at angle theta (from +u toward +v) leaving a gap of w_px through the image centre.

    length None: the bars run across the whole image. Returns (depth (H, W), obstacle mask, target mask).
    """
    u, v = _pixels(cam)
    x, y = u - cam.cx, v - cam.cy
    th = math.radians(theta_deg)
    across = -math.sin(th) * x + math.cos(th) * y
    along = math.cos(th) * x + math.sin(th) * y
    obs = (np.abs(across) >= w_px / 2) & (np.abs(across) < w_px / 2 + thick)
    if length is not None:
        obs &= np.abs(along) <= length / 2
    depth = np.full((cam.height, cam.width), Z_T + 0.15)
    depth[obs] = z_obs
    tmask = (np.abs(x) <= 4) & (np.abs(y) <= 4) & ~obs
    depth[tmask] = Z_T
    return depth.astype(np.float32), obs, tmask


def _masks(depth, tmask, cam):
    """JAX obstacle mask and window, checked equal to the reference's."""
    t = _target(cam, tmask)
    obs = np.asarray(esc.obstacle_mask(jnp.asarray(depth), t, cam))
    win = np.asarray(esc.gap_window(t.uv, PARAMS, cam))
    np.testing.assert_array_equal(obs, ref.obstacle_mask(depth, Z_T, tmask, cam))
    np.testing.assert_array_equal(win, ref.gap_window([cam.cx, cam.cy], PARAMS, cam))
    return obs, win


# ----------------------------------------------------------------------------- gap analysis

@pytest.mark.parametrize("theta", [-40.0, 0.0, 25.0, 60.0])
def test_two_bars_rotated_gap(theta):
    w_px = 24.0
    depth, obs_true, tmask = two_bars(CAM, theta, w_px)
    obs, win = _masks(depth, tmask, CAM)
    np.testing.assert_array_equal(obs, obs_true)
    r = ref.gap_analysis(obs, win)
    assert r["found"]
    assert esc.cc_block(PARAMS, CAM) == 4
    for block in (1, 2, 4):
        g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, block)
        assert bool(g.found)
        # against the OpenCV contour reference
        assert _angle_diff_deg(float(g.phi_gap), r["phi_gap"]) < 2.0
        assert abs(float(g.w_px) - r["w_px"]) / r["w_px"] < 0.05
        # against the constructed gap
        assert _angle_diff_deg(float(g.phi_gap), math.radians(theta)) < 2.0
        assert abs(float(g.w_px) - w_px) / w_px < 0.05
        assert abs(float(g.m10) / float(g.m00) - CAM.cx) < 1.0
        assert abs(float(g.m01) / float(g.m00) - CAM.cy) < 1.0
    # block 1 is exact: the area moments of the reference's component (cv2.moments of the filled region)
    g1 = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, 1)
    m = cv2.moments(r["region"].astype(np.uint8), binaryImage=True)
    assert float(g1.m00) == m["m00"]
    np.testing.assert_allclose([float(g1.m10), float(g1.m01)], [m["m10"], m["m01"]], rtol=1e-5)
    np.testing.assert_allclose([float(g1.mu20), float(g1.mu11), float(g1.mu02)],
                               [m["mu20"], m["mu11"], m["mu02"]], rtol=2e-4, atol=2e-4 * m["mu20"])


@pytest.mark.parametrize("block", [4, 8])
@pytest.mark.parametrize("theta", [-40.0, 25.0])
def test_two_bars_320x240(theta, block):
    cam = camera_params(320, 240)
    assert esc.cc_block(PARAMS, cam) == 8
    w_px = 48.0
    depth, _, tmask = two_bars(cam, theta, w_px, thick=90.0)
    obs, win = _masks(depth, tmask, cam)
    r = ref.gap_analysis(obs, win)
    g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, block)
    assert _angle_diff_deg(float(g.phi_gap), r["phi_gap"]) < 2.0
    assert abs(float(g.w_px) - r["w_px"]) / r["w_px"] < 0.05
    assert _angle_diff_deg(float(g.phi_gap), math.radians(theta)) < 2.0
    assert abs(float(g.w_px) - w_px) / w_px < 0.05


@pytest.mark.parametrize("theta", [-40.0, 25.0, 60.0])
def test_finite_bars_gap_excludes_box_corners(theta):
    """Rotated bars of finite length: the free corners of their bounding box are not part of the gap."""
    w_px = 24.0
    depth, _, tmask = two_bars(CAM, theta, w_px, thick=30.0, length=100.0)
    obs, win = _masks(depth, tmask, CAM)
    r = ref.gap_analysis(obs, win)
    g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, esc.cc_block(PARAMS, CAM))
    assert _angle_diff_deg(float(g.phi_gap), r["phi_gap"]) < 2.0
    assert abs(float(g.w_px) - r["w_px"]) / r["w_px"] < 0.05
    # the rule trims the strip's ends raggedly (about 1 degree of bias in the reference too)
    assert _angle_diff_deg(float(g.phi_gap), math.radians(theta)) < 3.0
    assert abs(float(g.w_px) - w_px) / w_px < 0.05
    # the plain bounding-box rule would merge the corners into the gap (much wider region)
    rows, cols = np.nonzero(obs)
    box = np.zeros_like(obs)
    box[rows.min():rows.max() + 1, cols.min():cols.max() + 1] = True
    _, labels, stats, _ = cv2.connectedComponentsWithStats((box & ~obs).astype(np.uint8), connectivity=4)
    big = labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])
    mb = cv2.moments(big.astype(np.uint8), binaryImage=True)
    lam = np.linalg.eigvalsh([[mb["mu20"], mb["mu11"]], [mb["mu11"], mb["mu02"]]])[0]
    assert math.sqrt(12 * lam / mb["m00"]) > 1.5 * w_px


def test_no_gap():
    u, v = _pixels(CAM)
    # a solid wall over the whole image
    depth = np.full((CAM.height, CAM.width), 0.3, np.float32)
    tmask = np.zeros(depth.shape, bool)
    obs, win = _masks(depth, tmask, CAM)
    g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, 4)
    assert not bool(g.found) and not ref.gap_analysis(obs, win)["found"]
    assert float(g.w_px) == 0.0 and float(g.phi_gap) == 0.0
    # a wall over the lower part, the target seen above it: free space is not *between* obstacles
    depth = np.full((CAM.height, CAM.width), Z_T + 0.15, np.float32)
    depth[v >= 50] = 0.3
    tmask = (np.abs(u - CAM.cx) < 6) & (v < 50) & (v > 35)
    depth[tmask] = Z_T
    obs, win = _masks(depth, tmask, CAM)
    g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, 4)
    assert not bool(g.found) and not ref.gap_analysis(obs, win)["found"]
    # no obstacle at all
    g = _gap(jnp.zeros(depth.shape, bool), jnp.asarray(win), PARAMS.cc_iters, 4)
    assert not bool(g.found)


@pytest.mark.parametrize("layout", [0, 1])
def test_several_gaps_largest_chosen(layout):
    """A wall with three slots: the largest (by area) is the gap, wherever it lies in raster order."""
    u, v = _pixels(CAM)
    slots = [  # (centre u, centre v, half width, half height)
        (30.0, 30.0, 6.0, 20.0),
        (80.0, 60.0, 12.0, 30.0),
        (130.0, 85.0, 8.0, 25.0),
    ]
    if layout == 1:   # the largest first in raster order
        slots = [(30.0, 30.0, 12.0, 22.0), (80.0, 60.0, 6.0, 30.0), (130.0, 85.0, 8.0, 25.0)]
    depth = np.full((CAM.height, CAM.width), 0.3, np.float32)
    areas = []
    for cu, cv_, hw, hh in slots:
        hole = (np.abs(u - cu) <= hw) & (np.abs(v - cv_) <= hh)
        depth[hole] = Z_T + 0.15
        areas.append(hole.sum())
    k = int(np.argmax(areas))
    tmask = np.zeros(depth.shape, bool)
    obs, win = _masks(depth, tmask, CAM)
    r = ref.gap_analysis(obs, win)
    for block in (1, 4):
        g = _gap(jnp.asarray(obs), jnp.asarray(win), PARAMS.cc_iters, block)
        cu, cv_, hw, hh = slots[k]
        assert float(g.m00) == areas[k] == r["region"].sum()
        np.testing.assert_allclose([float(g.m10) / float(g.m00), float(g.m01) / float(g.m00)], [cu, cv_], atol=1e-3)
        # an axis-aligned rectangle of n x m pixels: vertical major axis; the variance of n pixel
        # centres is (n^2 - 1) / 12, so w_px = sqrt(n^2 - 1) for the short side n
        assert _angle_diff_deg(float(g.phi_gap), math.pi / 2) < 0.01
        np.testing.assert_allclose(float(g.w_px), math.sqrt((2 * hw + 1) ** 2 - 1), rtol=1e-4)
        assert abs(float(g.w_px) - r["w_px"]) / r["w_px"] < 0.05


@pytest.mark.parametrize("shape,density", [((120, 160), 0.01), ((60, 80), 0.05), ((30, 45), 0.2)])
def test_gap_candidates_and_extent_match_reference(shape, density):
    """Exact equality on random sparse obstacles (rows/columns without any, sizes not divisible by 16)."""
    rng = np.random.default_rng(3)
    h, w = shape
    cam = camera_params(w, h)
    obs = rng.random(shape) < density
    obs[:, : w // 3] = False                        # empty columns and rows
    obs[: h // 4] = False
    depth = np.where(obs, rng.uniform(0.2, 0.6, shape), 0.9).astype(np.float32)
    win = ref.gap_window([w * 0.6, h * 0.5], replace(PARAMS, gap_window=0.3), cam)
    cand = np.asarray(jax.jit(esc.gap_candidates)(jnp.asarray(obs), jnp.asarray(win)))
    np.testing.assert_array_equal(cand, ref.gap_candidates(obs, win))
    got = jax.jit(esc.obstacle_extent)(jnp.asarray(depth), jnp.asarray(obs), jnp.asarray(win),
                                       jnp.asarray(E_CAM, F32), cam)
    np.testing.assert_allclose([float(x) for x in got], ref.obstacle_extent(depth, obs, win, E_CAM, cam), rtol=1e-5)


def test_reference_contour_moments_hand_values():
    """The oracle itself: Green's formula on the (k-times upsampled) contours of an n x m pixel
    rectangle with a one-pixel hole. The outer contour runs through the boundary sub-pixel centres,
    (n - 1/k)(m - 1/k); the hole's contour through the centres of the sub-pixels around it, a square
    of side (k + 1)/k with its four corners cut by half a sub-pixel^2: ((k + 1)^2 - 2) / k^2."""
    region = np.zeros((40, 50), bool)
    region[5:17, 10:40] = True           # 12 rows x 30 columns, centre (u, v) = (24.5, 10.5)
    region[8, 20] = False                 # a hole
    for k in (1, 4):
        m = ref.contour_moments(region, k)
        full = (30 - 1 / k) * (12 - 1 / k)
        hole = ((k + 1) ** 2 - 2) / k ** 2
        assert m["m00"] == pytest.approx(full - hole, rel=1e-9)
        assert m["m10"] == pytest.approx(full * 24.5 - hole * 20, rel=1e-9)
        assert m["m01"] == pytest.approx(full * 10.5 - hole * 8, rel=1e-9)


@pytest.mark.parametrize("seed,density", [(0, 0.55), (1, 0.62), (2, 0.7)])
def test_connected_components_matches_opencv(seed, density):
    mask = np.random.default_rng(seed).random((30, 40)) < density
    lab = np.asarray(_cc(jnp.asarray(mask), PARAMS.cc_iters))
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)
    flat = np.arange(mask.size).reshape(mask.shape)
    assert np.all(lab[~mask] == mask.size)
    for k in range(1, n):
        comp = labels == k
        assert np.all(lab[comp] == flat[comp].min())     # one label per component: its smallest index


def test_connected_components_spiral():
    """A one-pixel-wide spiral (a long path against the raster order) still converges within cc_iters."""
    h, w = 30, 40
    sp = np.zeros((h, w), bool)
    for k in range(0, 14, 4):
        sp[k, k:w - k] = True
        sp[k:h - k, w - 1 - k] = True
        sp[h - 1 - k, k + 2:w - k] = True
        sp[k + 2:h - k, k + 2] = True
    n, labels = cv2.connectedComponents(sp.astype(np.uint8), connectivity=4)
    lab = np.asarray(_cc(jnp.asarray(sp), PARAMS.cc_iters))
    assert len(np.unique(lab[sp])) == n - 1


# ----------------------------------------------------------------------------- Table I

def _plate(cam, z, x_lo, x_hi, y_top):
    """Depth with a plate at depth z over camera-frame x in [x_lo, x_hi], y >= y_top (down to the image
    bottom), the target behind it; returns (depth, plate mask, target mask)."""
    u, v = _pixels(cam)
    x = (u - cam.cx) * z / cam.fx
    y = (v - cam.cy) * z / cam.fy
    plate = (x >= x_lo) & (x <= x_hi) & (y >= y_top)
    depth = np.full((cam.height, cam.width), Z_T + 0.15, np.float32)
    depth[plate] = z
    tmask = (np.abs(u - cam.cx) <= 3) & (np.abs(v - cam.cy) <= 3) & ~plate
    depth[tmask] = Z_T
    return depth, plate, tmask


def _run(depth, tmask, r_wrist, params=PARAMS, cam=CAM, v_rep_cam=(0.0, 0.0, -0.2), v_att_cam=(0.01, 0.0, 0.25),
         target_d=Z_T, found=True, gripper_width=0.08):
    r_wrist = np.asarray(r_wrist, float)
    t = _target(cam, tmask, d=target_d, found=found)
    v_rep = r_wrist @ np.asarray(v_rep_cam)
    v_att = np.concatenate([r_wrist @ np.asarray(v_att_cam), np.zeros(3)])
    out = _escape(jnp.asarray(depth), t, jnp.asarray(v_rep, F32), jnp.asarray(v_att, F32), jnp.asarray(r_wrist, F32),
                  jnp.asarray(E_CAM, F32), jnp.asarray(gripper_width, F32), params, cam)
    r = ref.escape(depth, _np_target(t), v_rep, v_att, r_wrist, E_CAM, gripper_width, params, cam)
    return out, r


def _check_against_ref(out, r):
    assert bool(out.local_minimum) == r["local_minimum"]
    assert int(out.action) == r["action"]
    np.testing.assert_allclose(np.asarray(out.v_p), r["v_p"], atol=1e-5)
    np.testing.assert_allclose([float(out.d_top), float(out.d_left), float(out.d_right)],
                               [r["d_top"], r["d_left"], r["d_right"]], atol=1e-5)


def _edges(plate, z, cam):
    """Hand distances from E's pixel (the image centre) to the plate's top row, left and right columns."""
    rows, cols = np.nonzero(plate)
    return ((cam.cy - rows.min()) * z / cam.fy, (cam.cx - cols.min()) * z / cam.fx,
            (cols.max() - cam.cx) * z / cam.fx)


def _expected_v(disp_cam, r_wrist, params=PARAMS):
    v = np.asarray(r_wrist) @ np.asarray(disp_cam) / params.dt_plan
    n = np.linalg.norm(v)
    return v * min(1.0, params.v_max / n) if n > 0 else v


@pytest.mark.parametrize("r_wrist", [np.eye(3), R_TILT], ids=["identity", "tilted"])
def test_table_i_rotate(r_wrist):
    z = 0.22
    w_m = 0.10                                    # wider than gripper 0.08 + margin 0.01
    depth, obs, tmask = two_bars(CAM, 25.0, w_m * CAM.fx / z, thick=80.0, z_obs=z)
    out, r = _run(depth, tmask, r_wrist)
    assert bool(out.local_minimum) and int(out.action) == EscapeAction.ROTATE and bool(out.gap_found)
    assert abs(float(out.w_gap) - w_m) / w_m < 0.05
    assert _angle_diff_deg(float(out.phi_gap), r["phi_gap"]) < 2.0
    assert abs(float(out.w_gap) - r["w_gap"]) / r["w_gap"] < 0.05
    # eq (7): no translation, rotation about the optical axis taken into B0, clipped to omega_max
    phi = float(out.phi_gap)
    omega = np.asarray(r_wrist) @ np.array([0.0, 0.0, phi]) / PARAMS.dt_plan
    omega *= min(1.0, PARAMS.omega_max / np.linalg.norm(omega))
    np.testing.assert_allclose(np.asarray(out.v_p), np.concatenate([np.zeros(3), omega]), atol=1e-5)
    _check_against_ref(out, r)
    # the same gap is too narrow for a wider gripper: no rotation
    out2, r2 = _run(depth, tmask, r_wrist, gripper_width=0.12)
    assert int(out2.action) != EscapeAction.ROTATE and int(out2.action) == r2["action"]


@pytest.mark.parametrize("r_wrist", [np.eye(3), R_TILT], ids=["identity", "tilted"])
def test_table_i_up_by_d_e(r_wrist):
    z = 0.2
    depth, plate, tmask = _plate(CAM, z, -0.12, 0.12, -0.05)   # top 5 cm above E, sides near
    out, r = _run(depth, tmask, r_wrist)
    d_top, d_left, d_right = _edges(plate, z, CAM)
    assert d_top < PARAMS.d_e and d_left < PARAMS.d_side and d_right < PARAMS.d_side
    assert int(out.action) == EscapeAction.UP and not bool(out.gap_found)
    np.testing.assert_allclose([float(out.d_top), float(out.d_left), float(out.d_right)], [d_top, d_left, d_right],
                               rtol=1e-4)
    np.testing.assert_allclose(np.asarray(out.v_p[:3]), _expected_v([0.0, -d_top, 0.0], r_wrist), atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.v_p[3:]), 0.0)
    _check_against_ref(out, r)


@pytest.mark.parametrize("r_wrist", [np.eye(3), R_TILT], ids=["identity", "tilted"])
def test_table_i_up_both_sides_far(r_wrist):
    z = 0.25
    params = replace(PARAMS, d_side=0.15)
    depth, plate, tmask = _plate(CAM, z, -1.0, 1.0, -1.0)       # the plate fills the image
    out, r = _run(depth, tmask, r_wrist, params=params)
    d_top, d_left, d_right = _edges(plate, z, CAM)
    assert d_top > params.d_e and d_left > params.d_side and d_right > params.d_side
    assert int(out.action) == EscapeAction.UP
    v = _expected_v([0.0, -d_top, 0.0], r_wrist, params)
    assert np.linalg.norm(v) == pytest.approx(params.v_max)    # clipped to V_m
    np.testing.assert_allclose(np.asarray(out.v_p[:3]), v, atol=1e-5)
    _check_against_ref(out, r)
    # with the default d (larger than the half image at this depth) the nearer side is taken instead
    out2, r2 = _run(depth, tmask, r_wrist)
    assert int(out2.action) in (EscapeAction.LEFT, EscapeAction.RIGHT)
    _check_against_ref(out2, r2)


@pytest.mark.parametrize("r_wrist", [np.eye(3), R_TILT], ids=["identity", "tilted"])
@pytest.mark.parametrize("side", ["left", "right"])
def test_table_i_left_right(r_wrist, side):
    z = 0.25
    x_lo, x_hi = (-0.06, 0.15) if side == "left" else (-0.15, 0.06)
    depth, plate, tmask = _plate(CAM, z, x_lo, x_hi, -1.0)      # top beyond the image: d_top > d_e
    out, r = _run(depth, tmask, r_wrist)
    d_top, d_left, d_right = _edges(plate, z, CAM)
    assert d_top > PARAMS.d_e
    if side == "left":
        assert int(out.action) == EscapeAction.LEFT
        disp = [-d_left, 0.0, 0.0]
    else:
        assert int(out.action) == EscapeAction.RIGHT
        disp = [d_right, 0.0, 0.0]
    np.testing.assert_allclose(np.asarray(out.v_p[:3]), _expected_v(disp, r_wrist), atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.v_p[3:]), 0.0)
    # never down: the vertical camera component of the escape is <= 0 (optical y points down)
    assert (np.asarray(r_wrist).T @ np.asarray(out.v_p[:3]))[1] <= 1e-7
    _check_against_ref(out, r)


# ----------------------------------------------------------------------------- no local minimum

@pytest.mark.parametrize("case", ["sideways", "target_in_front", "not_opposing", "not_found", "angle"])
def test_no_local_minimum(case):
    z = 0.2
    depth, plate, tmask = _plate(CAM, z, -0.12, 0.12, -0.05)
    kw = {}
    if case == "sideways":
        kw = dict(v_rep_cam=(0.2, 0.0, -0.02))
    elif case == "target_in_front":
        kw = dict(target_d=0.19)
    elif case == "not_opposing":
        kw = dict(v_rep_cam=(0.0, 0.0, -0.2), v_att_cam=(0.0, 0.0, -0.1))
    elif case == "not_found":
        kw = dict(found=False)
    elif case == "angle":   # just outside lm_angle from -z
        a = PARAMS.lm_angle + 0.02
        kw = dict(v_rep_cam=(0.2 * math.sin(a), 0.0, -0.2 * math.cos(a)))
    out, r = _run(depth, tmask, R_TILT, **kw)
    assert not bool(out.local_minimum) and not r["local_minimum"]
    assert int(out.action) == EscapeAction.NONE
    np.testing.assert_array_equal(np.asarray(out.v_p), 0.0)
    # the same scene with V_repf just inside lm_angle is a local minimum
    a = PARAMS.lm_angle - 0.02
    out2, r2 = _run(depth, tmask, R_TILT, v_rep_cam=(0.2 * math.sin(a), 0.0, -0.2 * math.cos(a)))
    assert bool(out2.local_minimum) and r2["local_minimum"]


def test_front_obstacle_px_matches_reference():
    depth, plate, tmask = _plate(CAM, 0.2, -0.12, 0.12, -0.05)
    depth = depth.copy()
    depth[5:9, 5:60] = 0.12          # nearer than E: Flacco occlusion moves them to E's depth
    t = _target(CAM, tmask)
    n = float(esc.front_obstacle_px(jnp.asarray(depth), t, jnp.asarray(E_CAM, F32), PARAMS, CAM))
    assert n == ref.front_obstacle_px(depth, tmask, Z_T, E_CAM, PARAMS, CAM)
    assert n >= PARAMS.lm_min_px


# ----------------------------------------------------------------------------- batching, robustness

def test_vmap_over_inputs_and_params_equals_single_calls():
    z = 0.25
    scenes = [_plate(CAM, z, -0.06, 0.15, -1.0), _plate(CAM, z, -0.15, 0.06, -1.0),
              _plate(CAM, 0.2, -0.12, 0.12, -0.05)]
    depth = np.stack([s[0] for s in scenes])
    targets = [_target(CAM, s[2]) for s in scenes]
    tb = jax.tree.map(lambda *x: jnp.stack(x), *targets)
    r = jnp.asarray(R_TILT, F32)
    v_rep = jnp.asarray(R_TILT @ [0.0, 0.0, -0.2], F32)
    v_att = jnp.asarray(np.concatenate([R_TILT @ [0.01, 0.0, 0.25], np.zeros(3)]), F32)
    e = jnp.asarray(E_CAM, F32)
    ps = [replace(PARAMS, d_e=0.05), replace(PARAMS, d_e=0.2), replace(PARAMS, v_max=0.1)]
    pb = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(a) for a in x]), *ps)
    f = jax.jit(jax.vmap(esc.escape, in_axes=(0, 0, None, None, None, None, None, 0, None)))
    out = f(jnp.asarray(depth), tb, v_rep, v_att, r, e, jnp.asarray(0.08, F32), pb, CAM)
    actions = []
    for i in range(3):
        single = _escape(jnp.asarray(depth[i]), targets[i], v_rep, v_att, r, e, jnp.asarray(0.08, F32), ps[i], CAM)
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(jax.tree.map(lambda x: x[i], out))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
        actions.append(int(single.action))
    assert actions == [EscapeAction.LEFT, EscapeAction.UP, EscapeAction.UP]   # d_e = 0.2 turns RIGHT into UP


@pytest.mark.parametrize("pname", ["paper", "default"])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 31 - 1), target_d=st.sampled_from([0.7, 0.0, -1.0, float("nan"), float("inf")]),
       uv=st.sampled_from([(79.5, 59.5), (0.0, 0.0), (float("nan"), 3.0), (1e9, -1e9)]))
def test_garbage_inputs_finite(pname, seed, target_d, uv):
    params = PARAMS if pname == "paper" else SHIPPED
    rng = np.random.default_rng(seed)
    depth = rng.uniform(-0.5, 1.5, (CAM.height, CAM.width)).astype(np.float32)
    bad = rng.random(depth.shape)
    depth[bad < 0.05] = np.nan
    depth[(bad >= 0.05) & (bad < 0.1)] = np.inf
    depth[(bad >= 0.1) & (bad < 0.15)] = 0.0
    tmask = rng.random(depth.shape) < 0.1
    t = _target(CAM, tmask, d=target_d, uv=uv)
    out = _escape(jnp.asarray(depth), t, jnp.asarray([0.0, 0.0, -0.2], F32), jnp.asarray([0, 0, 0.2, 0, 0, 0], F32),
                  jnp.eye(3, dtype=F32), jnp.asarray(E_CAM, F32), jnp.asarray(0.08, F32), params, CAM)
    for leaf in jax.tree.leaves(out):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    # many random valid pixels of C lie in front of the target (the paper), in its corridor (lm_test = 1, a
    # target centred in the image): the gap path ran
    if target_d == 0.7 and (pname == "paper" or uv == (79.5, 59.5)):
        assert bool(out.local_minimum)
    assert np.linalg.norm(np.asarray(out.v_p[:3])) <= PARAMS.v_max + 1e-6
    assert np.linalg.norm(np.asarray(out.v_p[3:])) <= PARAMS.omega_max + 1e-6
    assert 0 <= int(out.action) <= 4


# ----------------------------------------------------------------------------- lm_test = 1 (the shipped reading)

_escape_full = jax.jit(esc.escape)
_wall = jax.jit(esc.wall_gap)
_region = jax.jit(esc.gap_region, static_argnums=(1, 2))
_table_i = jax.jit(esc.table_i_action)
_extent = jax.jit(esc.obstacle_extent)
_disp = jax.jit(esc.escape_displacement)


def _scene_boxes(name):
    target, table = scenes.box((0.74, 0.0, 0.745), (0.05, 0.05, 0.09)), scenes.table(0.70)
    extra = {
        "post": [scenes.box((0.62, 0.0, 0.78), (0.01, 0.03, 0.06))],
        "post_left": [scenes.box((0.62, 0.012, 0.78), (0.01, 0.03, 0.06))],       # B0 +y is the image's left
        "post_right": [scenes.box((0.62, -0.012, 0.78), (0.01, 0.03, 0.06))],
        "plate_left": [scenes.box((0.62, 0.075, 0.78), (0.01, 0.12, 0.3))],
        "plate_right": [scenes.box((0.62, -0.075, 0.78), (0.01, 0.12, 0.3))],
        "low_plate": [scenes.box((0.62, 0.0, 0.73), (0.01, 0.5, 0.06))],
        "bars": [scenes.box((0.62, 0.1, 0.80), (0.01, 0.08, 0.5)), scenes.box((0.62, -0.1, 0.80), (0.01, 0.08, 0.5))],
    }[name]
    return [target, table, *extra]


def _shipped_escape(home, boxes, params=SHIPPED, mem_points=None, mem_ok=None, cam=CAM):
    """escape() as plan_step calls it (camera pose, remembered points, the corridor's end), and the reference."""
    robot, kin = home
    depth, mask = scenes.render(boxes, kin.p_cam, kin.r_cam, cam)
    target = scenes.perceive(depth, mask, cam)
    mem_points = np.zeros((48, 3)) if mem_points is None else mem_points
    mem_ok = np.zeros(48, bool) if mem_ok is None else mem_ok
    goal = target_centre(target, cam)
    out = _escape_full(jnp.asarray(depth), jax.tree.map(jnp.asarray, target), jnp.zeros(3, F32), jnp.zeros(6, F32),
                       jnp.asarray(kin.r_cam, F32), jnp.asarray(robot.e_cam, F32), jnp.asarray(0.08, F32), params, cam,
                       p_cam=jnp.asarray(kin.p_cam, F32), mem_points=jnp.asarray(mem_points, F32),
                       mem_ok=jnp.asarray(mem_ok), goal=jnp.asarray(goal, F32))
    r = ref.escape(depth, target, np.zeros(3), np.zeros(6), kin.r_cam, robot.e_cam, 0.08, params, cam, p_cam=kin.p_cam,
                   mem_points=mem_points, mem_ok=mem_ok, goal=goal)
    return out, r, target


@pytest.mark.parametrize("name, action", [
    ("post", EscapeAction.LEFT), ("post_left", EscapeAction.RIGHT), ("post_right", EscapeAction.LEFT),
    ("plate_left", EscapeAction.RIGHT), ("plate_right", EscapeAction.LEFT), ("low_plate", EscapeAction.UP),
    ("bars", EscapeAction.ROTATE)])
def test_shipped_escape_on_scenes_equals_the_reference(home, name, action):
    """The corridor test, the gap the target is seen through (its walls), the footprint rule and the shortest
    step round the obstacle, on ray-cast scenes from the home pose: the hand-labelled action and every field of
    the reference (eqs 7, 8 and the escape goal's displacement)."""
    out, r, _ = _shipped_escape(home, _scene_boxes(name))
    assert bool(out.blocked) and bool(out.local_minimum) and r["blocked"]
    assert int(out.action) == r["action"] == action
    np.testing.assert_allclose([float(out.d_top), float(out.d_left), float(out.d_right)],
                               [r["d_top"], r["d_left"], r["d_right"]], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.v_p), r["v_p"], atol=1e-4)
    np.testing.assert_allclose(np.asarray(out.disp), r["disp"], rtol=1e-4, atol=1e-5)
    assert float(out.z_block) == pytest.approx(r["z_block"], abs=1e-5)
    if action == EscapeAction.ROTATE:   # a vertical gap between the bars, 0.12 m wide at their depth
        assert float(out.phi_gap) == pytest.approx(np.pi / 2, abs=0.02) == r["phi_gap"]
        assert float(out.w_gap) == pytest.approx(0.12, rel=0.06) and float(out.w_gap) == pytest.approx(r["w_gap"],
                                                                                                         rel=0.02)
    else:
        assert np.linalg.norm(np.asarray(out.disp)) > 0


@pytest.mark.parametrize("name, action", [("post_left", EscapeAction.RIGHT), ("post_right", EscapeAction.LEFT),
                                          ("plate_left", EscapeAction.RIGHT),
                                          ("low_plate", EscapeAction.UP), ("bars", EscapeAction.ROTATE)])
def test_escape_at_320x240_analyses_every_second_pixel(home, name, action):
    """At 320x240 the gap analysis sees the 160x120 grid of every second pixel (the corridor's), with that
    image's camera: the hand-labelled action, the reference's fields, and the 160x120 frame's gap."""
    cam = camera_params(320, 240)
    out, r, _ = _shipped_escape(home, _scene_boxes(name), cam=cam)
    assert bool(out.local_minimum) and int(out.action) == r["action"] == action
    np.testing.assert_allclose([float(out.d_top), float(out.d_left), float(out.d_right)],
                               [r["d_top"], r["d_left"], r["d_right"]], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.v_p), r["v_p"], atol=1e-4)
    np.testing.assert_allclose(np.asarray(out.disp), r["disp"], rtol=1e-4, atol=1e-5)
    half, _, _ = _shipped_escape(home, _scene_boxes(name))          # the same scene at 160x120
    np.testing.assert_allclose([float(out.d_top), float(out.d_left), float(out.d_right)],
                               [float(half.d_top), float(half.d_left), float(half.d_right)], atol=0.01)
    if action == EscapeAction.ROTATE:
        assert float(out.phi_gap) == pytest.approx(np.pi / 2, abs=0.02) == r["phi_gap"]
        assert float(out.w_gap) == pytest.approx(0.12, rel=0.06) and float(out.w_gap) == pytest.approx(r["w_gap"],
                                                                                                         rel=0.02)


def test_a_remembered_point_blocks_the_corridor(home):
    """A clear corridor in the image, one remembered point (the frame cannot show it) on E's line to the
    target: blocked, at that point's depth; the same point not remembered: clear."""
    robot, kin = home
    boxes = [scenes.box((0.74, 0.0, 0.745), (0.05, 0.05, 0.09)), scenes.table(0.70)]
    out, r, target = _shipped_escape(home, boxes)
    assert not bool(out.blocked) and not r["blocked"] and not bool(out.local_minimum)
    pts = np.zeros((48, 3))
    e = np.asarray(robot.e_cam, float)
    pts[7] = e + 0.4 * (target_centre(target, CAM) - e)
    ok = np.zeros(48, bool)
    ok[7] = True
    out, r, _ = _shipped_escape(home, boxes, mem_points=pts, mem_ok=ok)
    assert bool(out.blocked) and r["blocked"] and bool(out.local_minimum)
    assert float(out.z_block) == pytest.approx(pts[7, 2], abs=1e-5) == r["z_block"]
    assert int(out.action) == r["action"]
    # the paper's test ignores the corridor
    out, _, _ = _shipped_escape(home, boxes, params=PARAMS, mem_points=pts, mem_ok=ok)
    assert not bool(out.blocked)


def _cut_bars(theta_deg, w_px, v_end=25, thick=60.0):
    """Two parallel bars at theta (from +u toward +v) with a gap of w_px through (80, 12), running off the
    image's top border and ending at row v_end: the visible gap is shorter than it is wide."""
    u, v = _pixels(CAM)
    th = math.radians(theta_deg)
    x, y = u - 80.0, v - 12.0
    across = -math.sin(th) * x + math.cos(th) * y
    return (np.abs(across) >= w_px / 2) & (np.abs(across) < w_px / 2 + thick) & (v <= v_end)


@pytest.mark.parametrize("theta", [90.0, 80.0, -45.0])
def test_gap_orientation_from_its_walls_on_a_gap_cut_by_the_border(theta):
    """A gap the image cuts short (wider than its visible length): the region's moments put its axis across
    the gap, its walls give the walls' direction (and the width across them); against the constructed angle
    and width and against the OpenCV reference (cv2 labelling, cv2.filter2D gradients): exactly at block 1,
    closely at the default block."""
    obs = _cut_bars(theta, 40.0)
    win = np.ones_like(obs)
    cand = np.asarray(jax.jit(esc.gap_candidates)(jnp.asarray(obs), jnp.asarray(win)))
    at = jnp.asarray([80.0, 12.0], F32)
    want = ref.wall_gap(obs, ref.gap_region(cand, (80.0, 12.0)))
    assert want["found"] and _angle_diff_deg(want["phi_gap"], math.radians(theta)) < 2.5
    for block in (1, esc.cc_block(SHIPPED, CAM)):
        region = _region(jnp.asarray(cand), SHIPPED.cc_iters, block, at, True)
        moments = esc.moments_to_gap(esc.region_moments(region), (CAM.width - 1) / 2, (CAM.height - 1) / 2)
        walls = _wall(jnp.asarray(obs), region)
        assert bool(walls.found)
        assert _angle_diff_deg(float(moments.phi_gap), math.radians(theta)) > 30.0     # the moments: across it
        assert _angle_diff_deg(float(walls.phi_gap), math.radians(theta)) < 2.5
        assert float(walls.w_px) == pytest.approx(40.0, rel=0.05)
        tol = 1e-4 if block == 1 else 0.2
        assert _angle_diff_deg(float(walls.phi_gap), want["phi_gap"]) < math.degrees(tol) + 1e-6
        assert float(walls.w_px) == pytest.approx(want["w_px"], rel=1e-5 if block == 1 else 0.01)
        if block == 1:
            np.testing.assert_array_equal(np.asarray(region), ref.gap_region(cand, (80.0, 12.0)))


def test_gap_region_prefers_the_gap_the_target_is_seen_through():
    """Two slots in a wall, the target behind the smaller one: lm_test = 1 takes the target's slot, the
    paper the larger one; the reference labels the same pixels (block 1)."""
    u, v = _pixels(CAM)
    obs = np.ones((CAM.height, CAM.width), bool)
    small = (np.abs(u - 40) <= 6) & (np.abs(v - 60) <= 30)
    large = (np.abs(u - 110) <= 12) & (np.abs(v - 60) <= 30)
    obs[small | large] = False
    cand = np.asarray(jax.jit(esc.gap_candidates)(jnp.asarray(obs), jnp.asarray(np.ones_like(obs))))
    at = jnp.asarray([40.0, 60.0], F32)
    for block in (1, 4):
        pick = np.asarray(_region(jnp.asarray(cand), SHIPPED.cc_iters, block, at, True))
        big = np.asarray(_region(jnp.asarray(cand), SHIPPED.cc_iters, block, at, False))
        np.testing.assert_array_equal(pick, small)
        np.testing.assert_array_equal(big, large)
    np.testing.assert_array_equal(ref.gap_region(cand, (40.0, 60.0)), small)
    np.testing.assert_array_equal(ref.gap_region(cand), large)


@pytest.mark.parametrize("pname", ["paper", "default"])
def test_table_i_choice_equals_the_reference_on_a_grid(pname):
    """Every combination of gap found / width / length / angle and edge distances around the thresholds."""
    params = PARAMS if pname == "paper" else SHIPPED
    rng = np.random.default_rng(1)
    for _ in range(200):
        found = bool(rng.random() < 0.7)
        w_gap, l_gap = rng.uniform(0.03, 0.2, 2)
        phi = rng.uniform(-1.6, 1.6)
        d_top, d_left, d_right = rng.choice([rng.uniform(0, 0.4), esc.EDGE_UNSEEN], 3, p=[0.8, 0.2])
        got = int(_table_i(jnp.asarray(found), jnp.float32(w_gap), jnp.float32(d_top), jnp.float32(d_left),
                           jnp.float32(d_right), jnp.float32(0.08), params, jnp.float32(l_gap), jnp.float32(phi)))
        assert got == ref.table_i_action(found, w_gap, d_top, d_left, d_right, 0.08, params, l_gap, phi)


def test_table_i_footprint_and_shortest_step_by_hand():
    """lm_test = 1: ROTATE needs the footprint turned onto the gap to fit (w > 2 c_gy, l > 2 c_gx) and a turn
    worth making (|phi| > ROTATE_MIN); otherwise UP when d_top + c_gy is no longer than the nearer side's
    step (+ c_gx), else that side. The paper's rule on the same numbers differs."""
    gy, gx = SHIPPED.c_gy, SHIPPED.c_gx

    def act(found, w, l, phi, top, left, right, params=SHIPPED):
        return int(_table_i(jnp.asarray(found), jnp.float32(w), jnp.float32(top), jnp.float32(left),
                            jnp.float32(right), jnp.float32(0.08), params, jnp.float32(l), jnp.float32(phi)))
    assert act(True, 2 * gy + 0.005, 2 * gx + 0.01, 0.8, 0.1, 0.1, 0.1) == EscapeAction.ROTATE
    assert act(True, 2 * gy - 0.005, 2 * gx + 0.01, 0.8, 0.1, 0.2, 0.2) == EscapeAction.UP      # too narrow
    assert act(True, 2 * gy + 0.005, 2 * gx - 0.01, 0.8, 0.1, 0.2, 0.2) == EscapeAction.UP      # too short
    assert act(True, 2 * gy + 0.005, 2 * gx + 0.01, 0.1, 0.1, 0.2, 0.2) == EscapeAction.UP      # no turn needed
    assert act(False, 0.0, 0.0, 0.0, 0.10, 0.10 + gy - gx + 0.001, 0.3) == EscapeAction.UP      # up: the shorter
    assert act(False, 0.0, 0.0, 0.0, 0.10, 0.10 + gy - gx - 0.001, 0.3) == EscapeAction.LEFT
    assert act(False, 0.0, 0.0, 0.0, 0.10, 0.3, 0.10 + gy - gx - 0.001) == EscapeAction.RIGHT
    assert act(False, 0.0, 0.0, 0.0, esc.EDGE_UNSEEN, 0.05, 0.05) == EscapeAction.LEFT           # a tie: left
    # the paper: d_top < d_e -> UP although a side is nearer; its gap rule knows nothing of the footprint
    assert act(False, 0.0, 0.0, 0.0, 0.10, 0.01, 0.3, PARAMS) == EscapeAction.UP
    assert act(True, 0.095, 0.05, 0.1, 0.1, 0.1, 0.1, PARAMS) == EscapeAction.ROTATE


def test_obstacle_edges_on_the_image_border_are_unseen():
    """An obstacle reaching the left and top borders: with open edges (lm_test = 1) those distances are
    EDGE_UNSEEN, the right edge is measured; without (the paper) all three are measured."""
    u, v = _pixels(CAM)
    obs = (u <= 100) & (v >= 0) & (v <= 90)
    depth = np.where(obs, 0.3, 0.9).astype(np.float32)
    win = np.ones_like(obs)
    e = jnp.asarray(E_CAM, F32)
    closed = [float(x) for x in _extent(jnp.asarray(depth), jnp.asarray(obs), jnp.asarray(win), e, CAM)]
    opened = [float(x) for x in _extent(jnp.asarray(depth), jnp.asarray(obs), jnp.asarray(win), e, CAM, None, True)]
    u_e, v_e = CAM.cx, CAM.cy
    np.testing.assert_allclose(closed, [0.3, v_e * 0.3 / CAM.fy, u_e * 0.3 / CAM.fx, (100 - u_e) * 0.3 / CAM.fx],
                               rtol=1e-5)
    np.testing.assert_allclose(opened, [0.3, esc.EDGE_UNSEEN, esc.EDGE_UNSEEN, closed[3]], rtol=1e-5)
    np.testing.assert_allclose(opened, ref.obstacle_extent(depth, obs, win, E_CAM, CAM, open_edges=True), rtol=1e-5)


def test_escape_displacements_by_the_table_over_every_action():
    """ESCAPE_DISPLACEMENT has one entry per EscapeAction, and so has the reference's; each action's
    translation (camera frame turned into B0) is Table I's, past the edge by the footprint with lm_test = 1."""
    assert set(esc.ESCAPE_DISPLACEMENT) == set(EscapeAction) == set(ref.ESCAPE_DISPLACEMENT)
    d_top, d_left, d_right = 0.07, 0.11, 0.05
    hand = {EscapeAction.NONE: [0, 0, 0], EscapeAction.ROTATE: [0, 0, 0], EscapeAction.UP: [0, -d_top, 0],
            EscapeAction.LEFT: [-d_left, 0, 0], EscapeAction.RIGHT: [d_right, 0, 0]}
    pad = {EscapeAction.NONE: [0, 0, 0], EscapeAction.ROTATE: [0, 0, 0], EscapeAction.UP: [0, -SHIPPED.c_gy, 0],
           EscapeAction.LEFT: [-SHIPPED.c_gx, 0, 0], EscapeAction.RIGHT: [SHIPPED.c_gx, 0, 0]}
    for action in EscapeAction:
        for params, extra in ((PARAMS, 0.0), (SHIPPED, 1.0)):
            got = np.asarray(_disp(jnp.int32(action), jnp.float32(d_top), jnp.float32(d_left), jnp.float32(d_right),
                                   jnp.asarray(R_TILT, F32), params))
            want = R_TILT @ (np.asarray(hand[action], float) + extra * np.asarray(pad[action], float))
            np.testing.assert_allclose(got, want, atol=1e-6, err_msg=str(action))
            np.testing.assert_allclose(got, ref.escape_displacement(action, d_top, d_left, d_right, R_TILT, params),
                                       atol=1e-6)


@pytest.mark.parametrize("d_t, z_obs, want", [(0.6, 0.3, 0.5 / 0.3), (0.6, 0.5, 3.0), (0.6, 0.05, 1.0),
                                              (0.3, 0.4, 3.0)])
def test_line_scale_by_hand(d_t, z_obs, want):
    """(d_T - e_z) / (d_T - z_obs) in [1, LINE_SCALE_MAX] (e_z = 0.1), LINE_SCALE_MAX for an obstacle beyond
    the target; 1 with lm_test = 0."""
    t = _target(CAM, np.zeros((CAM.height, CAM.width), bool), d=d_t)
    assert float(esc.line_scale(t, jnp.float32(z_obs), jnp.asarray(E_CAM, F32), SHIPPED)) == pytest.approx(want,
                                                                                                        rel=1e-5)
    assert ref.line_scale(d_t, z_obs, 0.1, SHIPPED) == pytest.approx(want, rel=1e-9)
    assert float(esc.line_scale(t, jnp.float32(z_obs), jnp.asarray(E_CAM, F32), PARAMS)) == 1.0
