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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
