"""Benchmark: the outcome ablation, from the paper's readings to the shipped planner, family by family.

Each row of ``scenarios/params/ablation.toml`` (``ariojax.params.ablation_rows``: the paper preset plus
the changes of that row and of every row above it) runs the same scenes of every family: the scenes
and episode keys a sweep with ``--seed`` draws (``ariojax.tune.make_evaluator``), the rows of one planner
period through one compiled rollout (parameters as arguments, as a parameter search runs them), one row
after another so that each row's lines (and the Markdown table so far) are out when it is done. One JSON
line per row and family (bench="ablation"): clean_success, success, contact_before_grasp,
contact_after_grasp, gripper_collision, arm_collision, t_grasp_median_s (successful episodes), with the
device, resolution, seed and scene count; then one line per row over all families (family="all").
``--markdown FILE`` also writes the table docs/outcomes.md shows; ``--episodes FILE.parquet`` every
episode's row (family, scene, row, metrics) for the failure analysis; ``--extra NAME=TOML`` adds a row
of a parameter file's PlannerParams (a search's best_params.toml beside the shipped defaults).

    python benchmarks/ablation.py --n 4096 --resolution 160x120 --seed 0 --markdown ablation.md
    python benchmarks/ablation.py --n 2 --resolution 16x12 --horizon 0.5 --rows paper,default  # smoke
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import setup_cpu  # noqa: E402

FAMILIES = ("static_target", "moving_target", "dynamic_obstacle", "side_sweep", "gap", "wall_up", "left_right",
            "clutter", "target_lost")
COLUMNS = ("clean_success", "success", "contact_before_grasp", "contact_after_grasp", "gripper_collision",
           "arm_collision", "t_grasp_median_s")


def summarize(metrics: dict, family, horizon) -> dict:
    """Per-family (and "all") rates of one trial's metrics (each (S,))."""
    import numpy as np

    rows = {}
    fams = sorted(set(family.tolist()))
    for fam in fams + ["all"]:
        sel = np.ones(len(family), bool) if fam == "all" else family == fam
        m = {k: np.asarray(v)[sel] for k, v in metrics.items()}
        ok = m["success"].astype(bool)
        rows[fam] = {
            "episodes": int(sel.sum()),
            "clean_success": float(np.mean(m["clean_success"])),
            "success": float(np.mean(ok)),
            "contact_before_grasp": float(np.mean(m["contact_before_grasp"])),
            "contact_after_grasp": float(np.mean(m["contact_after_grasp"])),
            "gripper_collision": float(np.mean(m["gripper_contact"])),
            "arm_collision": float(np.mean(m["robot_contact"])),
            "t_grasp_median_s": float(np.median(m["t_grasp"][ok])) if ok.any() else float("nan"),
        }
    return rows


def markdown(results: list, families: list[str]) -> str:
    """The ablation table: one block of rows a family, columns COLUMNS."""
    lines = []
    for fam in families + ["all"]:
        lines += [f"**{fam}**", "", "| row | " + " | ".join(COLUMNS) + " |",
                  "|---|" + "---|" * len(COLUMNS)]
        for r in results:
            v = r["rows"][fam]
            cells = [f"{v[c]:.1%}" if c != "t_grasp_median_s" else f"{v[c]:.2f}" for c in COLUMNS]
            lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=",".join(FAMILIES), help="comma-separated shipped family names or files")
    ap.add_argument("--n", type=int, default=1024, help="scenes per family")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", default="160x120")
    ap.add_argument("--horizon", type=float, default=None, help="episode length override, s")
    ap.add_argument("--rows", default=None, help="comma-separated row names (default: all)")
    ap.add_argument("--chunk", type=int, default=None, help="episodes per compiled call")
    ap.add_argument("--markdown", type=Path, default=None)
    ap.add_argument("--episodes", type=Path, default=None, help="write every episode's metrics (Parquet)")
    ap.add_argument("--extra", action="append", default=[], metavar="NAME=TOML",
                    help="one more row after the others: the PlannerParams of a parameter file (e.g. a tune's "
                         "best_params.toml); repeatable")
    args = ap.parse_args(argv)
    setup_cpu()

    import jax
    import numpy as np

    from ariojax.params import ablation_rows, load_params
    from ariojax.scenario import resolve_family_path
    from ariojax.tune import TuneConfig, make_evaluator

    w, h = (int(x) for x in args.resolution.lower().split("x"))
    rows = ablation_rows()
    if args.rows:
        want = [r.strip() for r in args.rows.split(",")]
        names = [r[0] for r in rows]
        pick = [n for n in want if n in names or n == "default"]
        rows = [r for r in rows if r[0] in pick or ("default" in pick and r is rows[-1])]
    for spec in args.extra:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            ap.error(f"--extra {spec!r}: expected NAME=TOML")
        rows.append((name, f"the parameters of {Path(path).name}", load_params(path)))
    order = {r[0]: i for i, r in enumerate(rows)}
    paths = tuple(str(resolve_family_path(f.strip())) for f in args.families.split(","))
    # one evaluator (one compile) per planner period: the period fixes the rollout's substep count
    by_dt: dict[float, list] = {}
    for name, desc, params in rows:
        by_dt.setdefault(float(params.dt_plan), []).append((name, desc, params))
    device = jax.devices()[0].device_kind
    results, episodes = [], []
    for dt, group in by_dt.items():
        cfg = TuneConfig(families=paths, n=args.n, space="", trials=len(group), strategy="grid", seed=args.seed,
                         width=w, height=h, horizon_s=args.horizon, chunk=args.chunk)
        evaluate, setup, chunk = make_evaluator(cfg, group[0][2], log=lambda s: print(s, file=sys.stderr))
        # one row at a time through the same compiled chunks: each row's lines are out as soon as it is done
        # (a run cut short by a time limit keeps the rows it finished)
        for name, desc, params in group:
            t0 = time.perf_counter()
            m = evaluate([params])
            wall = time.perf_counter() - t0
            mk = {key: np.asarray(v)[0] for key, v in m.items()}
            res = {"name": name, "description": desc, "dt_plan": dt, "rows": summarize(mk, setup.family, setup.horizon)}
            results.append(res)
            for fam, v in res["rows"].items():
                print(json.dumps({"bench": "ablation", "device": device, "resolution": args.resolution,
                                  "seed": args.seed, "scenes_per_family": args.n, "row": name, "family": fam,
                                  "dt_plan": dt, "wall_s_row": round(wall, 2), **v}), flush=True)
            if args.episodes is not None:
                episodes.append({"row": np.array([name] * len(setup.family)), "family": setup.family,
                                 **{key: np.asarray(v) for key, v in mk.items()}})
            if args.markdown is not None:   # the table of the rows done so far, in the file's row order
                done = sorted(results, key=lambda r: order[r["name"]])
                fams = sorted(set(done[0]["rows"]) - {"all"})
                args.markdown.write_text(markdown(done, fams))
    if args.episodes is not None:
        import pandas as pd
        pd.concat([pd.DataFrame(e) for e in episodes]).to_parquet(args.episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
