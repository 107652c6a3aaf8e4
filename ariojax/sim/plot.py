"""Host: the episode figure (trajectory.png), in the spirit of the paper's Figs. 10, 12, 14 and 16.

Panels: (a) 3-D paths of the gripper centre E and the target with the potential vector V_p drawn
at the recorded ticks (and the obstacles' centres), (b) the top view (x-y), (c) the side view (x-z)
and (d) the front view (y-z, seen from behind the robot) of the same paths with the scene's bodies
(``bodies``: table and active obstacles, outlined where they are at the start and, for a moving one,
also where it was when the gripper came closest to it, with its centre's path), (e) the components
of V_p (translation) over time, (f) the planner's mode and the closest obstacle distance d_min over
time, with the first robot-obstacle contact marked when given.
Coordinates: the robot's start frame (world axes, origin at the base's start position; B0's axes
are the world's), metres.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from ariojax.planner.types import NO_OBSTACLE_DIST, Mode

MODE_COLORS = {Mode.SEARCH: "#bbbbbb", Mode.APPROACH: "#8ecae6", Mode.ESCAPE: "#ffb703",
               Mode.GRASP_APPROACH: "#90be6d", Mode.GRASPED: "#2a9d8f"}


@dataclasses.dataclass(frozen=True)
class PlotBody:
    """A scene body to draw: label, MuJoCo shape and geom size (3,), its mocap index in the
    trajectory's mocap_pos / mocap_quat, face colour (rgba) and whether it is an obstacle (the
    others are drawn at their start pose only)."""

    label: str
    shape: str
    size: tuple
    mocap: int
    rgba: tuple
    obstacle: bool = True


def scene_bodies(world, scene) -> list[PlotBody]:
    """The table (if active), the target and the active obstacles of one scene (host or device
    arrays) for :func:`plot_trajectory`."""
    g = lambda x: np.asarray(jax.device_get(x))  # noqa: E731
    out = []
    if bool(g(scene.table.active)):
        out.append(PlotBody("table", "box", tuple(g(scene.table.size)), int(world.table_mocap),
                            tuple(g(scene.table.rgba)), obstacle=False))
    out.append(PlotBody("target", world.spec.target_shape, tuple(g(scene.target.size)), int(world.target_mocap),
                        tuple(g(scene.target.rgba)), obstacle=False))
    active = g(scene.obstacles.active)
    for i, shape in enumerate(world.spec.obstacle_shapes):
        if bool(active[i]):
            out.append(PlotBody(f"obstacle {i}", shape, tuple(g(scene.obstacles.size)[i]),
                                int(world.obstacle_mocap[i]), tuple(g(scene.obstacles.rgba)[i])))
    return out


def _quat_mat(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _surface_points(shape: str, size) -> np.ndarray:
    """Points (K, 3) whose convex hull is the shape (body frame; boxes exact, round shapes sampled)."""
    size = np.asarray(size, float)
    if shape == "box":
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
    r = size[0]
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    sphere = np.concatenate([ring, ring[:, [0, 2, 1]], ring[:, [2, 0, 1]]]) * r
    if shape == "capsule":
        return np.concatenate([sphere + [0, 0, size[1]], sphere - [0, 0, size[1]]])
    return sphere


def _hull(p: np.ndarray) -> np.ndarray:
    """Convex hull (M, 2) of 2-D points, counter-clockwise (monotone chain)."""
    p = np.unique(np.round(p, 6), axis=0)
    if len(p) < 3:
        return p
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])  # noqa: E731
    lower, upper = [], []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in p[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def outline(shape: str, size, pos, quat, axes: tuple[int, int]) -> np.ndarray:
    """The outline (M, 2) of a body at pos (3,), wxyz quat (4,) projected on world ``axes``."""
    pts = _surface_points(shape, size) @ _quat_mat(np.asarray(quat, float)).T + np.asarray(pos, float)
    return _hull(pts[:, list(axes)])


def _np(traj) -> dict:
    return {k: np.asarray(jax.device_get(v)) for k, v in vars(traj).items()}


def draw_bodies(ax, tr: dict, bodies: Sequence[PlotBody], origin, axes: tuple[int, int], e) -> None:
    """Outlines of ``bodies`` on a 2-D matplotlib panel of world ``axes`` (start pose; a moving
    obstacle also at its closest approach to E, and its centre's path). ``tr``: the trajectory's
    arrays by name (mocap_pos, mocap_quat); ``origin`` (3,) subtracted from positions; ``e`` (T, 3)
    the gripper centre's path, origin subtracted."""
    from matplotlib.patches import Polygon
    for b in bodies:
        pos = tr["mocap_pos"][:, b.mocap] - origin
        quat = tr["mocap_quat"][:, b.mocap]
        moving = b.obstacle and (np.ptp(pos, axis=0).max() > 1e-3 or np.ptp(quat, axis=0).max() > 1e-3)
        face = tuple(b.rgba[:3]) + ((0.15,) if b.label == "table" else (0.35,))
        edge = "k" if b.obstacle else "0.5"
        ks = [0]
        if moving:
            ks.append(int(np.argmin(np.linalg.norm(e - pos, axis=1))))
        for j, k in enumerate(ks):
            poly = outline(b.shape, b.size, pos[k], quat[k], axes)
            ax.add_patch(Polygon(poly, closed=True, facecolor=face, edgecolor=edge, linewidth=0.8,
                                 linestyle="-" if j == 0 else "--", zorder=1))
        if moving:
            ax.plot(pos[:, axes[0]], pos[:, axes[1]], ":", color=edge, linewidth=0.8, zorder=1)


def equal_limits(ax, pts: np.ndarray, margin: float) -> None:
    """Equal-aspect limits around 2-D points (N, 2) plus ``margin`` (m)."""
    c = 0.5 * (pts.min(0) + pts.max(0))
    h = 0.5 * np.ptp(pts, axis=0).max() + margin
    ax.set_xlim(c[0] - h, c[0] + h)
    ax.set_ylim(c[1] - h, c[1] + h)
    ax.set_aspect("equal", adjustable="box")


def plot_trajectory(traj, out_png: str | Path, title: str = "", arrow_scale: float = 0.4,
                    bodies: Sequence[PlotBody] = (), t_first_contact: float = -1.0, dpi: int = 110) -> Path:
    """Write the figure to ``out_png`` (module docstring); returns the path. ``bodies``:
    :func:`scene_bodies` (none: paths only); ``t_first_contact`` (s, < 0: none) is marked on (f)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    tr = _np(traj)
    origin = np.array([tr["base"][0, 0], tr["base"][0, 1], 0.0])
    e = tr["p_grip"] - origin
    tg = tr["p_target"] - origin
    vp = tr["v_p"][:, :3] * arrow_scale
    t = tr["t"]
    base = tr["base"][:, :2] - origin[:2]
    fig = plt.figure(figsize=(15, 9.5))
    gs = fig.add_gridspec(2, 3)
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    ax.plot(e[:, 0], e[:, 1], e[:, 2], "b-", label="gripper E")
    ax.plot(tg[:, 0], tg[:, 1], tg[:, 2], "r-", label="target")
    ax.quiver(e[:, 0], e[:, 1], e[:, 2], vp[:, 0], vp[:, 1], vp[:, 2], color="g", linewidth=0.8,
              label=f"V_p (x{arrow_scale} s)")
    for b in bodies:
        if b.obstacle:
            c = tr["mocap_pos"][:, b.mocap] - origin
            ax.plot(c[:, 0], c[:, 1], c[:, 2], "o-" if np.ptp(c, axis=0).max() > 1e-3 else "o",
                    color=b.rgba[:3], markersize=3, linewidth=0.8)
    ax.scatter(*e[0], color="b", marker="o")
    ax.scatter(*tg[0], color="r", marker="o")
    pts = np.concatenate([e, tg])
    c, h = 0.5 * (pts.min(0) + pts.max(0)), 0.5 * np.ptp(pts, axis=0).max() + 0.02
    ax.set_xlim(c[0] - h, c[0] + h)
    ax.set_ylim(c[1] - h, c[1] + h)
    ax.set_zlim(c[2] - h, c[2] + h)
    ax.set_box_aspect((1.0, 1.0, 1.0))   # equal scales: the paths' true shape
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("(a) paths and potential vectors")
    ax.legend(loc="upper left", fontsize=8)

    handles = []
    views = (((0, 1), "top", "(b) top view"), ((0, 2), "side", "(c) side view"),
             ((1, 2), "front", "(d) front view (along +x, y to the left)"))
    for cell, (axes, name, label) in zip((gs[0, 1], gs[0, 2], gs[1, 0]), views):
        ax = fig.add_subplot(cell)
        draw_bodies(ax, tr, bodies, origin, axes, e)
        if name == "top":
            ax.plot(base[:, 0], base[:, 1], "k--", linewidth=0.8, label="base")
        ax.plot(e[:, axes[0]], e[:, axes[1]], "b-", label="gripper E")
        ax.plot(tg[:, axes[0]], tg[:, axes[1]], "r-", linewidth=2, label="target")
        ax.plot(*e[0, list(axes)], "bo", markersize=4)
        ax.plot(*e[-1, list(axes)], "bs", markersize=4)
        ax.plot(*tg[0, list(axes)], "ro", markersize=4)
        ax.quiver(e[:, axes[0]], e[:, axes[1]], vp[:, axes[0]], vp[:, axes[1]], color="g", angles="xy",
                  scale_units="xy", scale=1.0, width=0.003)
        pts = np.concatenate([e[:, list(axes)], tg[:, list(axes)]])
        equal_limits(ax, pts, 0.15)
        if name == "front":
            ax.invert_xaxis()
        ax.set_xlabel(f"{'xyz'[axes[0]]} (m)")
        ax.set_ylabel(f"{'xyz'[axes[1]]} (m)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if name == "top":
            handles, _ = ax.get_legend_handles_labels()
    if any(b.obstacle for b in bodies):
        handles.append(Patch(facecolor=(0.5, 0.5, 0.5, 0.35), edgecolor="k", label="obstacle (start)"))
        if any(np.ptp(tr["mocap_pos"][:, b.mocap], axis=0).max() > 1e-3 for b in bodies if b.obstacle):
            handles.append(Patch(facecolor=(0.5, 0.5, 0.5, 0.35), edgecolor="k", linestyle="--",
                                 label="moving obstacle nearest E"))
    if any(b.label == "table" for b in bodies):
        handles.append(Patch(facecolor=(0.5, 0.5, 0.5, 0.15), edgecolor="0.5", label="table"))
    fig.axes[1].legend(handles=handles, fontsize=7, loc="best")

    ax = fig.add_subplot(gs[1, 1])
    for i, (name, c) in enumerate(zip("xyz", "rgb")):
        ax.plot(t, tr["v_p"][:, i], c + "-", label=f"V_p {name}")
    ax.plot(t, np.linalg.norm(tr["v_rep"], axis=1), "k--", label="|V_repf|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m/s")
    ax.set_title("(e) potential vector (translation)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(gs[1, 2])
    mode = tr["mode"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    for k in range(len(t)):
        ax.axvspan(t[k], t[k] + dt, color=MODE_COLORS.get(Mode(int(mode[k])), "w"), alpha=0.5, linewidth=0)
    ax.step(t, mode, where="post", color="k", label="mode")
    ax.set_yticks([m.value for m in Mode])
    ax.set_yticklabels([m.name for m in Mode], fontsize=7)
    ax.set_xlabel("t (s)")
    ax.set_title("(f) mode and closest obstacle distance")
    if t_first_contact >= 0:
        ax.axvline(t_first_contact, color="r", linewidth=1.5, label="first contact")
        ax.legend(loc="upper left", fontsize=8)
    ax2 = ax.twinx()
    dmin = np.where(tr["d_min"] < NO_OBSTACLE_DIST, tr["d_min"], np.nan)
    ax2.plot(t, dmin, "m.-", markersize=3, label="d_min (m)")
    ax2.set_ylabel("d_min (m)")
    ax2.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png
