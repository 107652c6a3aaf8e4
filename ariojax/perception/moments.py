"""Area moments of a mask -> centroid, equivalent rectangle and major-axis angle (Sec. III-A).

Moments are sums over pixel centres (integer coordinates, u right, v down), the numbers of
``cv2.moments(mask, binaryImage=True)``. The ellipse of the central moments: lambda_max >= lambda_min
the principal variances (mu / m00), ``wh = sqrt(12 lambda)`` (length along phi, width across: exact
for a uniform bar), ``phi = 0.5 atan2(2 mu11, mu20 - mu02)`` wrapped to (-pi/2, pi/2], a right-handed
rotation about the optical z axis. Isotropy rule: phi = 0 when
``lambda_max - lambda_min <= ISOTROPY (lambda_max + lambda_min)`` (no reliable major axis).
"""

from __future__ import annotations

import jax.numpy as jnp

from ariojax.jmath import safe_norm

ISOTROPY = 0.1   # relative eigenvalue gap below which a blob has no major axis (phi = 0)


def mask_moments(mask) -> tuple[jnp.ndarray, ...]:
    """(H, W) bool -> area moments (m00, m10, m01, mu20, mu11, mu02) () over pixel centres."""
    w = jnp.asarray(mask).astype(jnp.float32)
    v, u = jnp.meshgrid(jnp.arange(w.shape[0], dtype=jnp.float32),
                        jnp.arange(w.shape[1], dtype=jnp.float32), indexing="ij")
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
    """Moments -> (centre (2,), wh (2,) = sqrt(12 lambda) major/minor, phi ()) in the moments' pixels;
    zeros (centre 0) for an empty mask."""
    n = jnp.where(m00 > 0, m00, 1.0)
    centre = jnp.stack([m10 / n, m01 / n])
    a, b, c = mu20 / n, mu11 / n, mu02 / n
    root = safe_norm(jnp.stack([a - c, 2.0 * b]), axis=0)
    lam_max = jnp.maximum(0.5 * (a + c + root), 0.0)
    lam_min = jnp.maximum(0.5 * (a + c - root), 0.0)
    wh = jnp.sqrt(12.0 * jnp.stack([lam_max, lam_min]))
    isotropic = root <= ISOTROPY * (lam_max + lam_min)
    phi = jnp.where(isotropic, 0.0, wrap_half_pi(0.5 * jnp.arctan2(2.0 * b, jnp.where(isotropic, 1.0, a - c))))
    return centre, jnp.where(m00 > 0, wh, 0.0), phi
