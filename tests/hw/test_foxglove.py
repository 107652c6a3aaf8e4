"""The Foxglove view of a robot session: the same channels in the MCAP log and live on Foxglove's
WebSocket protocol (``ariojax.viz``, ``ariojax.hw.log``; ``ariojax robot --live``).

One simulated session (the static target, ground-truth perception, colour every cycle) runs with a
live server on loopback and a log: a WebSocket client subscribed before the first tick receives every
advertised channel, each message decoded with its advertised schema; the log, read back with the
``mcap`` reader, decodes every schema, and its frames, markers and bodies are where the kinematics and
the simulator put them.
"""

import numpy as np
import pytest
from foxglove_client import FoxgloveClient, wait_received, wait_subscribed
from mcap.reader import make_reader

from ariojax import viz
from ariojax.kinematics import forward_kinematics
from ariojax.params import PlannerParams
from ariojax.hw import log as hwlog
from ariojax.hw.loop import LoopConfig, run_loop
from ariojax.hw.mujoco_driver import MujocoDriver
from ariojax.hw.perceive import ground_truth_perception


@pytest.fixture(scope="module")
def session(static_world, static_scenario, robot, camera, tmp_path_factory):
    """(live messages, the log's path, the cycle records, the WebSocket client) of one session served live."""
    out = tmp_path_factory.mktemp("fox")
    live = hwlog.live_server(port=0)
    try:
        assert live.host == "127.0.0.1" and live.port > 0
        client = FoxgloveClient(live.url, set(live.channels.topics))
        client.start()
        assert client.subscribed.wait(30) and client.error is None, client.error
        assert wait_subscribed(live.channels)
        records = []
        drv = MujocoDriver(static_world, static_scenario.scene, camera)
        res = run_loop(drv, PlannerParams(), robot, camera, ground_truth_perception(),
                       LoopConfig(duration=1.0, color_every=1), log_dir=out, driver_name="sim", live=live,
                       on_cycle=lambda k, rec: records.append(rec))
        assert res.status == "done" and res.planned == len(records) >= 4, res.reason
        wait_received(client)
    finally:
        live.close()
    return client, out / hwlog.SESSION_FILE, records


def test_a_websocket_client_gets_every_advertised_channel(session):
    client, _, records = session
    assert client.error is None and client.subprotocol is not None
    topics = {c["topic"] for c in client.channels.values()}
    assert topics == set(hwlog.SCHEMAS) | set(viz.FOXGLOVE_TOPICS)
    schemas = {c["topic"]: c["schemaName"] for c in client.channels.values()}
    assert schemas[hwlog.TOPIC_DEPTH] == "foxglove.RawImage" and schemas[hwlog.TOPIC_TF] == "foxglove.FrameTransforms"
    assert schemas[hwlog.TOPIC_MARKERS] == "foxglove.SceneUpdate" and schemas[hwlog.TOPIC_CYCLE] == "ariojax.Cycle"
    got = {}
    for topic, t, msg in client.received:
        got.setdefault(topic, []).append((t, msg))
    assert set(got) == topics, topics - set(got)                      # at least one message of each
    assert [m["cycle"] for _, m in got[hwlog.TOPIC_CYCLE]] == [r["cycle"] for r in records]
    depth = dict(got[hwlog.TOPIC_DEPTH])
    assert all(hwlog.decode_image(m).shape == (60, 80) for m in depth.values())
    assert [m["driver"] for _, m in got[hwlog.TOPIC_SESSION]] == ["sim"]


def test_the_log_decodes_every_schema_and_matches_the_live_view(session, robot):
    client, path, records = session
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=viz.decoder_factories())
        decoded = [(schema.name, ch.topic, m.log_time, d) for schema, ch, m, d in reader.iter_decoded_messages()]
        summary = reader.get_summary()
    assert summary.statistics.message_count == len(decoded)
    by_topic = {}
    for name, topic, t, d in decoded:
        by_topic.setdefault(topic, []).append((t, d))
    assert set(by_topic) == {c["topic"] for c in client.channels.values()}
    assert {n for n, *_ in decoded} >= {"foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransforms",
                                        "foxglove.PoseInFrame", "foxglove.SceneUpdate", "foxglove.Log",
                                        "ariojax.Session", "ariojax.Cycle", "ariojax.Exec", "ariojax.Event"}
    live_depth = {t: hwlog.decode_image(m) for topic, t, m in client.received if topic == hwlog.TOPIC_DEPTH}
    for t, m in by_topic[hwlog.TOPIC_DEPTH]:                          # the same bits in the file and on the wire
        assert hwlog.decode_image(m).tobytes() == live_depth[t].tobytes()

    rec = records[2]
    t_ns = viz.time_ns(rec["t_tick"])
    at = {topic: next(d for t, d in msgs if t == t_ns) for topic, msgs in by_topic.items()
          if any(t == t_ns for t, _ in msgs)}
    # frames: composing the tree down to the gripper gives the kinematics' E
    tf = {x.child_frame_id: x for x in at[hwlog.TOPIC_TF].transforms}
    assert set(tf) == {"B0", *viz.LINK_FRAMES, "gripper", "wrist_cam"}

    def pose(frame):
        x = tf[frame]
        w, xx, y, z = x.rotation.w, x.rotation.x, x.rotation.y, x.rotation.z
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (xx * y - w * z), 2 * (xx * z + w * y)],
                      [2 * (xx * y + w * z), 1 - 2 * (xx * xx + z * z), 2 * (y * z - w * xx)],
                      [2 * (xx * z - w * y), 2 * (y * z + w * xx), 1 - 2 * (xx * xx + y * y)]])
        p = np.array([x.translation.x, x.translation.y, x.translation.z])
        if x.parent_frame_id == "B0":
            return p, r
        pp, pr = pose(x.parent_frame_id)
        return pp + pr @ p, pr @ r
    kin = forward_kinematics(np.asarray(rec["q"], np.float32), robot)
    np.testing.assert_allclose(pose("gripper")[0], np.asarray(kin.p_grip), atol=1e-5)
    np.testing.assert_allclose(pose("wrist_cam")[1], np.asarray(kin.r_cam), atol=1e-5)
    np.testing.assert_allclose([tf["B0"].translation.x, tf["B0"].translation.y], rec["odom"][:2], atol=1e-9)
    # markers: C around E in the camera frame, the arrows as long as the speeds
    ents = {e.id: e for e in at[hwlog.TOPIC_MARKERS].entities}
    c = ents["ellipsoid_C"].spheres[0]
    p = PlannerParams()
    np.testing.assert_allclose([c.size.x, c.size.y, c.size.z], [2 * p.c_ax, 2 * p.c_ay, 2 * p.c_az], rtol=1e-6)
    assert ents["ellipsoid_C"].frame_id == "wrist_cam"
    np.testing.assert_allclose([c.pose.position.x, c.pose.position.y, c.pose.position.z], np.asarray(robot.e_cam),
                               atol=1e-6)
    for name, field in (("V_att", "v_att"), ("V_rep", "v_rep"), ("V_p", "v_p")):
        a = ents[name].arrows[0]
        speed = np.linalg.norm(np.asarray(rec["info"][field], float)[:3])
        assert ents[name].frame_id == "B0"
        assert a.shaft_length + a.head_length == pytest.approx(speed * viz.ARROW_SECONDS, abs=1e-6)
    # the simulator's bodies and the perceived target
    bodies = {e.id: e for e in at[hwlog.TOPIC_SCENE].entities}
    assert {"table", "target"} <= set(bodies) and not any(k.startswith("obstacle") for k in bodies)
    tp = bodies["target"].cylinders[0].pose.position
    np.testing.assert_allclose([tp.x, tp.y, tp.z], rec["sim"]["target"], atol=1e-6)
    assert rec["target"]["found"]
    target = at[hwlog.TOPIC_TARGET]
    assert target.frame_id == "wrist_cam" and target.pose.position.z == pytest.approx(float(rec["target"]["d"]))
    cal = at[hwlog.TOPIC_CALIBRATION]
    assert (cal.width, cal.height, cal.frame_id) == (80, 60, "wrist_cam") and cal.K[2] == pytest.approx(39.5)
    ccal = by_topic[hwlog.TOPIC_COLOR_CALIBRATION][0][1]
    assert (ccal.width, ccal.height) == (160, 120)
    logs = [d.message for _, d in by_topic[hwlog.TOPIC_PLANNER_LOG]]
    assert logs[0].startswith("mode ") and "escape action" in logs[0]


def test_the_committed_layout_is_the_generated_one_and_names_real_topics():
    """docs/foxglove_layout.json is ``viz.layout_json()`` (regenerate: ``python -m ariojax.viz``), and every
    topic it shows is a channel of a robot session or an MJX episode."""
    import json
    import re
    from pathlib import Path

    from ariojax.sim.episode import EPISODE_SCHEMAS

    path = Path(__file__).resolve().parents[2] / viz.LAYOUT_FILE
    text = path.read_text()
    assert text == viz.layout_json(), "docs/foxglove_layout.json is stale: python -m ariojax.viz > it"
    layout = json.loads(text)
    shown = set(re.findall(r'"(/[a-z_/]+)', json.dumps(layout)))
    topics = set(hwlog.SCHEMAS) | set(EPISODE_SCHEMAS) | set(viz.FOXGLOVE_TOPICS)
    assert shown and {t.split(".")[0] for t in shown} <= topics, shown - topics
    panels = re.findall(r'"panelType": "(\w+)"', json.dumps(layout, indent=1))
    assert {"ThreeDee", "Image", "Plot", "Log", "StateTransitions", "RawMessages"} <= set(panels)


def test_a_live_port_in_use_is_refused_naming_the_option():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(OSError, match=rf"--live: cannot serve on 127\.0\.0\.1:{port}"):
            hwlog.live_server(port=port)
