"""Rendered perception scenes: MuJoCo's C ``mj_multiRay`` is the renderer and the ground truth.

A small MJCF scene (table, a red target plate on a mocap body, distractors of other colours, a thin
mocap occluder pole) seen by a camera 0.62 m above the table, pitched 10 degrees. Colour is rendered
at 320x240 (geom id -> geom_rgba, Lambert-shaded by the ray's surface normal, light noise), depth at
160x120 through the depth pixels' rays; the two are registered by scale 2 and offset 0.5 colour px
(the colour pixel centres 2u, 2u+1 of a depth pixel u average to 2u + 0.5). Ground truth: the
target's top-face centre projected by the camera pose MuJoCo reports, and the projected long axis.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from ariojax.params import CameraParams, camera_params

TILT = math.radians(10.0)
HALF = (0.06, 0.03, 0.005)        # target plate half sizes, m
TABLE_TOP = 0.0

SCENE_XML = f"""
<mujoco>
  <asset><material name="m" rgba="1 1 1 1"/></asset>
  <worldbody>
    <camera name="cam" pos="0 -0.1 0.62" xyaxes="1 0 0 0 {math.cos(TILT):.9f} {math.sin(TILT):.9f}"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="1 1 0.02" rgba="0.55 0.55 0.52 1"/>
    <geom name="green" type="box" pos="0.26 0.16 0.02" size="0.04 0.03 0.02" rgba="0.1 0.8 0.2 1"/>
    <geom name="blue" type="box" pos="-0.27 -0.12 0.02" size="0.05 0.03 0.02" rgba="0.1 0.2 0.9 1"/>
    <geom name="yellow" type="sphere" pos="0.22 -0.17 0.03" size="0.03" rgba="0.9 0.85 0.1 1"/>
    <geom name="orange" type="box" pos="-0.05 0.115 0.01" size="0.035 0.02 0.01" rgba="1 0.5 0.05 1"/>
    <geom name="magenta" type="box" pos="0.12 0.13 0.01" size="0.03 0.03 0.01" rgba="0.85 0.1 0.75 1"/>
    <body name="target" mocap="true" pos="0 0 {TABLE_TOP + HALF[2]}">
      <geom name="target" type="box" size="{HALF[0]} {HALF[1]} {HALF[2]}" rgba="0.85 0.08 0.06 1"/>
    </body>
    <body name="pole" mocap="true" pos="0.02 0 0.30">
      <geom name="pole" type="capsule" fromto="0 -0.5 0 0 0.5 0" size="0.004" rgba="0.35 0.35 0.38 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class Frame:
    """One rendered frame and its ground truth (uv, phi in depth pixels / rad, corners (4, 2))."""

    bgr: np.ndarray
    rgb: np.ndarray
    rgb_depth_res: np.ndarray
    depth: np.ndarray
    uv: np.ndarray
    phi: float
    corners: np.ndarray
    p_target: np.ndarray      # top-face centre in the world, m
    z_target: float           # its depth (camera z), m
    seg: np.ndarray           # (H, W) bool: depth rays that hit the target (MuJoCo's segmentation)
    occluded: bool


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def axis_quat(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).ravel())
    return q


class Scene:
    """The MuJoCo model, data and the test cameras (depth 160x120, colour 320x240)."""

    def __init__(self, width: int = 160, height: int = 120):
        self.model = mujoco.MjModel.from_xml_string(SCENE_XML)
        self.data = mujoco.MjData(self.model)
        self.camera = camera_params(width, height, color_scale=2.0, color_offset_u=0.5,
                                    color_offset_v=0.5)
        self.target_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "target")
        self.pole_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "pole")
        self.cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "cam")
        self.rng = np.random.default_rng(0)

    # -- camera
    def optical(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position and optical-frame rotation (x right, y down, z forward) -> world."""
        pos = self.data.cam_xpos[self.cam_id].copy()
        r = self.data.cam_xmat[self.cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        return pos, r

    def project(self, p_world: np.ndarray, cam: CameraParams) -> np.ndarray:
        pos, r = self.optical()
        p = (np.atleast_2d(p_world) - pos) @ r
        return np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.cx, cam.fy * p[:, 1] / p[:, 2] + cam.cy], 1)

    def color_camera(self) -> CameraParams:
        c, s = self.camera, float(self.camera.color_scale)
        return dataclasses.replace(c, width=int(c.width * s), height=int(c.height * s),
                                   fx=c.fx * s, fy=c.fy * s, cx=c.cx * s + c.color_offset_u,
                                   cy=c.cy * s + c.color_offset_v)

    # -- rendering
    def cast(self, cam: CameraParams):
        """(geom id (H, W), depth z (H, W), world normals (H, W, 3)) through the camera's pixel centres."""
        pos, r = self.optical()
        v, u = np.meshgrid(np.arange(cam.height), np.arange(cam.width), indexing="ij")
        rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(u.shape)], -1)
        vec = (rays.reshape(-1, 3) @ r.T).ravel()
        n = u.size
        gid, dist, nrm = np.zeros(n, np.int32), np.zeros(n), np.zeros(3 * n)
        mujoco.mj_multiRay(self.model, self.data, pos, vec, None, 1, -1, gid, dist, nrm, n, 10.0)
        dist = np.where(gid >= 0, dist, 0.0)
        return gid.reshape(u.shape), dist.reshape(u.shape), nrm.reshape(u.shape + (3,))

    def shade(self, gid, nrm, noise: float):
        light = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
        rgba = np.where(gid[..., None] >= 0, self.model.geom_rgba[np.maximum(gid, 0)], 0.0)
        lam = 0.45 + 0.55 * np.abs(nrm @ light)
        rgb = rgba[..., :3] * lam[..., None] * 255.0
        rgb = rgb + self.rng.normal(0.0, noise, rgb.shape) * (gid[..., None] >= 0)
        return np.clip(np.round(rgb), 0, 255).astype(np.uint8)

    def render(self, pos, quat, pole_x: float | None = None, noise: float = 2.0) -> Frame:
        """Place the target (mocap pos, quat) and the pole (x, or None: out of the way); render."""
        self.data.mocap_pos[0] = pos
        self.data.mocap_quat[0] = quat
        self.data.mocap_pos[1] = [5.0 if pole_x is None else pole_x, 0.0, 0.30]
        mujoco.mj_forward(self.model, self.data)
        gid_c, _, nrm_c = self.cast(self.color_camera())
        gid_d, depth, nrm_d = self.cast(self.camera)
        rgb = self.shade(gid_c, nrm_c, noise)
        rgb_d = self.shade(gid_d, nrm_d, noise)
        xpos = self.data.geom_xpos[self.target_id].copy()
        xmat = self.data.geom_xmat[self.target_id].reshape(3, 3)
        top = xpos + HALF[2] * xmat[:, 2]
        ends = self.project(np.stack([top - HALF[0] * xmat[:, 0], top + HALF[0] * xmat[:, 0]]), self.camera)
        phi = math.atan2(ends[1, 1] - ends[0, 1], ends[1, 0] - ends[0, 0])
        phi = math.pi / 2 - (math.pi / 2 - phi) % math.pi
        sx, sy = np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1])
        corners = top + (sx[:, None] * HALF[0] * xmat[:, 0] + sy[:, None] * HALF[1] * xmat[:, 1])
        occluded = bool(np.any(gid_c == self.pole_id) and pole_x is not None and
                        _pole_over_target(gid_c, self.pole_id, self.project(corners, self.color_camera())))
        return Frame(bgr=np.ascontiguousarray(rgb[..., ::-1]), rgb=rgb, rgb_depth_res=rgb_d,
                     depth=depth.astype(np.float32), uv=self.project(top, self.camera)[0], phi=phi,
                     corners=self.project(corners, self.camera), p_target=top,
                     z_target=float((top - self.optical()[0]) @ self.optical()[1][:, 2]),
                     seg=gid_d == self.target_id, occluded=occluded)


def _pole_over_target(gid_c, pole_id, corners_c) -> bool:
    """Whether some pole pixel lies inside the target's projected top face (colour pixels)."""
    import cv2

    region = np.zeros(gid_c.shape, np.uint8)
    cv2.fillPoly(region, [np.round(corners_c).astype(np.int32)], 1)
    return bool(np.any((gid_c == pole_id) & (region > 0)))


def moving_sequence(scene: Scene, n: int = 24) -> list[Frame]:
    """The target slides across the table and turns by 120 degrees; it passes under the pole."""
    frames = []
    for t in np.linspace(0.0, 1.0, n):
        x = -0.16 + 0.32 * t
        y = 0.035 * math.sin(2 * math.pi * t) - 0.01
        yaw = math.radians(-35.0 + 120.0 * t)
        frames.append(scene.render([x, y, TABLE_TOP + HALF[2]], yaw_quat(yaw), pole_x=0.02))
    return frames


def facing_quat(scene: Scene, theta: float) -> np.ndarray:
    """Orientation of a plate facing the camera, then turned by theta about the optical y axis."""
    _, r = scene.optical()
    r_face = np.stack([r[:, 0], -r[:, 1], -r[:, 2]], 1)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, axis_quat(r[:, 1], theta))
    return mat_to_quat(rot.reshape(3, 3) @ r_face)


def tilted_frame(scene: Scene, theta: float) -> Frame:
    """The target floating 0.45 m in front of the camera, tilted by theta about the optical y axis."""
    mujoco.mj_forward(scene.model, scene.data)
    pos, r = scene.optical()
    return scene.render(pos + 0.45 * r[:, 2] + 0.03 * r[:, 0], facing_quat(scene, theta))


def leave_sequence(scene: Scene) -> list[Frame]:
    """The target drives out of the view to the right and comes back."""
    xs = np.concatenate([np.linspace(0.0, 0.75, 7), np.full(2, 0.75), np.linspace(0.75, 0.05, 8)])
    return [scene.render([x, 0.0, TABLE_TOP + HALF[2]], yaw_quat(math.radians(20.0 + 40 * x)))
            for x in xs]
