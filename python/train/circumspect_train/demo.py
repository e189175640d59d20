"""The small end-to-end experiment: train ``small`` and evaluate every policy on both setups.

``circumspect-demo --out results/`` trains one model per setup (plain, occluder) on live
scenes for a fixed number of updates, evaluates random (3 seeds), static +1/+2/+5, greedy and
oracle on the same 512 test-split episodes, and writes ``results/<setup>/`` (episodes.csv, actions.csv,
success.csv, streams.csv, eval.json, success.png, delta.png, trajectories.png) plus
``results/summary.csv`` / ``summary.json``, and prints the tables with the greedy policy's
paired differences. The two setups run side by side, each in a process of its own with one
torch thread (``--jobs``, ``--threads``). It does a fixed amount of work, so a seed gives the
same numbers on every run, with any ``--jobs`` and on any x86-64 CPU with AVX2 (``numerics``;
docs/learning.md), and a slower machine takes longer rather than training less; the 2-core
VM took 9 to 14 minutes (docs/benchmarks.md, "Demo"). ``--quick`` runs a few updates and
episodes only (for tests).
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
from circumspect_train.jobs import JobArgs, run_jobs
from circumspect_train.train import Args, train_or_continue, training_line

DEMO_UPDATES = 400
"""Training updates per setup in the demo (16 episodes of 14 frames each)."""


@dataclass
class DemoArgs(JobArgs):
    """Arguments of the demo experiment."""

    out: str = "results"
    """Output directory."""
    runs_dir: str = "runs"
    """Where the training runs (logs, checkpoints) go."""
    setups: tuple[str, ...] = ("plain", "occluder")
    """Scene setups, one trained model each."""
    seed: int = 1
    """Training seed (the run names carry it)."""
    preset: str = "small"
    """Model preset (``small``, ``small-paper``, ``paper``)."""
    updates: int = DEMO_UPDATES
    """Training updates per setup (a fixed amount of work, whatever the machine's speed)."""
    eps_end: float = 0.1
    """ε reached after ``updates`` updates: the demo's ε decay is eps_end**(1/updates)."""
    q_target: str = Args.q_target
    """Q target (``circumspect-train --q-target``)."""
    eval_episodes: int = 512
    """Test episodes per policy (the same episodes for every policy)."""
    eval_seed: int = 0
    """Seed of the test scene sequence."""
    random_seeds: int = 3
    """Seeds of the random policy (its results are their mean)."""
    quick: bool = False
    """Tiny run (a few updates, short episodes) to check the pipeline."""
    progress: bool = True
    """Show progress bars."""
    resume: bool = True
    """Keep what an earlier demo with the same settings and code left in ``runs_dir``: a
    finished training run is kept, and a killed one continues from its last checkpoint (a run
    of other settings or code is trained again; the evaluation always runs);
    ``--no-resume`` trains from the start."""


def run_demo(args: DemoArgs) -> dict[str, Any]:
    """Train and evaluate every setup (up to ``args.jobs`` at once); returns {setup: eval results}."""
    if args.quick:
        args.updates, args.num_envs, args.steps, args.eval_episodes = 3, 2, 4, 4
    out = Path(args.out)
    summary: dict[str, Any] = {"args": asdict(args), "setups": {}}
    started = time.perf_counter()
    done = run_jobs(_train_and_evaluate, [(args, setup) for setup in args.setups], args.jobs)
    for setup, results in zip(args.setups, done, strict=True):
        summary["setups"][setup] = results
        trained = training_line(results["train_run"], results["train"], results["train_seconds"])
        print(f"\n{setup}: {trained}, evaluated in {results['eval_seconds']:.0f} s")
        print(format_table(results))
    summary["seconds"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    with (out / "summary.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["setup", "policy", "metric", *[f"frame_{i + 1}" for i in range(args.steps)]])
        for setup, results in summary["setups"].items():
            for policy, res in results["policies"].items():
                writer.writerow([setup, policy, "success", *[f"{v:.4f}" for v in res["success_rate"]]])
                writer.writerow([setup, policy, "delta", *[f"{v:.4f}" for v in res["delta"]]])
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\ndemo finished in {summary['seconds']:.0f} s; results in {out}/")
    return summary


def _train_and_evaluate(job: tuple[DemoArgs, str]) -> dict[str, Any]:
    """One setup of the demo: train (or keep, or continue) its model, then evaluate it."""
    args, setup = job
    t0 = time.perf_counter()
    train_args = Args(
        exp_name="demo",
        runs_dir=args.runs_dir,
        seed=args.seed,
        setup=setup,
        preset=args.preset,
        max_objects=args.max_objects,
        resolution=args.resolution,
        steps=args.steps,
        num_envs=args.num_envs,
        updates=args.updates,
        eps_decay=args.eps_end ** (1.0 / max(1, args.updates)),
        q_target=args.q_target,
        checkpoint_every=max(1, args.updates // 4),
        threads=args.threads,
        progress=args.progress,
    )
    run_dir, how = train_or_continue(train_args, fresh=not args.resume)
    t_train = time.perf_counter() - t0
    results = evaluate(
        EvalArgs(
            checkpoint=str(run_dir / "checkpoint.pt"),
            out=str(Path(args.out) / setup),
            policies=POLICIES,
            episodes=args.eval_episodes,
            num_envs=min(16, args.eval_episodes),
            seed=args.eval_seed,
            random_seeds=args.random_seeds,
            trajectories=0 if args.quick else 4,
            threads=args.threads,
            title=f"{setup} setup, {args.resolution}×{args.resolution}, test split",
            progress=args.progress,
        )
    )
    results["train"] = json.loads((run_dir / "train_summary.json").read_text())
    results["train_seconds"] = t_train
    results["eval_seconds"] = time.perf_counter() - t0 - t_train
    results["train_run"] = how
    return results


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-demo``."""
    run_cli(lambda: run_demo(parse(DemoArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
