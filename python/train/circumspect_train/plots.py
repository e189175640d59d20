"""The paper's Figure 3 (enumerate success rate against frames seen, one line per policy),
and the same axes for the total loss δ, the uncertainty that the policies try to reduce."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from matplotlib import pyplot as plt


def plot_curves(curves: dict[str, list[float]], path: Path, title: str, ylabel: str, ylim: tuple[float, float]) -> None:
    """Write a PNG of ``curves[policy][i]`` (the value after frame i + 1) to ``path``."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for policy, values in curves.items():
        frames = range(1, len(values) + 1)
        ax.plot(
            frames,
            values,
            marker="o",
            markersize=3,
            label=policy,
            linestyle="--" if policy == "oracle" else "-",
        )
    ax.set_xlabel("frames seen")
    ax.set_ylabel(ylabel)
    ax.set_ylim(*ylim)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_success(success: dict[str, list[float]], path: Path, title: str) -> None:
    """Success rate against frames seen (the paper's Figure 3)."""
    top = max((max(v) for v in success.values() if v), default=1.0)
    plot_curves(success, path, title, "success rate (enumerate)", (0.0, max(0.05, min(1.0, 1.1 * top))))


def plot_delta(deltas: dict[str, list[float]], path: Path, title: str) -> None:
    """Mean δ (the sum of the seven stream losses; lower is more certain) against frames seen."""
    values = [v for curve in deltas.values() for v in curve]
    low, high = (min(values), max(values)) if values else (0.0, 1.0)
    margin = 0.05 * (high - low) or 0.5
    plot_curves(deltas, path, title, "mean δ, sum of stream losses (lower is better)", (low - margin, high + margin))
