"""Does it learn, and where does the time go? A few minutes of CPU training on a fixed problem.

``python -m circumspect_train.benchmark --minutes 5`` trains ``small`` on the plain setup,
then reports (1) each stream's training loss over the first and the last updates, (2) count
and exists accuracy on held-out scenes against chance (the majority answer of those
scenes), (3) training throughput in episodes/s and the share of time in env stepping and
rendering versus model compute, and (4) the env alone (reset + T−1 random steps) in
episodes/s. Writes ``benchmark.json`` in the run directory and prints a summary.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from circumspect_train import checkpoint
from circumspect_train.cli import parse
from circumspect_train.envs import EnvArgs, make_env
from circumspect_train.evaluate import evaluate_policy
from circumspect_train.model import SceneModel
from circumspect_train.streams import STREAMS
from circumspect_train.train import Args, train


@dataclass
class BenchArgs(EnvArgs):
    """Arguments of the learning benchmark."""

    minutes: float = 5.0
    """Training wall-clock budget."""
    updates: int = 100_000
    """Stop after this many updates if the time budget lasts that long (a fixed amount of
    training whatever the machine's speed)."""
    setup: str = "plain"
    """Scene setup."""
    seed: int = 1
    """Training seed."""
    window: int = 20
    """Updates averaged at the start and at the end of training."""
    eval_episodes: int = 128
    """Held-out episodes for the accuracy check."""
    runs_dir: str = "runs"
    """Where the run goes."""
    exists_weight: float = Args.exists_weight
    """Weight of the exists stream in the supervised loss (``circumspect-train --exists-weight``)."""
    env_groups: int = Args.env_groups
    """Env groups taking turns (``circumspect-train --env-groups``)."""


def env_only_episodes_per_s(args: BenchArgs, rounds: int = 5) -> float:
    """Episodes/s of the env alone: reset plus T−1 random steps, no model."""
    env = make_env(
        setup=args.setup, num_envs=args.num_envs, steps=args.steps, resolution=args.resolution,
        min_objects=3, max_objects=args.max_objects, seed=999, split="train",
    )  # fmt: skip
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(rounds):
        env.reset()
        for _ in range(args.steps - 1):
            env.step(rng.integers(env.n_actions, size=env.num_envs))
    return rounds * env.num_envs / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``python -m circumspect_train.benchmark``."""
    args = parse(BenchArgs, __doc__.splitlines()[0] if __doc__ else "", argv)
    torch.set_num_threads(args.threads)
    train_args = Args(
        exp_name="bench", runs_dir=args.runs_dir, seed=args.seed, setup=args.setup,
        resolution=args.resolution, steps=args.steps, num_envs=args.num_envs, max_objects=args.max_objects,
        updates=args.updates,
        max_minutes=args.minutes,
        checkpoint_every=100_000, threads=args.threads, exists_weight=args.exists_weight,
        env_groups=args.env_groups,
    )  # fmt: skip
    run_dir = train(train_args)
    history = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    w = min(args.window, max(1, len(history) // 2))
    losses = {
        s: (
            np.mean([h[f"losses/{s}"] for h in history[:w]]),
            np.mean([h[f"losses/{s}"] for h in history[-w:]]),
        )
        for s in (*STREAMS, "supervised", "q")
    }
    summary = json.loads((run_dir / "train_summary.json").read_text())

    payload = checkpoint.load(run_dir / "checkpoint.pt")
    model = SceneModel(checkpoint.model_config_of(payload))
    checkpoint.load_model_state(model, payload, run_dir / "checkpoint.pt")
    env = make_env(
        setup=args.setup, num_envs=16, steps=args.steps, resolution=args.resolution, min_objects=3,
        max_objects=args.max_objects, seed=0, split="val",
    )  # fmt: skip
    rounds = -(-args.eval_episodes // 16)
    run = evaluate_policy(model, env, "static+2", rounds, 0, 0.1, torch.device("cpu"), progress=False)
    with np.errstate(all="ignore"):
        streams_mean = {k: np.nanmean(v, axis=0).tolist() for k, v in run["metrics"].items()}
    res = {"success_rate": run["success"].mean(axis=0).tolist(), "streams": streams_mean}
    counts, exists = [], []
    obs_labels = env.reset(seed=0)
    for r in range(rounds):
        labels = obs_labels[1] if r == 0 else env.reset()[1]
        counts += list(np.asarray(labels["count"]))
        exists += list(np.asarray(labels["exists_answer"]))
    count_chance = np.bincount(counts).max() / len(counts)
    exists_chance = max(np.mean(exists), 1 - np.mean(exists))
    report = {
        "updates": summary["updates"],
        "episodes": summary["updates"] * args.num_envs,
        "train_seconds": summary["seconds"],
        "episodes_per_s": summary["episodes_per_s"],
        "env_time_share": summary["env_time_share"],
        "env_only_episodes_per_s": env_only_episodes_per_s(args),
        "loss_first_last": {k: [float(a), float(b)] for k, (a, b) in losses.items()},
        "count_acc_last_frame": res["streams"]["count_acc"][-1],
        "count_chance": float(count_chance),
        "exists_acc_last_frame": res["streams"]["exists_acc"][-1],
        "exists_chance": float(exists_chance),
        "exists_pairs_acc_last_frame": res["streams"]["exists_pairs_acc"][-1],
        "success_rate_static2": res["success_rate"],
        "streams_static2_last_frame": {k: v[-1] for k, v in res["streams"].items()},
    }
    Path(run_dir / "benchmark.json").write_text(json.dumps(report, indent=2))
    print(f"{report['updates']} updates ({report['episodes']} episodes) in {report['train_seconds']:.0f} s: "
          f"{report['episodes_per_s']:.2f} episodes/s, "
          f"{100 * report['env_time_share']:.0f}% in env step+render; "
          f"env alone {report['env_only_episodes_per_s']:.1f} episodes/s")  # fmt: skip
    print(f"{'stream':<12}{'first':>9}{'last':>9}")
    for k, (a, b) in losses.items():
        print(f"{k:<12}{a:9.3f}{b:9.3f}")
    print(
        f"count acc (last frame, static+2) {report['count_acc_last_frame']:.3f}",
        f"vs chance {count_chance:.3f}",
    )
    print(
        f"exists acc (last frame, static+2) {report['exists_acc_last_frame']:.3f}",
        f"vs chance {exists_chance:.3f};",
        f"over all (shape, colour) pairs, balanced, {report['exists_pairs_acc_last_frame']:.3f} vs chance 0.500",
    )
    print("success rate (static+2) per frame:", *(f"{v:.3f}" for v in report["success_rate_static2"]))


if __name__ == "__main__":
    main()
