"""The shared small math of the JAX code: norms, clipping, quaternions, SO(3) exp / log (one copy each).

Pure ``jax.numpy``; imports nothing else of the package, so the planner, the kinematics, the simulator
and the robot side all use it. Every function is NaN-free in its value and its gradient for all finite
inputs, zero vectors included: a square root or a division is taken of a substituted safe value
(``jnp.where`` on the argument, then on the result), the pattern of MuJoCo MJX's ``math.py``.

Conventions: vectors along the last axis; quaternions wxyz (MuJoCo's order), Hamilton product;
rotation vectors w = angle * unit axis, angle in [0, pi]; ``quat_to_mat(q) @ v`` and
``so3_exp(w) @ v`` rotate v (active rotation, body -> parent frame).

Thresholds: ``eps`` of :func:`safe_norm` and :func:`normalize_with_norm` compares the sum of squares
with ``eps ** 2``; with the default 0 only the exact zero vector is degenerate.
"""

from __future__ import annotations

import jax.numpy as jnp

_SMALL_ANGLE2 = 1e-6   # theta^2 below which so3_exp uses its Taylor series
_SMALL_SIN2 = 1e-8     # sin^2(theta) below which so3_log (theta < pi/2 branch) uses its series
_NEAR_PI_COS = -0.7    # cos(theta) below which so3_log takes the axis from the symmetric part


# ----------------------------------------------------------------------------- reductions

def first_min(x, axis=None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(the minimum, ``jnp.argmin``'s first index at it; int32) for x without NaN, by two plain reductions
    (XLA's CPU backend runs an index-carrying argmin element by element). ``axis`` None (flat index), an
    int, or a tuple of axes (the row-major index over those axes, as argmin of x with them moved last and
    merged, without that transposed copy)."""
    x = jnp.asarray(x)
    if axis is None:
        x, axis = x.reshape(-1), 0
    axes = (axis,) if isinstance(axis, int) else tuple(axis)
    idx, n = jnp.zeros((1,) * x.ndim, jnp.int32), 1
    for a in reversed(axes):                      # row-major: the last axis counts fastest
        shape = [1] * x.ndim
        shape[a] = x.shape[a]
        idx = idx + jnp.arange(x.shape[a], dtype=jnp.int32).reshape(shape) * n
        n *= x.shape[a]
    m = jnp.min(x, axis=axes, keepdims=True)
    return jnp.squeeze(m, axes), jnp.min(jnp.where(x == m, idx, n), axis=axes).astype(jnp.int32)


def first_argmin(x, axis=None) -> jnp.ndarray:
    """``jnp.argmin`` (the first minimum; int32) for x without NaN: ``first_min``'s index."""
    return first_min(x, axis)[1]


# ----------------------------------------------------------------------------- norms

def sumsq(x) -> jnp.ndarray:
    """Sum of squares over the (short, static) last axis, (..., n) -> (...), written as n products (no
    reduction op: XLA on CPU fuses it with its neighbours)."""
    return sum(x[..., i] * x[..., i] for i in range(x.shape[-1]))


def safe_norm(x, axis=-1, eps=0.0) -> jnp.ndarray:
    """Euclidean norm over ``axis``; 0 where the sum of squares is <= eps^2 (the gradient there is 0)."""
    n2 = jnp.sum(x * x, axis=axis)
    ok = n2 > eps * eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


def normalize_with_norm(x, axis=-1, eps=0.0) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(x / |x|, |x|) over ``axis``; both 0 where the sum of squares is <= eps^2."""
    n2 = jnp.sum(x * x, axis=axis)
    ok = n2 > eps * eps
    n = jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 1.0)
    okx = jnp.expand_dims(ok, axis)
    return jnp.where(okx, x / jnp.expand_dims(n, axis), 0.0), jnp.where(ok, n, 0.0)


def normalize(x, axis=-1, eps=0.0) -> jnp.ndarray:
    """x / |x| over ``axis``; 0 where the sum of squares is <= eps^2."""
    return normalize_with_norm(x, axis, eps)[0]


def clip_norm(x, max_norm) -> jnp.ndarray:
    """x scaled down to norm ``max_norm`` (>= 0) where longer, direction kept, over the last axis;
    (..., n) -> (..., n); x itself where |x| <= max_norm (and at x = 0)."""
    n2 = sumsq(x)
    pos = n2 > 0
    n = jnp.sqrt(jnp.where(pos, n2, 1.0))
    return x * jnp.where(pos, jnp.minimum(1.0, max_norm / n), 1.0)[..., None]


# ----------------------------------------------------------------------------- quaternions (wxyz)

def quat_mul(a, b) -> jnp.ndarray:
    """Hamilton product a * b of wxyz quaternions; (4,), (4,) -> (4,)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw])


def quat_conj(q) -> jnp.ndarray:
    """Conjugate of a wxyz quaternion (the inverse of a unit one); (4,) -> (4,)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_to_mat(quat) -> jnp.ndarray:
    """Rotation matrix (3, 3) of a wxyz quaternion (4,), normalised first (zero gives the identity)."""
    quat = jnp.asarray(quat)
    n2 = jnp.sum(quat * quat)
    ok = n2 > 0
    q = jnp.where(ok, quat / jnp.sqrt(jnp.where(ok, n2, 1.0)),
                  jnp.array([1.0, 0.0, 0.0, 0.0], quat.dtype))
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])])


def rpy_to_quat(rpy) -> jnp.ndarray:
    """Roll-pitch-yaw (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) -> wxyz quaternion (4,)."""
    r, p, y = rpy[0] / 2, rpy[1] / 2, rpy[2] / 2
    cr, sr, cp, sp, cy, sy = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p), jnp.cos(y), jnp.sin(y)
    return jnp.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


# ----------------------------------------------------------------------------- SO(3)

def hat(w) -> jnp.ndarray:
    """Skew matrix [w]_x (3, 3) of w (3,), so that hat(w) @ v = w x v."""
    w = jnp.asarray(w)
    z = jnp.zeros_like(w[0])
    return jnp.stack([jnp.stack([z, -w[2], w[1]]),
                      jnp.stack([w[2], z, -w[0]]),
                      jnp.stack([-w[1], w[0], z])])


def so3_exp(w) -> jnp.ndarray:
    """Rotation matrix (3, 3) of the rotation vector w (3,) (Rodrigues; series near 0)."""
    w = jnp.asarray(w)
    th2 = jnp.sum(w * w)
    small = th2 < _SMALL_ANGLE2
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)            # sin(th)/th
    half = 0.5 * th
    b = jnp.where(small, 0.5 - th2 / 24.0, 0.5 * (jnp.sin(half) / half) ** 2)  # (1-cos th)/th^2
    k = hat(w)
    return jnp.eye(3, dtype=w.dtype) + a * k + b * (k @ k)


def so3_log(r) -> jnp.ndarray:
    """Rotation vector (3,) of the rotation matrix r (3, 3), angle in [0, pi] (stable at 0 and pi)."""
    r = jnp.asarray(r)
    v = 0.5 * jnp.stack([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])  # sin(th) a
    c = jnp.clip(0.5 * (jnp.trace(r) - 1.0), -1.0, 1.0)                               # cos(th)
    s2 = jnp.sum(v * v)
    pos = s2 > 0
    s = jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), 0.0)
    th = jnp.arctan2(s, c)
    # regular branch: w = th / sin(th) * v (series 1 + s^2/6 for small angles)
    small = s2 < _SMALL_SIN2
    w_reg = jnp.where(small, 1.0 + s2 / 6.0, th / jnp.where(small, 1.0, s)) * v
    # near pi: (R + R^T)/2 - cos(th) I = (1 - cos th) a a^T; take its largest column
    b = 0.5 * (r + r.T) - c * jnp.eye(3, dtype=r.dtype)
    d = jnp.diagonal(b)
    k = jnp.argmax(d)
    col = b[:, k]
    den = (1.0 - c) * d[k]
    a = col / jnp.sqrt(jnp.where(den > 0, den, 1.0))
    na2 = jnp.sum(a * a)
    a = a / jnp.sqrt(jnp.where(na2 > 0, na2, 1.0))
    a = jnp.where(jnp.dot(a, v) < 0, -a, a)
    w_pi = th * a
    return jnp.where(c < _NEAR_PI_COS, w_pi, w_reg)
