"""Failure gallery: one PNG strip per failing episode of the scenario families (docs/figures/gallery/).

What it runs: for each entry FAMILY:SEED, exactly the episode of

    ariojax run scenarios/FAMILY.toml --seed SEED --out DIR

(``ariojax.sim.episode``: scene 0 of the family sampled with ``family_key(SEED)``, the family's
resolution and horizon, default PlannerParams, episode key ``PRNGKey(SEED)``, frames recorded),
with the rollout compiled once per family. An episode fails when it is not a clean success (no
grasp, or a contact with an obstacle or the table before the lift). Each failing episode gets a
strip ``gallery/FAMILY_seedSEED.png``: the external view and the wrist camera's measured depth at
key moments (the target first seen, the first escape, the first obstacle contact and the first
table touch, or else the smallest d_min, the end), the top and side views of the gripper's path
among the scene's bodies and the mode timeline; its title gives the reason (final mode, mode at
the first obstacle contact and the robot and scene geoms nearest each other then, the first table
touch, what went wrong). An entry that turns out to be a clean success (the planner or the
simulator changed since the search) is reported and gets no strip.

The default entries (``DEFAULT_ENTRIES``) are failing scenes found by such a search over seeds
(scene 0 of each seed, the scene ``ariojax run FAMILY.toml --seed S`` samples); ``--search FAMILY
--seeds A-B`` runs the search with this tool (one compile, then one episode per seed) and prints
the failing seeds; ``--strips N`` also draws the first N.

    python benchmarks/failure_gallery.py                       # the default entries
    python benchmarks/failure_gallery.py gap:23 wall_up:0,14     # chosen entries
    python benchmarks/failure_gallery.py --search wall_up --seeds 0-63 --strips 3
    python benchmarks/failure_gallery.py --out /tmp/gallery --summary gallery.json

Writes the PNGs under ``--out`` (default docs/figures/gallery) and, with ``--summary``, a JSON list
of the entries' metrics and reasons.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from ariojax.planner.types import Mode  # noqa: E402

MODE_NAMES = [m.name for m in Mode]

# Failing (not clean) episodes of `ariojax run scenarios/FAMILY.toml --seed SEED`, up to 3 a family, found by
# searching seeds 0-31 (0-63 for static_target and wall_up; side_sweep: seeds 0-191 of an earlier search);
# an empty or short list: no more failing seeds in that range.
DEFAULT_ENTRIES: dict[str, list[int]] = {
    "static_target": [],
    "moving_target": [25],
    "dynamic_obstacle": [],
    "side_sweep": [117, 189],
    "gap": [],
    "wall_up": [],
    "left_right": [4, 13, 27],
    "clutter": [],
    "target_lost": [5, 18],
}



class FamilyRunner:
    """The compiled episode of ``ariojax run FAMILY.toml`` for one family (any seed)."""

    def __init__(self, family: str):
        from ariojax.params import load_params
        from ariojax.robot import load_robot_params
        from ariojax.scenario import resolve_family_path
        from ariojax.sim.episode import enable_compilation_cache, episode_program, load_scenario

        enable_compilation_cache()
        self.path = resolve_family_path(family)
        self.robot = load_robot_params()
        self._load = lambda seed: load_scenario(self.path, self.robot, seed)
        sc = self._load(0)
        self.params = load_params(None)
        self.config, self.world, self.camera, self.rollout = episode_program(sc, self.params, frames=True)

    def run(self, seed: int):
        """(scenario, metrics dict, host trajectory) of the episode with ``seed``."""
        import jax

        from ariojax.sim.metrics import metrics_to_dict
        from ariojax.sim.rollout import check_rollout_inputs
        from ariojax.sim.validate import validate_scenes

        sc = self._load(seed)
        validate_scenes(self.world, sc.scene)
        check_rollout_inputs(self.world, self.config, sc.scene, self.params)
        met, traj = self.rollout(sc.scene, self.params, jax.random.PRNGKey(seed))
        traj = jax.tree.map(lambda x: np.asarray(jax.device_get(x)), traj)
        return sc, metrics_to_dict(met), traj


def contact_kind(m: dict) -> str:
    parts = [name for key, name in (("gripper_contact", "gripper-obstacle"), ("robot_contact", "arm-obstacle"),
                                    ("table_contact", "robot-table")) if m[key]]
    return ", ".join(parts) if parts else "none"


def reason(m: dict, traj, world=None, sc=None) -> dict:
    """The episode's failure in words: final mode, mode at the first obstacle contact, what went wrong."""
    t, mode = np.asarray(traj.t), np.asarray(traj.mode)
    tc = float(m["t_first_contact"])
    mode_at_contact = MODE_NAMES[int(mode[max(int(np.searchsorted(t, tc, side="right")) - 1, 0)])] if tc >= 0 else "-"
    final = MODE_NAMES[int(m["final_mode"])]
    contacts = contact_kind(m)
    if m["success"]:
        what = f"grasped and lifted, but with contact before the lift ({contacts})"
    elif m["ever_attached"]:
        what = "the jaws held the target but it was not lifted by the lift height (dropped or stalled)"
    elif final == "SEARCH":
        what = "the target was lost from view and not re-acquired before the horizon"
    elif final == "ESCAPE":
        what = "still escaping at the horizon (local minimum not resolved)"
    elif final in ("APPROACH", "GRASP_APPROACH"):
        what = f"no grasp within the horizon (ended in {final})"
    elif final == "GRASPED":
        what = "the jaws closed (GRASPED) but the target was never between them (never attached)"
    else:
        what = "no lift within the horizon"
    if not m["success"] and contacts != "none":
        what += f"; contacts: {contacts}"
    pair = closest_pair(world, sc, traj, tc) if tc >= 0 and world is not None else "-"
    t_table, mode_table = -1.0, "-"
    if m["table_contact"] and world is not None:
        k = first_table_tick(world, sc, traj)
        if k >= 0:
            t_table, mode_table = float(t[k]), MODE_NAMES[int(mode[k])]
            what += f"; the robot first touches the table at about {t_table:.1f} s, in {mode_table}"
    return {"final_mode": final, "mode_at_first_contact": mode_at_contact, "t_first_contact": tc,
            "first_contact_geoms": pair, "contacts": contacts, "t_table_contact": t_table,
            "mode_at_table_contact": mode_table, "what": what}


def closest_pair(world, sc, traj, t_contact: float) -> str:
    """The robot geom and scene geom (obstacle or table) nearest each other over the ticks around
    ``t_contact`` (replayed in MuJoCo C from the recorded joint and mocap states), as "robot/scene"."""
    import mujoco

    from ariojax.sim.scene import scene_mj_model

    m = scene_mj_model(world, sc.scene)
    d = mujoco.MjData(m)
    t = np.asarray(traj.t)
    k0 = max(int(np.searchsorted(t, t_contact, side="right")) - 1, 0)
    active = np.asarray(sc.scene.obstacles.active)
    others = [int(g) for g, a in zip(world.obstacle_geoms, active) if a] + [int(world.table_geom)]
    best, pair = np.inf, "?"
    fromto = np.zeros(6)
    for k in range(k0, min(k0 + 2, len(t))):
        d.qpos[:] = traj.qpos[k]
        d.mocap_pos[:] = traj.mocap_pos[k]
        d.mocap_quat[:] = traj.mocap_quat[k]
        mujoco.mj_kinematics(m, d)
        for g1 in world.index.collision_robot_geoms:
            for g2 in others:
                dist = mujoco.mj_geomDistance(m, d, int(g1), g2, 0.2, fromto)
                if dist < best:
                    best, pair = dist, f"{m.geom(int(g1)).name}/{m.geom(g2).name}"
    return pair


def first_table_tick(world, sc, traj) -> int:
    """The first recorded tick where a robot geom penetrates the table (replayed in MuJoCo C; a touch
    between two ticks is missed), -1 if none."""
    import mujoco

    from ariojax.sim.scene import scene_mj_model

    m = scene_mj_model(world, sc.scene)
    d = mujoco.MjData(m)
    fromto = np.zeros(6)
    for k in range(len(np.asarray(traj.t))):
        d.qpos[:] = traj.qpos[k]
        d.mocap_pos[:] = traj.mocap_pos[k]
        d.mocap_quat[:] = traj.mocap_quat[k]
        mujoco.mj_kinematics(m, d)
        for g in world.index.collision_robot_geoms:
            if mujoco.mj_geomDistance(m, d, int(g), int(world.table_geom), 0.05, fromto) < 0:
                return k
    return -1


def key_ticks(traj, m: dict, why: dict | None = None) -> list[tuple[int, str]]:
    """Ticks to show: target first seen, first escape, first obstacle contact, first table touch (one
    of the two, else the smallest d_min), end."""
    t, mode = np.asarray(traj.t), np.asarray(traj.mode)
    out = []
    seen = np.flatnonzero(np.asarray(traj.found))
    out.append((int(seen[0]) if len(seen) else 0, "target seen" if len(seen) else "start (target unseen)"))
    esc = np.flatnonzero(mode == 2)
    if len(esc):
        out.append((int(esc[0]), "first ESCAPE"))
    tc = float(m["t_first_contact"])
    if tc >= 0:
        out.append((max(int(np.searchsorted(t, tc, side="right")) - 1, 0), "first contact"))
    t_table = -1.0 if why is None else why.get("t_table_contact", -1.0)
    if t_table >= 0:
        out.append((int(np.argmin(np.abs(t - t_table))), "table touch"))
    if tc < 0 and t_table < 0:
        d = np.asarray(traj.d_min)
        out.append((int(np.argmin(d)), "smallest d_min"))
    out.append((len(t) - 1, "end"))
    labels: dict[int, list[str]] = {}
    for k, lab in out:
        labels.setdefault(k, []).append(lab)
    return [(k, ", ".join(labels[k])) for k in sorted(labels)]


def external_view(traj) -> tuple[np.ndarray, np.ndarray]:
    """(eye, look-at) of the external camera: front-left of the robot, framing the gripper's path and
    the target's start."""
    e, tg = np.asarray(traj.p_grip), np.asarray(traj.p_target)
    look = 0.5 * (e[0] + tg[0])
    span = max(np.linalg.norm(tg[0] - e[0]), 0.4)
    return look + span * np.array([-0.2, -1.5, 0.9]), look


def strip(family: str, seed: int, sc, world, m: dict, traj, why: dict, out_png: Path, dpi: int = 80) -> Path:
    """The gallery strip of one episode (module docstring)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from ariojax.planner.types import NO_OBSTACLE_DIST, Mode
    from ariojax.sim import plot
    from ariojax.sim.scene import scene_mj_model
    from ariojax.sim.video import depth_to_rgb, external_frames

    ticks = key_ticks(traj, m, why)
    ks = [k for k, _ in ticks]
    eye, look = external_view(traj)
    ext = external_frames(scene_mj_model(world, sc.scene), traj.qpos[ks], traj.mocap_pos[ks], traj.mocap_quat[ks],
                          width=240, height=180, eye=eye, target=look, fovy_deg=45.0)
    d_max = float(np.asarray(sc.scene.sensor.d_max))
    n = len(ticks)
    fig = plt.figure(figsize=(2.7 * n + 7.5, 5.4))
    gs = fig.add_gridspec(2, n + 2, width_ratios=[1.0] * n + [1.3, 1.6], height_ratios=[1.0, 1.0])
    t, mode = np.asarray(traj.t), np.asarray(traj.mode)
    for j, (k, lab) in enumerate(ticks):
        ax = fig.add_subplot(gs[0, j])
        ax.imshow(ext[j])
        ax.set_title(f"t={t[k]:.1f} s: {lab}\nmode {MODE_NAMES[int(mode[k])]}", fontsize=8)
        ax.axis("off")
        ax = fig.add_subplot(gs[1, j])
        ax.imshow(depth_to_rgb(traj.depth[k], d_max))
        ax.set_title("wrist depth" + (", target detected" if bool(traj.found[k]) else ", no target"), fontsize=8)
        ax.axis("off")
    origin = np.array([traj.base[0, 0], traj.base[0, 1], 0.0])
    e, tg = traj.p_grip - origin, traj.p_target - origin
    bodies = plot.scene_bodies(world, sc.scene)
    for row, axes in ((0, (0, 1)), (1, (0, 2))):
        ax = fig.add_subplot(gs[row, n])
        plot.draw_bodies(ax, vars(traj), bodies, origin, axes, e)
        ax.plot(e[:, axes[0]], e[:, axes[1]], "b-", label="gripper E")
        ax.plot(tg[:, axes[0]], tg[:, axes[1]], "r-", linewidth=2, label="target")
        ax.plot(e[ks, axes[0]], e[ks, axes[1]], "kx", markersize=6, label="key ticks")
        plot.equal_limits(ax, np.concatenate([e[:, list(axes)], tg[:, list(axes)]]), 0.1)
        ax.set_title("top view (x-y, m)" if row == 0 else "side view (x-z, m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if row == 0:
            ax.legend(fontsize=6, loc="best")
    ax = fig.add_subplot(gs[:, n + 1])
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    for k in range(len(t)):
        ax.axvspan(t[k], t[k] + dt, color=plot.MODE_COLORS[Mode(int(mode[k]))], alpha=0.6, linewidth=0)
    ax.step(t, mode, where="post", color="k")
    ax.set_yticks(range(5))
    ax.set_yticklabels(MODE_NAMES, fontsize=7)
    for k in ks:
        ax.axvline(t[k], color="k", linestyle=":", linewidth=0.8)
    if why["t_first_contact"] >= 0:
        ax.axvline(why["t_first_contact"], color="r", linewidth=1.5)
    ax.set_xlabel("t (s)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax2 = ax.twinx()
    dmin = np.where(traj.d_min < NO_OBSTACLE_DIST, traj.d_min, np.nan)
    ax2.plot(t, dmin, "m-", linewidth=1.0)
    ax2.set_ylabel("d_min (m)", fontsize=8, color="m")
    ax2.tick_params(labelsize=7)
    ax.set_title("mode (black), d_min (magenta)\ndotted: key ticks, red: first contact", fontsize=8)
    head = f"{family} seed {seed}: final mode {why['final_mode']}, "
    head += (f"first obstacle contact at {why['t_first_contact']:.2f} s in {why['mode_at_first_contact']} "
             f"({why['first_contact_geoms']})"
             if why["t_first_contact"] >= 0 else "no obstacle contact")
    if why["t_table_contact"] >= 0:
        head += f", table touched at about {why['t_table_contact']:.1f} s in {why['mode_at_table_contact']}"
    fig.suptitle(head, fontsize=11)
    fig.text(0.5, 0.01, why["what"], ha="center", fontsize=9, style="italic")
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    img = Image.open(out_png).convert("RGB")   # palette PNG: a few times smaller, same look
    img.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(out_png, optimize=True)
    return out_png


def entry_row(fam: str, seed: int, m: dict, why: dict) -> dict:
    """One entry of the --summary JSON."""
    return {"family": fam, "seed": seed, "command": f"ariojax run scenarios/{fam}.toml --seed {seed} --out DIR",
            "clean_success": m["clean_success"], "success": m["success"], **why, "png": None,
            "metrics": {k: m[k] for k in ("t_grasp", "ever_attached", "escapes_triggered", "escapes_resolved",
                                          "min_clearance", "min_gripper_clearance", "frames_found", "path_length")}}


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("entries", nargs="*", help="FAMILY:SEED (default: the script's DEFAULT_ENTRIES)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "gallery"))
    ap.add_argument("--search", default=None, help="a family to search: print the failing seeds of --seeds")
    ap.add_argument("--seeds", default="0-15", help="seeds for --search, e.g. 0-63")
    ap.add_argument("--strips", type=int, default=0, help="with --search: also write the strips of the first N failures")
    ap.add_argument("--summary", default=None, help="write the entries' metrics and reasons (JSON) here")
    a = ap.parse_args(argv)
    summary = []
    if a.search:
        runner = FamilyRunner(a.search)
        fails = []
        for s in parse_seeds(a.seeds):
            t0 = time.perf_counter()
            sc, m, traj = runner.run(s)
            why = reason(m, traj, runner.world, sc)
            print(f"{a.search} seed {s}: clean={m['clean_success']} success={m['success']} final={why['final_mode']} "
                  f"contact={why['contacts']}@{why['t_first_contact']:.2f}({why['mode_at_first_contact']}) "
                  f"[{time.perf_counter() - t0:.1f}s]", flush=True)
            row = entry_row(a.search, s, m, why)
            if not m["clean_success"]:
                fails.append(s)
                if len(fails) <= a.strips:
                    row["png"] = str(strip(a.search, s, sc, runner.world, m, traj, why,
                                           Path(a.out) / f"{a.search}_seed{s}.png"))
            summary.append(row)
        print(f"{a.search}: failing seeds {fails} of {len(summary)}")
        if a.summary:
            Path(a.summary).write_text(json.dumps(summary, indent=2, default=float))
        return 0
    if a.entries:
        entries: dict[str, list[int]] = {}
        for e in a.entries:
            fam, _, seed = e.partition(":")
            entries.setdefault(fam, []).extend(parse_seeds(seed))
    else:
        entries = DEFAULT_ENTRIES
    for fam, seeds in entries.items():
        if not seeds:
            print(f"{fam}: no entries (no failing seed found)")
            continue
        runner = FamilyRunner(fam)
        for s in seeds:
            t0 = time.perf_counter()
            sc, m, traj = runner.run(s)
            why = reason(m, traj, runner.world, sc)
            row = entry_row(fam, s, m, why)
            if m["clean_success"]:
                print(f"{fam} seed {s}: clean success (no strip)", flush=True)
            else:
                png = strip(fam, s, sc, runner.world, m, traj, why, Path(a.out) / f"{fam}_seed{s}.png")
                row["png"] = str(png)
                print(f"{fam} seed {s}: {why['what']} (final {why['final_mode']}, first contact "
                      f"{why['t_first_contact']:.2f}s in {why['mode_at_first_contact']}) -> {png} "
                      f"[{time.perf_counter() - t0:.1f}s]", flush=True)
            summary.append(row)
    if a.summary:
        Path(a.summary).write_text(json.dumps(summary, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
