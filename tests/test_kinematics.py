"""ariojax.kinematics against MuJoCo (mj_kinematics, mj_jacSite); its rotation helpers: tests/test_jmath.py."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax import kinematics as kin
from ariojax import robot as rb
from ariojax.params import replace

N_CONFIGS = 100
FLIP = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera frame -> optical frame (pi about x)


@pytest.fixture(scope="module")
def model():
    return rb.load_model()


def random_qpos(model, rng, n):
    """n random full qpos vectors: base anywhere, yaw over several turns, joints within ranges."""
    idx = rb.robot_index(model)
    qpos = np.tile(model.qpos0, (n, 1))
    qpos[:, idx.base_xy_qpos] = rng.uniform(-3.0, 3.0, (n, 2))
    qpos[:, idx.chain_qpos[0]] = rng.uniform(-7.0, 7.0, n)
    for k, adr in enumerate(idx.chain_qpos[1:], start=1):
        j = rb.CHAIN_JOINTS[k]
        lo, hi = model.joint(j).range
        qpos[:, adr] = rng.uniform(lo, hi, n)
    for adr, j in zip(idx.finger_qpos, rb.FINGER_JOINTS):
        lo, hi = model.joint(j).range
        qpos[:, adr] = rng.uniform(lo, hi, n)
    return qpos


def mujoco_oracle(model, qpos):
    """Per config: grip pos/mat, optical camera pos/mat in B0, and the 6x6 site Jacobian."""
    idx = rb.robot_index(model)
    data = mujoco.MjData(model)
    out = {k: [] for k in ("p_grip", "r_grip", "p_cam", "r_cam", "jac")}
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for qp in qpos:
        data.qpos[:] = qp
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_camlight(model, data)  # cam_xpos/cam_xmat
        b0 = data.xpos[idx.base_body].copy()  # B0: base origin, world axes
        out["p_grip"].append(data.site_xpos[idx.grip_site] - b0)
        out["r_grip"].append(data.site_xmat[idx.grip_site].reshape(3, 3).copy())
        out["p_cam"].append(data.cam_xpos[idx.wrist_cam] - b0)
        out["r_cam"].append(data.cam_xmat[idx.wrist_cam].reshape(3, 3) @ FLIP)
        mujoco.mj_jacSite(model, data, jacp, jacr, idx.grip_site)
        out["jac"].append(np.concatenate([jacp[:, idx.chain_dof], jacr[:, idx.chain_dof]]))
    return {k: np.array(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def configs(model):
    qpos = random_qpos(model, np.random.default_rng(0), N_CONFIGS)
    q = qpos[:, rb.robot_index(model).chain_qpos]
    return q, mujoco_oracle(model, qpos)


def _fk_and_jac(q, robot):
    k = kin.forward_kinematics(q, robot)
    return k.p_grip, k.r_grip, k.p_cam, k.r_cam, kin.jacobian(q, robot)


def test_fk_and_jacobian_match_mujoco_float64(model, configs):
    q, ref = configs
    with jax.enable_x64(True):
        robot = rb.robot_params_from_model(model, dtype=jnp.float64)
        out = jax.jit(jax.vmap(_fk_and_jac, in_axes=(0, None)))(jnp.asarray(q), robot)
        out = [np.asarray(o) for o in out]
    assert out[0].dtype == np.float64
    for got, key in zip(out, ("p_grip", "r_grip", "p_cam", "r_cam", "jac")):
        np.testing.assert_allclose(got, ref[key], atol=1e-5, rtol=0, err_msg=key)
        assert np.max(np.abs(got - ref[key])) < 1e-9, key  # float64 is exact to rounding


def test_fk_and_jacobian_match_mujoco_float32(model, configs):
    q, ref = configs
    robot = rb.robot_params_from_model(model)  # float32 leaves
    out = jax.jit(jax.vmap(_fk_and_jac, in_axes=(0, None)))(jnp.asarray(q, jnp.float32), robot)
    for got, key in zip(out, ("p_grip", "r_grip", "p_cam", "r_cam", "jac")):
        assert got.dtype == jnp.float32
        # q itself is rounded to float32 (|yaw| up to 7 rad: ~4e-7 rad), hence 1e-5 not tighter
        np.testing.assert_allclose(np.asarray(got), ref[key], atol=1e-5, rtol=0, err_msg=key)


def test_camera_sees_grip_center_on_axis(model, configs):
    """E lies on the optical axis 0.10 m ahead in every configuration (E_D at the image centre)."""
    q, ref = configs
    e_in_cam = np.einsum("nji,nj->ni", ref["r_cam"], ref["p_grip"] - ref["p_cam"])
    np.testing.assert_allclose(e_in_cam, np.tile([0.0, 0.0, 0.10], (len(q), 1)), atol=1e-9)
    robot = rb.robot_params_from_model(model)
    np.testing.assert_allclose(np.asarray(robot.e_cam), [0.0, 0.0, 0.10], atol=1e-7)


def test_jacobian_linear_rows_equal_jacfwd(model, configs):
    """The analytic linear rows equal the derivative of forward_kinematics' p_grip."""
    q, _ = configs
    with jax.enable_x64(True):
        robot = rb.robot_params_from_model(model, dtype=jnp.float64)
        qs = jnp.asarray(q[:10])
        num = jax.jit(jax.vmap(jax.jacfwd(lambda x: kin.forward_kinematics(x, robot).p_grip)))(qs)
        ana = jax.jit(jax.vmap(kin.jacobian, in_axes=(0, None)))(qs, robot)
        np.testing.assert_allclose(np.asarray(ana[:, :3]), np.asarray(num), atol=1e-12)


def test_gripper_pose_matches_mujoco_rotation_vector(model, configs):
    q, ref = configs
    with jax.enable_x64(True):
        robot = rb.robot_params_from_model(model, dtype=jnp.float64)
        pose = np.asarray(jax.jit(jax.vmap(kin.gripper_pose, in_axes=(0, None)))(jnp.asarray(q), robot))
    for p, r, got in zip(ref["p_grip"], ref["r_grip"], pose):
        quat, vel = np.zeros(4), np.zeros(3)
        mujoco.mju_mat2Quat(quat, r.ravel())
        mujoco.mju_quat2Vel(vel, quat, 1.0)  # rotation vector, angle in [0, pi]
        np.testing.assert_allclose(got, np.concatenate([p, vel]), atol=1e-9)


def test_vmap_over_robot_params(model):
    """A batch of RobotParams (a longer upper arm in the second) equals separate calls."""
    r1 = rb.robot_params_from_model(model)
    body_pos = r1.body_pos.at[3, 0].set(0.40)
    r2 = replace(r1, body_pos=body_pos)
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), r1, r2)
    q = r1.q_home
    both = jax.jit(jax.vmap(kin.jacobian, in_axes=(None, 0)))(q, batch)
    single = jax.jit(kin.jacobian)
    np.testing.assert_allclose(both[0], single(q, r1), atol=1e-6)
    np.testing.assert_allclose(both[1], single(q, r2), atol=1e-6)
    assert not np.allclose(both[0], both[1], atol=1e-3)


# ----------------------------------------------------------------------------- manipulability

def test_manipulability_against_numpy_and_singular_arm(model):
    rng = np.random.default_rng(4)
    js = rng.normal(size=(5, 6, 6))
    np.testing.assert_allclose(jax.vmap(kin.manipulability)(jnp.asarray(js)),
                               np.sqrt(np.linalg.det(js @ js.transpose(0, 2, 1))), rtol=1e-4)
    robot = rb.robot_params_from_model(model)
    jac = jax.jit(kin.jacobian)
    # arm stretched straight out (elbow 0, wrist pitch 0): pitch axes parallel, points collinear
    j0 = jac(jnp.zeros(6), robot)
    assert np.linalg.matrix_rank(np.asarray(j0, float), tol=1e-6) < 6
    assert float(kin.manipulability(j0)) < 1e-6
    g = jax.jit(jax.grad(lambda q: kin.manipulability(kin.jacobian(q, robot))))(jnp.zeros(6))
    assert np.all(np.isfinite(np.asarray(g)))
    jh = np.asarray(jac(robot.q_home, robot), float)
    np.testing.assert_allclose(kin.manipulability(jnp.asarray(jh)), abs(np.linalg.det(jh)),
                               rtol=1e-4)
    assert abs(np.linalg.det(jh)) > 1e-3  # the ready pose is well away from singularities


# ----------------------------------------------------------------------------- reach

def test_arm_reach_and_shoulder_against_mujoco(model):
    robot = rb.load_robot_params()
    reach = float(kin.arm_reach(robot))
    assert reach == pytest.approx(0.30 + 0.25 + 0.02 + 0.10, abs=1e-6)   # ario.xml's link lengths
    data = mujoco.MjData(model)
    names = ("base_yaw", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll")
    adr = [model.jnt_qposadr[model.joint(n).id] for n in names]
    site = model.site("grip_center").id
    shoulder_body = model.body("upper_arm").id
    rng = np.random.default_rng(4)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    dists = []
    for k in range(200):
        q = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0)) if k else np.zeros(6)
        data.qpos[:] = 0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        sh = data.xpos[shoulder_body]
        np.testing.assert_allclose(np.asarray(kin.shoulder_position(q[0], robot)), sh, atol=1e-5)
        dists.append(np.linalg.norm(data.site_xpos[site] - sh))
    assert max(dists) <= reach + 1e-6
    assert dists[0] == pytest.approx(reach, abs=1e-5)   # straight arm at q = 0
    # vmappable over a batch of robots
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), robot)
    assert np.allclose(np.asarray(jax.vmap(kin.arm_reach)(batch)), reach)


def test_reach_check_at_uses_the_camera_pose_mujoco_reports(model):
    robot = rb.load_robot_params()
    data = mujoco.MjData(model)
    names = ("base_yaw", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll")
    q = np.array([0.4, -0.3, 0.5, 0.6, 0.2, 0.3])
    for n, x in zip(names, q):
        data.qpos[model.jnt_qposadr[model.joint(n).id]] = x
    mujoco.mj_forward(model, data)
    cam_id = model.camera("wrist_cam").id
    r_opt = data.cam_xmat[cam_id].reshape(3, 3) @ FLIP
    check = jax.jit(kin.reach_check_at)(q, robot)
    np.testing.assert_allclose(np.asarray(check.p_cam), data.cam_xpos[cam_id], atol=1e-5)
    np.testing.assert_allclose(np.asarray(check.r_cam), r_opt, atol=1e-5)
    # points straight ahead of the camera: in reach iff |p - shoulder| <= 0.67 (hand geometry)
    sh = data.xpos[model.body("upper_arm").id]
    for d in (0.15, 0.3, 0.5, 0.9):
        p = data.cam_xpos[cam_id] + d * r_opt[:, 2]
        expect = np.linalg.norm(p - sh) <= 0.67
        assert bool(kin.in_reach(jnp.array([0.0, 0.0, d]), check)) == bool(expect)
