"""The paper's Figure 3: enumerate success rate against frames seen, one line per policy."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from matplotlib import pyplot as plt


def plot_success(success: dict[str, list[float]], path: Path, title: str) -> None:
    """Write a PNG of ``success[policy][i]`` (success rate after frame i + 1) to ``path``."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for policy, values in success.items():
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
    ax.set_ylabel("success rate (enumerate)")
    ax.set_ylim(0.0, max(0.05, min(1.0, 1.1 * max((max(v) for v in success.values() if v), default=1.0))))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
