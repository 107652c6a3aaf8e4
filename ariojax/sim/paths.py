"""Scripted motion of mocap bodies (obstacles, moving targets): line, arc, sinusoid, waypoint spline.

One ``Path`` pytree describes every kind (fixed shapes, so paths of different kinds batch together);
``kind`` selects which fields are read. Time runs from ``t0``: before it the body rests at its start
(tau = max(t - t0, 0)). Positions in the world frame, m; orientations wxyz quaternions.

- STATIC: p(tau) = p0.
- LINE: from p0 toward p1 at ``speed``; holds at p1 when reached.
- ARC: p0 rotated about the line through ``centre`` along ``axis`` (right hand) at angular speed
  speed / radius (radius = distance of p0 from that line) up to ``arc_angle`` rad, then holds.
- SINUSOID: p(tau) = p0 + amp sin(2 pi freq tau + phase) (p0 is the centre of the oscillation).
- WAYPOINTS: a Catmull-Rom spline through p0, waypoints[0 .. n_waypoints-1] (end tangents by
  reflected phantom points); each segment lasts chord length / speed; holds at the last point.

Every path also turns the body about the world z axis at ``yaw_rate`` (rad/s) from ``quat0``.
All functions are pure JAX, NaN-free (zero speed, zero radius, coincident points are guarded).
"""

from __future__ import annotations

import enum
from typing import Any

import jax.numpy as jnp
import numpy as np

from ariojax.jmath import normalize, normalize_with_norm, quat_mul, safe_norm
from ariojax.params import pytree_dataclass

_EPS = 1e-9


class PathKind(enum.IntEnum):
    """Which motion a Path describes."""

    STATIC = 0
    LINE = 1
    ARC = 2
    SINUSOID = 3
    WAYPOINTS = 4


@pytree_dataclass
class Path:
    """A scripted motion (module docstring).

    kind () int32 (PathKind); t0 () s; speed () m/s; p0 (3,); p1 (3,) LINE end; centre (3,), axis (3,),
    arc_angle () rad: ARC; amp (3,) m, freq () Hz, phase () rad: SINUSOID; waypoints (K, 3),
    n_waypoints () int32 (0..K): WAYPOINTS; yaw_rate () rad/s; quat0 (4,) wxyz.
    """

    kind: Any
    t0: Any
    speed: Any
    p0: Any
    p1: Any
    centre: Any
    axis: Any
    arc_angle: Any
    amp: Any
    freq: Any
    phase: Any
    waypoints: Any
    n_waypoints: Any
    yaw_rate: Any
    quat0: Any


def make_path(kind: PathKind | int = PathKind.STATIC, p0=(0.0, 0.0, 0.0), *, n_max_waypoints: int = 4,
              t0: float = 0.0, speed: float = 0.0, p1=None, centre=None, axis=(0.0, 0.0, 1.0),
              arc_angle: float = 2 * np.pi, amp=(0.0, 0.0, 0.0), freq: float = 0.0, phase: float = 0.0,
              waypoints=(), yaw_rate: float = 0.0, quat0=(1.0, 0.0, 0.0, 0.0)) -> Path:
    """A Path with float32/int32 leaves (host-side constructor; unused fields get neutral values)."""
    p0 = np.asarray(p0, np.float64).reshape(3)
    wp = np.asarray(waypoints, np.float64).reshape(-1, 3)
    if len(wp) > n_max_waypoints:
        raise ValueError(f"path: {len(wp)} waypoints exceed n_max_waypoints = {n_max_waypoints}")
    pad = np.repeat((wp[-1:] if len(wp) else p0[None]), n_max_waypoints - len(wp), axis=0)
    wp_full = np.concatenate([wp, pad], axis=0) if n_max_waypoints else np.zeros((0, 3))
    f = lambda x: jnp.asarray(np.asarray(x, np.float64), jnp.float32)  # noqa: E731
    return Path(kind=jnp.asarray(int(kind), jnp.int32), t0=f(t0), speed=f(speed), p0=f(p0),
                p1=f(p0 if p1 is None else p1), centre=f(p0 if centre is None else centre), axis=f(axis),
                arc_angle=f(arc_angle), amp=f(amp), freq=f(freq), phase=f(phase), waypoints=f(wp_full),
                n_waypoints=jnp.asarray(len(wp), jnp.int32), yaw_rate=f(yaw_rate), quat0=f(quat0))


def elapsed(path: Path, t) -> jnp.ndarray:
    """tau = max(t - t0, 0); () -> ()."""
    return jnp.maximum(jnp.asarray(t, jnp.float32) - path.t0, 0.0)


def line_position(path: Path, tau) -> jnp.ndarray:
    """LINE: p0 + min(speed tau, |p1 - p0|) unit(p1 - p0); () -> (3,)."""
    d = path.p1 - path.p0
    s = jnp.minimum(jnp.maximum(path.speed, 0.0) * tau, safe_norm(d))
    return path.p0 + s * normalize(d, eps=_EPS)


def rotate_about(v, axis, angle) -> jnp.ndarray:
    """Rodrigues rotation of v (3,) about the unit axis (3,) by angle (); (3,)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return v * c + jnp.cross(axis, v) * s + axis * jnp.dot(axis, v) * (1.0 - c)


def arc_position(path: Path, tau) -> jnp.ndarray:
    """ARC: p0 turned about (centre, axis) by min(speed tau / radius, arc_angle); () -> (3,)."""
    a = normalize(path.axis, eps=_EPS)
    r_vec = path.p0 - path.centre
    radius = safe_norm(r_vec - a * jnp.dot(a, r_vec))
    omega = jnp.where(radius > _EPS, jnp.maximum(path.speed, 0.0) / jnp.where(radius > _EPS, radius, 1.0), 0.0)
    angle = jnp.minimum(omega * tau, path.arc_angle)
    return path.centre + rotate_about(r_vec, a, angle)


def sinusoid_position(path: Path, tau) -> jnp.ndarray:
    """SINUSOID: p0 + amp sin(2 pi freq tau + phase); () -> (3,)."""
    return path.p0 + path.amp * jnp.sin(2.0 * jnp.pi * path.freq * tau + path.phase)


def catmull_rom(p_prev, p_a, p_b, p_next, s) -> jnp.ndarray:
    """Uniform Catmull-Rom segment from p_a (s = 0) to p_b (s = 1); (3,) x 4, () -> (3,)."""
    s2, s3 = s * s, s * s * s
    return 0.5 * (2.0 * p_a + (p_b - p_prev) * s + (2.0 * p_prev - 5.0 * p_a + 4.0 * p_b - p_next) * s2
                  + (3.0 * p_a - p_prev - 3.0 * p_b + p_next) * s3)


def waypoint_position(path: Path, tau) -> jnp.ndarray:
    """WAYPOINTS: the spline through p0 and the first n_waypoints waypoints, timed by chord/speed; (3,)."""
    k = path.waypoints.shape[0]
    pts = jnp.concatenate([path.p0[None], path.waypoints], axis=0)          # (K+1, 3)
    m = jnp.clip(path.n_waypoints, 0, k)                                     # segments in use
    idx = jnp.arange(k + 1)
    last = pts[m]
    pts = jnp.where((idx <= m)[:, None], pts, last)                           # pad beyond the end
    lengths = safe_norm(pts[1:] - pts[:-1])                                       # (K,)
    v = jnp.maximum(path.speed, 0.0)
    dur = jnp.where(v > _EPS, lengths / jnp.where(v > _EPS, v, 1.0), 0.0)
    dur = jnp.where(jnp.arange(k) < m, dur, 0.0)
    t_end = jnp.cumsum(dur)
    total = t_end[-1] if k else jnp.asarray(0.0)
    seg = jnp.clip(jnp.sum((t_end <= tau) & (jnp.arange(k) < m)), 0, jnp.maximum(m - 1, 0))
    t_start = jnp.where(seg > 0, t_end[jnp.maximum(seg - 1, 0)], 0.0)
    d = dur[seg]
    s = jnp.where(d > _EPS, (tau - t_start) / jnp.where(d > _EPS, d, 1.0), 1.0)
    s = jnp.clip(s, 0.0, 1.0)
    p_a, p_b = pts[seg], pts[seg + 1]
    p_prev = jnp.where(seg > 0, pts[jnp.maximum(seg - 1, 0)], 2.0 * p_a - p_b)
    p_next = jnp.where(seg + 2 <= m, pts[jnp.minimum(seg + 2, k)], 2.0 * p_b - p_a)
    p = catmull_rom(p_prev, p_a, p_b, p_next, s)
    p = jnp.where((m > 0) & (tau < total), p, last)
    return jnp.where(m > 0, p, path.p0)


def path_position(path: Path, t) -> jnp.ndarray:
    """Position (3,) of the body at time t (s)."""
    tau = elapsed(path, t)
    cands = jnp.stack([path.p0, line_position(path, tau), arc_position(path, tau),
                       sinusoid_position(path, tau), waypoint_position(path, tau)])
    return cands[jnp.clip(path.kind, 0, len(PathKind) - 1)]


def path_quat(path: Path, t) -> jnp.ndarray:
    """Orientation (4,) wxyz: quat0 turned about world z by yaw_rate tau."""
    half = 0.5 * path.yaw_rate * elapsed(path, t)
    qz = jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)])
    unit, n = normalize_with_norm(quat_mul(qz, path.quat0), eps=_EPS)
    return jnp.where(n > 0, unit, jnp.array([1.0, 0.0, 0.0, 0.0], unit.dtype))
