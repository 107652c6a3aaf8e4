"""Batched target perception in pure JAX: HSV colour segmentation -> ``TargetObs`` (Sec. III-A, V).

The simulator renders a flat-shaded RGB image; this module finds the target in it by an HSV range
test, as the robot-side path (:mod:`ariojax.perception`, OpenCV CamShift) does, and fills the same
``TargetObs`` fields. Everything is jittable and vmappable over batch axes of the images, of
:class:`ColorRange`, of :class:`~ariojax.params.CameraParams` leaves and of :class:`ReachCheck`.

Conventions (shared with the host path):

- HSV in OpenCV's 8-bit units: H in [0, 180) (degrees / 2), S and V in [0, 255]. A range with
  ``h_lo > h_hi`` wraps through 0 (red).
- Colour pixel (u_c, v_c) registers to depth pixel ``((u_c - off_u) / s, (v_c - off_v) / s)``
  (``camera.color_to_depth_uv``). Pixel centres sit at integer coordinates. When the RGB image has
  the depth image's (H, W), it is taken as already registered to the depth pixels (the simulator's
  case: it shoots the colour through the depth rays); otherwise the registration maps it.
- The depth-resolution target mask samples the colour mask at the registered point of each depth
  pixel (nearest colour pixel, ties rounded up).
- ``uv``: centroid of the colour mask's area moments, in depth pixels. ``wh`` = (length along
  ``phi``, width across) of the uniform rectangle with the mask's second moments,
  ``sqrt(12 lambda / m00)``, in depth pixels (wh[0] >= wh[1]). ``phi = 0.5 atan2(2 mu11, mu20 - mu02)``,
  the major axis' angle in image coordinates (u right, v down), i.e. a right-handed rotation about
  the optical z axis, wrapped to (-pi/2, pi/2].
- ``d``: median of the valid depths (``camera.valid_depth_mask``) over the target mask (an exact
  selection by bisection, :func:`masked_kth`, instead of a sort).
- ``theta``: least-squares plane ``z = a x + b y + c`` through the camera-frame points of the target's
  interior depth pixels (mask eroded by one pixel, outside the image counting as background). Its
  camera-facing normal is ``n = (a, b, -1)``; ``theta = atan2(-n_x, -n_z)`` is the right-handed
  rotation of the surface about the optical y axis (a surface turned by +theta about y has
  ``n = -(sin theta, 0, cos theta)``). 0 when ill-conditioned (fewer than ``PLANE_MIN_PX`` points or
  points nearly collinear in x-y).
- ``found``: at least ``min_area_px`` target pixels (depth-pixel units), a valid depth, and, when a
  :class:`ReachCheck` is given, the target point within ``reach`` of the shoulder (the paper: no
  inverse-kinematics solution -> target "does not exist").
- ``mask``: the target's depth pixels; empty when the target is not in view (area below
  ``min_area_px``), kept when ``found`` is False for want of depth or reach. Not-found fields:
  ``uv`` = the principal point, the rest 0.
- The batched path takes every in-range pixel as the target: scenes carry one target-coloured
  object (the host path's CamShift window separates several).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ariojax.camera import backproject, color_to_depth_uv, pixel_grid, valid_depth_mask
from ariojax.kinematics import forward_kinematics
from ariojax.params import CameraParams, RobotParams, leaf, pytree_dataclass
from ariojax.planner.types import TargetObs

PLANE_MIN_PX = 6          # fewest interior depth pixels for the plane fit of theta
PLANE_COND_EPS = 1e-3     # det(C_xy) / tr(C_xy)^2 below this: points nearly collinear -> theta 0


@pytree_dataclass
class ColorRange:
    """Target colour as an HSV box in OpenCV 8-bit units (H wraps through 0 when h_lo > h_hi)."""

    h_lo: float = leaf(170.0, 0.0, 180.0, "lowest hue, OpenCV units (deg / 2)")
    h_hi: float = leaf(10.0, 0.0, 180.0, "highest hue (h_hi < h_lo: the range wraps through 0)")
    s_lo: float = leaf(100.0, 0.0, 255.0, "lowest saturation")
    s_hi: float = leaf(255.0, 0.0, 255.0, "highest saturation")
    v_lo: float = leaf(50.0, 0.0, 255.0, "lowest value")
    v_hi: float = leaf(255.0, 0.0, 255.0, "highest value")


@pytree_dataclass
class ReachCheck:
    """Inputs of the reach test: p_cam (3,), r_cam (3, 3) camera pose in B0 (camera -> B0);
    shoulder (3,) shoulder position in B0; reach () metres."""

    p_cam: jnp.ndarray
    r_cam: jnp.ndarray
    shoulder: jnp.ndarray
    reach: jnp.ndarray


def red_range() -> ColorRange:
    """The default target colour: saturated red (hue 170..10, S >= 100, V >= 50)."""
    return ColorRange()


# ----------------------------------------------------------------------------- colour

def _rgb_to_hsv_u8(rgb) -> jnp.ndarray:
    """OpenCV's 8-bit fixed-point RGB -> HSV (``hsv_shift`` 12 division tables), bit-exact."""
    x = rgb.astype(jnp.int32)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = jnp.max(x, axis=-1)
    diff = v - jnp.min(x, axis=-1)
    i = np.arange(256, dtype=np.float64)
    with np.errstate(divide="ignore"):
        sdiv = np.where(i > 0, np.round((255 << 12) / i), 0).astype(np.int32)
        hdiv = np.where(i > 0, np.round((180 << 12) / (6.0 * i)), 0).astype(np.int32)
    s = jnp.right_shift(diff * jnp.asarray(sdiv)[v] + (1 << 11), 12)
    h = jnp.where(v == r, g - b, jnp.where(v == g, b - r + 2 * diff, r - g + 4 * diff))
    h = jnp.right_shift(h * jnp.asarray(hdiv)[diff] + (1 << 11), 12)
    h = jnp.where(h < 0, h + 180, h)
    return jnp.stack([h, s, v], axis=-1).astype(jnp.float32)


def rgb_to_hsv(rgb) -> jnp.ndarray:
    """(..., 3) RGB (uint8, or float in [0, 1]) -> (..., 3) float32 HSV in OpenCV 8-bit units.

    uint8 input: bit-exact ``cv2.cvtColor(..., COLOR_RGB2HSV)`` (its fixed-point arithmetic).
    Float input: the same quantities unrounded (V = 255 max, S = 255 (max - min) / max, H = deg / 2).
    """
    rgb = jnp.asarray(rgb)
    if rgb.dtype == jnp.uint8:
        return _rgb_to_hsv_u8(rgb)
    x = rgb.astype(jnp.float32) * 255.0
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = jnp.max(x, axis=-1)
    c = v - jnp.min(x, axis=-1)
    s = jnp.where(v > 0, 255.0 * c / jnp.where(v > 0, v, 1.0), 0.0)
    cs = jnp.where(c > 0, c, 1.0)
    h = jnp.where(v == r, 60.0 * (g - b) / cs,
                  jnp.where(v == g, 120.0 + 60.0 * (b - r) / cs, 240.0 + 60.0 * (r - g) / cs))
    h = jnp.where(c > 0, h, 0.0)
    h = jnp.mod(jnp.where(h < 0, h + 360.0, h) / 2.0, 180.0)
    return jnp.stack([h, s, v], axis=-1)


def in_color_range(hsv, color: ColorRange) -> jnp.ndarray:
    """(..., 3) HSV -> (...) bool: inside the (hue-wrapping) HSV box."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    in_h = jnp.where(color.h_lo <= color.h_hi, (h >= color.h_lo) & (h <= color.h_hi),
                     (h >= color.h_lo) | (h <= color.h_hi))
    return in_h & (s >= color.s_lo) & (s <= color.s_hi) & (v >= color.v_lo) & (v <= color.v_hi)


def color_mask_to_depth(mask_c, camera: CameraParams) -> jnp.ndarray:
    """(Hc, Wc) colour-image mask -> (H, W) depth-image mask: nearest registered colour pixel."""
    hc, wc = mask_c.shape
    u, v = pixel_grid(camera)
    uc = u * camera.color_scale + camera.color_offset_u
    vc = v * camera.color_scale + camera.color_offset_v
    iu = jnp.floor(uc + 0.5).astype(jnp.int32)
    iv = jnp.floor(vc + 0.5).astype(jnp.int32)
    inside = (iu >= 0) & (iu < wc) & (iv >= 0) & (iv < hc)
    return inside & mask_c[jnp.clip(iv, 0, hc - 1), jnp.clip(iu, 0, wc - 1)]


# ----------------------------------------------------------------------------- moments

def mask_moments(mask) -> tuple[jnp.ndarray, ...]:
    """(H, W) bool -> area moments (m00, m10, m01, mu20, mu11, mu02) over pixel centres."""
    w = mask.astype(jnp.float32)
    v, u = jnp.meshgrid(jnp.arange(mask.shape[0], dtype=jnp.float32),
                        jnp.arange(mask.shape[1], dtype=jnp.float32), indexing="ij")
    m00 = jnp.sum(w)
    m10 = jnp.sum(w * u)
    m01 = jnp.sum(w * v)
    n = jnp.where(m00 > 0, m00, 1.0)
    du, dv = u - m10 / n, v - m01 / n
    return m00, m10, m01, jnp.sum(w * du * du), jnp.sum(w * du * dv), jnp.sum(w * dv * dv)


def wrap_half_pi(a) -> jnp.ndarray:
    """Angle wrapped to (-pi/2, pi/2] (an axis direction, defined modulo pi)."""
    return jnp.pi / 2 - jnp.mod(jnp.pi / 2 - a, jnp.pi)


def ellipse_from_moments(m00, m10, m01, mu20, mu11, mu02):
    """Moments -> (centre (2,), wh (2,) = sqrt(12 lambda / m00) major/minor, phi) in the moments' pixels."""
    n = jnp.where(m00 > 0, m00, 1.0)
    centre = jnp.stack([m10 / n, m01 / n])
    a, b, c = mu20 / n, mu11 / n, mu02 / n
    root = jnp.sqrt(jnp.maximum((a - c) ** 2 + 4.0 * b * b, 0.0))
    lam_max = jnp.maximum(0.5 * (a + c + root), 0.0)
    lam_min = jnp.maximum(0.5 * (a + c - root), 0.0)
    wh = jnp.sqrt(12.0 * jnp.stack([lam_max, lam_min]))
    phi = wrap_half_pi(0.5 * jnp.arctan2(2.0 * b, a - c))
    return centre, jnp.where(m00 > 0, wh, 0.0), phi


# ----------------------------------------------------------------------------- depth

def _order_key(x) -> jnp.ndarray:
    """float32 -> int32 with the same order (sign-magnitude bits folded for negatives)."""
    b = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)
    return jnp.where(b < 0, b ^ jnp.int32(0x7FFFFFFF), b)


def masked_kth(x, mask, k) -> jnp.ndarray:
    """The k-th smallest (0-based, k (m,) int32) finite value of x over mask -> (m,) float32, exactly.

    Bisection over the order-preserving integer keys of float32 (32 fixed steps of a masked count):
    O(32 N) and no sort, which XLA runs slowly on CPU. Requires 0 <= k < count(mask).
    """
    key = _order_key(x).ravel()
    m = mask.ravel()
    lo = jnp.full(k.shape, jnp.iinfo(jnp.int32).min, jnp.int32)   # count(key <= lo) <= k
    hi = jnp.full(k.shape, jnp.iinfo(jnp.int32).max, jnp.int32)   # count(key <= hi) > k

    def step(_, lohi):
        lo, hi = lohi
        mid = (lo >> 1) + (hi >> 1) + (lo & hi & 1)
        c = jnp.sum(m[None, :] & (key[None, :] <= mid[:, None]), axis=1)
        above = c > k
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    _, hi = jax.lax.fori_loop(0, 32, step, (lo, hi))
    b = jnp.where(hi < 0, hi ^ jnp.int32(0x7FFFFFFF), hi)
    return jax.lax.bitcast_convert_type(b, jnp.float32)


def masked_median(depth, mask) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Median of finite ``depth`` over ``mask`` (H, W) -> (median (), count () int32); (0, 0) when empty."""
    n = jnp.sum(mask).astype(jnp.int32)
    ns = jnp.maximum(n, 1)
    mid = masked_kth(jnp.where(mask, depth, 0.0), mask, jnp.stack([(ns - 1) // 2, ns // 2]))
    med = 0.5 * mid[0] + 0.5 * mid[1]
    return jnp.where(n > 0, med, 0.0).astype(jnp.float32), n


def erode_mask(mask) -> jnp.ndarray:
    """3x3 binary erosion (outside the image counts as background)."""
    p = jnp.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = mask
    for dv in range(3):
        for du in range(3):
            out = out & p[dv:dv + h, du:du + w]
    return out


def plane_tilt(depth, mask, camera: CameraParams) -> jnp.ndarray:
    """theta () = atan2(-n_x, -n_z) of the LSQ plane z = a x + b y + c over ``mask``'s points; 0 if ill-conditioned."""
    pts = backproject(*pixel_grid(camera), jnp.where(mask, depth, 0.0), camera)
    w = mask.astype(jnp.float32)
    n = jnp.sum(w)
    ns = jnp.where(n > 0, n, 1.0)
    mean = jnp.sum(pts * w[..., None], axis=(0, 1)) / ns
    q = (pts - mean) * w[..., None]
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    cxx, cxy, cyy = jnp.sum(x * x), jnp.sum(x * y), jnp.sum(y * y)
    cxz, cyz = jnp.sum(x * z), jnp.sum(y * z)
    det = cxx * cyy - cxy * cxy
    tr = cxx + cyy
    ok = (n >= PLANE_MIN_PX) & (det > PLANE_COND_EPS * tr * tr) & (tr > 0)
    dets = jnp.where(ok, det, 1.0)
    a = (cyy * cxz - cxy * cyz) / dets
    return jnp.where(ok, jnp.arctan2(-a, 1.0), 0.0).astype(jnp.float32)


# ----------------------------------------------------------------------------- reach

def arm_reach(robot: RobotParams) -> jnp.ndarray:
    """Reach () = sum of the link lengths past the shoulder: sum |body_pos[3:]| + |grip_pos|.

    The shoulder is ``arm_mount``, the shoulder-pitch body's origin (body 2; ``ariojax.robot``), so
    the links are the offsets of bodies 3..5 and of the grip site: by the triangle inequality an
    upper bound on the shoulder-to-gripper distance over all q (reached with the links aligned;
    ARIO at q = 0: 0.67 m). Vmappable over robots.
    """
    links = jnp.linalg.norm(jnp.asarray(robot.body_pos)[..., 3:, :], axis=-1)
    return jnp.sum(links, axis=-1) + jnp.linalg.norm(jnp.asarray(robot.grip_pos), axis=-1)


def shoulder_position(base_yaw, robot: RobotParams) -> jnp.ndarray:
    """Shoulder in B0 (3,): ``arm_mount`` turned by the base yaw about B0's z axis."""
    c, s = jnp.cos(base_yaw), jnp.sin(base_yaw)
    m = jnp.asarray(robot.arm_mount)
    return jnp.stack([c * m[0] - s * m[1], s * m[0] + c * m[1], m[2]])


def make_reach_check(p_cam, r_cam, q, robot: RobotParams, reach=None) -> ReachCheck:
    """ReachCheck from a camera pose in B0 (p_cam (3,), r_cam (3, 3)), q (6,) and the robot."""
    reach = arm_reach(robot) if reach is None else reach
    return ReachCheck(p_cam=jnp.asarray(p_cam, jnp.float32), r_cam=jnp.asarray(r_cam, jnp.float32),
                      shoulder=shoulder_position(jnp.asarray(q)[0], robot).astype(jnp.float32),
                      reach=jnp.asarray(reach, jnp.float32))


def reach_check_at(q, robot: RobotParams, reach=None) -> ReachCheck:
    """ReachCheck at joint positions q (6,): the camera pose from ``kinematics.forward_kinematics``."""
    kin = forward_kinematics(jnp.asarray(q, jnp.float32), robot)
    return make_reach_check(kin.p_cam, kin.r_cam, q, robot, reach)


def in_reach(uv, d, camera: CameraParams, check: ReachCheck) -> jnp.ndarray:
    """() bool: |p_B0(target) - shoulder| <= reach, target = backproject(uv, d) in the camera frame."""
    p_c = backproject(uv[0], uv[1], d, camera)
    p_b = check.p_cam + check.r_cam @ p_c
    return jnp.sum((p_b - check.shoulder) ** 2) <= check.reach ** 2


# ----------------------------------------------------------------------------- detection

def _check_shapes(rgb, depth, camera: CameraParams) -> None:
    """Trace-time shape/dtype checks (static information only)."""
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth: expected shape {(camera.height, camera.width)}, got {depth.shape}")
    if not jnp.issubdtype(depth.dtype, jnp.floating):
        raise ValueError(f"depth: expected float metres, got dtype {depth.dtype}")
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb: expected shape (H, W, 3), got {rgb.shape}")
    if not (rgb.dtype == jnp.uint8 or jnp.issubdtype(rgb.dtype, jnp.floating)):
        raise ValueError(f"rgb: expected uint8 or float in [0, 1], got dtype {rgb.dtype}")


def target_mask(rgb, color: ColorRange, camera: CameraParams) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(colour-resolution mask (Hc, Wc), depth-resolution mask (H, W)) of in-range pixels."""
    mask_c = in_color_range(rgb_to_hsv(rgb), color)
    if mask_c.shape == (camera.height, camera.width):
        return mask_c, mask_c
    return mask_c, color_mask_to_depth(mask_c, camera)


def detect_target(rgb, depth, color: ColorRange, camera: CameraParams, min_area_px=8.0,
                  reach: ReachCheck | None = None) -> TargetObs:
    """rgb (Hc, Wc, 3), depth (H, W) m -> TargetObs (found, uv, d, wh, phi, theta, mask (H, W))."""
    rgb, depth = jnp.asarray(rgb), jnp.asarray(depth)
    _check_shapes(rgb, depth, camera)
    mask_c, mask = target_mask(rgb, color, camera)
    registered = mask_c.shape == mask.shape
    centre_c, wh_c, phi = ellipse_from_moments(*mask_moments(mask_c))
    if registered:
        uv, wh, area = centre_c, wh_c, jnp.sum(mask_c)
    else:
        uv = jnp.stack(color_to_depth_uv(centre_c[0], centre_c[1], camera))
        wh = wh_c / camera.color_scale
        area = jnp.sum(mask_c) / camera.color_scale ** 2
    valid = valid_depth_mask(depth, camera)
    depth0 = jnp.where(valid, depth, 0.0).astype(jnp.float32)
    d, n_d = masked_median(depth0, mask & valid)
    theta = plane_tilt(depth0, erode_mask(mask) & valid, camera)
    in_view = area >= min_area_px
    mask = mask & in_view
    found = in_view & (n_d > 0)
    if reach is not None:
        found = found & in_reach(uv, d, camera, reach)
    return TargetObs(found=found,
                     uv=jnp.where(found, uv, jnp.stack([camera.cx, camera.cy])).astype(jnp.float32),
                     d=jnp.where(found, d, 0.0).astype(jnp.float32),
                     wh=jnp.where(found, wh, 0.0).astype(jnp.float32),
                     phi=jnp.where(found, phi, 0.0).astype(jnp.float32),
                     theta=jnp.where(found, theta, 0.0).astype(jnp.float32),
                     mask=mask)


# ----------------------------------------------------------------------------- sensor model

def noisy_target(target: TargetObs, key, sigma_px, p_drop, sigma_phi=0.0) -> TargetObs:
    """Detection noise and dropout: uv += N(0, sigma_px^2) per axis, phi += N(0, sigma_phi^2);
    with probability p_drop the detection is lost (found False, mask cleared). Vmappable over all."""
    k_uv, k_phi, k_drop = jax.random.split(key, 3)
    h, w = target.mask.shape[-2:]
    uv = target.uv + sigma_px * jax.random.normal(k_uv, (2,), jnp.float32)
    uv = jnp.clip(uv, 0.0, jnp.array([w - 1, h - 1], jnp.float32))
    phi = wrap_half_pi(target.phi + sigma_phi * jax.random.normal(k_phi, (), jnp.float32))
    kept = jax.random.uniform(k_drop, ()) >= p_drop
    found = target.found & kept
    return TargetObs(found=found, uv=jnp.where(found, uv, target.uv).astype(jnp.float32),
                     d=target.d, wh=target.wh,
                     phi=jnp.where(found, phi, target.phi).astype(jnp.float32),
                     theta=target.theta, mask=target.mask & kept)
