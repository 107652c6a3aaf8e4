"""Host: an episode video (GIF) of the wrist camera's measured depth and RGB, and an external view.

MuJoCo's OpenGL renderer needs an OpenGL context, which headless machines here lack; the external
view is therefore ray-cast on the host with MuJoCo C (``mj_multiRay`` with normals, all geom groups
so the robot is visible, simple headlight shading) on the scene's MuJoCo C model
(``scene.scene_mj_model``), replaying the recorded joint and mocap states of each recorded tick.
"""

from __future__ import annotations

from pathlib import Path

import jax
import mujoco
import numpy as np

from ariojax.sim.render import BACKGROUND_RGB

EXTERNAL_EYE = (0.35, -1.45, 1.45)     # m, world frame (robot start at the origin, looking along +x)
EXTERNAL_LOOK_AT = (0.55, 0.0, 0.75)
EXTERNAL_FOVY_DEG = 50.0


def look_at_rays(eye, target, width: int, height: int, fovy_deg: float) -> np.ndarray:
    """Unit ray directions (H*W, 3) of a pinhole camera at ``eye`` looking at ``target`` (z up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    f = (height / 2.0) / np.tan(np.radians(fovy_deg) / 2.0)
    v, u = np.mgrid[0:height, 0:width].astype(float)
    d = (fwd[None, None] + ((u - (width - 1) / 2) / f)[..., None] * right
         + ((v - (height - 1) / 2) / f)[..., None] * down)
    d = d.reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def geom_rgb(m: mujoco.MjModel) -> np.ndarray:
    """Per-geom colour (ngeom, 3) in [0, 1]: material colour if any, else geom_rgba."""
    mat = m.mat_rgba[np.maximum(m.geom_matid, 0), :3]
    return np.where((m.geom_matid >= 0)[:, None], mat, m.geom_rgba[:, :3])


def external_frames(m: mujoco.MjModel, qpos, mocap_pos, mocap_quat, width: int = 160, height: int = 120,
                    eye=EXTERNAL_EYE, target=EXTERNAL_LOOK_AT, fovy_deg: float = EXTERNAL_FOVY_DEG) -> np.ndarray:
    """Shaded external views (T, H, W, 3) uint8 of recorded states (T, nq), (T, nmocap, 3|4)."""
    d = mujoco.MjData(m)
    rays = look_at_rays(eye, target, width, height, fovy_deg)
    n = rays.shape[0]
    col = geom_rgb(m)
    frames = []
    gid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    nrm = np.zeros(3 * n)
    for q, mp, mq in zip(np.asarray(qpos), np.asarray(mocap_pos), np.asarray(mocap_quat)):
        d.qpos[:] = q
        d.mocap_pos[:] = mp
        d.mocap_quat[:] = mq
        mujoco.mj_kinematics(m, d)
        mujoco.mj_multiRay(m, d, np.asarray(eye, float), rays.reshape(-1), None, 1, -1, gid, dist, nrm, n, 50.0)
        hit = gid >= 0
        shade = 0.35 + 0.65 * np.abs(np.sum(nrm.reshape(-1, 3) * rays, axis=1))
        rgb = np.where(hit[:, None], col[np.maximum(gid, 0)] * shade[:, None] * 255.0,
                       np.asarray(BACKGROUND_RGB, float))
        frames.append(np.clip(np.round(rgb), 0, 255).astype(np.uint8).reshape(height, width, 3))
    return np.stack(frames)


def depth_to_rgb(depth, d_max: float = 1.0) -> np.ndarray:
    """Depth (..., H, W) m -> a grey-scale image (..., H, W, 3) uint8 (near = bright, 0 = black)."""
    depth = np.asarray(depth, float)
    g = np.where(depth > 0, 255.0 * (1.0 - 0.8 * np.clip(depth / d_max, 0.0, 1.0)), 0.0)
    return np.repeat(np.round(g).astype(np.uint8)[..., None], 3, axis=-1)


def _upscale(img: np.ndarray, height: int) -> np.ndarray:
    k = max(1, int(round(height / img.shape[0])))
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def compose(depth_rgb, rgb, external, height: int = 240) -> np.ndarray:
    """One video frame: [depth | RGB | external] side by side, upscaled (nearest) to ~``height``."""
    parts = [_upscale(depth_rgb, height), _upscale(rgb, height)]
    if external is not None:
        parts.append(_upscale(external, height))
    h = max(p.shape[0] for p in parts)
    parts = [np.pad(p, ((0, h - p.shape[0]), (0, 4), (0, 0))) for p in parts]
    return np.concatenate(parts, axis=1)


def write_gif(frames, path: str | Path, fps: float = 4.0) -> Path:
    """Write frames (T, H, W, 3) uint8 as an animated GIF."""
    from PIL import Image
    path = Path(path)
    imgs = [Image.fromarray(np.asarray(f)) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return path


def episode_video(traj, m_scene: mujoco.MjModel | None, path: str | Path, fps: float = 4.0,
                  d_max: float = 1.0) -> Path:
    """The episode GIF from a Trajectory recorded with ``record_frames`` (external view if a model)."""
    tr = {k: np.asarray(jax.device_get(v)) for k, v in vars(traj).items()}
    if tr["depth"].ndim != 3 or tr["depth"].shape[1] == 0:
        raise ValueError("the trajectory has no frames: run with RolloutConfig(record_frames=True)")
    ext = (external_frames(m_scene, tr["qpos"], tr["mocap_pos"], tr["mocap_quat"])
           if m_scene is not None else [None] * len(tr["t"]))
    frames = [compose(depth_to_rgb(dp, d_max), rgb, e) for dp, rgb, e in zip(tr["depth"], tr["rgb"], ext)]
    return write_gif(frames, path, fps)
