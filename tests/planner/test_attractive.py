"""ariojax.planner.attractive against hand-derived values and the NumPy reference (Sec. III-A)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ariojax.npmath import rotvec_from_mat
from ariojax.params import PlannerParams, camera_params, paper_params, replace
from ariojax.planner import attractive as att
from ariojax.planner.types import AttractiveState, TargetObs
from ariojax.reference import attractive as ref

from scenes import PARAM_SETS  # tests/planner is on sys.path

CAM = camera_params(320, 240)
E_CAM = np.array([0.01, 0.02, 0.10])
# camera optical frame -> B0 for a camera looking along +x of B0 (z_cam = x_B0, x_cam = -y_B0, y_cam = -z_B0)
R_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_attractive_jit = jax.jit(att.attractive_vector)
displacement_jit = jax.jit(att.attractive_displacement)


def attractive_jit(target, e_cam, r_wrist, e_r, t, state, params, camera, shift=np.zeros(3)):
    """attractive_vector jitted once (every call with its base shift)."""
    return _attractive_jit(target, e_cam, r_wrist, e_r, t, state, params, camera, jnp.asarray(shift, jnp.float32))
velocity_jit = jax.jit(att.target_velocity)


def _rotz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _target(uv, d, phi=0.0, theta=0.0, found=True):
    """An elongated target (30 x 10 px) needing wrist roll ``phi``: its major axis is at phi + pi/2."""
    return TargetObs(found=jnp.asarray(found), uv=jnp.asarray(uv, jnp.float32), d=jnp.float32(d),
                     wh=jnp.array([30.0, 10.0], jnp.float32), phi=jnp.float32(phi + math.pi / 2),
                     theta=jnp.float32(theta), mask=jnp.zeros((CAM.height, CAM.width), bool))


@pytest.mark.parametrize("phi, wh, roll", [
    (math.pi / 2, (40.0, 10.0), 0.0),           # upright bottle: jaws (camera x) already across it
    (0.0, (40.0, 10.0), -math.pi / 2),          # lying along u: roll a quarter turn
    (math.pi / 2 - 0.3, (40.0, 10.0), -0.3),
    (-math.pi / 2 + 0.2, (40.0, 10.0), 0.2),    # wraps into [-pi/2, pi/2)
    (0.7, (11.0, 10.0), 0.0),                   # no clear major axis: no roll
])
def test_grasp_roll_puts_the_jaws_across_the_major_axis(phi, wh, roll):
    t = replace(_target([CAM.cx, CAM.cy], 0.5), phi=jnp.float32(phi), wh=jnp.asarray(wh, jnp.float32))
    assert float(att.grasp_roll(t)) == pytest.approx(roll, abs=1e-6)


def _state(s_att=np.zeros(6), e_r=np.zeros(6), t=0.0, valid=False):
    return AttractiveState(s_att=jnp.asarray(s_att, jnp.float32), e_r=jnp.asarray(e_r, jnp.float32),
                           t=jnp.float32(t), valid=jnp.asarray(valid))


def test_displacement_by_hand():
    u, v, d = CAM.cx + 50.0, CAM.cy - 20.0, 0.5
    t_cam = np.array([50.0 * d / CAM.fx, -20.0 * d / CAM.fy, d])
    s = np.asarray(displacement_jit(_target([u, v], d, phi=0.3, theta=0.1), E_CAM, np.eye(3), CAM))
    np.testing.assert_allclose(s[:3], t_cam - E_CAM, rtol=1e-6)
    np.testing.assert_allclose(s[3:], [0.0, 0.1, 0.3], rtol=1e-6)       # [psi = 0, theta, phi]
    s = np.asarray(displacement_jit(_target([u, v], d, phi=0.3, theta=0.1), E_CAM, R_FORWARD, CAM))
    # camera z (forward) is B0 x, camera x (right) is -B0 y, camera y (down) is -B0 z
    dx, dy, dz = t_cam - E_CAM
    np.testing.assert_allclose(s[:3], [dz, -dx, -dy], rtol=1e-6)
    np.testing.assert_allclose(s[3:], [0.3, 0.0, -0.1], rtol=1e-6, atol=1e-8)


def _observe(p_target, phi_target_b0, p_cam, roll):
    """Camera looking along B0 x from p_cam, rolled by ``roll`` about its optical axis.

    Returns (target, r_wrist, e_r): the target's pixel/depth/in-plane angle, R_wrist, and the
    gripper pose [p, rotvec] in B0 (the gripper frame is the camera frame shifted by E_CAM).
    """
    r_wrist = R_FORWARD @ _rotz(roll)             # roll about the optical z axis
    t_cam = r_wrist.T @ (np.asarray(p_target) - p_cam)
    u = CAM.fx * t_cam[0] / t_cam[2] + CAM.cx
    v = CAM.fy * t_cam[1] / t_cam[2] + CAM.cy
    phi = phi_target_b0 - roll                    # in-plane angle relative to the camera
    e_r = np.concatenate([p_cam + r_wrist @ E_CAM, rotvec_from_mat(r_wrist)])
    return _target([u, v], t_cam[2], phi=phi), r_wrist, e_r


def _velocity(obs0, obs1, dt):
    (tg0, r0, e0), (tg1, r1, e1) = obs0, obs1
    s0 = displacement_jit(tg0, E_CAM, r0, CAM)
    st0 = _state(s0, e0, 0.0, True)
    s1 = displacement_jit(tg1, E_CAM, r1, CAM)
    return np.asarray(velocity_jit(s1, e1, dt, st0, PlannerParams()))


def test_static_target_gives_zero_velocity_while_the_gripper_moves():
    p_target = np.array([0.6, 0.05, 0.8])
    obs0 = _observe(p_target, 0.4, np.array([0.1, 0.0, 0.75]), roll=0.2)
    obs1 = _observe(p_target, 0.4, np.array([0.16, -0.03, 0.78]), roll=0.35)
    assert not np.allclose(obs0[2], obs1[2])      # the gripper really moved and turned
    np.testing.assert_allclose(_velocity(obs0, obs1, 0.25), np.zeros(6), atol=2e-5)


def test_moving_target_gives_its_velocity():
    v_target, w_target = np.array([0.1, -0.05, 0.02]), 0.3    # m/s in B0, rad/s about the optical axis
    p0 = np.array([0.6, 0.05, 0.8])
    dt = 0.25
    obs0 = _observe(p0, 0.4, np.array([0.1, 0.0, 0.75]), roll=0.2)
    obs1 = _observe(p0 + v_target * dt, 0.4 + w_target * dt, np.array([0.13, 0.01, 0.74]), roll=0.1)
    t_v = _velocity(obs0, obs1, dt)
    np.testing.assert_allclose(t_v[:3], v_target, atol=2e-5)
    np.testing.assert_allclose(t_v[3:], w_target * R_FORWARD[:, 2], atol=2e-5)   # optical axis = B0 x


@pytest.mark.parametrize("dt, valid", [(0.0, True), (-0.1, True), (1.5, True), (0.25, False)])
def test_velocity_is_zero_without_a_usable_previous_step(dt, valid):
    s0, s1 = np.array([0.1, 0.0, 0.3, 0.0, 0.1, 0.2]), np.array([0.2, 0.1, 0.2, 0.1, 0.0, 0.3])
    t_v = velocity_jit(jnp.asarray(s1), np.zeros(6), dt, _state(s0, np.zeros(6), 0.0, valid),
                              PlannerParams())
    assert np.array_equal(np.asarray(t_v), np.zeros(6))


def test_velocity_finite_difference_by_hand():
    s0, s1 = np.array([0.1, 0.0, 0.3, 0.0, 0.1, 0.2]), np.array([0.2, 0.1, 0.2, 0.1, 0.0, 0.3])
    e0 = np.array([0.0, 0.0, 0.7, 0.0, 0.0, 0.5])
    e1 = np.array([0.05, 0.0, 0.7, 0.0, 0.0, 0.6])   # turned 0.1 rad about z
    t_v = np.asarray(velocity_jit(jnp.asarray(s1), e1, 0.5, _state(s0, e0, 0.0, True), paper_params()))
    np.testing.assert_allclose(t_v, ((s1 - s0) + [0.05, 0, 0, 0, 0, 0.1]) / 0.5, atol=1e-6)
    # dt_plan 0.1 (the shipped planner): 0.5 s is more than four periods, a stale memory
    t_v = np.asarray(velocity_jit(jnp.asarray(s1), e1, 0.5, _state(s0, e0, 0.0, True), PlannerParams()))
    assert np.array_equal(t_v, np.zeros(6))


def test_clipping_keeps_direction_and_caps_the_norm():
    params = replace(PlannerParams(), v_max=0.25, omega_max=0.5, dt_plan=0.25)
    target = _target([CAM.cx + 80, CAM.cy + 30], 0.9, phi=1.2, theta=-0.4)
    v, s_attf, state = attractive_jit(target, E_CAM, np.eye(3), np.zeros(6), 0.0, _state(), params, CAM)
    v, s_attf = np.asarray(v), np.asarray(s_attf)
    assert np.linalg.norm(s_attf[:3]) / 0.25 > 0.25 and np.linalg.norm(s_attf[3:]) / 0.25 > 0.5
    assert np.linalg.norm(v[:3]) == pytest.approx(0.25, rel=1e-6)
    assert np.linalg.norm(v[3:]) == pytest.approx(0.5, rel=1e-6)
    np.testing.assert_allclose(v[:3] / 0.25, s_attf[:3] / np.linalg.norm(s_attf[:3]), atol=1e-6)
    np.testing.assert_allclose(v[3:] / 0.5, s_attf[3:] / np.linalg.norm(s_attf[3:]), atol=1e-6)
    assert bool(state.valid)
    small = _target([CAM.cx + 2, CAM.cy], 0.11, phi=0.01)               # near E: no clipping
    v, s_attf, _ = attractive_jit(small, np.array([0, 0, 0.1]), np.eye(3), np.zeros(6), 0.0, _state(), params, CAM)
    np.testing.assert_allclose(np.asarray(v), np.asarray(s_attf) / 0.25, rtol=1e-6)


def test_alpha_extrapolates_with_the_target_velocity():
    params = replace(PlannerParams(), alpha=0.5, v_max=2.0, omega_max=5.0)
    t0, t1 = _target([CAM.cx, CAM.cy], 0.5), _target([CAM.cx, CAM.cy], 0.45)
    _, s0, st = attractive_jit(t0, np.zeros(3), np.eye(3), np.zeros(6), 0.0, _state(), params, CAM)
    _, s1, _ = attractive_jit(t1, np.zeros(3), np.eye(3), np.zeros(6), 0.25, st, params, CAM)
    # target approaches at 0.2 m/s along z; gripper still: S_attf = S_att + alpha T_v
    np.testing.assert_allclose(np.asarray(s1)[:3], [0.0, 0.0, 0.45 - 0.5 * 0.2], atol=1e-6)


@pytest.mark.parametrize("bad", ["not_found", "nan_depth", "zero_depth", "nan_uv"])
def test_not_found_gives_zeros_and_invalid_state(bad):
    target = _target([CAM.cx + 10, CAM.cy], 0.5)
    if bad == "not_found":
        target = replace(target, found=jnp.asarray(False))
    elif bad == "nan_depth":
        target = replace(target, d=jnp.float32(np.nan))
    elif bad == "zero_depth":
        target = replace(target, d=jnp.float32(0.0))
    else:
        target = replace(target, uv=jnp.array([np.nan, 3.0], jnp.float32))
    prev = _state(np.ones(6), np.zeros(6), 0.0, True)
    v, s_attf, state = attractive_jit(target, E_CAM, np.eye(3), np.ones(6), 0.25, prev, PlannerParams(), CAM)
    assert np.array_equal(np.asarray(v), np.zeros(6)) and np.array_equal(np.asarray(s_attf), np.zeros(6))
    assert not bool(state.valid)


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("pname", sorted(PARAM_SETS))
@pytest.mark.parametrize("seed", range(4))
def test_random_inputs_match_reference(seed, pname):
    """Eq (3) and the kept velocity's state against the reference, random poses, targets and kept states."""
    rng = np.random.default_rng(seed)
    params = replace(PARAM_SETS[pname], alpha=float(rng.uniform(0, 1)), v_max=float(rng.uniform(0.1, 1.0)),
                     omega_max=float(rng.uniform(0.1, 2.0)))
    kept = dict(t_v=rng.normal(scale=0.1, size=6), t_v_t=float(rng.uniform(-2.5, 0.0)), x_f=rng.normal(size=3),
                f_on=bool(seed % 2))
    state = replace(_state(rng.normal(scale=0.3, size=6), np.concatenate([rng.normal(size=3),
                                                                           rotvec_from_mat(_random_rotation(rng))]),
                           0.0, True), **{k: jnp.asarray(v, jnp.float32) for k, v in kept.items()})
    target = _target(rng.uniform([0, 0], [CAM.width, CAM.height]), rng.uniform(0.2, 1.0),
                     phi=rng.uniform(-1, 1), theta=rng.uniform(-0.5, 0.5))
    r_wrist = _random_rotation(rng)
    e_r = np.concatenate([rng.normal(size=3), rotvec_from_mat(_random_rotation(rng))])
    t = float(rng.uniform(0.1, 0.9))
    shift = rng.normal(scale=0.02, size=3)
    v, s_attf, new = attractive_jit(target, E_CAM, r_wrist, e_r, t, state, params, CAM, shift)
    np_state = AttractiveState(s_att=np.asarray(state.s_att, np.float64), e_r=np.asarray(state.e_r, np.float64),
                               t=0.0, valid=True, **{k: np.asarray(getattr(state, k), np.float64) if k != "f_on"
                                                     else bool(state.f_on) for k in kept})
    np_target = jax.tree.map(np.asarray, target)
    v_ref, s_ref, new_ref = ref.attractive_vector(np_target, E_CAM, r_wrist, e_r, t, np_state, params, CAM, shift)
    np.testing.assert_allclose(np.asarray(s_attf), s_ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(v), v_ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(new.s_att), new_ref.s_att, rtol=1e-5, atol=1e-6)
    assert bool(new.valid) == new_ref.valid and bool(new.f_on) == new_ref.f_on
    for k in ("t_v", "x_f", "t_v_t"):
        np.testing.assert_allclose(np.asarray(getattr(new, k)), getattr(new_ref, k), rtol=1e-4, atol=1e-5, err_msg=k)


def test_look_at_takes_the_bearing_as_theta():
    """look_at = 1: theta_T of S_att_rot is atan((u - cx) / fx), the rotation about camera y that turns the
    optical axis onto the target's centre, whatever the measured tilt; look_at = 0: the tilt (eq 1)."""
    u, v, d = CAM.cx + 60.0, CAM.cy - 25.0, 0.5
    target = _target([u, v], d, phi=0.3, theta=-0.4)
    s0 = np.asarray(displacement_jit(target, E_CAM, np.eye(3), CAM, 0.0))
    s1 = np.asarray(displacement_jit(target, E_CAM, np.eye(3), CAM, 1.0))
    np.testing.assert_allclose(s0[3:], [0.0, -0.4, 0.3], atol=1e-6)
    np.testing.assert_allclose(s1[3:], [0.0, math.atan(60.0 / CAM.fx), 0.3], atol=1e-6)
    np.testing.assert_allclose(s1[:3], s0[:3])
    # camera y turned by the bearing maps the optical axis onto the ray through the target's centre
    ray = np.array([60.0 / CAM.fx, 0.0, 1.0])
    c, s_ = math.cos(s1[4]), math.sin(s1[4])
    np.testing.assert_allclose(np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]]) @ [0, 0, 1.0], ray / np.linalg.norm(ray),
                               atol=1e-6)
    np.testing.assert_allclose(s1, ref.attractive_displacement(jax.tree.map(np.asarray, target), E_CAM, np.eye(3),
                                                               CAM, 1.0), atol=1e-6)


def _kept_run(positions, times, shifts=None, border=None, params=PlannerParams()):
    """Observe a target at B0 positions (N, 3) from a camera looking along B0 x (fixed, 0.4 m behind),
    through attractive_vector; returns the states (JAX) and the reference's states."""
    p_cam = np.array([0.0, 0.0, 0.75])
    st_j, st_r = _state(), AttractiveState(s_att=np.zeros(6), e_r=np.zeros(6), t=0.0, valid=False, t_v=np.zeros(6),
                                           t_v_t=0.0, x_f=np.zeros(3), f_on=False)
    out = []
    for i, (p, t) in enumerate(zip(positions, times)):
        target, r_wrist, e_r = _observe(p, 0.0, p_cam, 0.0)
        if border is not None and border[i]:
            target = replace(target, mask=jnp.zeros((CAM.height, CAM.width), bool).at[:, 0].set(True))
        shift = np.zeros(3) if shifts is None else shifts[i]
        _, _, st_j = attractive_jit(target, E_CAM, r_wrist, e_r, t, st_j, params, CAM, shift)
        _, _, st_r = ref.attractive_vector(jax.tree.map(np.asarray, target), E_CAM, r_wrist, e_r, t, st_r, params,
                                           CAM, shift)
        np.testing.assert_allclose(np.asarray(st_j.t_v), st_r.t_v, atol=2e-4)
        np.testing.assert_allclose(np.asarray(st_j.x_f), st_r.x_f, atol=2e-4)
        out.append(st_j)
    return out


def test_kept_velocity_converges_to_a_constant_target_velocity():
    """The alpha-beta filter of the target's position: a target sliding at 0.1 m/s across and 0.03 m/s away
    is tracked without lag (the velocity within 2 mm/s after 30 frames of 0.1 s), starting at rest."""
    vel = np.array([0.03, 0.1, 0.0])
    times = 0.1 * np.arange(30)
    states = _kept_run(np.array([0.6, -0.05, 0.75]) + times[:, None] * vel, times)
    np.testing.assert_allclose(np.asarray(states[0].t_v), 0.0)            # the first measurement: at rest
    np.testing.assert_allclose(np.asarray(states[-1].t_v)[:3], vel, atol=2e-3)
    np.testing.assert_allclose(np.asarray(states[-1].x_f), [0.6, -0.05, 0.75] + times[-1] * vel, atol=2e-3)


def test_kept_velocity_ignores_a_target_cut_by_the_border_and_drops_a_stale_estimate():
    """A frame whose target mask touches the image's first column is no measurement: the estimate (and its
    time) stays; after TV_HOLD_S without a measurement it is dropped, and the next measurement starts at rest."""
    vel = np.array([0.0, 0.1, 0.0])
    times = np.concatenate([0.1 * np.arange(12), [1.2, 1.3, 1.1 + att.TV_HOLD_S + 0.2, 4.0]])
    border = [False] * 12 + [True, True, True, False]
    states = _kept_run(np.array([0.6, -0.05, 0.75]) + times[:, None] * vel, times, border=border)
    kept = np.asarray(states[11].t_v)
    assert kept[1] > 0.05
    for s in states[12:14]:                                  # cut by the border: held
        np.testing.assert_array_equal(np.asarray(s.t_v), kept)
        assert float(s.t_v_t) == pytest.approx(1.1) and bool(s.f_on)
    assert not bool(states[14].f_on) and np.array_equal(np.asarray(states[14].t_v), np.zeros(6))   # stale
    np.testing.assert_allclose(np.asarray(states[15].t_v), 0.0)                # restarted at rest
    np.testing.assert_allclose(np.asarray(states[15].x_f), [0.6, -0.05 + 0.4, 0.75], atol=1e-5)


def test_kept_position_follows_the_base_shift():
    """A static target seen from a base that drives 2 cm a frame: in B0 it moves back by the base's motion,
    which ``base_shift`` accounts for (the kept velocity stays zero); without it the filter reads the base's
    motion as the target's."""
    times = 0.1 * np.arange(15)
    step_b0 = np.array([0.02, 0.0, 0.0])
    positions = np.array([0.7, 0.02, 0.75]) - np.outer(np.arange(15), step_b0)
    with_shift = _kept_run(positions, times, shifts=[step_b0] * 15)
    without = _kept_run(positions, times)
    np.testing.assert_allclose(np.asarray(with_shift[-1].t_v)[:3], 0.0, atol=1e-4)
    assert np.asarray(without[-1].t_v)[0] < -0.15


def test_vmap_over_alpha():
    alphas = jnp.linspace(0.0, 1.0, 8)
    params = replace(PlannerParams(), alpha=alphas, v_max=2.0)
    axes = replace(jax.tree.map(lambda _: None, PlannerParams()), alpha=0)
    t0, t1 = _target([CAM.cx, CAM.cy], 0.5), _target([CAM.cx, CAM.cy], 0.45)
    _, _, st = attractive_jit(t0, np.zeros(3), np.eye(3), np.zeros(6), 0.0, _state(), PlannerParams(), CAM)
    fn = jax.jit(jax.vmap(att.attractive_vector, in_axes=(None, None, None, None, None, None, axes, None)))
    _, s_attf, _ = fn(t1, np.zeros(3), np.eye(3), np.zeros(6), 0.25, st, params, CAM)
    np.testing.assert_allclose(np.asarray(s_attf)[:, 2], 0.45 - np.asarray(alphas) * 0.2, atol=1e-6)


@pytest.mark.parametrize("uv, d, found", [([CAM.cx, CAM.cy], 0.1, True), ([CAM.cx + 40, CAM.cy], 0.8, True),
                                          ([CAM.cx, CAM.cy], 0.5, False), ([CAM.cx, CAM.cy], 0.0, True)])
def test_gradients_stay_finite(uv, d, found):
    def loss(uv, d, e_r):
        target = replace(_target([0, 0], 0.5, phi=0.2, found=found), uv=uv, d=d)
        v, s, _ = att.attractive_vector(target, jnp.array([0.0, 0.0, 0.1]), np.eye(3), e_r, 0.25,
                                        _state(np.zeros(6), np.zeros(6), 0.0, True), PlannerParams(), CAM)
        return jnp.sum(v) + jnp.sum(s)
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(jnp.asarray(uv, jnp.float32), jnp.float32(d), jnp.zeros(6))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
