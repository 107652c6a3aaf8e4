"""NumPy / OpenCV reference of the target measurement: a mask and the depth image -> ``TargetObs``.

Follows the docstrings of ``ariojax.perception`` (``target``, ``moments``, ``depth``), independently
of the JAX code: ``cv2.moments`` and the covariance's eigenvectors (``np.linalg.eigh``) for the blob,
``np.median`` for the depth, ``cv2.erode`` and ``np.linalg.lstsq`` for the plane. Float64 throughout.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ariojax.params import CameraParams
from ariojax.planner.types import TargetObs

ISOTROPY = 0.1
PLANE_MIN_PX = 6
PLANE_COND_EPS = 1e-3
THETA_MAX = 1.05


def blob(mask: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
    """(area, centre (2,), wh (2,) = sqrt(12 lambda) major/minor, phi) of a mask, in its own pixels."""
    m = cv2.moments(np.asarray(mask, np.uint8), binaryImage=True)
    if m["m00"] == 0:
        return 0.0, np.zeros(2), np.zeros(2), 0.0
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    lam, vec = np.linalg.eigh(cov)
    lam = np.maximum(lam, 0.0)
    major = vec[:, 1]
    phi = math.atan2(major[1], major[0])
    phi = phi - math.pi * math.floor((phi + math.pi / 2) / math.pi)       # [-pi/2, pi/2)
    phi = math.pi / 2 if phi == -math.pi / 2 else phi                     # (-pi/2, pi/2]
    if lam[1] - lam[0] <= ISOTROPY * (lam[1] + lam[0]):
        phi = 0.0
    return m["m00"], np.array([m["m10"], m["m01"]]) / m["m00"], np.sqrt(12.0 * lam[::-1]), phi


def depth_mask(mask_c: np.ndarray, camera: CameraParams) -> np.ndarray:
    """Colour mask (Hc, Wc) -> depth mask (H, W): the nearest registered colour pixel (ties up)."""
    hc, wc = mask_c.shape
    s = float(camera.color_scale)
    iu = np.floor(np.arange(camera.width) * s + float(camera.color_offset_u) + 0.5).astype(int)
    iv = np.floor(np.arange(camera.height) * s + float(camera.color_offset_v) + 0.5).astype(int)
    ok = ((iv >= 0) & (iv < hc))[:, None] & ((iu >= 0) & (iu < wc))[None, :]
    return ok & np.asarray(mask_c, bool)[np.clip(iv, 0, hc - 1)[:, None], np.clip(iu, 0, wc - 1)[None, :]]


def valid_depth(depth: np.ndarray, camera: CameraParams) -> np.ndarray:
    """Finite depths inside [d_min, d_max] (and > 0)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0) & (depth >= float(camera.d_min)) & (depth <= float(camera.d_max))


def plane_theta(depth: np.ndarray, points: np.ndarray, camera: CameraParams) -> float:
    """theta = -atan(a) of the LSQ plane z = a x + b y + c through the selected pixels' points, clipped."""
    v, u = np.nonzero(points)
    if u.size < PLANE_MIN_PX:
        return 0.0
    z = depth[v, u].astype(np.float64)
    x = (u - float(camera.cx)) * z / float(camera.fx)
    y = (v - float(camera.cy)) * z / float(camera.fy)
    cov = np.cov(np.stack([x, y]), bias=True)
    if np.trace(cov) <= 0 or np.linalg.det(cov) <= PLANE_COND_EPS * np.trace(cov) ** 2:
        return 0.0
    (a, _, _), *_ = np.linalg.lstsq(np.stack([x, y, np.ones_like(x)], axis=1), z, rcond=None)
    return float(np.clip(-math.atan(a), -THETA_MAX, THETA_MAX))


def target_from_mask(mask, depth, camera: CameraParams, min_area_px: float = 8.0, reach=None,
                     fit_theta: bool = True) -> TargetObs:
    """TargetObs of a colour- or depth-resolution mask (``ariojax.perception.target``'s rules); ``reach``:
    any object with ``p_cam``, ``r_cam``, ``shoulder``, ``reach``."""
    mask, depth = np.asarray(mask, bool), np.asarray(depth, np.float64)
    area, centre, wh, phi = blob(mask)
    if mask.shape == (camera.height, camera.width):
        uv, dmask = centre, mask
    else:
        s = float(camera.color_scale)
        area, wh = area / s ** 2, wh / s
        uv = (centre - [float(camera.color_offset_u), float(camera.color_offset_v)]) / s
        dmask = depth_mask(mask, camera)
    valid = valid_depth(depth, camera)
    vals = depth[dmask & valid]
    d = float(np.median(vals)) if vals.size else 0.0
    inner = cv2.erode(dmask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)
    theta = plane_theta(depth, inner & valid, camera) if fit_theta else 0.0
    if area < min_area_px:                                 # not in view
        return TargetObs(found=False, uv=np.array([float(camera.cx), float(camera.cy)]), d=0.0,
                         wh=np.zeros(2), phi=0.0, theta=0.0, mask=np.zeros_like(dmask))
    found = vals.size > 0
    if found and reach is not None:
        p_c = np.array([(uv[0] - float(camera.cx)) * d / float(camera.fx),
                        (uv[1] - float(camera.cy)) * d / float(camera.fy), d])
        p_b = np.asarray(reach.p_cam, np.float64) + np.asarray(reach.r_cam, np.float64) @ p_c
        found = bool(np.linalg.norm(p_b - np.asarray(reach.shoulder, np.float64)) <= float(reach.reach))
    return TargetObs(found=found, uv=uv, d=d, wh=wh, phi=phi, theta=theta, mask=dmask)
