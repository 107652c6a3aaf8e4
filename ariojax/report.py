"""Summary tables (terminal) and Markdown reports with PNG plots for sweeps and searches."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from ariojax.planner.types import NO_OBSTACLE_DIST, Mode

MODE_NAMES = {int(m): m.name for m in Mode}
RATE_COLUMNS = ("clean_success", "success", "contact_before_grasp", "contact_after_grasp", "gripper_collision",
                "arm_collision")


def family_summary(df: pd.DataFrame, by: str = "family") -> pd.DataFrame:
    """Per-family rates and distributions of the episode metrics."""
    df = df.assign(t_grasp_ok=df["t_grasp"].where(df["success"].astype(bool)),
                   clearance=df["min_clearance"].where(df["min_clearance"] < NO_OBSTACLE_DIST - 1))
    g = df.groupby(by, sort=True)
    cols = {"episodes": g.size()}
    if "clean_success" in df:   # (run directories of earlier versions have no clean_success column)
        cols["clean_success"] = g["clean_success"].mean()
    cols["success"] = g["success"].mean()
    if "contact_before_grasp" in df:
        cols["contact_before_grasp"] = g["contact_before_grasp"].mean()
        cols["contact_after_grasp"] = g["contact_after_grasp"].mean()
    out = pd.DataFrame({
        **cols,
        "gripper_collision": g["gripper_contact"].mean(),
        "arm_collision": g["robot_contact"].mean(),
        "t_grasp_median_s": g["t_grasp_ok"].median(),
        "clearance_min_m": g["clearance"].min(),
        "clearance_median_m": g["clearance"].median(),
        "escapes": g["escapes_triggered"].sum(),
    })
    return out


def print_table(summary: pd.DataFrame, title: str = "ariojax sweep") -> str:
    """Render a summary table with rich; return the plain text as printed."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column(summary.index.name or "")
    for c in summary.columns:
        table.add_column(c, justify="right")
    for idx in summary.index:
        cells = []
        for c in summary.columns:
            v = summary.at[idx, c]
            if isinstance(v, (int, np.integer)):
                cells.append(str(int(v)))
            elif isinstance(v, (float, np.floating)):
                cells.append("-" if not np.isfinite(v) else (f"{v:.1%}" if c in RATE_COLUMNS else f"{v:.3f}"))
            else:
                cells.append(str(v))
        table.add_row(str(idx), *cells)
    console = Console(record=True, width=140)
    console.print(table)
    return console.export_text()


def _savefig(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def sweep_report(df: pd.DataFrame, out: Path, title: str = "Robustness sweep",
                 notes: Sequence[str] = ()) -> Path:
    """Write ``report.md`` and its PNG plots into ``out``; return the report's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    summary = family_summary(df)
    figs = []

    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(summary))
    bars = [(c, c.replace("_", " ")) for c in ("clean_success", "success", "contact_before_grasp",
                                               "contact_after_grasp") if c in summary]
    width = 0.8 / max(len(bars), 1)
    for i, (col, label) in enumerate(bars):
        ax.bar(x + (i - (len(bars) - 1) / 2) * width, summary[col].values, width=width, label=label)
    ax.set_xticks(x, summary.index, rotation=20)
    ax.set_ylim(0, 1)
    ax.set_ylabel("rate")
    ax.legend()
    figs.append(("Success and collision rates per family", _savefig(fig, out / "rates.png")))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for fam, sub in df.groupby("family"):
        c = sub["min_clearance"].to_numpy(float)
        c = c[np.isfinite(c)]
        if len(c):
            ax.hist(np.clip(c, 0, 0.5), bins=30, alpha=0.5, label=fam)
    ax.set_xlabel("minimum gripper-obstacle clearance, m (clipped at 0.5)")
    ax.set_ylabel("episodes")
    ax.legend(fontsize=7)
    figs.append(("Clearance histogram", _savefig(fig, out / "clearance.png")))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    data, labels = [], []
    for fam, sub in df.groupby("family"):
        t = sub.loc[sub["success"].astype(bool), "t_grasp"].to_numpy(float)
        if len(t):
            data.append(t)
            labels.append(fam)
    if data:
        ax.boxplot(data)
        ax.set_xticks(np.arange(1, len(labels) + 1), labels, rotation=20)
    ax.set_ylabel("time to grasp, s (successful episodes)")
    figs.append(("Time-to-grasp distribution", _savefig(fig, out / "time_to_grasp.png")))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    failed = df[~df["clean_success" if "clean_success" in df else "success"].astype(bool)]
    modes = sorted(MODE_NAMES)
    fams = sorted(df["family"].unique())
    bottom = np.zeros(len(fams))
    for m in modes:
        counts = np.array([((failed["family"] == f) & (failed["final_mode"] == m)).sum() for f in fams])
        ax.bar(fams, counts, bottom=bottom, label=MODE_NAMES[m])
        bottom += counts
    ax.set_ylabel("failed episodes")
    ax.tick_params(axis="x", rotation=20)
    ax.legend(fontsize=7, title="final mode")
    figs.append(("Failure modes by final mode", _savefig(fig, out / "failure_modes.png")))

    lines = [f"# {title}", "", f"{len(df)} episodes.", ""]
    lines += list(notes) + [""] if notes else []
    lines += ["## Summary", "", summary.to_markdown() if _has_tabulate() else "```\n" + summary.to_string() + "\n```", ""]
    return write_markdown(out, lines, figs)


def write_markdown(out: Path, lines: list[str], figs: Sequence[tuple[str, str]]) -> Path:
    """``out/report.md``: the lines, then one section per (caption, PNG name) figure."""
    for caption, name in figs:
        lines = lines + [f"## {caption}", "", f"![{caption}]({name})", ""]
    path = Path(out) / "report.md"
    path.write_text("\n".join(lines))
    return path


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True
