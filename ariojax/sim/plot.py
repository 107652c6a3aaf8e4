"""Host: the episode figure (trajectory.png), in the spirit of the paper's Figs. 10, 12, 14 and 16.

Panels: (a) 3-D paths of the gripper centre E and the target with the potential vector V_p drawn
at the recorded ticks, (b) the side view (x-z) with the same vectors, (c) the components of V_p
(translation) over time, (d) the planner's mode and the closest obstacle distance d_min over time.
Coordinates: the robot's start frame (world axes, origin at the base's start position; B0's axes
are the world's), metres.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from ariojax.planner.types import NO_OBSTACLE_DIST, Mode


def _np(traj) -> dict:
    return {k: np.asarray(jax.device_get(v)) for k, v in vars(traj).items()}


def plot_trajectory(traj, out_png: str | Path, title: str = "", arrow_scale: float = 0.4) -> Path:
    """Write the figure to ``out_png`` (module docstring); returns the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = _np(traj)
    origin = np.array([tr["base"][0, 0], tr["base"][0, 1], 0.0])
    e = tr["p_grip"] - origin
    tg = tr["p_target"] - origin
    vp = tr["v_p"][:, :3] * arrow_scale
    t = tr["t"]
    fig = plt.figure(figsize=(12, 9))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    ax.plot(e[:, 0], e[:, 1], e[:, 2], "b-", label="gripper E")
    ax.plot(tg[:, 0], tg[:, 1], tg[:, 2], "r-", label="target")
    ax.quiver(e[:, 0], e[:, 1], e[:, 2], vp[:, 0], vp[:, 1], vp[:, 2], color="g", linewidth=0.8,
              label=f"V_p (x{arrow_scale} s)")
    ax.scatter(*e[0], color="b", marker="o")
    ax.scatter(*tg[0], color="r", marker="o")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("(a) paths and potential vectors")
    ax.legend(loc="upper left", fontsize=8)

    ax = fig.add_subplot(2, 2, 2)
    ax.plot(e[:, 0], e[:, 2], "b-", label="gripper E")
    ax.plot(tg[:, 0], tg[:, 2], "r-", label="target")
    ax.quiver(e[:, 0], e[:, 2], vp[:, 0], vp[:, 2], color="g", angles="xy", scale_units="xy", scale=1.0,
              width=0.003)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("(b) side view")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 2, 3)
    for i, (name, c) in enumerate(zip("xyz", "rgb")):
        ax.plot(t, tr["v_p"][:, i], c + "-", label=f"V_p {name}")
    ax.plot(t, np.linalg.norm(tr["v_rep"], axis=1), "k--", label="|V_repf|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m/s")
    ax.set_title("(c) potential vector (translation)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(2, 2, 4)
    ax.step(t, tr["mode"], where="post", color="k", label="mode")
    ax.set_yticks([m.value for m in Mode])
    ax.set_yticklabels([m.name for m in Mode], fontsize=7)
    ax.set_xlabel("t (s)")
    ax.set_title("(d) mode and closest obstacle distance")
    ax2 = ax.twinx()
    dmin = np.where(tr["d_min"] < NO_OBSTACLE_DIST, tr["d_min"], np.nan)
    ax2.plot(t, dmin, "m.-", label="d_min (m)")
    ax2.set_ylabel("d_min (m)")
    ax2.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
