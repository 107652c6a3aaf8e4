"""ariojax.hw.pext_server: owner-only Unix socket (TCP with a token as the option), validated poses, every bad
input answered, logged and survived; connection cap and rate limit."""

import json
import os
import shutil
import socket
import stat
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from ariojax.robot import load_robot_params
from ariojax.hw import pext_server as ps

GOOD = b'{"p_ext": [0.5, 0.1, 0.6, 0, 0, 0.2]}\n'

# (line, what the reply's error says, whether the connection stays open afterwards)
BAD_LINES = [
    (b"POST /pose HTTP/1.1\r\n", "malformed JSON", False),                       # an HTTP request
    (b'{"p_ext": [' + b"9" * 400 + b', 0, 0.6, 0, 0, 0]}\n', "too large", False),  # OverflowError
    (b"[" * 3000 + b"]" * 3000 + b"\n", "longer than", True),                       # over MAX_LINE
    (b"[" * 4000 + b"\n", "RecursionError", False),                              # deep nesting
    (b'{"p_ext": [0.5, 0, 0.6, 0, 0, 0], "speed": 9}\n', "unknown keys", False),
    (b'{"p_ext": [0.5, 0, 0.6, 0, 0, 0], "p_ext": [0.5, 0, 0.6, 0, 0, 0]}\n', "duplicate keys", False),
    (b'{"p_ext": [0.5, 0, 0.6, 0, 0, NaN]}\n', "NaN is not JSON", False),
    (b'{"p_ext": [0.5, 0, 0.6, 0, 0, 1e999]}\n', "non-finite", False),
    (b'{"p_ext": [0.5, 0, 0.6, 0, true, 0]}\n', "6 numbers", False),
    (b'{"p_ext": [0.5, 0, 0.6]}\n', "6 numbers", False),
    (b'{"clear": false}\n', "expected", False),
    (b'[0.5, 0, 0.6, 0, 0, 0]\n', "JSON object", False),
    (b"\xff\xfe{}\n", "malformed JSON", False),                                  # not UTF-8
    (b'{"p_ext": [3.0, 0, 0.6, 0, 0, 0]}\n', "beyond the arm's reach", True),    # well-formed, out of range
    (b'{"p_ext": [0.5, 0, -0.1, 0, 0, 0]}\n', "below the floor", True),
    (b'{"p_ext": [0.5, 0, 0.6, 3.2, 0, 0]}\n', "longer than pi", True),
]


@pytest.fixture(scope="module")
def robot():
    return load_robot_params()


@pytest.fixture
def server(robot):
    srv = ps.PextServer(robot)
    yield srv
    srv.close()


def _events(server, n, timeout=5.0):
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
    for bad in ("0,0,0", [1, 2, 3], [0.5, 0, 0.6, 0, 0, float("nan")], [0.5, 0, 0.6, 0, 0, "x"], None,
                [0.5, 0, 0.6, 0, 0, 10**400]):
        with pytest.raises(ValueError, match="p_ext"):
            ps.validate_pose(bad, robot)


def test_parse_option(robot):
    assert np.allclose(ps.parse_p_ext("0.5,0,0.6,0,0,0.3", robot), [0.5, 0, 0.6, 0, 0, 0.3])
    with pytest.raises(ValueError, match="--p-ext"):
        ps.parse_p_ext("0.5,0,zero,0,0,0", robot)
    with pytest.raises(ValueError, match="--p-ext"):
        ps.parse_p_ext("5,0,0.6,0,0,0", robot)


def test_unix_socket_is_owner_only(server):
    mode = server.path.stat().st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o600
    assert stat.S_IMODE(server.path.parent.stat().st_mode) == 0o700
    assert server.port is None and server.token is None
    ok = ps.send_pose(server.path, {"p_ext": [0.5, 0.1, 0.6, 0.0, 0.0, 0.2]})
    assert ok["ok"] and np.allclose(ok["p_ext"], [0.5, 0.1, 0.6, 0.0, 0.0, 0.2])
    path = server.path
    server.close()
    assert not path.exists() and not path.parent.exists()       # nothing left behind


def _connect_as(uid: int, path) -> str:
    """Connect to ``path`` from a forked child running as ``uid`` and send one line: its reply, or EACCES."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:   # the child: no exec (the interpreter may not be readable by that user), only os calls
        out = b"?"
        try:
            os.close(r)
            os.setgid(uid)
            os.setuid(uid)
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(5)
            try:
                s.connect(str(path))
                s.sendall(b'{"clear": true}\n')
                out = s.recv(4096)
            except PermissionError:
                out = b"EACCES"
        finally:
            os.write(w, out)
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    return data.decode().strip()


@pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0, reason="needs root to act as another user")
@pytest.mark.filterwarnings("ignore:os.fork")   # the child makes no JAX call: only setuid and a socket
def test_another_user_is_refused(robot):
    """Another user id cannot connect: the private directory and the socket's 0600 mode stop it, and
    where the mode is opened up by hand the server's peer-credential check still refuses it."""
    nobody = 65534
    srv = ps.PextServer(robot)
    try:
        assert _connect_as(nobody, srv.path) == "EACCES"
    finally:
        srv.close()
    open_dir = Path(tempfile.mkdtemp())                      # under /tmp: reachable by everyone
    os.chmod(open_dir, 0o777)
    srv = ps.PextServer(robot, path=open_dir / "p.sock")
    try:
        os.chmod(srv.path, 0o777)                                # opened up by hand
        reply = json.loads(_connect_as(nobody, srv.path))
        assert not reply["ok"] and "user id" in reply["error"]
        assert [e.kind for e in _events(srv, 1)] == ["refused"]
    finally:
        srv.close()
        shutil.rmtree(open_dir, ignore_errors=True)


def test_socket_path_stale_live_and_not_a_socket(robot, tmp_path):
    path = tmp_path / "p.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()                                                 # a dead session's socket file
    srv = ps.PextServer(robot, path=path)
    try:
        assert ps.send_pose(path, {"clear": True})["ok"]
        with pytest.raises(FileExistsError, match="another server"):
            ps.PextServer(robot, path=path)
    finally:
        srv.close()
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="not a socket"):
        ps.PextServer(robot, path=tmp_path / "file")


def test_each_bad_line_is_answered_logged_and_survived(server):
    """Every bad input: answered with an error, logged as a 'rejected' event, the connection closed
    after a malformed line (nothing after it is read) and kept after an oversized or out-of-range one;
    the server serves the next client."""
    for line, message, keep_open in BAD_LINES:
        replies = ps.send_lines(server.path, [line, GOOD])
        assert not replies[0]["ok"] and message in replies[0]["error"], (line[:40], replies)
        if keep_open:
            assert len(replies) == 2 and replies[1]["ok"], (line[:40], replies)   # the next line is served
        else:
            assert len(replies) == 1 and "connection closed" in replies[0]["error"], (line[:40], replies)
        events = _events(server, 2 if keep_open else 1)
        assert events[0].kind == "rejected" and message in events[0].error, (line[:40], events)
        assert [e.kind for e in events[1:]] == (["accepted"] if keep_open else [])
    assert ps.send_pose(server.path, {"p_ext": [0.45, 0, 0.7, 0, 0, 0]})["ok"]   # still serving


def test_an_oversized_lines_tail_is_never_parsed(server):
    """The tail of an oversized line is a valid message on its own; it must be discarded with the line."""
    line = b'{"pad": "' + b"x" * (ps.MAX_LINE + 100) + b'"}' + GOOD
    replies = ps.send_lines(server.path, [line, b'{"clear": true}\n'])
    assert [r["ok"] for r in replies] == [False, True] and "longer than" in replies[0]["error"]
    assert [e.kind for e in _events(server, 2)] == ["rejected", "cleared"]


def test_an_exception_in_a_connection_thread_is_caught_and_logged(server, monkeypatch):
    def broken(line, robot):
        raise RuntimeError("parser bug")
    monkeypatch.setattr(ps, "handle_line", broken)
    assert ps.send_lines(server.path, [GOOD]) == []               # closed without an answer
    (ev,) = _events(server, 1)
    assert ev.kind == "error" and "RuntimeError: parser bug" in ev.error
    monkeypatch.undo()
    assert ps.send_pose(server.path, {"clear": True})["ok"]       # the server goes on


def test_connection_cap_and_rate_limit(robot):
    srv = ps.PextServer(robot, max_connections=2, max_rate=10)
    try:
        held = [ps._connect(srv.path, 5.0) for _ in range(2)]
        for s in held:                     # each one served (so counted) before the one too many
            s.sendall(b'{"clear": true}\n')
            assert json.loads(s.recv(4096))["ok"]
        (r,) = ps.send_lines(srv.path, [GOOD])
        assert not r["ok"] and "too many connections" in r["error"]
        for s in held:
            s.close()
        t_end = time.time() + 5
        while srv.connections and time.time() < t_end:
            time.sleep(0.01)
        replies = ps.send_lines(srv.path, [GOOD] * 25)               # a burst of 10 passes, then cut off
        assert [x["ok"] for x in replies] == [True] * 10 + [False] and "rate limit" in replies[-1]["error"]
        kinds = [e.kind for e in _events(srv, 14)]
        assert kinds == ["cleared"] * 2 + ["refused"] + ["accepted"] * 10 + ["rejected"]
        assert ps.send_pose(srv.path, {"clear": True})["ok"]
    finally:
        srv.close()


def test_tcp_needs_the_token(robot):
    srv = ps.PextServer(robot, port=0, auth_timeout=0.3)
    try:
        assert srv._sock.getsockname()[0] == "127.0.0.1" and srv.port > 0
        assert srv.token_path.read_text().strip() == srv.token and stat.S_IMODE(srv.token_path.stat().st_mode) == 0o600
        assert ps.send_pose(srv.port, {"p_ext": [0.5, 0.1, 0.6, 0, 0, 0.2]}, token=srv.token)["ok"]
        for token in (None, "wrong", ""):
            (r,) = ps.send_lines(srv.port, [GOOD], token=token)
            assert not r["ok"] and "token" in r["error"]
        http = b"POST /pose HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\r\n" + GOOD
        (r,) = ps.send_lines(srv.port, [http])
        assert not r["ok"]
        with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:   # silent client: cut off
            reply = json.loads(s.recv(4096))
        assert "no token" in reply["error"]
        kinds = [(e.kind, e.error) for e in _events(srv, 6)]
        assert [k for k, _ in kinds] == ["accepted"] + ["refused"] * 5
        token_path = srv.token_path
    finally:
        srv.close()
    assert not token_path.exists()


def test_non_loopback_host_and_bad_port_refused(robot):
    with pytest.raises(ValueError, match="loopback"):
        ps.PextServer(robot, port=0, host="0.0.0.0")
    with pytest.raises(ValueError, match="--pext-port"):
        ps.PextServer(robot, port=99999)


def test_overlong_line_rejected(robot):
    event, reply, keep_open = ps.handle_line(b"[" + b"1," * 3000 + b"1]", robot)
    assert event.kind == "rejected" and "longer than" in reply["error"] and keep_open
