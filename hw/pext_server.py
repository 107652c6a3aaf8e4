"""The external command P_ext: validation, parsing and the loopback JSON-lines socket.

P_ext is the paper's human command (eq 9): a gripper pose ``[x, y, z, rx, ry, rz]`` in B0 (the base
centre with the odometry frame's axes; position in m, rotation vector in rad) that the planner
follows when the target is not seen and after the grasp. It comes from the scenario file, the
``--p-ext x,y,z,rx,ry,rz`` option, or :class:`PextServer`, a TCP socket bound to 127.0.0.1 only.

Protocol (one JSON object per line, UTF-8, at most ``MAX_LINE`` bytes):
  ``{"p_ext": [x, y, z, rx, ry, rz]}``  -> ``{"ok": true, "p_ext": [...]}`` or ``{"ok": false, "error": "..."}``
  ``{"clear": true}``                   -> ``{"ok": true, "cleared": true}`` (back to the file / option pose)
A malformed line or an out-of-reach pose is rejected with a reason; the connection and the loop go on.

Reach: a pose is out of reach when its position is farther from the shoulder (``robot.arm_mount``
turned by the base yaw that brings it nearest: the base can turn) than ``ariojax.perception_jax.arm_reach(robot)`` (the perception's reach bound: the sum of the link
offsets, an upper bound of the true reach), when it is below the floor (z < 0), or when its
rotation vector is longer than pi. P_ext is an arm pose relative to the base (B0), not a place to
drive to.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import queue
import socket
import threading
import time

import numpy as np

from ariojax.params import RobotParams
from ariojax.perception_jax import arm_reach

MAX_LINE = 4096


def shoulder_distance(p, robot: RobotParams) -> float:
    """Distance from a B0 point (3,) to the shoulder at the best base yaw (the shoulder's circle about z), m."""
    m = np.asarray(robot.arm_mount, np.float64)
    radial = np.hypot(p[0], p[1]) - np.hypot(m[0], m[1])
    return float(np.hypot(radial, p[2] - m[2]))


def validate_pose(value, robot: RobotParams, name: str = "p_ext") -> np.ndarray:
    """A P_ext value -> (6,) float64, or ValueError naming ``name`` (malformed or out of reach)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name}: expected 6 numbers [x, y, z, rx, ry, rz], got {value!r}")
    if len(value) != 6 or any(isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
                              for v in value):
        raise ValueError(f"{name}: expected 6 numbers [x, y, z, rx, ry, rz], got {value!r}")
    p = np.asarray(value, np.float64)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: non-finite value in {p.tolist()}")
    if p[2] < 0.0:
        raise ValueError(f"{name}: position z = {p[2]!r} m is below the floor")
    reach = float(arm_reach(robot))
    dist = shoulder_distance(p[:3], robot)
    if dist > reach:
        raise ValueError(f"{name}: position {p[:3].tolist()} is {dist:.3f} m from the shoulder, "
                         f"beyond the arm's reach {reach:.3f} m")
    if float(np.linalg.norm(p[3:])) > math.pi + 1e-9:
        raise ValueError(f"{name}: rotation vector {p[3:].tolist()} is longer than pi")
    return p


def parse_p_ext(text: str, robot: RobotParams) -> np.ndarray:
    """The ``--p-ext x,y,z,rx,ry,rz`` option -> validated (6,) pose (ValueError naming ``--p-ext``)."""
    try:
        values = [float(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--p-ext: expected x,y,z,rx,ry,rz numbers, got {text!r}") from None
    return validate_pose(values, robot, "--p-ext")


@dataclasses.dataclass(frozen=True)
class PextEvent:
    """What a client sent: kind 'accepted' | 'rejected' | 'cleared', pose (6,) or None, error, peer."""

    kind: str
    pose: np.ndarray | None
    error: str | None
    peer: str
    t_wall: float


def handle_line(line: bytes, robot: RobotParams) -> tuple[PextEvent, dict]:
    """One protocol line -> (event, reply dict); never raises."""
    def rejected(msg):
        return PextEvent("rejected", None, msg, "", time.time()), {"ok": False, "error": msg}
    if len(line) > MAX_LINE:
        return rejected(f"line longer than {MAX_LINE} bytes")
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        return rejected(f"malformed JSON: {e}")
    if not isinstance(obj, dict) or not ({"p_ext"} <= set(obj) or obj.get("clear") is True):
        return rejected('expected {"p_ext": [x, y, z, rx, ry, rz]} or {"clear": true}')
    if obj.get("clear") is True:
        return PextEvent("cleared", None, None, "", time.time()), {"ok": True, "cleared": True}
    try:
        pose = validate_pose(obj["p_ext"], robot)
    except ValueError as e:
        return rejected(str(e))
    return PextEvent("accepted", pose, None, "", time.time()), {"ok": True, "p_ext": pose.tolist()}


class PextServer:
    """Loopback TCP server for P_ext poses; the loop drains :meth:`poll` once per tick."""

    def __init__(self, robot: RobotParams, port: int = 0, host: str = "127.0.0.1"):
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"PextServer host: {host!r} is not a loopback address (127.0.0.1 only)")
        self._robot = robot
        self._events: queue.Queue[PextEvent] = queue.Queue()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(4)
        self._sock.settimeout(0.2)
        self.port = self._sock.getsockname()[1]
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._accept_thread = threading.Thread(target=self._accept, name="pext-accept", daemon=True)
        self._accept_thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            t = threading.Thread(target=self._serve, args=(conn, f"{addr[0]}:{addr[1]}"), daemon=True)
            self._threads.append(t)
            t.start()

    def _serve(self, conn: socket.socket, peer: str) -> None:
        conn.settimeout(0.2)
        buf = b""
        with conn:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(MAX_LINE)
                except socket.timeout:
                    continue
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf or len(buf) > MAX_LINE:
                    line, sep, rest = buf.partition(b"\n")
                    buf = rest if sep else b""
                    if not line.strip():
                        continue
                    event, reply = handle_line(line.strip(), self._robot)
                    self._events.put(dataclasses.replace(event, peer=peer))
                    try:
                        conn.sendall((json.dumps(reply) + "\n").encode())
                    except OSError:
                        return

    def poll(self) -> list[PextEvent]:
        """Events received since the last call, oldest first."""
        out = []
        while True:
            try:
                out.append(self._events.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Stop accepting, close the socket and join the threads."""
        self._stop.set()
        self._sock.close()
        self._accept_thread.join(timeout=2.0)
        for t in self._threads:
            t.join(timeout=2.0)


def send_pose(port: int, message: dict, timeout: float = 5.0) -> dict:
    """Client helper: send one JSON line to a running loop's P_ext socket and return its reply."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall((json.dumps(message) + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(MAX_LINE)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf.decode())
