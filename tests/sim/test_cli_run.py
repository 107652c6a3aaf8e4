"""``ariojax run`` end to end (ariojax/cli/run.py, ariojax/sim/episode.py), the plot and the video writer.

The scenario below builds exactly the session fixture's program (capsule target + two box slots,
40x30, 2.5 s), so with the test suite's persistent compilation cache it does not compile again.
"""

import json

import numpy as np
import pytest
from PIL import Image

from ariojax.cli import main
from ariojax.params import PlannerParams
from ariojax.hw.log import read_log
from ariojax.sim.rollout import Trajectory
from ariojax.sim.scene import build_world, make_body, make_scene, scene_mj_model
from ariojax.sim.video import compose, depth_to_rgb, episode_video, external_frames

from sim_setup import HEIGHT, HORIZON_S, SPEC, WIDTH

SCENARIO = f"""
[family]
horizon_s = {HORIZON_S}
[table]
size = [0.25, 0.40, 0.35]
pos = [0.75, 0.0, 0.35]
[target]
shape = "capsule"
size = [0.03, 0.05]
pos = [0.65, 0.0, 0.78]
rgba = [0.9, 0.1, 0.1, 1.0]
[[obstacles]]
shape = "box"
size = [0.03, 0.03, 0.03]
pos = [0.49, 0.35, 1.05]
[obstacles.motion]              # straight to y = -0.35 through four evenly spaced waypoints (the session
kind = "waypoints"              # fixture's waypoint capacity, SceneSpec.n_waypoints = 4)
waypoint_offsets = [[0.0, -0.175, 0.0], [0.0, -0.35, 0.0], [0.0, -0.525, 0.0], [0.0, -0.70, 0.0]]
speed = 0.3
t0 = 0.25
[[obstacles]]
shape = "box"
size = [0.03, 0.03, 0.03]
pos = [0.45, -0.30, 0.60]
"""


def test_run_writes_metrics_plot_and_trajectory(tmp_path, capsys):
    path = tmp_path / "scene.toml"
    path.write_text(SCENARIO)
    params = tmp_path / "p.toml"
    params.write_text("[planner]\ngamma = 5.0\n")
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--seed", "3", "--params", str(params),
                 "--no-frames", "--width", str(WIDTH), "--height", str(HEIGHT)]) == 0
    # (without frames: the session fixture's program, already compiled)
    out = capsys.readouterr().out
    assert "success" in out and "min_clearance" in out and "compile" in out
    res = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert res["seed"] == 3 and res["resolution"] == f"{WIDTH}x{HEIGHT}" and "gamma = 5.0" in res["params_toml"]
    m = res["metrics"]
    assert m["success"] and m["ever_attached"] and m["min_gripper_clearance"] < 1.0
    tr = np.load(tmp_path / "out" / "trajectory.npz")
    assert tr["t"].shape == (int(round(HORIZON_S / float(PlannerParams().dt_plan))),) and tr["p_grip"].shape[1] == 3
    img = Image.open(tmp_path / "out" / "trajectory.png")
    assert img.size[0] > 600 and img.size[1] > 400
    log = read_log(tmp_path / "out" / "episode.mcap")               # the Foxglove view, without images
    assert log.complete and log.error is None
    ticks = [m.payload for m in log.topic("/ariojax/tick")]
    assert [t["t"] for t in ticks] == tr["t"].tolist() and not log.topic("/camera/depth")
    assert len(log.topic("/tf")) == len(ticks) and log.topic("/sim/scene") and log.topic("/planner/markers")


def test_run_reports_bad_input_as_an_error(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO.replace('shape = "capsule"', 'shape = "cylinder"'))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "target.shape: unknown shape 'cylinder'" in capsys.readouterr().err


def test_video_frames_show_the_wrist_camera_and_the_robot(tmp_path):
    world = build_world(SPEC)
    scene = make_scene(SPEC, world.robot, target=make_body("capsule", [0.03, 0.05], rgba=(0.9, 0.1, 0.1, 1),
                                                          pos=(0.65, 0.0, 0.78)),
                       table=make_body("box", [0.25, 0.4, 0.35], pos=(0.75, 0, 0.35)))
    m = scene_mj_model(world, scene)
    n = 3
    qpos = np.tile(world.mj_model.key_qpos[0], (n, 1))
    qpos[:, 0] = [0.0, 0.1, 0.2]                      # the base drives forward
    mp = np.zeros((n, m.nmocap, 3))
    mp[:, world.table_mocap] = (0.75, 0, 0.35)
    mp[:, world.target_mocap] = (0.65, 0, 0.78)
    mp[:, world.obstacle_mocap] = (5.0, 0.0, -50.0)
    mq = np.zeros((n, m.nmocap, 4))
    mq[..., 0] = 1
    ext = external_frames(m, qpos, mp, mq, width=80, height=60)
    assert ext.shape == (n, 60, 80, 3)
    assert np.any(ext[0] != ext[2])                   # the robot moved between the frames
    red = (ext[0, ..., 0] > 150) & (ext[0, ..., 1] < 60)
    assert red.sum() > 3                               # the red target is in the external view
    depth = np.linspace(0.2, 1.2, 12 * 16).reshape(12, 16)
    frame = compose(depth_to_rgb(depth), np.zeros((12, 16, 3), np.uint8), ext[0], height=60)
    assert frame.shape[0] == 60 and frame.dtype == np.uint8
    T, H, W = n, 12, 16
    z = np.zeros
    traj = Trajectory(t=z(T), p_grip=z((T, 3)), p_target=z((T, 3)), base=z((T, 3)), v_p=z((T, 6)),
                      v_att=z((T, 6)), v_rep=z((T, 3)), mode=z(T, int), escape_action=z(T, int), d_min=z(T),
                      found=z(T, bool), close=z(T, bool), attached=z(T, bool), qpos=qpos, mocap_pos=mp,
                      mocap_quat=mq, depth=np.tile(depth, (T, 1, 1)), rgb=z((T, H, W, 3), np.uint8))
    gif = episode_video(traj, m, tmp_path / "e.gif")
    assert Image.open(gif).n_frames == n
    with pytest.raises(ValueError, match="no frames"):
        episode_video(Trajectory(**{**vars(traj), "depth": z((T, 0, 0)), "rgb": z((T, 0, 0, 3))}), m,
                      tmp_path / "f.gif")
