"""``ariojax run``'s Foxglove view (``ariojax.sim.episode``): ``episode.mcap`` and the live server carry
the same channels, every schema decodes with the ``mcap`` reader and on the wire.

The default test drives the writer with a recorded-looking trajectory (no compile); the slow one runs
``ariojax run --live`` end to end with the wrist camera's frames (one more rollout compile).
"""

from pathlib import Path

import numpy as np
import pytest
from foxglove_client import FoxgloveClient, wait_received, wait_subscribed
from mcap.reader import make_reader

from ariojax import viz
from ariojax.params import PlannerParams
from ariojax.robot import load_camera_params
from ariojax.sim.episode import EPISODE_FILE, EPISODE_SCHEMAS, TOPIC_TICK, episode_live_server, write_episode_log
from ariojax.sim.rollout import Trajectory
from ariojax.sim.scene import make_body, make_scene


def _trajectory(world, n=4, h=12, w=16):
    """n ticks: the robot's keyframe pose with the base driving forward, the target on the table, one
    obstacle active, frames of a depth ramp and a red RGB image."""
    m = world.mj_model
    qpos = np.tile(m.key_qpos[0], (n, 1))
    qpos[:, world.index.base_xy_qpos[0]] = 0.05 * np.arange(n)
    mp = np.zeros((n, m.nmocap, 3))
    mp[:, world.table_mocap] = (0.75, 0, 0.35)
    mp[:, world.target_mocap] = (0.65, 0, 0.78)
    mp[:, world.obstacle_mocap[0]] = (0.5, 0.2, 0.9)
    mp[:, world.obstacle_mocap[1]] = (5.0, 0.0, -50.0)
    mq = np.zeros((n, m.nmocap, 4))
    mq[..., 0] = 1
    z = np.zeros
    depth = np.tile(np.linspace(0.2, 1.2, h * w, dtype=np.float32).reshape(h, w), (n, 1, 1))
    rgb = np.zeros((n, h, w, 3), np.uint8)
    rgb[..., 0] = 200
    v_att = np.tile([0.1, 0.0, 0.05, 0, 0, 0], (n, 1))
    return Trajectory(t=0.25 * np.arange(n), p_grip=z((n, 3)), p_target=np.tile((0.65, 0, 0.78), (n, 1)),
                      base=np.c_[0.05 * np.arange(n), z(n), z(n)], v_p=v_att, v_att=v_att,
                      v_rep=np.tile([0.0, -0.02, 0.0], (n, 1)), mode=np.array([0, 1, 1, 2][:n]),
                      escape_action=np.array([0, 0, 0, 2][:n]), d_min=np.full(n, 0.3), found=np.ones(n, bool),
                      close=z(n, bool), attached=z(n, bool), qpos=qpos, mocap_pos=mp, mocap_quat=mq,
                      depth=depth, rgb=rgb)


def test_episode_log_and_live_server_carry_every_channel(sim_world, tmp_path):
    world = sim_world
    scene = make_scene(world.spec, world.robot, target=make_body("capsule", [0.03, 0.05], rgba=(0.9, 0.1, 0.1, 1),
                                                          pos=(0.65, 0.0, 0.78)),
                       table=make_body("box", [0.25, 0.4, 0.35], pos=(0.75, 0, 0.35)),
                       obstacles=[make_body("box", [0.03, 0.03, 0.03], pos=(0.5, 0.2, 0.9)),
                                  make_body("box", [0.03, 0.03, 0.03], active=False)])
    camera = load_camera_params(width=16, height=12, color_scale=1.0)
    traj = _trajectory(world)
    live = episode_live_server(port=0)
    try:
        client = FoxgloveClient(live.url, set(live.channels.topics))
        client.start()
        assert client.subscribed.wait(30) and client.error is None, client.error
        assert wait_subscribed(live.channels)
        path = write_episode_log(tmp_path, traj, world, scene, world.robot, camera, PlannerParams(),
                                 {"scenario": "test", "seed": 0}, live=live, speed=None)
        topics = set(EPISODE_SCHEMAS) | set(viz.FOXGLOVE_TOPICS) - {viz.TOPIC_MASK}   # (no perception mask in MJX)
        with open(path, "rb") as f:
            n_file = make_reader(f).get_summary().statistics.message_count
        wait_received(client, topics, count=n_file)
    finally:
        live.close()
    assert path == tmp_path / EPISODE_FILE and client.error is None
    assert {t for t, _, _ in client.received} == topics            # every channel with data reached the client
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=viz.decoder_factories())
        msgs = [(s.name, c.topic, m.log_time, d) for s, c, m, d in reader.iter_decoded_messages()]
    assert {t for _, t, _, _ in msgs} == topics
    wire = sorted((t, lt, repr(viz.as_dict(d))) for t, lt, d in client.received)
    assert wire == sorted((t, lt, repr(viz.as_dict(d))) for _, t, lt, d in msgs)   # file = wire
    by = {}
    for _, t, lt, d in msgs:
        by.setdefault(t, []).append((lt, d))
    ticks = [d for _, d in by[TOPIC_TICK]]
    assert [t["mode_name"] for t in ticks] == ["SEARCH", "APPROACH", "APPROACH", "ESCAPE"]
    assert ticks[3]["escape_action_name"] == "UP" and ticks[0]["command"] == {"gripper": False,
                                                                              "v_p": [0.1, 0.0, 0.05, 0, 0, 0]}
    assert [d.message for _, d in by[viz.TOPIC_PLANNER_LOG]] == [       # on each change only
        "mode SEARCH, escape action NONE", "mode APPROACH, escape action NONE", "mode ESCAPE, escape action UP"]
    depth = [viz.decode_image(d) for _, d in by[viz.TOPIC_DEPTH]]
    assert len(depth) == 4 and depth[0].tobytes() == traj.depth[0].tobytes()
    rgb = by[viz.TOPIC_COLOR][0][1]
    assert rgb.encoding == "rgb8" and viz.decode_image(rgb)[0, 0].tolist() == [200, 0, 0]
    bodies = {e.id: e for e in by[viz.TOPIC_SCENE][0][1].entities}
    assert set(bodies) == {"table", "target", "obstacle_0"}          # the parked slot is left out
    c = bodies["obstacle_0"].cubes[0]
    assert [c.size.x, c.pose.position.y] == pytest.approx([0.06, 0.2])
    tf = {x.child_frame_id: x for x in by[viz.TOPIC_TF][3][1].transforms}
    assert tf["B0"].translation.x == pytest.approx(0.15) and tf["wrist_cam"].parent_frame_id == "wrist_roll"
    target = by[viz.TOPIC_TARGET][0][1]
    assert target.frame_id == "world" and target.pose.position.x == pytest.approx(0.65)


@pytest.mark.slow  # a rollout compile with frames recorded (minutes on CPU)
def test_run_live_serves_the_episode(tmp_path, capsys):
    import re
    import threading

    from ariojax.cli import main

    rc = {}
    th = threading.Thread(target=lambda: rc.setdefault("rc", main(
        ["run", str(Path(__file__).parents[2] / "scenarios" / "static_target.toml"), "--out", str(tmp_path / "out"), "--width", "40", "--height", "30",
         "--horizon", "2.5", "--live", "--live-port", "0", "--live-speed", "20"])))
    th.start()
    th.join(900)
    assert rc["rc"] == 0
    out = capsys.readouterr().out
    assert re.search(r"Foxglove live: ws://127\.0\.0\.1:\d+", out)
    from ariojax.hw.log import read_log
    log = read_log(tmp_path / "out" / EPISODE_FILE)
    assert log.complete and len(log.topic(viz.TOPIC_DEPTH)) == len(log.topic(TOPIC_TICK)) > 0
    assert viz.decode_image(log.topic(viz.TOPIC_DEPTH)[0].payload).shape == (30, 40)
