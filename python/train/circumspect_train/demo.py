"""The small end-to-end experiment: train ``small`` and evaluate every policy on both setups.

``circumspect-demo --out results/`` trains one model per setup (plain, occluder) on live
scenes, evaluates random, static +1/+2/+5, greedy and oracle on held-out scenes, writes
``results/<setup>/`` (success.csv, streams.csv, eval.json, success.png, delta.png) plus
``results/summary.csv`` / ``summary.json``, and prints the success-rate tables. The defaults
fit in about 15 minutes on a 2-core CPU; ``--quick`` runs a few updates only (for tests).
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from circumspect_train.cli import parse, run_cli
from circumspect_train.evaluate import POLICIES, EvalArgs, evaluate, format_table
from circumspect_train.train import Args, run_name, train


@dataclass
class DemoArgs:
    """Arguments of the demo experiment."""

    out: str = "results"
    """Output directory."""
    runs_dir: str = "runs"
    """Where the training runs (logs, checkpoints) go."""
    setups: tuple[str, ...] = ("plain", "occluder")
    """Scene setups, one trained model each."""
    seed: int = 1
    """Training seed (the run names carry it)."""
    updates: int = 1500
    """Training updates per setup."""
    max_minutes: float = 4.5
    """Wall-clock cap of each setup's training, minutes."""
    num_envs: int = 16
    """Episodes per training batch."""
    steps: int = 14
    """Frames per episode."""
    resolution: int = 64
    """Square image side, pixels."""
    max_objects: int = 6
    """Most objects per scene."""
    eps_end: float = 0.1
    """ε reached after ``updates`` updates: the demo's ε decay is eps_end**(1/updates)."""
    eval_episodes: int = 256
    """Held-out episodes per policy (about 30 s per setup for all six policies on 2 cores)."""
    eval_seed: int = 0
    """Seed of the held-out scene sequence."""
    quick: bool = False
    """Tiny run (a few updates, short episodes) to check the pipeline."""
    threads: int = 2
    """Torch CPU threads."""
    progress: bool = True
    """Show progress bars."""


def run_demo(args: DemoArgs) -> dict[str, Any]:
    """Train and evaluate every setup; returns {setup: eval results}."""
    if args.quick:
        args.updates, args.num_envs, args.steps, args.eval_episodes = 3, 2, 4, 2
    out = Path(args.out)
    summary: dict[str, Any] = {"args": asdict(args), "setups": {}}
    started = time.perf_counter()
    for setup in args.setups:
        t0 = time.perf_counter()
        train_args = Args(
            exp_name="demo",
            runs_dir=args.runs_dir,
            seed=args.seed,
            setup=setup,
            max_objects=args.max_objects,
            resolution=args.resolution,
            steps=args.steps,
            num_envs=args.num_envs,
            updates=args.updates,
            max_minutes=args.max_minutes,
            eps_decay=args.eps_end ** (1.0 / max(1, args.updates)),
            checkpoint_every=max(1, args.updates // 4),
            threads=args.threads,
            progress=args.progress,
        )
        run_dir = train(train_args)
        t_train = time.perf_counter() - t0
        results = evaluate(
            EvalArgs(
                checkpoint=str(Path(args.runs_dir) / run_name(train_args) / "checkpoint.pt"),
                out=str(out / setup),
                policies=POLICIES,
                episodes=args.eval_episodes,
                num_envs=min(16, args.eval_episodes),
                seed=args.eval_seed,
                threads=args.threads,
                title=f"{setup} setup, {args.resolution}×{args.resolution}",
                progress=args.progress,
            )
        )
        train_summary = json.loads((run_dir / "train_summary.json").read_text())
        results["train"] = train_summary
        results["train_seconds"] = t_train
        results["eval_seconds"] = time.perf_counter() - t0 - t_train
        summary["setups"][setup] = results
        print(
            f"\n{setup}: trained {train_summary['updates']} updates in {t_train:.0f} s "
            f"({train_summary['episodes_per_s']:.1f} episodes/s, env share "
            f"{100 * train_summary['env_time_share']:.0f}%), evaluated in {results['eval_seconds']:.0f} s"
        )
        print(format_table(results))
    summary["seconds"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    with (out / "summary.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        steps = args.steps
        writer.writerow(["setup", "policy", *[f"frame_{i + 1}" for i in range(steps)]])
        for setup, results in summary["setups"].items():
            for policy, res in results["policies"].items():
                writer.writerow([setup, policy, *[f"{v:.4f}" for v in res["success_rate"]]])
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\ndemo finished in {summary['seconds']:.0f} s; results in {out}/")
    return summary


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-demo``."""
    run_cli(lambda: run_demo(parse(DemoArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
