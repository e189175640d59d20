"""The longer experiment: several training seeds per setup, a hierarchical bootstrap over seeds
and episodes, and the figure and table of the README.

``circumspect-experiment --out results/experiment`` trains ``seeds`` models per setup (a fixed
number of updates each), evaluates each on its share of ``episodes`` test episodes (the same
episodes for every policy of a seed; each seed its own episodes), and writes per setup:

- ``seed<k>/``: that seed's full evaluation (``circumspect-eval``'s outputs);
- ``experiment.json``: per policy the per-frame mean S and δ over seeds with 95 % bands, and
  the greedy policy's paired differences against every other policy (S over frames 2–6 and
  at frame T, δ over frames 2–6), from a bootstrap that resamples seeds and then 16-env
  batches within each, with Holm's correction across the baselines;
- ``success.png`` and ``delta.png`` with those bands.

Run again after a kill (or to redraw the figures), the same command keeps what is done: the
finished seeds' runs and evaluations are kept, and a killed run continues from its last
checkpoint (``--no-resume`` starts over). A run left by other settings or other code is
trained again, and an evaluation of another checkpoint or of other arguments runs again.

Two seeds run at a time, each in a process of its own with one torch thread (``--jobs``,
``--threads``; ``--jobs`` does not change the numbers): 54 to 70 minutes on the 2-core VM with the
defaults (docs/benchmarks.md, "Experiment"). It does not tune anything: settings come from
the validation split, and this reports on the test split.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from circumspect_train import stats
from circumspect_train.cli import parse, run_cli
from circumspect_train.evaluate import (
    BASELINES,
    POLICIES,
    EvalArgs,
    early_mean,
    episode_batches,
    evaluate,
    read_episodes,
)
from circumspect_train.jobs import JobArgs, run_jobs
from circumspect_train.plots import plot_delta, plot_success
from circumspect_train.train import Args, train_or_continue, training_line


@dataclass
class ExperimentArgs(JobArgs):
    """Arguments of the longer experiment."""

    out: str = "results/experiment"
    """Output directory."""
    runs_dir: str = "runs"
    """Where the training runs go."""
    setups: tuple[str, ...] = ("plain", "occluder")
    """Scene setups."""
    seeds: tuple[int, ...] = (1, 2, 3)
    """Training seeds per setup."""
    preset: str = "small"
    """Model preset."""
    updates: int = 800
    """Training updates per seed (16 episodes of 14 frames each)."""
    eps_end: float = 0.1
    """ε reached after ``updates`` updates."""
    episodes: int = 2048
    """Test episodes per policy and setup, split evenly over the seeds (whole batches)."""
    replicates: int = 2000
    """Bootstrap replicates."""
    progress: bool = True
    """Show progress bars."""
    resume: bool = True
    """Keep what an earlier experiment with the same settings and code left in ``runs_dir`` and
    ``out``: finished training runs and their evaluations are kept, and a killed run continues
    from its last checkpoint, so a kill costs at most a quarter of one seed's training (a run
    of other settings or code is trained again); ``--no-resume`` trains and evaluates every
    seed again."""


def combine(per_seed: list[dict[str, dict[str, np.ndarray]]], num_envs: int, replicates: int) -> dict[str, Any]:
    """Means over seeds and hierarchical bootstrap comparisons of the greedy policy."""
    policies = list(per_seed[0])
    clusters = [episode_batches(s[policies[0]]["success"].shape[0], num_envs) for s in per_seed]
    steps = per_seed[0][policies[0]]["success"].shape[1]
    zeros = [np.zeros(c.shape[0]) for c in clusters]

    def boot(a: list[np.ndarray], b: list[np.ndarray]) -> stats.Comparison:
        return stats.hierarchical_bootstrap(a, b, clusters, replicates=replicates)

    summary: dict[str, Any] = {"policies": {}, "comparisons": {}, "seeds": len(per_seed), "steps": steps}
    for policy in policies:
        entry: dict[str, Any] = {}
        for key in ("success", "delta"):
            per_frame = [boot([s[policy][key][:, i] for s in per_seed], zeros) for i in range(steps)]
            entry[key] = [c.mean for c in per_frame]
            entry[f"{key}_band"] = [[c.low for c in per_frame], [c.high for c in per_frame]]
            entry[f"{key}_early"] = float(np.mean([early_mean(s[policy][key]).mean() for s in per_seed]))
            entry[f"{key}_per_seed_last"] = [float(s[policy][key][:, -1].mean()) for s in per_seed]
        summary["policies"][policy] = entry
    if "greedy" in policies:
        greedy = [s["greedy"] for s in per_seed]
        for other in policies:
            if other == "greedy":
                continue
            them = [s[other] for s in per_seed]

            def pick(runs: list[dict[str, np.ndarray]], key: str, early: bool) -> list[np.ndarray]:
                return [early_mean(r[key]) if early else r[key][:, -1] for r in runs]

            summary["comparisons"][other] = {
                "success_early": boot(pick(greedy, "success", True), pick(them, "success", True)).as_dict(),
                "success_last": boot(pick(greedy, "success", False), pick(them, "success", False)).as_dict(),
                "delta_early": boot(pick(them, "delta", True), pick(greedy, "delta", True)).as_dict(),
            }
        baselines = [b for b in BASELINES if b in summary["comparisons"]]
        for key in ("success_early", "delta_early"):
            corrected = stats.holm({b: summary["comparisons"][b][key]["p_value"] for b in baselines})
            for b in baselines:
                summary["comparisons"][b][key]["holm"] = corrected[b]
    return summary


def format_summary(setup: str, summary: dict[str, Any]) -> str:
    """The experiment's table for one setup as text."""
    steps = summary["steps"]
    lines = [f"{setup}: {summary['seeds']} seeds; S (tau = 0.1 m) after each frame, mean over seeds"]
    lines.append(f"{'policy':<10}" + "".join(f"{i + 1:>6}" for i in range(steps)) + "   2-6")
    for policy, entry in summary["policies"].items():
        cells = "".join(f"{v:6.3f}" for v in entry["success"])
        lines.append(f"{policy:<10}{cells}{entry['success_early']:6.3f}")
    for other, c in summary["comparisons"].items():
        s, d, last = c["success_early"], c["delta_early"], c["success_last"]
        ps = f" p_holm {s['holm']['p_adjusted']:.3f}" if "holm" in s else ""
        lines.append(
            f"  greedy vs {other:<9} S(2-6) {s['mean']:+.3f} [{s['low']:+.3f}, {s['high']:+.3f}]{ps}"
            f"  S({steps}) {last['mean']:+.3f} [{last['low']:+.3f}, {last['high']:+.3f}]"
            f"  δ(2-6) {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]"
        )
    return "\n".join(lines)


EVALUATED = "evaluated.json"
"""The file in a seed's directory that says which checkpoint and arguments its outputs are of."""


def evaluate_once(args: EvalArgs, fresh: bool = False) -> bool:
    """Evaluate, unless ``args.out`` already holds this evaluation (the same arguments and a
    checkpoint with the same bytes, as :data:`EVALUATED` records once every output is
    written) and not ``fresh``. Returns whether it evaluated."""
    marker = Path(args.out) / EVALUATED
    record = {k: v for k, v in asdict(args).items() if k != "progress"}
    record["checkpoint_sha256"] = hashlib.sha256(Path(args.checkpoint).read_bytes()).hexdigest()
    record = json.loads(json.dumps(record))
    if not fresh and marker.is_file() and json.loads(marker.read_text()) == record:
        print(f"{args.out}: evaluated with the same checkpoint and settings, kept", flush=True)
        return False
    marker.unlink(missing_ok=True)  # outputs being rewritten are not the recorded ones any more
    evaluate(args)
    marker.write_text(json.dumps(record, indent=2))
    return True


def run_experiment(args: ExperimentArgs) -> dict[str, Any]:
    """Train and evaluate every seed of every setup (up to ``args.jobs`` at once); returns
    {setup: summary}."""
    out = Path(args.out)
    started = time.perf_counter()
    result: dict[str, Any] = {"args": asdict(args), "episodes_per_seed": per_seed_episodes(args), "setups": {}}
    runs = [(args, setup, k) for setup in args.setups for k in range(len(args.seeds))]
    rates = iter(run_jobs(_train_and_evaluate, runs, args.jobs))  # setup by setup, seed by seed
    for setup in args.setups:
        per_seed = [read_episodes(out / setup / f"seed{seed}" / "episodes.csv") for seed in args.seeds]
        summary = combine(per_seed, args.num_envs, args.replicates)
        summary["train_episodes_per_s"] = [next(rates) for _ in args.seeds]
        result["setups"][setup] = summary
        title = f"{setup} setup, {len(args.seeds)} seeds × {result['episodes_per_seed']} test episodes"
        policies = summary["policies"]
        plot_success({p: (e["success"], e["success_band"]) for p, e in policies.items()}, out / setup / "success.png",
                     title)  # fmt: skip
        plot_delta({p: (e["delta"], e["delta_band"]) for p, e in policies.items()}, out / setup / "delta.png", title)
        (out / setup / "experiment.json").write_text(json.dumps(summary, indent=2))
        print(format_summary(setup, summary))
    result["seconds"] = time.perf_counter() - started
    (out / "experiment.json").write_text(json.dumps(result, indent=2))
    print(f"\nexperiment finished in {result['seconds'] / 60:.1f} min; results in {out}/")
    return result


def per_seed_episodes(args: ExperimentArgs) -> int:
    """Test episodes per seed: ``args.episodes`` split evenly over the seeds, in whole batches."""
    return args.num_envs * max(1, round(args.episodes / len(args.seeds) / args.num_envs))


def _train_and_evaluate(run: tuple[ExperimentArgs, str, int]) -> float:
    """Seed ``args.seeds[k]`` of ``setup``: train (or keep, or continue) its model, then
    evaluate it into ``<out>/<setup>/seed<seed>/`` (or keep that evaluation). Returns its
    training speed, episodes/s."""
    args, setup, k = run
    seed = args.seeds[k]
    train_args = Args(
        exp_name="experiment", runs_dir=args.runs_dir, seed=seed, setup=setup, preset=args.preset,
        resolution=args.resolution, steps=args.steps, num_envs=args.num_envs, max_objects=args.max_objects,
        updates=args.updates, eps_decay=args.eps_end ** (1.0 / args.updates),
        checkpoint_every=max(1, args.updates // 4), threads=args.threads, progress=args.progress,
    )  # fmt: skip
    t0 = time.perf_counter()
    run_dir, how = train_or_continue(train_args, fresh=not args.resume)
    train_summary = json.loads((run_dir / "train_summary.json").read_text())
    print(f"{run_dir}: {training_line(how, train_summary, time.perf_counter() - t0)}", flush=True)
    eval_args = EvalArgs(
        checkpoint=str(run_dir / "checkpoint.pt"), out=str(Path(args.out) / setup / f"seed{seed}"),
        policies=POLICIES, episodes=per_seed_episodes(args), num_envs=args.num_envs, seed=k,
        trajectories=4 if k == 0 else 0,
        threads=args.threads, progress=args.progress, replicates=500,
        title=f"{setup} setup, seed {seed}, test split",
    )  # fmt: skip
    evaluate_once(eval_args, fresh=not args.resume)
    return float(train_summary["episodes_per_s"])


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-experiment``."""
    run_cli(lambda: run_experiment(parse(ExperimentArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
