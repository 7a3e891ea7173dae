"""PNG plots of the Fig. 4 sweeps: capture rate and capture timestep, one line per method."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

LABELS = {"radius": "catch radius $d_c$ [m]", "speed": "evader speed $v_e$ [m/s]"}


def plot_sweep(result: dict, path: str | Path) -> Path:
    """Two panels (capture rate, capture timestep) against the swept value, error bars = std
    over seeds. The radius axis runs from large to small d_c (easy to hard), as the curriculum."""
    kind, values = result["kind"], result["values"]
    fixed = ", ".join(f"{'$v_e$' if k == 'evader_speed' else '$d_c$'} = {v:g}" for k, v in result["fixed"].items())
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for metric, ax, ylabel in (("capture_rate", axes[0], "capture rate"),
                               ("capture_timestep", axes[1], "capture timestep")):
        for m in result["methods"]:
            pts = result["results"][m]
            mean = [p["summary"][metric]["mean"] for p in pts]
            std = [p["summary"][metric]["std"] for p in pts]
            ax.errorbar(values, mean, yerr=std, marker="o", ms=4, capsize=3, label=m)
        ax.set_xlabel(LABELS[kind])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if kind == "radius":
            ax.invert_xaxis()
        if metric == "capture_rate":
            ax.set_ylim(-0.02, 1.02)
        else:
            ax.set_ylim(0, result["params"]["episode_length"] * 1.02)
    axes[0].legend()
    n = result["params"]
    fig.suptitle(f"{result['scenario']}, {fixed}; {len(n['seeds'])} seeds x {n['episodes']} episodes")
    return _save(fig, path)


def plot_obstacles(result: dict, path: str | Path) -> Path:
    """Fig. 5: capture rate by obstacle count (bars, error bars = std over seeds), one bar per method."""
    import numpy as np
    methods, scenarios = result["methods"], result["scenarios"]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(scenarios))
    for i, m in enumerate(methods):
        cells = [result["results"][m][s]["capture_rate"] for s in scenarios]
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, [c["mean"] for c in cells], width,
               yerr=[c["std"] for c in cells], capsize=3, label=m)
    ax.set_xticks(x, [str(k) for k in range(len(scenarios))])
    ax.set_xlabel("obstacles")
    ax.set_ylabel("capture rate")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    n = result["params"]
    ax.set_title(f"training distribution, d_c = {n['catch_radius']:g}, v_e = {n['evader_speed']:g}; "
                 f"{len(n['seeds'])} seeds x {n['episodes']} episodes", fontsize=9)
    return _save(fig, path)


def plot_learning_curves(runs: dict, path: str | Path) -> Path | None:
    """Capture rate at the run's target task (its periodic evaluations, RUN/eval.csv) against
    frames, one line per run folder; None when no run has evaluations."""
    import csv
    fig, ax = plt.subplots(figsize=(7, 3.8))
    drawn = 0
    for label, run in runs.items():
        f = Path(run) / "eval.csv"
        if not f.exists():
            continue
        rows = list(csv.DictReader(f.open()))
        if rows:
            ax.plot([int(r["frames"]) / 1e6 for r in rows], [float(r["capture_rate"]) for r in rows],
                    marker="o", ms=3, label=label)
            drawn += 1
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("frames [M]")
    ax.set_ylabel("capture rate at the target")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    """Lay out, write (folders created) at 120 dpi, close; returns the path."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
