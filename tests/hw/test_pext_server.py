"""hw.pext_server: loopback only, validated poses, bad lines rejected without stopping the server."""

import json
import socket
import time

import numpy as np
import pytest

from ariojax.robot import load_robot_params
from hw import pext_server as ps


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


def _wait_events(server, n, timeout=5.0):
    out, t = [], time.time()
    while len(out) < n and time.time() - t < timeout:
        out += server.poll()
        time.sleep(0.01)
    return out


def test_reach_bound_is_the_chain_length(robot):
    # ario.xml: shoulder pitch at (0.10, 0, 0.75); links 0.30 + 0.25 + 0.02 + grip 0.10 = 0.67 m
    reach = float(ps.arm_reach(robot))
    assert reach == pytest.approx(0.67, abs=1e-6)
    inside = [0.10 + 0.66, 0.0, 0.75, 0.0, 0.0, 0.0]
    assert np.allclose(ps.validate_pose(inside, robot), inside)
    # best base yaw: a point behind the robot at the same radius is as reachable
    assert ps.shoulder_distance(np.array([-0.76, 0.0, 0.75]), robot) == pytest.approx(0.66)
    assert np.allclose(ps.validate_pose([-0.76, 0.0, 0.75, 0, 0, 0], robot)[0], -0.76)
    with pytest.raises(ValueError, match="beyond the arm's reach"):
        ps.validate_pose([0.10 + 0.68, 0.0, 0.75, 0, 0, 0], robot)
    with pytest.raises(ValueError, match="below the floor"):
        ps.validate_pose([0.3, 0.0, -0.01, 0, 0, 0], robot)
    with pytest.raises(ValueError, match="longer than pi"):
        ps.validate_pose([0.5, 0.0, 0.6, 3.2, 0, 0], robot)
    for bad in ("0,0,0", [1, 2, 3], [0.5, 0, 0.6, 0, 0, float("nan")], [0.5, 0, 0.6, 0, 0, "x"], None):
        with pytest.raises(ValueError, match="p_ext"):
            ps.validate_pose(bad, robot)


def test_parse_option(robot):
    assert np.allclose(ps.parse_p_ext("0.5,0,0.6,0,0,0.3", robot), [0.5, 0, 0.6, 0, 0, 0.3])
    with pytest.raises(ValueError, match="--p-ext"):
        ps.parse_p_ext("0.5,0,zero,0,0,0", robot)
    with pytest.raises(ValueError, match="--p-ext"):
        ps.parse_p_ext("5,0,0.6,0,0,0", robot)


def test_non_loopback_host_refused(robot):
    with pytest.raises(ValueError, match="loopback"):
        ps.PextServer(robot, host="0.0.0.0")


def test_socket_accepts_rejects_and_keeps_running(robot):
    server = ps.PextServer(robot)
    try:
        assert server._sock.getsockname()[0] == "127.0.0.1"
        ok = ps.send_pose(server.port, {"p_ext": [0.5, 0.1, 0.6, 0.0, 0.0, 0.2]})
        assert ok["ok"] and np.allclose(ok["p_ext"], [0.5, 0.1, 0.6, 0.0, 0.0, 0.2])
        far = ps.send_pose(server.port, {"p_ext": [3.0, 0.0, 0.6, 0.0, 0.0, 0.0]})
        assert not far["ok"] and "reach" in far["error"]
        # several lines on one connection, a malformed one in the middle
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(b'{"p_ext": [0.4, 0, 0.7, 0, 0, 0]}\nnot json\n{"pose": 1}\n{"clear": true}\n')
            buf = b""
            while buf.count(b"\n") < 4:
                buf += s.recv(4096)
        replies = [json.loads(x) for x in buf.decode().splitlines()]
        assert [r["ok"] for r in replies] == [True, False, False, True]
        assert "malformed JSON" in replies[1]["error"] and replies[3]["cleared"]
        ok2 = ps.send_pose(server.port, {"p_ext": [0.45, 0, 0.7, 0, 0, 0]})  # still serving
        assert ok2["ok"]
        events = _wait_events(server, 7)
        assert [e.kind for e in events] == ["accepted", "rejected", "accepted", "rejected", "rejected",
                                            "cleared", "accepted"]
        assert all(e.peer.startswith("127.0.0.1:") for e in events)
        assert np.allclose(events[-1].pose, [0.45, 0, 0.7, 0, 0, 0])
    finally:
        server.close()


def test_overlong_line_rejected(robot):
    event, reply = ps.handle_line(b"[" + b"1," * 3000 + b"1]", robot)
    assert event.kind == "rejected" and "longer than" in reply["error"]
