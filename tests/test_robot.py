"""ariojax.robot: the ARIO MJCF, RobotParams / CameraParams loading, MuJoCo/MJX checks."""

import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ariojax import camera as cam
from ariojax import kinematics as kin
from ariojax import robot as rb
from ariojax.jmath import quat_to_mat

REPO = Path(__file__).resolve().parents[1]
SCENARIO_XML = REPO / "scenarios" / "ario.xml"
FLIP = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def model():
    return rb.load_model()


@pytest.fixture(scope="module")
def robot():
    return rb.load_robot_params()


# ----------------------------------------------------------------------------- the model file

def test_scenarios_ario_xml_is_the_one_model_file(robot):
    """scenarios/ario.xml is the model the loaders read by default, and the repository's only ario.xml."""
    # the repository's file, or its installed copy (ariojax.scenarios of a non-editable install)
    assert rb.model_path().name == SCENARIO_XML.name
    assert rb.model_path().read_bytes() == SCENARIO_XML.read_bytes()
    other = rb.load_robot_params(SCENARIO_XML)
    for a, b in zip(jax.tree_util.tree_leaves(robot), jax.tree_util.tree_leaves(other)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the only one in the source tree (what git tracks: a `pip install .` leaves a build/ copy behind)
    tracked = subprocess.run(["git", "ls-files", "--", "*ario.xml"], cwd=REPO, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    assert sorted(tracked.stdout.split()) == ["scenarios/ario.xml"]


def test_model_respects_mjx_and_naming_rules(model):
    assert model.nmat >= 1                                    # mjx.ray indexes mat_rgba
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(model.geom_type)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.timestep == pytest.approx(0.01)
    idx = rb.robot_index(model)
    assert set(model.geom_group[idx.robot_geoms]) == {2}
    assert np.all(model.geom_conaffinity[idx.robot_geoms] == 0)
    assert np.all(model.geom_contype[idx.collision_robot_geoms] == 1)
    names = {model.geom(g).name for g in idx.gripper_geoms}
    assert names == {"gripper_palm", "finger_left", "finger_right"}
    for n in ("v_base_x", "v_base_y", *rb.CHAIN_ACTUATORS, *rb.FINGER_ACTUATORS):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) >= 0, n
    floor = model.geom("floor")
    assert floor.contype[0] == 0 and floor.conaffinity[0] == 0


def test_robot_params_hand_derived_values(model, robot):
    """The numbers documented in the MJCF reach RobotParams."""
    assert robot.body_pos.shape == (6, 3) and robot.body_quat.shape == (6, 4)
    np.testing.assert_allclose(robot.body_pos, [[0, 0, 0], [0.10, 0, 0.70], [0, 0, 0.05],
                                                [0.30, 0, 0], [0.25, 0, 0], [0.02, 0, 0]], atol=1e-7)
    np.testing.assert_allclose(robot.joint_axis, [[0, 0, 1], [0, 0, 1], [0, 1, 0], [0, 1, 0],
                                                  [0, 1, 0], [1, 0, 0]], atol=1e-7)
    np.testing.assert_allclose(robot.arm_mount, [0.10, 0.0, 0.75], atol=1e-7)
    np.testing.assert_allclose(robot.grip_pos, [0.10, 0, 0], atol=1e-7)
    np.testing.assert_allclose(robot.e_cam, [0, 0, 0.10], atol=1e-7)
    # optical frame in the wrist-roll link: z (forward) = link +x, y (down) = link -z, x = link -y
    np.testing.assert_allclose(quat_to_mat(robot.cam_quat),
                               [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-6)
    for i, j in enumerate(rb.CHAIN_JOINTS):
        a = model.actuator(f"v_{j}")
        assert robot.qdot_max[i] == pytest.approx(a.ctrlrange[1])
        if i == 0:
            assert robot.q_min[0] == -rb.UNLIMITED and robot.q_max[0] == rb.UNLIMITED
        else:
            np.testing.assert_allclose([robot.q_min[i], robot.q_max[i]], model.joint(j).range)
    np.testing.assert_allclose(robot.qdot_max, 1.0)
    np.testing.assert_allclose(robot.q_home, [0, 0, -1.2, 1.9, -0.2, 0], atol=1e-7)
    assert np.all((robot.q_home >= robot.q_min) & (robot.q_home <= robot.q_max))
    for name, value in (("wheel_radius", 0.08), ("track", 0.40), ("v_base_max", 0.3),
                        ("gripper_width", 0.08)):
        assert float(getattr(robot, name)) == pytest.approx(value)
    assert model.actuator("v_base_x").ctrlrange[1] == pytest.approx(float(robot.v_base_max))
    # finger ranges give the documented open width
    assert 2 * model.joint("finger_left").range[1] == pytest.approx(float(robot.gripper_width))


def test_home_pose_looks_forward_down_at_a_table(robot):
    k = kin.forward_kinematics(robot.q_home, robot)
    axis = np.asarray(k.r_cam)[:, 2]                         # optical axis in B0
    down = math.degrees(math.asin(-axis[2]))
    assert axis[0] > 0.8 and 15.0 < down < 45.0               # forward, 15-45 deg below horizon
    assert 0.75 < float(k.p_cam[2]) < 1.0                     # above a 0.72 m table
    reach = np.linalg.norm(np.asarray(k.p_grip) - np.asarray(robot.arm_mount))
    assert reach < 0.67


def test_dtype_option():
    with jax.enable_x64(True):
        r64 = rb.load_robot_params(dtype=jnp.float64)
        assert r64.body_pos.dtype == jnp.float64
    assert rb.load_robot_params().body_pos.dtype == jnp.float32


# ----------------------------------------------------------------------------- errors

def _variant(tmp_path, old, new, name="bad.xml"):
    text = rb.model_path().read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def test_missing_file_names_it(tmp_path):
    path = tmp_path / "nowhere" / "ario.xml"
    with pytest.raises(ValueError, match="nowhere"):
        rb.load_robot_params(path)
    with pytest.raises(ValueError, match="nowhere"):
        rb.load_camera_params(path, 80, 60)


def test_malformed_file_names_it(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body name='a'></worldbody>")
    with pytest.raises(ValueError, match="broken.xml"):
        rb.load_robot_params(path)


def test_missing_element_names_file_and_element(tmp_path):
    path = _variant(tmp_path, 'name="wrist_roll"', 'name="wrist_twist"', "no_roll.xml")
    with pytest.raises(ValueError, match=r"no_roll\.xml.*wrist_roll"):
        rb.load_robot_params(path)
    path = _variant(tmp_path, '<key name="home"', '<key name="rest"', "no_home.xml")
    with pytest.raises(ValueError, match=r"no_home\.xml.*home"):
        rb.load_robot_params(path)
    path = _variant(tmp_path, '<numeric name="track" data="0.40"/>', "", "no_track.xml")
    with pytest.raises(ValueError, match=r"no_track\.xml.*track"):
        rb.load_robot_params(path)


def test_hinge_off_body_origin_is_rejected(tmp_path):
    path = _variant(tmp_path, 'name="elbow_pitch" type="hinge"',
                    'name="elbow_pitch" type="hinge" pos="0.01 0 0"', "offset.xml")
    with pytest.raises(ValueError, match=r"offset\.xml.*elbow_pitch.*origin"):
        rb.load_robot_params(path)


def test_fixed_intermediate_body_is_folded(tmp_path, robot):
    """A joint-free body between elbow and wrist pitch is folded into body_pos/body_quat."""
    path = _variant(tmp_path, '<body name="wrist_link" pos="0.25 0 0" gravcomp="1">',
                    '<body name="spacer" pos="0.10 0 0" euler="0 0 0.3">'
                    '<body name="wrist_link" pos="0.15 0 0" euler="0 0 -0.3" gravcomp="1">',
                    "folded.xml")
    # one more </body>: all closers are alike, so the spacer ends up wrapping wrist_link
    path.write_text(path.read_text().replace("</worldbody>", "</body></worldbody>", 1))
    folded = rb.load_robot_params(path)
    m = rb.load_model(path)
    assert m.nbody == rb.load_model().nbody + 1
    rng = np.random.default_rng(5)
    qs = jnp.asarray(rng.uniform(-1, 1, (8, 6)), jnp.float32)
    fk = jax.jit(jax.vmap(kin.gripper_pose, in_axes=(0, None)))
    # the spacer rotates the path, so the chain differs from ARIO's: compare with MuJoCo
    data = mujoco.MjData(m)
    idx = rb.robot_index(m)
    got = np.asarray(fk(qs, folded))
    for q, g in zip(np.asarray(qs, float), got):
        data.qpos[:] = m.qpos0
        data.qpos[idx.chain_qpos] = q
        mujoco.mj_kinematics(m, data)
        np.testing.assert_allclose(g[:3], data.site_xpos[idx.grip_site] - data.xpos[idx.base_body],
                                   atol=1e-5)
    assert not np.allclose(np.asarray(folded.body_pos[4]), np.asarray(robot.body_pos[4]))


# ----------------------------------------------------------------------------- MuJoCo dynamics

def test_velocity_servos_track_and_saturate(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    idx = rb.robot_index(model)
    cmd = np.array([0.5, -0.5, 0.4, -0.6, 0.8, -0.8])   # rad/s, chain order
    data.ctrl[idx.chain_act] = cmd
    data.ctrl[idx.base_xy_act] = [0.2, -0.1]
    for _ in range(30):                                  # 0.3 s
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qvel[idx.chain_dof], cmd, rtol=0.03, atol=0.01)
    np.testing.assert_allclose(data.qvel[idx.base_xy_dof], [0.2, -0.1], atol=0.005)
    data.ctrl[idx.chain_act] = 3.0                        # beyond the 1 rad/s limit
    for _ in range(20):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qvel[idx.chain_dof[:2]], 1.0, atol=0.03)


def test_home_pose_holds_still(model):
    """Gravity compensation + servos: zero command keeps the arm at home (no sag)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    q0 = data.qpos.copy()
    for _ in range(100):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, q0, atol=2e-3)


def test_model_loads_in_mjx(model):
    from mujoco import mjx
    mx = mjx.put_model(model)
    dx = mjx.make_data(mx)
    assert dx.qpos.shape == (model.nq,) and mx.nmat >= 1
    assert mx.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


@pytest.mark.slow
def test_model_steps_in_mjx_like_mujoco(model):
    """20 jitted mjx.step from home under velocity commands stay finite and follow MuJoCo."""
    from mujoco import mjx
    mx = mjx.put_model(model)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    idx = rb.robot_index(model)
    data.ctrl[idx.chain_act] = [0.3, 0.3, -0.3, 0.3, -0.3, 0.3]
    dx = mjx.put_data(model, data)

    @jax.jit
    def roll(dx):
        return jax.lax.fori_loop(0, 20, lambda _, d: mjx.step(mx, d), dx)

    dx = roll(dx)
    for _ in range(20):
        mujoco.mj_step(model, data)
    qpos = np.asarray(dx.qpos)
    assert np.all(np.isfinite(qpos))
    np.testing.assert_allclose(qpos, data.qpos, atol=1e-3)


# ----------------------------------------------------------------------------- camera

def test_camera_params_from_fovy(model):
    c = rb.load_camera_params(width=320, height=240)
    fovy = math.radians(model.cam_fovy[model.camera(rb.WRIST_CAM).id])
    assert fovy == pytest.approx(math.radians(58.0))
    assert c.fy == pytest.approx(120.0 / math.tan(math.radians(29.0)))
    assert c.fx == c.fy and (c.cx, c.cy) == (159.5, 119.5)
    # the top edge of the image (v = -0.5) is fovy/2 off the optical axis
    top = np.asarray(cam.backproject(c.cx, -0.5, 1.0, c))
    assert math.atan2(-top[1], top[2]) == pytest.approx(fovy / 2)
    hfov = 2 * math.degrees(math.atan(160.0 / c.fx))
    assert 72.0 < hfov < 75.0                               # DS325: ~74 x 58 deg
    small = rb.load_camera_params(width=80, height=60, d_max=2.0)
    assert small.fy == pytest.approx(c.fy / 4) and small.d_max == 2.0
    with pytest.raises(ValueError):
        rb.load_camera_params(width=0, height=60)


def _scene_with_balls(points):
    """ARIO plus small world spheres (group 0) at the given world points."""
    spec = mujoco.MjSpec.from_file(str(rb.model_path()))
    for i, p in enumerate(points):
        spec.worldbody.add_geom(name=f"ball{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                size=[0.01, 0, 0], pos=list(p), contype=0, conaffinity=1)
    return spec.compile()


def test_mj_ray_agrees_with_optical_frame_and_pinhole(model, robot):
    """Rays cast by MuJoCo along our optical frame / pixel directions hit balls placed with
    MuJoCo's own camera convention (x right, y up, looking along -z)."""
    c = rb.load_camera_params(width=320, height=240)
    rng = np.random.default_rng(6)
    idx = rb.robot_index(model)
    data = mujoco.MjData(model)
    offsets = [(0.0, 0.0, 0.6), (0.10, 0.05, 0.5), (-0.08, -0.12, 0.4)]  # (right, up, ahead) m
    for trial in range(3):
        data.qpos[:] = model.qpos0
        data.qpos[idx.base_xy_qpos] = rng.uniform(-1, 1, 2)
        for k, j in enumerate(rb.CHAIN_JOINTS):
            lo, hi = (-3.0, 3.0) if k == 0 else model.joint(j).range
            data.qpos[idx.chain_qpos[k]] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        mj_pos = data.cam_xpos[idx.wrist_cam].copy()
        mj_mat = data.cam_xmat[idx.wrist_cam].reshape(3, 3).copy()
        balls = [mj_pos + mj_mat @ np.array([x, y, -z]) for x, y, z in offsets]
        scene = _scene_with_balls(balls)
        sdata = mujoco.MjData(scene)
        sdata.qpos[:] = data.qpos
        mujoco.mj_kinematics(scene, sdata)

        k = kin.forward_kinematics(jnp.asarray(data.qpos[idx.chain_qpos], jnp.float32), robot)
        b0 = data.xpos[idx.base_body]
        p_cam = np.asarray(k.p_cam, float) + b0
        r_cam = np.asarray(k.r_cam, float)
        np.testing.assert_allclose(p_cam, mj_pos, atol=1e-5)
        groups = np.array([1, 1, 0, 1, 1, 1], np.uint8)  # skip the robot (group 2)
        for i, ((x, y, z), ball) in enumerate(zip(offsets, balls)):
            # expected pixel from MuJoCo's convention: right -> larger u, up -> smaller v
            u_exp, v_exp = c.cx + c.fx * x / z, c.cy - c.fy * y / z
            u, v, d = cam.project(jnp.asarray(r_cam.T @ (ball - p_cam), jnp.float32), c)
            np.testing.assert_allclose([float(u), float(v), float(d)], [u_exp, v_exp, z],
                                       atol=2e-3)
            ray = r_cam @ np.asarray(cam.backproject(u_exp, v_exp, 1.0, c), float)
            ray /= np.linalg.norm(ray)
            geomid = np.array([-1], np.int32)
            dist = mujoco.mj_ray(scene, sdata, p_cam, ray, groups, 1, -1, geomid)
            assert scene.geom(int(geomid[0])).name == f"ball{i}"
            assert dist == pytest.approx(np.linalg.norm(ball - p_cam) - 0.01, abs=1e-3)
        # the principal-point ray is the optical +z axis = MuJoCo's camera -z
        np.testing.assert_allclose(r_cam[:, 2], -mj_mat[:, 2], atol=1e-5)


# ----------------------------------------------------------------------------- indices

def test_robot_index_in_a_scene_with_obstacles():
    spec = mujoco.MjSpec.from_file(str(rb.model_path()))
    ob = spec.worldbody.add_body(name="obstacle", mocap=True, pos=[0.8, 0, 0.8])
    ob.add_geom(name="obstacle_box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05],
                contype=0, conaffinity=1)
    tgt = spec.worldbody.add_body(name="target", pos=[0.9, 0, 0.75])
    tgt.add_freejoint(name="target_free")
    tgt.add_geom(name="target_box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, 0.02])
    scene = spec.compile()
    idx = rb.robot_index(scene)
    for adr, j in zip(idx.chain_qpos, rb.CHAIN_JOINTS):
        assert scene.joint(j).qposadr[0] == adr
    for adr, j in zip(idx.finger_dof, rb.FINGER_JOINTS):
        assert scene.joint(j).dofadr[0] == adr
    names = {scene.geom(g).name for g in idx.robot_geoms}
    assert "obstacle_box" not in names and "target_box" not in names and "floor" not in names
    # world geoms added to the model keep MuJoCo's defaults (robot defaults are class "ario")
    assert scene.geom("target_box").group[0] == 0 and scene.geom("target_box").conaffinity[0] == 1
    assert {scene.geom(g).name for g in idx.arm_geoms} >= {"arm_upper", "finger_left"}
    assert "base_chassis" not in {scene.geom(g).name for g in idx.arm_geoms}
    assert scene.actuator(int(idx.chain_act[2])).name == "v_shoulder_pitch"
    np.testing.assert_allclose(rb.robot_params_from_model(scene).q_home,
                               rb.load_robot_params().q_home)


# ----------------------------------------------------------------------------- packaging

@pytest.mark.slow
def test_pip_install_non_editable_finds_the_model(tmp_path):
    """`pip install .` (non-editable, fresh venv) then load_robot_params() from another directory.

    Needs the network for pip's isolated build (setuptools); dependencies come from this venv.
    """
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files", "pyproject.toml", "README.md", "ariojax", "hw", "scenarios"],
                           cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        if (REPO / f).is_symlink():                      # ariojax/hw -> ../hw: the link itself
            (src / f).symlink_to(os.readlink(REPO / f))
        else:
            (src / f).write_bytes((REPO / f).read_bytes())
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in sys.path if p.endswith("site-packages")]
    Path(site, "deps.pth").write_text("\n".join(deps) + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(src)], check=True)
    out = subprocess.run([str(py), "-c", "import ariojax.robot as r; p = r.load_robot_params(); "
                          "print(r.__file__); print(float(p.e_cam[2]))"],
                         cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert out[0].startswith(site) and float(out[1]) == pytest.approx(0.10)
