"""The evaluation's figures: the enumerate success rate S against frames seen
(one line per policy, with 95 % bands), the same axes for the total loss δ, and a top-down view
of a few scenes with each policy's camera path and what it enumerated."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")

from matplotlib import pyplot as plt  # noqa: E402

import circumspect as cs  # noqa: E402

Curve = tuple[list[float], list[list[float]] | None]
"""Per-frame values and, optionally, their [low, high] band."""

COLOURS_RGB = {
    "red": "#d62728",
    "green": "#2ca02c",
    "blue": "#1f77b4",
    "yellow": "#e6c619",
    "cyan": "#17becf",
    "magenta": "#c51bc5",
    "orange": "#ff7f0e",
    "white": "#bbbbbb",
}
SHAPE_MARKERS = {"cube": "s", "sphere": "o", "cylinder": "8", "cone": "^", "capsule": "D", "pyramid": "p"}


def plot_curves(curves: dict[str, Curve], path: Path, title: str, ylabel: str, ylim: tuple[float, float]) -> None:
    """Write a PNG of ``curves[policy]`` (values after frames 1..T, optional band) to ``path``."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for policy, (values, band) in curves.items():
        frames = np.arange(1, len(values) + 1)
        (line,) = ax.plot(
            frames, values, marker="o", markersize=3, label=policy, linestyle="--" if policy == "oracle" else "-"
        )
        if band is not None:
            ax.fill_between(frames, band[0], band[1], color=line.get_color(), alpha=0.15, linewidth=0)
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


def plot_success(success: dict[str, Curve], path: Path, title: str) -> None:
    """Success rate against frames seen, with 95 % bands."""
    tops = [max(band[1]) if band is not None else max(v) for v, band in success.values() if v]
    top = max(tops, default=1.0)
    plot_curves(success, path, title, "success rate S (enumerate, τ = 0.1 m)", (0.0, max(0.05, min(1.0, 1.1 * top))))


def plot_delta(deltas: dict[str, Curve], path: Path, title: str) -> None:
    """Mean δ (the sum of the seven stream losses; lower is more certain) against frames seen."""
    values = [v for curve, band in deltas.values() for v in [*curve, *(band[0] + band[1] if band else [])]]
    low, high = (min(values), max(values)) if values else (0.0, 1.0)
    margin = 0.05 * (high - low) or 0.5
    plot_curves(deltas, path, title, "mean δ, sum of stream losses (lower is better)", (low - margin, high + margin))


def _world(points_base: np.ndarray, world_from_base: np.ndarray) -> np.ndarray:
    """[N, 3] camera-base points → [N, 3] world points."""
    return points_base @ world_from_base[:3, :3].T + world_from_base[:3, 3]


def plot_trajectories(
    scenes: list[cs.Scene],
    trajectories: dict[str, list[dict[str, Any]]],
    config: cs.SceneConfig,
    path: Path,
    title: str,
    frames: tuple[int, int] = (5, 14),
) -> None:
    """One row per scene, one column per policy: the scene from above (objects coloured and
    shaped as they are, the occluder grey), the ring of views, the policy's views in order
    (numbered), and what it enumerated after ``frames`` (hollow: the first, crosses: the second),
    moved from each frame's camera-base frame into the world."""
    policies = [p for p in trajectories if trajectories[p]]
    rows = min(len(scenes), *(len(trajectories[p]) for p in policies)) if policies else 0
    if rows == 0:
        return
    world_from_base = np.asarray(config.camera_base_poses(), dtype=np.float64)
    eyes = np.asarray(config.camera_poses(), dtype=np.float64)[:, :3, 3]
    fig, axes = plt.subplots(rows, len(policies), figsize=(2.6 * len(policies), 2.7 * rows), dpi=110, squeeze=False)
    limit = 1.05 * float(np.abs(eyes[:, :2]).max())
    for r in range(rows):
        scene = scenes[r]
        for c, policy in enumerate(policies):
            ax = axes[r][c]
            traj = trajectories[policy][r]
            ax.scatter(eyes[:, 0], eyes[:, 1], s=4, color="#cccccc", zorder=1)
            if scene.occluder is not None:
                (x, y, _), (hx, hy, _) = scene.occluder["position_world"], scene.occluder["half_extents_m"]
                ax.add_patch(plt.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="#888888", zorder=2))
            for obj in scene.objects:
                x, y, _ = obj["position_world"]
                ax.scatter(x, y, s=60, marker=SHAPE_MARKERS[obj["shape"]], color=COLOURS_RGB[obj["colour"]],
                           edgecolors="black", linewidths=0.5, zorder=3)  # fmt: skip
            views = traj["views"]
            path_xy = eyes[views, :2]
            ax.plot(path_xy[:, 0], path_xy[:, 1], color="black", linewidth=0.6, alpha=0.5, zorder=2)
            for i, (x, y) in enumerate(path_xy):
                ax.annotate(str(i + 1), (x, y), fontsize=5, ha="center", va="center", zorder=4,
                            bbox={"boxstyle": "circle,pad=0.1", "fc": "white", "ec": "black", "lw": 0.3})  # fmt: skip
            for frame, style in zip(frames, ("hollow", "cross"), strict=True):
                if frame > len(views):
                    continue
                predicted = np.asarray(traj["predicted"][frame - 1], dtype=np.float64).reshape(-1, 5)
                if len(predicted) == 0:
                    continue
                world = _world(predicted[:, 2:5], world_from_base[views[frame - 1]])
                for (shape, colour), (x, y, _) in zip(predicted[:, :2].astype(int), world, strict=True):
                    rgb = COLOURS_RGB[cs.COLOURS[colour]]
                    if style == "cross":
                        ax.scatter(x, y, s=28, marker="x", color=rgb, linewidths=1.0, zorder=5)
                    else:
                        ax.scatter(x, y, s=90, marker=SHAPE_MARKERS[cs.SHAPES[shape]], facecolors="none",
                                   edgecolors=rgb, linewidths=1.0, zorder=5)  # fmt: skip
            ax.set_xlim(-limit, limit)
            ax.set_ylim(-limit, limit)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(policy, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"scene {scene.index}", fontsize=8)
    fig.suptitle(
        f"{title}: views in order; enumerated after frame {frames[0]} (hollow) and {frames[1]} (×)", fontsize=9
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
