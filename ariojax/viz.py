"""Foxglove messages of a planner session, written and served through the Foxglove SDK (``foxglove-sdk``).

The robot loop (``ariojax.hw.log``, ``ariojax robot``) and the simulator's episodes (``ariojax.sim.episode``,
``ariojax run``) publish the same channels, on the SDK's typed channels (Protobuf encoding, the
``foxglove.*`` schemas) and, for the project's own records, JSON channels with a JSON schema. One
:class:`SessionChannels` holds them in one ``foxglove.Context``; an MCAP writer (``foxglove.open_mcap``)
and a :class:`LiveServer` (``foxglove.start_server``, Foxglove's WebSocket protocol) attached to that
context receive every message logged on it.

Frames (``FrameTransforms`` on ``/tf``): ``world`` (odometry / simulator world) -> ``B0`` (the base
centre on the floor, world axes: the planner's frame) -> ``base`` (turned by the base yaw) ->
``shoulder_yaw`` -> ... -> ``wrist_roll`` (the arm's bodies, ``ariojax.kinematics``' chain) ->
``gripper`` (the control point E) and ``wrist_cam`` (the camera's optical frame: x right, y down,
z forward; the images' frame).

=============================  ==========================  ==============================================
topic                          schema                      content
=============================  ==========================  ==============================================
``/camera/depth``              foxglove.RawImage           depth, 32FC1 metres (0 = invalid), bit-exact
``/camera/color``              foxglove.RawImage           colour (bgr8 on the robot, rgb8 in MJX)
``/perception/target_mask``    foxglove.RawImage           the perceived target's pixels, mono8 0 / 255
``/camera/calibration``        foxglove.CameraCalibration  depth intrinsics (frame ``wrist_cam``)
``/camera/color/calibration``  foxglove.CameraCalibration  colour intrinsics (registered to depth)
``/tf``                        foxglove.FrameTransforms    the frame tree above
``/target/pose``               foxglove.PoseInFrame        the target: perceived (camera frame) on the
                                                           robot, the simulator's body in MJX episodes
``/planner/markers``           foxglove.SceneUpdate        ellipsoid C around E (camera frame, semi-axes
                                                           c_ax, c_ay, c_az); arrows V_att, V_rep, V_p
                                                           at E (B0; length = speed x ARROW_SECONDS)
``/sim/scene``                 foxglove.SceneUpdate        table, target and active obstacles (simulator)
``/planner/log``               foxglove.Log                planner mode and escape action, on each change
=============================  ==========================  ==============================================
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any, Mapping, Sequence

import numpy as np

FRAME_WORLD = "world"
FRAME_B0 = "B0"
FRAME_CAMERA = "wrist_cam"
FRAME_GRIPPER = "gripper"
LINK_FRAMES = ("base", "shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll")

TOPIC_DEPTH = "/camera/depth"
TOPIC_COLOR = "/camera/color"
TOPIC_MASK = "/perception/target_mask"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_COLOR_CALIBRATION = "/camera/color/calibration"
TOPIC_TF = "/tf"
TOPIC_TARGET = "/target/pose"
TOPIC_MARKERS = "/planner/markers"
TOPIC_SCENE = "/sim/scene"
TOPIC_PLANNER_LOG = "/planner/log"

ARROW_SECONDS = 1.0   # an arrow's length is its velocity times this (m per m/s)
ARROW_COLORS = {"V_att": (0.1, 0.8, 0.2, 1.0), "V_rep": (0.9, 0.2, 0.1, 1.0), "V_p": (0.2, 0.4, 1.0, 1.0)}
ELLIPSOID_COLOR = (0.3, 0.6, 1.0, 0.25)

_ENCODINGS = {"32FC1": (np.dtype("<f4"), 1), "bgr8": (np.dtype(np.uint8), 3), "rgb8": (np.dtype(np.uint8), 3),
              "mono8": (np.dtype(np.uint8), 1)}


def _fm():
    from foxglove import messages
    return messages


def _typed_channels() -> dict[str, Any]:
    """topic -> the SDK's typed channel class."""
    from foxglove import channels as fc
    return {TOPIC_DEPTH: fc.RawImageChannel, TOPIC_COLOR: fc.RawImageChannel, TOPIC_MASK: fc.RawImageChannel,
            TOPIC_CALIBRATION: fc.CameraCalibrationChannel, TOPIC_COLOR_CALIBRATION: fc.CameraCalibrationChannel,
            TOPIC_TF: fc.FrameTransformsChannel, TOPIC_TARGET: fc.PoseInFrameChannel,
            TOPIC_MARKERS: fc.SceneUpdateChannel, TOPIC_SCENE: fc.SceneUpdateChannel,
            TOPIC_PLANNER_LOG: fc.LogChannel}


FOXGLOVE_TOPICS = (TOPIC_DEPTH, TOPIC_COLOR, TOPIC_MASK, TOPIC_CALIBRATION, TOPIC_COLOR_CALIBRATION, TOPIC_TF,
                   TOPIC_TARGET, TOPIC_MARKERS, TOPIC_SCENE, TOPIC_PLANNER_LOG)


# ----------------------------------------------------------------------------- JSON

def _jsonable(x: Any, path: str, bad: list[str]) -> Any:
    """Plain-JSON copy of ``x``: arrays -> lists, numpy scalars -> Python, non-finite -> None."""
    if isinstance(x, dict):
        return {k: _jsonable(v, f"{path}.{k}" if path else k, bad) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v, f"{path}[{i}]", bad) for i, v in enumerate(x)]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist(), path, bad)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        if not math.isfinite(f):
            bad.append(path)
            return None
        return f
    return x


def encode_json(payload: dict) -> bytes:
    """Strict-JSON bytes of a payload; non-finite numbers become null and are listed in ``nonfinite``."""
    bad: list[str] = []
    clean = _jsonable(payload, "", bad)
    if bad:
        clean["nonfinite"] = sorted(set(clean.get("nonfinite", [])) | set(bad))
    return json.dumps(clean, allow_nan=False, separators=(",", ":")).encode()


def time_ns(t: float) -> int:
    """Session time in s -> log time in ns (clamped at 0)."""
    return max(0, int(round(float(t) * 1e9)))


def stamp(t: float):
    """foxglove Timestamp of a session time in s."""
    ns = time_ns(t)
    return _fm().Timestamp(sec=ns // 10**9, nsec=ns % 10**9)


# ----------------------------------------------------------------------------- channels

class SessionChannels:
    """Every channel of a session in one ``foxglove.Context``: the typed ones (:data:`FOXGLOVE_TOPICS`) and
    one JSON channel per entry of ``json_schemas`` (topic -> JSON schema with a ``title``).

    :meth:`log` takes a dict (JSON topics; written as strict JSON by :func:`encode_json`) or a foxglove
    message (typed topics) and logs it at session time ``t``; an unknown topic raises ValueError."""

    def __init__(self, json_schemas: Mapping[str, dict], context=None):
        import foxglove
        self.context = foxglove.Context() if context is None else context
        self.json_topics = tuple(json_schemas)
        self._channels: dict[str, Any] = {}
        for topic, schema in json_schemas.items():
            self._channels[topic] = foxglove.Channel(topic, schema=dict(schema), message_encoding="json",
                                                     context=self.context)
        for topic, cls in _typed_channels().items():
            self._channels[topic] = cls(topic, context=self.context)

    @property
    def topics(self) -> tuple[str, ...]:
        return tuple(self._channels)

    def log(self, topic: str, t: float, payload) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            raise ValueError(f"topic {topic!r}: not a channel of this session (known: {', '.join(self._channels)})")
        data = encode_json(payload) if isinstance(payload, dict) else payload
        ch.log(data, log_time=time_ns(t))

    def subscribed(self) -> bool:
        """Whether every channel has a sink (an MCAP writer, a WebSocket client subscribed to it)."""
        return all(ch.has_sinks() for ch in self._channels.values())

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()


class LiveServer:
    """Foxglove's WebSocket server (``foxglove.start_server``) serving a :class:`SessionChannels` while a
    session runs: open Foxglove, "Open connection", ``ws://HOST:PORT`` (:attr:`url`). ``host`` defaults
    to loopback; ``port`` 0 picks a free one (:attr:`port`). A port that cannot be bound raises OSError
    naming it."""

    def __init__(self, json_schemas: Mapping[str, dict], host: str = "127.0.0.1", port: int = 8765,
                 name: str = "ariojax"):
        import foxglove
        self.channels = SessionChannels(json_schemas)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port), context=self.channels.context)
        except Exception as e:  # noqa: BLE001 - the SDK raises its own error type for a port in use
            self.channels.close()
            raise OSError(f"--live: cannot serve on {host}:{port} ({e})") from None
        self.host = host

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def close(self) -> None:
        self.server.stop()
        self.channels.close()


# ----------------------------------------------------------------------------- geometry

def quat_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (3, 3)."""
    import mujoco
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, np.float64).reshape(9))
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])


def _quat(x, y, z, w):
    return _fm().Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _vec(v) -> Any:
    v = np.asarray(v, np.float64).reshape(3)
    return _fm().Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _pose(p, r=None):
    fm = _fm()
    q = (0.0, 0.0, 0.0, 1.0) if r is None else quat_xyzw(r)
    return fm.Pose(position=_vec(p), orientation=_quat(*q))


def _color(rgba):
    return _fm().Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _x_to(v: np.ndarray) -> np.ndarray:
    """A rotation taking +x onto the direction of v (identity for v = 0)."""
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return np.eye(3)
    d = v / n
    axis = np.cross([1.0, 0.0, 0.0], d)
    s, c = float(np.linalg.norm(axis)), float(d[0])
    if s < 1e-12:
        return np.eye(3) if c > 0 else _rot_z(math.pi)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * (kx @ kx)


@functools.lru_cache(maxsize=None)
def _link_fn(batched: bool):
    import jax
    import jax.numpy as jnp

    from ariojax.jmath import quat_to_mat, so3_exp

    def frames(q, robot):
        """Each body's pose in B0 after its joint, then E and the camera: positions (8, 3), rotations (8, 3, 3)."""
        p, rot = jnp.zeros(3, q.dtype), jnp.eye(3, dtype=q.dtype)
        ps, rs = [], []
        for i in range(robot.body_pos.shape[0]):
            p = p + rot @ robot.body_pos[i]
            rot = rot @ quat_to_mat(robot.body_quat[i]) @ so3_exp(robot.joint_axis[i] * q[i])
            ps.append(p)
            rs.append(rot)
        ps += [p + rot @ robot.grip_pos, p + rot @ robot.cam_pos]
        rs += [rot @ quat_to_mat(robot.grip_quat), rot @ quat_to_mat(robot.cam_quat)]
        return jnp.stack(ps), jnp.stack(rs)

    return jax.jit(jax.vmap(frames, in_axes=(0, None)) if batched else frames)


def link_frames(q, robot) -> tuple[np.ndarray, np.ndarray]:
    """The arm's body frames, E and the camera in B0 for joints q (6,) or (T, 6), through the planner's
    kinematic chain (``ariojax.kinematics``): positions (..., 8, 3), rotations (..., 8, 3, 3), in the order
    LINK_FRAMES, gripper, wrist_cam. Jitted once a process."""
    q = np.asarray(q, np.float32)
    p, r = _link_fn(q.ndim == 2)(q, robot)
    return np.asarray(p, np.float64), np.asarray(r, np.float64)


def frame_transforms(t: float, base_xy, q, robot, frames=None):
    """FrameTransforms of the tree in the module docstring at time t: B0 at ``base_xy`` in the world,
    the chain at joints q (``frames``: a precomputed :func:`link_frames` result)."""
    fm = _fm()
    ts = stamp(t)
    p, r = link_frames(q, robot) if frames is None else frames
    xy = np.asarray(base_xy, np.float64).reshape(-1)
    out = [fm.FrameTransform(timestamp=ts, parent_frame_id=FRAME_WORLD, child_frame_id=FRAME_B0,
                             translation=_vec([xy[0], xy[1], 0.0]), rotation=_quat(0, 0, 0, 1))]
    names = LINK_FRAMES + (FRAME_GRIPPER, FRAME_CAMERA)
    parent, p_par, r_par = FRAME_B0, np.zeros(3), np.eye(3)
    for i, name in enumerate(names):
        rel_p, rel_r = r_par.T @ (p[i] - p_par), r_par.T @ r[i]
        out.append(fm.FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=name,
                                     translation=_vec(rel_p), rotation=_quat(*quat_xyzw(rel_r))))
        if i < len(LINK_FRAMES):   # each body hangs off the one before; gripper and camera off the last
            parent, p_par, r_par = name, p[i], r[i]
    return fm.FrameTransforms(transforms=out)


# ----------------------------------------------------------------------------- messages

def raw_image(image: np.ndarray, encoding: str, t: float, frame_id: str = FRAME_CAMERA):
    """foxglove RawImage of an (H, W) or (H, W, C) array (``encoding`` 32FC1, bgr8, rgb8 or mono8; bit-exact)."""
    if encoding not in _ENCODINGS:
        raise ValueError(f"raw_image: encoding {encoding!r} (known: {', '.join(_ENCODINGS)})")
    dtype, channels = _ENCODINGS[encoding]
    a = np.ascontiguousarray(image, dtype=dtype)
    h, w = a.shape[:2]
    if a.size != h * w * channels or (channels == 1 and a.ndim != 2):
        raise ValueError(f"raw_image: {encoding} expects {channels} channel(s), got shape {a.shape}")
    return _fm().RawImage(timestamp=stamp(t), frame_id=frame_id, width=int(w), height=int(h), encoding=encoding,
                          step=int(w * channels * dtype.itemsize), data=a.tobytes())


def decode_image(msg) -> np.ndarray:
    """A RawImage (decoded Protobuf message, or a JSON dict with base64 ``data``) -> array (H, W) or (H, W, 3)."""
    import base64
    if isinstance(msg, dict):
        enc, w, h, data = msg["encoding"], msg["width"], msg["height"], base64.b64decode(msg["data"])
    else:
        enc, w, h, data = msg.encoding, msg.width, msg.height, bytes(msg.data)
    dtype, channels = _ENCODINGS[enc]
    a = np.frombuffer(data, dtype=dtype)
    shape = (h, w) if channels == 1 else (h, w, channels)
    return a.reshape(shape).astype(dtype.newbyteorder("="), copy=True)


def calibration(camera, t: float, color: bool = False, frame_id: str = FRAME_CAMERA):
    """CameraCalibration of the depth camera (or, ``color``, of the colour image registered to it:
    colour px = depth px x color_scale + color_offset)."""
    s = float(camera.color_scale) if color else 1.0
    fx, fy = float(camera.fx) * s, float(camera.fy) * s
    cx = float(camera.cx) * s + (float(camera.color_offset_u) if color else 0.0)
    cy = float(camera.cy) * s + (float(camera.color_offset_v) if color else 0.0)
    w = int(round(camera.width * s)) if color else int(camera.width)
    h = int(round(camera.height * s)) if color else int(camera.height)
    return _fm().CameraCalibration(timestamp=stamp(t), frame_id=frame_id, width=w, height=h,
                                   distortion_model="plumb_bob", D=[0.0] * 5,
                                   K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                                   R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                                   P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def target_in_camera(target: Mapping[str, Any], camera) -> tuple[np.ndarray, np.ndarray] | None:
    """The perceived target (a TargetObs dict: found, uv, d, phi) as (position, rotation) in the camera
    frame: the pixel uv back-projected at depth d, turned by phi about the optical axis; None when not found."""
    if not target or not target.get("found"):
        return None
    u, v = (float(x) for x in np.asarray(target["uv"], np.float64))
    d, phi = float(target["d"]), float(target["phi"])
    if not all(math.isfinite(x) for x in (u, v, d, phi)):
        return None
    p = np.array([(u - float(camera.cx)) / float(camera.fx) * d, (v - float(camera.cy)) / float(camera.fy) * d, d])
    return p, _rot_z(phi)


def pose_in_frame(t: float, frame_id: str, p, r=None):
    """PoseInFrame at time t."""
    return _fm().PoseInFrame(timestamp=stamp(t), frame_id=frame_id, pose=_pose(p, r))


def planner_markers(t: float, params, e_cam, p_grip, v_att, v_rep, v_p):
    """SceneUpdate: ellipsoid C (semi-axes c_ax, c_ay, c_az along the camera axes, centred at E = ``e_cam``
    in the camera frame) and arrows of V_att, V_rep and V_p (translation parts, B0) at E = ``p_grip``."""
    fm = _fm()
    ts = stamp(t)
    size = [2.0 * float(np.asarray(getattr(params, n))) for n in ("c_ax", "c_ay", "c_az")]
    ents = [fm.SceneEntity(timestamp=ts, frame_id=FRAME_CAMERA, id="ellipsoid_C", spheres=[
        fm.SpherePrimitive(pose=_pose(e_cam), size=_vec(size), color=_color(ELLIPSOID_COLOR))])]
    for name, v in (("V_att", v_att), ("V_rep", v_rep), ("V_p", v_p)):
        v = np.nan_to_num(np.asarray(v, np.float64).reshape(-1)[:3])
        n = float(np.linalg.norm(v)) * ARROW_SECONDS
        head = min(0.03, 0.4 * n)
        ents.append(fm.SceneEntity(timestamp=ts, frame_id=FRAME_B0, id=name, arrows=[fm.ArrowPrimitive(
            pose=_pose(p_grip, _x_to(v)), shaft_length=max(n - head, 0.0), shaft_diameter=0.006 if n else 0.0,
            head_length=head, head_diameter=0.018 if n else 0.0, color=_color(ARROW_COLORS[name]))]))
    return fm.SceneUpdate(entities=ents)


@dataclasses.dataclass(frozen=True)
class SceneObject:
    """A simulated body: name, shape (box / capsule / sphere, MuJoCo size convention), world pose, rgba."""

    name: str
    shape: str
    size: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    rgba: np.ndarray


def scene_objects(model, data, world) -> list[SceneObject]:
    """Table, target and active obstacles of a MuJoCo model/data pair (poses after ``mj_kinematics``);
    parked or invisible bodies (alpha 0) are left out."""
    names = ["table", "target"] + [f"obstacle_{i}" for i in range(len(world.scene_geoms) - 2)]
    out = []
    for name, g, shape in zip(names, world.scene_geoms, world.scene_shapes):
        rgba = np.asarray(model.geom_rgba[g], np.float64)
        if rgba[3] <= 0.0:
            continue
        out.append(SceneObject(name, shape, np.asarray(model.geom_size[g], np.float64).copy(),
                               np.asarray(data.geom_xpos[g], np.float64).copy(),
                               np.asarray(data.geom_xmat[g], np.float64).reshape(3, 3).copy(), rgba.copy()))
    return out


def scene_update(t: float, objects: Sequence[SceneObject]):
    """SceneUpdate of simulated bodies in the world frame (a capsule is drawn as its enclosing cylinder)."""
    fm = _fm()
    ts = stamp(t)
    ents = []
    for o in objects:
        pose, c = _pose(o.pos, o.rot), _color(o.rgba)
        kw: dict[str, list] = {}
        if o.shape == "box":
            kw["cubes"] = [fm.CubePrimitive(pose=pose, size=_vec(2.0 * o.size[:3]), color=c)]
        elif o.shape == "sphere":
            kw["spheres"] = [fm.SpherePrimitive(pose=pose, size=_vec([2.0 * o.size[0]] * 3), color=c)]
        elif o.shape == "capsule":
            r, half = float(o.size[0]), float(o.size[1])
            kw["cylinders"] = [fm.CylinderPrimitive(pose=pose, size=_vec([2 * r, 2 * r, 2 * (half + r)]),
                                                    bottom_scale=1.0, top_scale=1.0, color=c)]
        else:
            raise ValueError(f"scene object {o.name}: unknown shape {o.shape!r}")
        ents.append(fm.SceneEntity(timestamp=ts, frame_id=FRAME_WORLD, id=o.name, **kw))
    return fm.SceneUpdate(entities=ents)


def _enum_name(enum_cls, value: int) -> str:
    try:
        return enum_cls(int(value)).name
    except ValueError:
        return str(int(value))


def mode_log(t: float, mode: int, escape_action: int):
    """foxglove Log: the planner's mode and escape action."""
    from ariojax.planner.types import EscapeAction, Mode
    fm = _fm()
    text = f"mode {_enum_name(Mode, mode)}, escape action {_enum_name(EscapeAction, escape_action)}"
    return fm.Log(timestamp=stamp(t), level=fm.LogLevel.Info, message=text, name="planner", file="", line=0)


def mode_names(mode: int, escape_action: int) -> dict[str, str]:
    """{"mode_name", "escape_action_name"} of the ints (for the JSON records)."""
    from ariojax.planner.types import EscapeAction, Mode
    return {"mode_name": _enum_name(Mode, mode), "escape_action_name": _enum_name(EscapeAction, escape_action)}


# ----------------------------------------------------------------------------- reading back

class JsonDecoderFactory:
    """An ``mcap`` decoder factory for JSON messages (for ``make_reader(..., decoder_factories=...)``)."""

    def decoder_for(self, message_encoding: str, schema):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data)


def decoder_factories() -> list:
    """The decoders of every channel of a session file: JSON, and Protobuf (``mcap_protobuf``) for the
    foxglove schemas. Pass to ``mcap.reader.make_reader(f, decoder_factories=...)``."""
    from mcap_protobuf.decoder import DecoderFactory
    return [JsonDecoderFactory(), DecoderFactory()]


def as_dict(payload) -> Any:
    """A payload as plain data: dicts as they are; decoded Protobuf messages and SDK messages through
    ``google.protobuf.json_format.MessageToDict`` (field names as in the schema)."""
    from google.protobuf.json_format import MessageToDict
    if isinstance(payload, dict):
        return payload
    if hasattr(payload, "DESCRIPTOR"):
        return MessageToDict(payload, preserving_proto_field_name=True)
    schema = type(payload).get_schema()
    from mcap.records import Schema as McapSchema
    decode = decoder_factories()[1].decoder_for("protobuf", McapSchema(id=1, name=schema.name, encoding="protobuf",
                                                                      data=bytes(schema.data)))
    return MessageToDict(decode(payload.encode()), preserving_proto_field_name=True)


# ----------------------------------------------------------------------------- the Foxglove layout

LAYOUT_FILE = "docs/foxglove_layout.json"


def foxglove_layout():
    """The Foxglove layout of a session (``foxglove.layouts``; committed as docs/foxglove_layout.json):
    a 3D panel (the frame tree, the markers, the simulator's bodies and the target, from the camera's
    frame), the depth and colour images with their calibration, a plot of the command's mode, escape
    action and V_p, the planner log, and the raw cycle records."""
    import foxglove.layouts as fl

    topics_3d = {t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in (TOPIC_MARKERS, TOPIC_SCENE)}
    topics_3d[TOPIC_TARGET] = fl.BaseRendererPoseTopicSettings(visible=True)
    three_d = fl.ThreeDeePanel(title="3D: arm, C, V_att / V_rep / V_p, bodies", config=fl.ThreeDeeConfig(
        follow_tf=FRAME_B0, topics=topics_3d))
    depth = fl.ImagePanel(title="depth", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=TOPIC_DEPTH, calibration_topic=TOPIC_CALIBRATION)))
    color = fl.ImagePanel(title="colour", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=TOPIC_COLOR, calibration_topic=TOPIC_COLOR_CALIBRATION)))
    modes = fl.StateTransitionsPanel(title="mode and escape action", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/ariojax/cycle.command.mode", label="mode (robot)"),
        fl.StateTransitionsSeries(value="/ariojax/cycle.info.escape_action", label="escape action (robot)"),
        fl.StateTransitionsSeries(value="/ariojax/tick.mode", label="mode (MJX)"),
        fl.StateTransitionsSeries(value="/ariojax/tick.escape_action", label="escape action (MJX)")]))
    plot = fl.PlotPanel(title="V_p and commands", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/ariojax/cycle.info.v_p[0]", label="V_p x (robot)"),
        fl.PlotSeries(value="/ariojax/cycle.info.v_p[2]", label="V_p z (robot)"),
        fl.PlotSeries(value="/ariojax/exec.qdot[1]", label="shoulder yaw rate sent"),
        fl.PlotSeries(value="/ariojax/tick.v_p[0]", label="V_p x (MJX)"),
        fl.PlotSeries(value="/ariojax/tick.v_p[2]", label="V_p z (MJX)")]))
    log = fl.LogPanel(title="planner log", config=fl.LogConfig(topic_to_render=TOPIC_PLANNER_LOG))
    raw = fl.RawMessagesPanel(title="cycle record", config=fl.RawMessagesConfig(topic_path="/ariojax/cycle"))

    def split(direction, *items):
        return fl.SplitContainer(direction=direction, items=[fl.SplitItem(proportion=p, content=c) for p, c in items])
    return fl.Layout(content=split("row",
                                   (3, split("column", (3, three_d), (1, split("row", (1, modes), (1, plot))))),
                                   (2, split("column", (1, depth), (1, color), (1, split("row", (1, log), (1, raw)))))))


def layout_json() -> str:
    """The layout as the JSON Foxglove imports (Layouts -> Import), indented."""
    return json.dumps(json.loads(foxglove_layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":   # python -m ariojax.viz > docs/foxglove_layout.json
    import sys
    sys.stdout.write(layout_json())
