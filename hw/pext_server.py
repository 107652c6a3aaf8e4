"""The external command P_ext: validation, parsing and the command socket.

P_ext is the paper's human command (eq 9): a gripper pose ``[x, y, z, rx, ry, rz]`` in B0 (the base
centre with the odometry frame's axes; position in m, rotation vector in rad) that the planner
follows when the target is not seen and after the grasp. It comes from the scenario file, the
``--p-ext x,y,z,rx,ry,rz`` option, or :class:`PextServer`; every one of them goes through
:func:`validate_pose` (the same reach and range check).

The socket (:class:`PextServer`) is, by default, a Unix domain socket that only its owner can use:
mode 0600, inside a fresh 0700 directory unless a path is given, and a peer of another user id is
refused (``SO_PEERCRED``, where the platform has it). The option: TCP on a loopback address only,
where the first line of every connection must be ``{"token": "<the server's token>"}``.

Protocol (one JSON object per line, UTF-8, at most ``MAX_LINE`` bytes):
  ``{"p_ext": [x, y, z, rx, ry, rz]}``  -> ``{"ok": true, "p_ext": [...]}`` or ``{"ok": false, "error": "..."}``
  ``{"clear": true}``                   -> ``{"ok": true, "cleared": true}`` (back to the file / option pose)
Rules:
- a malformed line (not UTF-8 JSON, NaN/Infinity, duplicate or unknown keys, not exactly one of the
  two messages, not 6 finite numbers, a number no float can hold, nesting too deep to parse) is
  answered with an error and closes the connection: nothing after it is read;
- a line longer than ``MAX_LINE`` is discarded up to its newline (its tail is never parsed),
  answered with an error; the connection goes on;
- a well-formed pose that fails the range check (:func:`validate_pose`) is answered with an error;
  the connection goes on;
- at most ``max_connections`` connections at once (more are answered with an error and closed), at
  most ``max_rate`` lines a second on each (a connection over it is answered and closed), a TCP
  client that has not sent its token within ``auth_timeout`` seconds is closed;
- every outcome is a :class:`PextEvent` (accepted, rejected, cleared, refused, error) that the loop
  logs; an exception in a connection's thread is caught and becomes an ``error`` event. The loop
  applies the newest accepted (or cleared) pose of each tick.

Reach: a pose is out of reach when its position is farther from the shoulder (``robot.arm_mount``
turned by the base yaw that brings it nearest: the base can turn) than ``ariojax.kinematics.arm_reach(robot)``
(the perception's reach bound: the sum of the link offsets, an upper bound of the true reach), when it is below the floor (z < 0), or when its
rotation vector is longer than pi. P_ext is an arm pose relative to the base (B0), not a place to
drive to.
"""

from __future__ import annotations

import dataclasses
import hmac
import ipaddress
import json
import math
import os
import secrets
import shutil
import socket
import stat
import struct
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ariojax.kinematics import arm_reach
from ariojax.params import RobotParams

MAX_LINE = 4096          # bytes of one protocol line, newline excluded
REFUSE_DRAIN_S = 0.5     # s: a refused connection gets its reply, then this long to close before it is dropped
MAX_CONNECTIONS = 4      # connections at once
MAX_RATE = 20.0          # lines a second on one connection (a burst of as many is allowed)
AUTH_TIMEOUT = 5.0       # s: a TCP client must send its token line within this
MAX_EVENTS = 1000        # events kept between two polls (more: counted, reported as one 'error' event)


def shoulder_distance(p, robot: RobotParams) -> float:
    """Distance from a B0 point (3,) to the shoulder at the best base yaw (the shoulder's circle about z), m."""
    m = np.asarray(robot.arm_mount, np.float64)
    radial = np.hypot(p[0], p[1]) - np.hypot(m[0], m[1])
    return float(np.hypot(radial, p[2] - m[2]))


def _six_floats(value, name: str) -> np.ndarray:
    """``value`` as 6 finite float64, or ValueError naming ``name`` (the shape and type check)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name}: expected 6 numbers [x, y, z, rx, ry, rz], got {value!r}")
    if len(value) != 6 or any(isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
                              for v in value):
        raise ValueError(f"{name}: expected 6 numbers [x, y, z, rx, ry, rz], got {value!r}")
    try:
        p = np.array([float(v) for v in value], np.float64)
    except OverflowError:
        raise ValueError(f"{name}: a value is too large for a float") from None
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: non-finite value in {p.tolist()}")
    return p


def validate_pose(value, robot: RobotParams, name: str = "p_ext") -> np.ndarray:
    """A P_ext value -> (6,) float64, or ValueError naming ``name`` (malformed or out of reach)."""
    p = _six_floats(value, name)
    if p[2] < 0.0:
        raise ValueError(f"{name}: position z = {float(p[2])!r} m is below the floor")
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
    """What a client did: kind 'accepted' | 'rejected' | 'cleared' | 'refused' (a connection turned away:
    cap, token, user id) | 'error' (an exception in the server, caught); pose (6,) or None, error, peer."""

    kind: str
    pose: np.ndarray | None
    error: str | None
    peer: str
    t_wall: float


class _Malformed(ValueError):
    """A line that is not a protocol message: answered, then the connection is closed."""


def _no_constants(name: str):
    raise _Malformed(f"{name} is not JSON")


def _unique_keys(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise _Malformed(f"duplicate keys {sorted(k for k in set(keys) if keys.count(k) > 1)}")
    return dict(pairs)


def decode_line(line: bytes) -> dict:
    """One line -> its JSON object, or _Malformed with the reason (any parser failure included)."""
    try:
        obj = json.loads(line.decode("utf-8"), parse_constant=_no_constants, object_pairs_hook=_unique_keys)
    except _Malformed:
        raise
    except Exception as e:  # noqa: BLE001 - decode errors, RecursionError (deep nesting), int digit limits
        raise _Malformed(f"malformed JSON: {type(e).__name__}: {e}"[:300]) from None
    if not isinstance(obj, dict):
        raise _Malformed(f"expected a JSON object, got {type(obj).__name__}")
    return obj


_USAGE = 'expected {"p_ext": [x, y, z, rx, ry, rz]} or {"clear": true}'


def handle_line(line: bytes, robot: RobotParams) -> tuple[PextEvent, dict, bool]:
    """One protocol line -> (event, reply, keep_open); never raises. keep_open False: close the connection."""
    def out(kind, pose, error, keep_open=True):
        reply = {"ok": False, "error": error} if error else (
            {"ok": True, "cleared": True} if kind == "cleared" else {"ok": True, "p_ext": pose.tolist()})
        return PextEvent(kind, pose, error, "", time.time()), reply, keep_open
    try:
        if len(line) > MAX_LINE:
            return out("rejected", None, f"line longer than {MAX_LINE} bytes: discarded")
        obj = decode_line(line)
        if set(obj) == {"clear"} and obj["clear"] is True:
            return out("cleared", None, None)
        if set(obj) != {"p_ext"}:
            unknown = sorted(set(obj) - {"p_ext", "clear"})
            raise _Malformed(f"unknown keys {unknown}; {_USAGE}" if unknown else _USAGE)
        try:
            pose = _six_floats(obj["p_ext"], "p_ext")
        except ValueError as e:
            raise _Malformed(str(e)) from None
        try:
            pose = validate_pose(pose, robot)
        except ValueError as e:
            return out("rejected", None, str(e))
        return out("accepted", pose, None)
    except _Malformed as e:
        return out("rejected", None, f"{e}; connection closed", keep_open=False)
    except Exception as e:  # noqa: BLE001 - never let a line kill the connection thread unlogged
        return out("rejected", None, f"internal error {type(e).__name__}: {e}; connection closed"[:300],
                   keep_open=False)


class _Bucket:
    """Token bucket: ``rate`` lines a second, bursts of ``rate``."""

    def __init__(self, rate: float):
        self.rate, self.level, self.t = float(rate), float(rate), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.level = min(self.rate, self.level + (now - self.t) * self.rate)
        self.t = now
        if self.level < 1.0:
            return False
        self.level -= 1.0
        return True


def _peer_uid(conn: socket.socket) -> int | None:
    """The connecting process's user id on a Unix socket (Linux SO_PEERCRED), else None."""
    opt = getattr(socket, "SO_PEERCRED", None)
    if opt is None:
        return None
    try:
        _, uid, _ = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, opt, struct.calcsize("3i")))
    except OSError:
        return None
    return uid


def _bind_unix(path: Path) -> socket.socket:
    """A listening AF_UNIX socket at ``path`` with mode 0600 (a stale socket file is replaced)."""
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise FileExistsError(f"--pext-socket: {path} exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink()            # nobody listens: a stale socket of a dead session
        else:
            raise FileExistsError(f"--pext-socket: another server is listening at {path}")
        finally:
            probe.close()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)            # born 0600: no window in which others may connect
    try:
        sock.bind(str(path))
    except OSError:
        sock.close()
        raise
    finally:
        os.umask(old)
    os.chmod(path, 0o600)
    return sock


class PextServer:
    """The P_ext command socket (module docstring); the loop drains :meth:`poll` once per tick.

    ``PextServer(robot)``: a Unix socket in a fresh private directory (:attr:`path`);
    ``path=P``: a Unix socket at P; ``port=N``: TCP on ``host`` (loopback only; 0 = any free port,
    :attr:`port`) with the token :attr:`token` (generated unless given; also in the owner-only file
    :attr:`token_path`).
    """

    def __init__(self, robot: RobotParams, path: str | Path | None = None, *, port: int | None = None,
                 host: str = "127.0.0.1", token: str | None = None, max_connections: int = MAX_CONNECTIONS,
                 max_rate: float = MAX_RATE, auth_timeout: float = AUTH_TIMEOUT):
        if port is not None and path is not None:
            raise ValueError("PextServer: a Unix socket path or a TCP port, not both")
        if not (isinstance(max_connections, int) and max_connections >= 1):
            raise ValueError(f"PextServer max_connections: expected an integer >= 1, got {max_connections!r}")
        if not (math.isfinite(max_rate) and max_rate >= 1.0):
            raise ValueError(f"PextServer max_rate: expected lines a second >= 1, got {max_rate!r}")
        self._robot = robot
        self._max_connections, self._max_rate, self._auth_timeout = max_connections, float(max_rate), auth_timeout
        self._lock = threading.Lock()
        self._events: list[PextEvent] = []
        self._lost_events = 0
        self._active = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._private_dir: Path | None = None
        self.path: Path | None = None
        self.port: int | None = None
        self.token: str | None = None
        self.token_path: Path | None = None
        if port is None:
            if path is None:
                self._private_dir = Path(tempfile.mkdtemp(prefix="ariojax-pext-"))   # mode 0700
                path = self._private_dir / "pext.sock"
            self.path = Path(path)
            self._sock = _bind_unix(self.path)
        else:
            if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
                raise ValueError(f"--pext-port: expected a port number 0-65535, got {port!r}")
            if not ipaddress.ip_address(host).is_loopback:
                raise ValueError(f"PextServer host: {host!r} is not a loopback address (127.0.0.1 only)")
            self.token = token if token is not None else secrets.token_urlsafe(24)
            if not self.token:
                raise ValueError("PextServer token: empty")
            self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                self._sock.bind((host, port))
            except OSError:
                self._sock.close()
                raise
            self.port = self._sock.getsockname()[1]
            self._private_dir = Path(tempfile.mkdtemp(prefix="ariojax-pext-"))
            self.token_path = self._private_dir / "token"
            fd = os.open(self.token_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(self.token + "\n")
        self._sock.listen(8)
        self._sock.settimeout(0.2)
        self._accept_thread = threading.Thread(target=self._accept, name="pext-accept", daemon=True)
        self._accept_thread.start()

    @property
    def address(self) -> str:
        """Where clients connect: the socket path, or host:port."""
        if self.path is not None:
            return str(self.path)
        host, port = self._sock.getsockname()[:2]
        return f"{host}:{port}"

    @property
    def connections(self) -> int:
        """Connections open now."""
        with self._lock:
            return self._active

    # ------------------------------------------------------------------ events
    def _event(self, kind: str, error: str | None, peer: str, pose: np.ndarray | None = None) -> None:
        with self._lock:
            if len(self._events) >= MAX_EVENTS:
                self._lost_events += 1
                return
            self._events.append(PextEvent(kind, pose, error, peer, time.time()))

    def poll(self) -> list[PextEvent]:
        """Events received since the last call, oldest first."""
        with self._lock:
            out, self._events = self._events, []
            lost, self._lost_events = self._lost_events, 0
        if lost:
            out.append(PextEvent("error", None, f"{lost} events not kept (more than {MAX_EVENTS} between two "
                                                "polls)", "", time.time()))
        return out

    # ------------------------------------------------------------------ connections
    def _accept(self) -> None:
        n = 0
        while not self._stop.is_set():
            try:
                conn, addr = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            n += 1
            peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else f"unix#{n}"
            try:
                refused = None
                if self.path is not None:
                    uid = _peer_uid(conn)
                    if uid is not None and uid != os.getuid():
                        refused = f"peer user id {uid} is not the server's ({os.getuid()})"
                with self._lock:
                    if refused is None and self._active >= self._max_connections:
                        refused = f"too many connections (at most {self._max_connections})"
                    if refused is None:
                        self._active += 1
                if refused is not None:
                    self._refuse(conn, peer, refused)
                    continue
                t = threading.Thread(target=self._serve, args=(conn, peer), name="pext-conn", daemon=True)
                try:
                    t.start()
                except BaseException:
                    with self._lock:
                        self._active -= 1
                    raise
                self._threads = [x for x in self._threads if x.is_alive()] + [t]
            except Exception as e:  # noqa: BLE001 - the accept loop outlives any one connection
                self._event("error", f"accept: {type(e).__name__}: {e}", peer)
                conn.close()

    def _refuse(self, conn: socket.socket, peer: str, why: str) -> None:
        self._event("refused", why, peer)
        try:
            conn.settimeout(REFUSE_DRAIN_S)
            conn.sendall((json.dumps({"ok": False, "error": why}) + "\n").encode())
            # close gracefully: end our side, then discard what the peer already sent (closing with
            # unread input resets the connection, and the peer would lose the reply)
            conn.shutdown(socket.SHUT_WR)
            t_end = time.monotonic() + REFUSE_DRAIN_S
            while time.monotonic() < t_end and conn.recv(4096):
                pass
        except OSError:
            pass
        finally:
            conn.close()

    def _serve(self, conn: socket.socket, peer: str) -> None:
        try:
            self._serve_lines(conn, peer)
        except Exception as e:  # noqa: BLE001 - logged, the connection closed, the server goes on
            self._event("error", f"connection thread: {type(e).__name__}: {e}"[:300], peer)
        finally:
            with self._lock:
                self._active -= 1
            try:
                conn.close()
            except OSError:
                pass

    def _serve_lines(self, conn: socket.socket, peer: str) -> None:
        conn.settimeout(0.2)
        buf = bytearray()
        discarding = False        # inside an oversized line: drop bytes up to its newline
        authed = self.token is None
        t_open = time.monotonic()
        bucket = _Bucket(self._max_rate)

        def reply(obj) -> bool:
            try:
                conn.sendall((json.dumps(obj) + "\n").encode())
                return True
            except OSError:
                return False

        while not self._stop.is_set():
            if not authed and time.monotonic() - t_open > self._auth_timeout:
                self._event("refused", f"no token within {self._auth_timeout:g} s", peer)
                reply({"ok": False, "error": "no token: connection closed"})
                return
            try:
                chunk = conn.recv(MAX_LINE)
            except socket.timeout:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while True:
                nl = buf.find(b"\n")
                if discarding:
                    if nl < 0:
                        buf.clear()
                        break
                    del buf[:nl + 1]
                    discarding = False
                    continue
                if nl < 0 and len(buf) <= MAX_LINE:
                    break
                if nl < 0 or nl > MAX_LINE:   # oversized: reject once, drop it up to its newline
                    if nl < 0:
                        buf.clear()
                        discarding = True
                    else:
                        del buf[:nl + 1]
                    self._event("rejected", f"line longer than {MAX_LINE} bytes: discarded up to its newline",
                                peer)
                    if not reply({"ok": False, "error": f"line longer than {MAX_LINE} bytes: discarded"}):
                        return
                    continue
                line = bytes(buf[:nl]).strip()
                del buf[:nl + 1]
                if not line:
                    continue
                if not bucket.take():
                    why = f"rate limit: more than {self._max_rate:g} lines a second; connection closed"
                    self._event("rejected", why, peer)
                    reply({"ok": False, "error": why})
                    return
                if not authed:
                    if self._token_ok(line):
                        authed = True
                        if not reply({"ok": True, "authenticated": True}):
                            return
                        continue
                    self._event("refused", "the first line is not the server's token", peer)
                    reply({"ok": False, "error": 'expected {"token": "..."} first: connection closed'})
                    return
                event, answer, keep_open = handle_line(line, self._robot)
                self._event(event.kind, event.error, peer, event.pose)
                if not reply(answer) or not keep_open:
                    return

    def _token_ok(self, line: bytes) -> bool:
        try:
            obj = decode_line(line)
        except ValueError:
            return False
        given = obj.get("token") if set(obj) == {"token"} else None
        return isinstance(given, str) and hmac.compare_digest(given.encode(), self.token.encode())

    def close(self) -> None:
        """Stop accepting, close the socket, join the threads, remove the socket / token files."""
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        self._accept_thread.join(timeout=2.0)
        for t in self._threads:
            t.join(timeout=2.0)
        if self.path is not None:
            try:
                self.path.unlink()
            except OSError:
                pass
        if self._private_dir is not None:
            shutil.rmtree(self._private_dir, ignore_errors=True)


def _connect(address: str | Path | int, timeout: float) -> socket.socket:
    """A client socket: an int is a loopback TCP port, "host:port" a TCP address, else a Unix socket path."""
    if isinstance(address, int):
        return socket.create_connection(("127.0.0.1", address), timeout=timeout)
    text = str(address)
    if not isinstance(address, Path) and ":" in text and not os.path.exists(text):
        host, _, port = text.rpartition(":")
        return socket.create_connection((host.strip("[]"), int(port)), timeout=timeout)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(text)
    except OSError:
        s.close()
        raise
    return s


def send_lines(address: str | Path | int, lines: list[bytes], token: str | None = None,
               timeout: float = 5.0) -> list[dict]:
    """Client helper: send raw lines (the token line first when given) and return every reply until the
    server has answered each line or closed the connection."""
    with _connect(address, timeout) as s:
        data = ((json.dumps({"token": token}) + "\n").encode() if token is not None else b"") + b"".join(lines)
        want = (token is not None) + sum(1 for line in lines if line.strip(b"\n").strip())
        try:
            s.sendall(data)
        except OSError:
            pass                      # the server closed early: its replies are still readable
        buf = b""
        while buf.count(b"\n") < want:
            try:
                chunk = s.recv(65536)
            except (socket.timeout, OSError):
                break
            if not chunk:
                break
            buf += chunk
    replies = [json.loads(x) for x in buf.decode().splitlines() if x.strip()]
    return replies[1:] if token is not None and replies and replies[0].get("authenticated") else replies


def send_pose(address: str | Path | int, message: dict, token: str | None = None, timeout: float = 5.0) -> dict:
    """Client helper: send one JSON message to a running loop's P_ext socket and return its reply."""
    replies = send_lines(address, [(json.dumps(message) + "\n").encode()], token, timeout)
    if not replies:
        raise ConnectionError(f"P_ext socket {address}: closed without a reply")
    return replies[-1]
