"""What the direction of a ±5 sweep is worth, read from ``circumspect-eval`` outputs.

On the default ring the learned policy is a ±5 sweep at frames 2–6 (docs/learning.md), so its
one choice there is the direction. ``python -m circumspect_train.sweeps DIR DIR ...`` takes
the output directories of evaluations of different checkpoints over the same episodes (same
setup, split, seed and episode count; each with ``static+5``, ``static-5`` and ``greedy``,
and, if they were evaluated, ``sweep-oracle`` and ``sweep-toward``) and prints, per
checkpoint, S at τ = 0.1 m over frames 2–6 as a difference from static +5 for these ways of
choosing each episode's sweep:

- ``static-5``: always −5;
- ``hindsight``: per episode the better of the two sweeps for this checkpoint (it reads the
  results);
- ``shared``: the sweep that the *other* checkpoints' hindsight prefers (the sign of their
  summed S differences, +5 on a tie). What independently trained models agree on comes from
  the scene and the start view, not from one model's errors: this is what the better direction
  is worth when it is chosen by what the scene does to models in general;
- ``sweep-oracle``, ``sweep-toward`` and ``greedy``: those policies' own runs;

and how often the greedy policy's first move is the hindsight, the shared and sweep-toward's
one. The policies' differences come with 95 % intervals of a bootstrap that resamples the
evaluation's batches (as ``circumspect-eval``'s comparisons do).

With ``--seeds`` the directories are instead one setup's training seeds, each evaluated on
its own episodes (as ``circumspect-experiment`` does, ``--seed`` k − 1 for training seed k):
it prints every policy's difference from static +5 over the seeds, with the experiment's
bootstrap over seeds and then batches.

It runs no policy and trains nothing (``circumspect-eval`` does); it reads ``episodes.csv``,
``actions.csv`` and ``eval.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from circumspect_train import stats
from circumspect_train.cli import run_cli
from circumspect_train.evaluate import batch_size, early_mean, episode_batches, read_episodes

PLUS, MINUS = "static+5", "static-5"
"""The two sweeps compared."""
NEEDED = (PLUS, MINUS, "greedy")
OPTIONAL = ("sweep-oracle", "sweep-toward")
"""Policies reported when every evaluation has them."""


def read_success(path: Path) -> dict[str, np.ndarray]:
    """``episodes.csv`` → {policy: [episodes, frames] success}."""
    return {policy: table["success"] for policy, table in read_episodes(path).items()}


def read_first_moves(path: Path, policy: str) -> np.ndarray:
    """``actions.csv`` → [episodes] the move (in views) of ``policy`` after frame 1."""
    moves: dict[int, int] = {}
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            if r["policy"] == policy and r["frame"] == "1":
                moves[int(r["episode"])] = int(r["move"])
    return np.array([moves[e] for e in range(len(moves))])


def sweep_by(prefer: np.ndarray, plus: np.ndarray, minus: np.ndarray) -> np.ndarray:
    """Per episode, ``minus`` where ``prefer`` < 0, else ``plus`` (a tie takes +5)."""
    return np.where(np.asarray(prefer) < 0, minus, plus)


def shared_preference(plus: np.ndarray, minus: np.ndarray) -> np.ndarray:
    """[K, N] early S of +5 and −5 for K checkpoints → [K, N]: for each checkpoint the summed
    ``plus − minus`` of the *other* K − 1 (> 0: they prefer +5)."""
    diff = np.asarray(plus) - np.asarray(minus)
    if diff.shape[0] < 2:
        raise ValueError("the shared direction needs at least two checkpoints")
    return diff.sum(axis=0, keepdims=True) - diff


def agreement(moves: np.ndarray, prefer: np.ndarray) -> float:
    """Share of the episodes with a preference (≠ 0) in which ``moves`` has its sign."""
    keep = np.asarray(prefer) != 0
    return float((np.sign(moves[keep]) == np.sign(prefer[keep])).mean()) if keep.any() else float("nan")


def _batches(meta: dict[str, Any]) -> np.ndarray:
    """[N] the batch (bootstrap cluster) of every episode of an evaluation."""
    return episode_batches(meta["episodes"], batch_size(meta["args"]["num_envs"], meta["args"]["episodes"]))


def analyse(dirs: list[Path]) -> list[dict[str, Any]]:
    """One row per evaluation directory (see the module doc)."""
    if len(dirs) < 2:
        raise ValueError("give at least two evaluation directories (of different checkpoints)")
    metas = [json.loads((d / "eval.json").read_text()) for d in dirs]
    keys = ("setup", "split", "seed", "episodes")
    for d, m in zip(dirs, metas, strict=True):
        if any(m[k] != metas[0][k] for k in keys):
            raise ValueError(f"{d} is not over the same episodes as {dirs[0]} ({', '.join(keys)} differ)")
        missing = [p for p in NEEDED if p not in m["policies"]]
        if missing:
            needed = " ".join(NEEDED)
            raise ValueError(f"{d} lacks the policies {', '.join(missing)} (evaluate with --policies {needed})")
    optional = [p for p in OPTIONAL if all(p in m["policies"] for m in metas)]
    success = [read_success(d / "episodes.csv") for d in dirs]
    plus = np.stack([early_mean(s[PLUS]) for s in success])
    minus = np.stack([early_mean(s[MINUS]) for s in success])
    shared = shared_preference(plus, minus)
    rows = []
    for k, d in enumerate(dirs):
        base = plus[k].mean()
        greedy = read_first_moves(d / "actions.csv", "greedy")
        row = {
            "dir": str(d),
            "static+5": float(base),
            "static-5": float(minus[k].mean() - base),
            "hindsight": float(np.maximum(plus[k], minus[k]).mean() - base),
            "shared": float(sweep_by(shared[k], plus[k], minus[k]).mean() - base),
        }
        for p in (*optional, "greedy"):
            c = stats.cluster_bootstrap(early_mean(success[k][p]), plus[k], _batches(metas[k]))
            row[p] = (c.mean, c.low, c.high)
        row["agrees hindsight"] = agreement(greedy, plus[k] - minus[k])
        row["agrees shared"] = agreement(greedy, shared[k])
        if "sweep-toward" in optional:
            row["agrees sweep-toward"] = agreement(greedy, read_first_moves(d / "actions.csv", "sweep-toward"))
        rows.append(row)
    return rows


def pooled(dirs: list[Path]) -> list[dict[str, Any]]:
    """``--seeds``: one row per policy of the evaluations (one per training seed, each on its
    own episodes): its mean S over frames 2–6 and seeds, and its difference from static +5
    with the experiment's hierarchical bootstrap (2,000 replicates)."""
    metas = [json.loads((d / "eval.json").read_text()) for d in dirs]
    for d, m in zip(dirs, metas, strict=True):
        if m["setup"] != metas[0]["setup"] or PLUS not in m["policies"]:
            raise ValueError(f"{d}: every evaluation must be of {metas[0]['setup']} and include {PLUS}")
    success = [read_success(d / "episodes.csv") for d in dirs]
    policies = [p for p in success[0] if all(p in s for s in success)]
    plus = [early_mean(s[PLUS]) for s in success]
    clusters = [_batches(m) for m in metas]
    rows = []
    for p in policies:
        early = [early_mean(s[p]) for s in success]
        row: dict[str, Any] = {"dir": p, "S": float(np.mean([e.mean() for e in early]))}
        if p != PLUS:
            c = stats.hierarchical_bootstrap(early, plus, clusters, replicates=2000)
            row[f"− {PLUS}"] = (c.mean, c.low, c.high)
        rows.append(row)
    return rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of :func:`analyse`'s (or :func:`pooled`'s) rows: static +5's S, the
    others' differences from it (with intervals where computed), and greedy's agreement
    shares in per cent."""

    def cell(name: str, value: Any) -> str:
        if value is None:
            return ""
        if isinstance(value, tuple):
            return f"{value[0]:+.3f} [{value[1]:+.3f}, {value[2]:+.3f}]"
        if name.startswith("agrees"):
            return f"{100 * value:.0f} %"
        return f"{value:.3f}" if name in ("static+5", "S") else f"{value:+.3f}"

    columns = list(dict.fromkeys(c for r in rows for c in r if c != "dir"))
    lines = ["| eval | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    lines += ["| " + r["dir"] + " | " + " | ".join(cell(c, r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``python -m circumspect_train.sweeps DIR DIR ...``"""
    parser = argparse.ArgumentParser(
        prog="python -m circumspect_train.sweeps",
        description="What the direction of a ±5 sweep is worth: S over frames 2-6 against static +5 "
        "for static -5, the better sweep in hindsight, the sweep the other checkpoints' hindsight "
        "prefers, and sweep-oracle, sweep-toward and greedy where they were evaluated, with how often "
        "greedy's first move agrees; from circumspect-eval outputs of several checkpoints over the same "
        "episodes (each with at least --policies static+5 static-5 greedy).",
    )
    parser.add_argument("dirs", nargs="+", type=Path, help="circumspect-eval --out directories")
    parser.add_argument(
        "--seeds",
        action="store_true",
        help="the directories are one setup's training seeds, each evaluated on its own episodes: print "
        "every policy's difference from static +5 over them (a bootstrap over seeds, then batches)",
    )
    args = parser.parse_args(argv)
    print(run_cli(lambda: format_rows(pooled(args.dirs) if args.seeds else analyse(args.dirs))))


if __name__ == "__main__":
    main()
