"""ariojax.jmath: hand-derived values, NumPy, and MuJoCo's rotation routines (mju_*) as oracles."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax import jmath as jm

F32 = jnp.float32


# ----------------------------------------------------------------------------- norms

def test_sumsq_and_safe_norm_values():
    x = jnp.asarray([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 2.0]], F32)
    np.testing.assert_allclose(jm.sumsq(x), [25.0, 0.0, 9.0])
    np.testing.assert_allclose(jm.safe_norm(x), [5.0, 0.0, 3.0])
    np.testing.assert_allclose(jm.safe_norm(x, axis=0), np.linalg.norm(np.asarray(x), axis=0), rtol=1e-6)
    # eps: a vector whose sum of squares is <= eps^2 counts as zero
    tiny = jnp.asarray([1e-13, 0.0, 0.0], F32)
    assert float(jm.safe_norm(tiny)) == pytest.approx(1e-13, rel=1e-5)
    assert float(jm.safe_norm(tiny, eps=1e-12)) == 0.0


def test_safe_norm_and_normalize_gradients_finite_at_zero():
    z = jnp.zeros(3, F32)
    g = jax.grad(lambda v: jm.safe_norm(v))(z)
    np.testing.assert_array_equal(g, np.zeros(3))
    jn = jax.jacfwd(lambda v: jm.normalize(v))(z)
    assert np.all(np.isfinite(np.asarray(jn)))
    jc = jax.jacfwd(lambda v: jm.clip_norm(v, 0.5))(z)
    np.testing.assert_allclose(jc, np.eye(3))          # x itself below the limit
    # away from 0: d|x|/dx = x / |x|
    x = jnp.asarray([3.0, 0.0, 4.0], F32)
    np.testing.assert_allclose(jax.grad(jm.safe_norm)(x), [0.6, 0.0, 0.8], rtol=1e-6)


def test_normalize_with_norm():
    x = jnp.asarray([[0.0, 3.0, 4.0], [0.0, 0.0, 0.0], [1e-13, 0.0, 0.0]], F32)
    u, n = jm.normalize_with_norm(x, eps=1e-12)
    np.testing.assert_allclose(u, [[0.0, 0.6, 0.8], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-7)
    np.testing.assert_allclose(n, [5.0, 0.0, 0.0])
    np.testing.assert_allclose(jm.normalize(x)[2], [1.0, 0.0, 0.0])   # eps = 0: any non-zero vector
    u0, n0 = jm.normalize_with_norm(x.T, axis=0)
    np.testing.assert_allclose(u0[:, 0], [0.0, 0.6, 0.8], atol=1e-7)
    np.testing.assert_allclose(n0[0], 5.0)


def test_clip_norm_limits():
    v = jnp.asarray([3.0, 4.0, 0.0], F32)
    np.testing.assert_allclose(jm.clip_norm(v, 1.0), [0.6, 0.8, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(jm.clip_norm(v, 5.0), v)            # at the limit: unchanged
    np.testing.assert_array_equal(jm.clip_norm(v, 7.0), v)
    np.testing.assert_array_equal(jm.clip_norm(jnp.zeros(3, F32), 1.0), np.zeros(3))
    np.testing.assert_array_equal(jm.clip_norm(v, 0.0), np.zeros(3))
    rng = np.random.default_rng(0)
    batch = rng.normal(size=(200, 6)) * rng.uniform(0, 3, (200, 1))
    got = np.asarray(jm.clip_norm(jnp.asarray(batch, F32), 1.5))
    n = np.linalg.norm(batch, axis=1, keepdims=True)
    np.testing.assert_allclose(got, batch * np.minimum(1.0, 1.5 / n), rtol=1e-5, atol=1e-6)
    assert np.all(np.linalg.norm(got, axis=1) <= 1.5 * (1 + 1e-6))


# ----------------------------------------------------------------------------- quaternions

def test_quat_to_mat_known_rotation():
    h = math.sqrt(0.5)
    rz = np.asarray(jm.quat_to_mat(jnp.asarray([h, 0.0, 0.0, h], F32)))    # +90 deg about z
    np.testing.assert_allclose(rz, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(rz @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-6)
    rx = np.asarray(jm.quat_to_mat(jnp.asarray([0.0, 2.0, 0.0, 0.0], F32)))  # 180 deg about x, not unit
    np.testing.assert_allclose(rx, np.diag([1.0, -1.0, -1.0]), atol=1e-6)


def test_quat_mul_conj_against_mujoco():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = (q / np.linalg.norm(q) for q in rng.normal(size=(2, 4)))
        ref = np.zeros(4)
        mujoco.mju_mulQuat(ref, a, b)
        np.testing.assert_allclose(jm.quat_mul(jnp.asarray(a, F32), jnp.asarray(b, F32)), ref, atol=1e-6)
        # R(a b) = R(a) R(b); a* a = identity
        np.testing.assert_allclose(jm.quat_to_mat(jnp.asarray(ref, F32)),
                                   np.asarray(jm.quat_to_mat(jnp.asarray(a, F32)))
                                   @ np.asarray(jm.quat_to_mat(jnp.asarray(b, F32))), atol=1e-5)
        aa = jm.quat_mul(jm.quat_conj(jnp.asarray(a, F32)), jnp.asarray(a, F32))
        np.testing.assert_allclose(aa, [1.0, 0.0, 0.0, 0.0], atol=1e-6)


def test_rpy_to_quat_matches_mujoco():
    rng = np.random.default_rng(0)
    for rpy in rng.uniform(-3, 3, (20, 3)):
        ref = np.zeros(4)
        mujoco.mju_euler2Quat(ref, rpy, "XYZ")
        q = np.asarray(jm.rpy_to_quat(jnp.asarray(rpy, F32)))
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-5


# ----------------------------------------------------------------------------- rotations

def mj_exp(w):
    """MuJoCo oracle: rotation vector -> matrix via axis-angle quaternion."""
    th = np.linalg.norm(w)
    quat, mat = np.zeros(4), np.zeros(9)
    axis = w / th if th > 0 else np.array([1.0, 0.0, 0.0])
    mujoco.mju_axisAngle2Quat(quat, axis, th)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def special_vectors(rng):
    """Rotation vectors at and near angle 0 and pi, plus random ones."""
    axes = rng.normal(size=(12, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    axes = np.concatenate([np.eye(3), axes])
    angles = [0.0, 1e-9, 1e-6, 1e-4, 1e-3, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-5, np.pi - 1e-7]
    vecs = [a * ax for a in angles for ax in axes]
    vecs += list(rng.uniform(-1.8, 1.8, size=(50, 3)))
    return np.array(vecs)


def test_so3_exp_matches_mujoco():
    vecs = special_vectors(np.random.default_rng(1))
    with jax.enable_x64(True):
        got = np.asarray(jax.vmap(jm.so3_exp)(jnp.asarray(vecs)))
    for w, r in zip(vecs, got):
        np.testing.assert_allclose(r, mj_exp(w), atol=1e-12)
    got32 = np.asarray(jax.vmap(jm.so3_exp)(jnp.asarray(vecs, jnp.float32)))
    for w, r in zip(vecs, got32):
        np.testing.assert_allclose(r, mj_exp(w), atol=2e-6)


def test_so3_log_round_trip_near_zero_and_pi():
    vecs = special_vectors(np.random.default_rng(2))
    mats = np.array([mj_exp(w) for w in vecs])
    with jax.enable_x64(True):
        back = np.asarray(jax.vmap(jm.so3_log)(jnp.asarray(mats)))
    assert np.all(np.isfinite(back))
    # angle < pi: the vector itself comes back; at ~pi the axis sign is ambiguous only at exactly pi
    np.testing.assert_allclose(back, vecs, atol=1e-6)
    for r, w in zip(mats, back):
        np.testing.assert_allclose(mj_exp(w), r, atol=1e-9)
    back32 = np.asarray(jax.vmap(jm.so3_log)(jnp.asarray(mats, jnp.float32)))
    for r, w in zip(mats, back32):
        assert np.all(np.isfinite(w))
        np.testing.assert_allclose(mj_exp(w.astype(float)), r, atol=5e-6)


def test_so3_log_exactly_pi():
    mats = np.array([np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                     np.diag([-1.0, -1.0, 1.0]), mj_exp(np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2))])
    ws = np.asarray(jax.vmap(jm.so3_log)(jnp.asarray(mats, jnp.float32)))
    for r, w in zip(mats, ws):
        assert np.isclose(np.linalg.norm(w), np.pi, atol=1e-6)
        np.testing.assert_allclose(mj_exp(w.astype(float)), r, atol=1e-6)


def test_so3_gradients_finite_and_correct_at_zero():
    jexp = jax.jit(jax.jacfwd(jm.so3_exp))(jnp.zeros(3))  # (3, 3, 3): d R / d w_i = hat(e_i)
    hats = np.array([[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
                     [[0, -1, 0], [1, 0, 0], [0, 0, 0]]], float)
    for i in range(3):
        np.testing.assert_allclose(jexp[:, :, i], hats[i], atol=1e-7)
    assert np.all(np.isfinite(jax.jit(jax.grad(lambda w: jnp.sum(jm.so3_exp(w))))(jnp.zeros(3))))
    mats = jnp.asarray(np.array([np.eye(3), np.diag([1.0, -1.0, -1.0]),
                                 mj_exp(np.array([0.0, 0.0, np.pi - 1e-4]))]), jnp.float32)
    jlog = jax.jit(jax.vmap(jax.jacfwd(jm.so3_log)))(mats)
    glog = jax.jit(jax.vmap(jax.grad(lambda m: jnp.sum(jm.so3_log(m) ** 2))))(mats)
    assert np.all(np.isfinite(np.asarray(jlog))) and np.all(np.isfinite(np.asarray(glog)))
    # d log(exp(w)) / dw = I at w = 0
    j = jax.jit(jax.jacfwd(lambda w: jm.so3_log(jm.so3_exp(w))))(jnp.zeros(3))
    np.testing.assert_allclose(j, np.eye(3), atol=1e-6)


def test_quat_to_mat_matches_mujoco():
    rng = np.random.default_rng(3)
    quats = rng.normal(size=(20, 4))
    got = np.asarray(jax.vmap(jm.quat_to_mat)(jnp.asarray(quats * 3.0, jnp.float32)))
    for qt, r in zip(quats, got):
        ref = np.zeros(9)
        mujoco.mju_quat2Mat(ref, qt / np.linalg.norm(qt))
        np.testing.assert_allclose(r, ref.reshape(3, 3), atol=1e-6)
    np.testing.assert_allclose(jm.quat_to_mat(jnp.zeros(4)), np.eye(3))


def test_first_argmin_over_two_axes_is_argmin_of_them_merged():
    """axis (1, 3): NumPy's argmin with those axes moved last and merged (row-major), ties included."""
    x = np.random.default_rng(1).integers(0, 3, (2, 3, 4, 5)).astype(np.float32)
    x[1, :, 2, :] = np.inf
    want = np.argmin(x.transpose(0, 2, 1, 3).reshape(2, 4, 15), axis=-1)
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda a: jm.first_argmin(a, (1, 3)))(jnp.asarray(x))), want)


@pytest.mark.parametrize("axis", [None, 0, 1])
def test_first_argmin_is_numpys_argmin(axis):
    """NumPy's argmin (the first minimum) on random integers (many ties), +inf rows included."""
    rng = np.random.default_rng(0)
    x = rng.integers(0, 4, (7, 9)).astype(np.float32)
    x[2] = np.inf
    x[:, 5] = np.inf
    got = np.asarray(jax.jit(lambda a: jm.first_argmin(a, axis))(jnp.asarray(x)))
    np.testing.assert_array_equal(got, np.argmin(x, axis=axis))
    assert got.dtype == np.int32
