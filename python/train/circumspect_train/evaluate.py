"""Evaluate a trained model on held-out scenes under several camera policies (docs/spec.md, docs/learning.md).

For each policy — ``random``, ``static+1``, ``static+2``, ``static+5``, ``greedy`` (argmax Q)
and ``oracle`` (peek every action, take the one whose next frame gives the lowest true δ),
and on request ``static±K`` for any move K of the action set, ``sweep-oracle`` (a bound on
what choosing a sweep's direction can buy: at the first move, the one of ±5 whose next frame
gives the lower true δ, then that move on every frame) and ``sweep-toward`` (a fixed rule:
at the first move, ±5 toward the side of the objects the model enumerates after frame 1, then
that move on every frame), and the learned policy's two parts apart: ``greedy-unvisited``
(argmax Q over the moves to views the episode has not seen yet) and ``sweep-greedy`` (greedy's
first move, then that move on every frame) — every policy sees the same scenes,
from the same start views, with the same queries: episode ``e`` is the same for all of them.
Scenes come from the ``test`` split (``val`` for choosing settings and checkpoints; neither is
ever trained on). Batchnorm normalises with the statistics of the current frame's batch of
episodes, as in training
(:meth:`SceneModel.use_batch_statistics`). The random policy runs with ``random_seeds``
seeds and its per-episode results are their mean.

After each of the T frames it records the enumerate stream's success rate S
(``circumspect.success_rate_batch``, positions in the current camera-base frame) at τ = 0.1,
0.2, 0.3 m and ∞ (only shape and colour count), δ, the enumerate metrics (matched position
error, shape and colour accuracy, precision, recall) and every stream's accuracy or error,
and the actions. The greedy policy is compared with every other policy on the paired
per-episode differences, with 95 % intervals of a bootstrap that resamples 16-env batches and
Holm's correction across the baselines (``stats.py``). Written under ``--out``:

- ``episodes.csv``: ``policy,episode,frame,success,delta``, one row per policy, episode and
  frame 1..T (S at τ = ``--tau``), the raw results behind every number;
- ``actions.csv``: ``policy,episode,frame,action,move``, the move each policy made after frames
  1..T−1 of each episode (an index into the action set, and its step in views; the random
  policy's: its first seed's run);
- ``success.csv`` (S per policy, τ and frame), ``streams.csv``, ``eval.json`` (everything,
  with the comparisons and the action histograms per frame);
- ``success.png`` (S against frames seen, with 95 % bands), ``delta.png`` and
  ``trajectories.png`` (a few scenes from above: each policy's views in order and what it
  enumerated at two frames, against the true objects);
- with ``--record K``, ``recordings/<policy>/episode-XXXX.mcap``: the first K episodes of every
  policy as Foxglove recordings (``record.py``: per frame the view, its pose and calibration,
  the true and the enumerated objects, δ and S).
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import circumspect as cs
from circumspect_train import checkpoint, output_lock, stats, streams
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import (
    BatchArgs,
    frame_input,
    largest_moves,
    make_env,
    peek_next_delta,
    pick_device,
    rig_for,
    visit,
)
from circumspect_train.geometry import Rig, Visits
from circumspect_train.jobs import progress_bar
from circumspect_train.model import ModelState, SceneModel, StepOutput
from circumspect_train.plots import plot_delta, plot_success, plot_trajectories

POLICIES = ("random", "static+1", "static+2", "static+5", "greedy", "oracle")
BASELINES = ("random", "static+1", "static+2", "static+5")
"""The policies the learned greedy policy must beat (Holm's correction runs across them)."""
TAUS = (0.1, 0.2, 0.3, float("inf"))
"""Position tolerances of the reported success rates, metres (at ∞ only shape and colour count)."""
EARLY_FRAMES = (2, 6)
"""Frames (1-based, inclusive) over which the head start is measured."""


@dataclass
class EvalArgs(BatchArgs):
    """Arguments of an evaluation."""

    checkpoint: str = "runs/circumspect__plain__s1/checkpoint.pt"
    """Checkpoint written by ``circumspect-train``."""
    out: str = "results"
    """Output directory (episodes.csv, actions.csv, success.csv, streams.csv, eval.json and the plots)."""
    policies: tuple[str, ...] = POLICIES
    """Policies to evaluate (any of random, static+1, static+2, static+5, static±K, greedy, oracle,
    sweep-oracle, the one-step oracle's choice between ±5 at the first move kept all episode,
    sweep-toward, ±5 toward the side of the objects enumerated after frame 1 kept all episode,
    greedy-unvisited, argmax Q over the moves to views not seen yet, and sweep-greedy, greedy's
    first move kept all episode)."""
    episodes: int = 512
    """Episodes per policy (rounded up to whole batches)."""
    split: str = "test"
    """Scene split: ``test`` for reported numbers, ``val`` for choosing settings and checkpoints."""
    seed: int = 0
    """Seed of the evaluated scene sequence (scenes, start views, queries)."""
    random_seeds: int = 3
    """Seeds of the random policy; its per-episode results are the mean over them."""
    setup: str | None = None
    """Scene setup; default the one the checkpoint was trained on."""
    tau: float = 0.1
    """Position tolerance of a correct enumerated object, metres (episodes.csv, comparisons)."""
    trajectories: int = 4
    """Scenes shown in trajectories.png (0: no plot)."""
    record: int = 0
    """Episodes per policy (the first K) written as Foxglove MCAP files to
    OUT/recordings/<policy>/episode-XXXX.mcap: per frame (log time frame × 1 s) the view (rgb,
    depth, mask), its pose (/tf) and calibration, the true (/scene) and enumerated (/predicted)
    objects in the world frame, and δ and S (/metrics). The random policy's are its first
    seed's run. 0: none."""
    replicates: int = 4000
    """Bootstrap replicates."""
    source: str = "live"
    """``live`` or a dataset directory."""
    backend: str | None = None
    """Renderer backend passed to the env."""
    view_cache: int = cs.DEFAULT_VIEW_CACHE
    """Views kept per env for revisits (``BatchEnv(view_cache=...)``); the oracle's lookahead
    and revisits are copied, not rendered again. 0 renders every frame."""
    device: str = "auto"
    """``auto`` (CUDA if available), ``cpu`` or ``cuda[:N]``."""
    last_weights: bool = False
    """Evaluate the last update's weights, not their running average (a checkpoint trained
    with ``--ema-decay 0`` holds only those)."""
    direction_hold: int | None = None
    """With a checkpoint that has the direction head: act on its first prediction for this many
    decisions instead of the checkpoint's own ``direction_hold``."""
    title: str | None = None
    """Plot title; default names the setup."""
    progress: bool = True
    """Show a tqdm progress bar."""


def _static_move(policy: str) -> int:
    return int(policy.removeprefix("static"))


def choose_actions(
    policy: str,
    out: StepOutput,
    env: cs.BatchEnv,
    model: SceneModel,
    state: ModelState,
    views: torch.Tensor,
    visited: Visits | None,
    rig: Rig | None,
    rng: np.random.Generator,
    device: torch.device,
) -> np.ndarray:
    """The next action index of every env under ``policy``."""
    batch = env.num_envs
    if policy == "random":
        return rng.integers(env.n_actions, size=batch)
    if policy.startswith("static"):
        move = _static_move(policy)
        if move not in env.actions:
            raise ValueError(f"policy {policy}: move {move} is not in the action set {env.actions}")
        return np.full(batch, env.actions.index(move), dtype=np.int64)
    if policy in ("greedy", "sweep-greedy"):  # sweep-greedy: evaluate_policy keeps the first move
        return model.policy_q(out).argmax(dim=1).cpu().numpy()
    if policy == "greedy-unvisited":
        # The learned Q head's best move among those to views not seen yet this episode (all
        # moves where every one leads to a seen view).
        if visited is None or rig is None or rig.view_table is None:
            raise ValueError(f"policy {policy}: needs a model with a camera rig (odometry)")
        fresh = visited.counts.gather(1, rig.view_table[views.to(rig.device)]) == 0  # [B, A]
        fresh |= ~fresh.any(dim=1, keepdim=True)
        q = model.policy_q(out).to(fresh.device).masked_fill(~fresh, float("-inf"))
        return q.argmax(dim=1).cpu().numpy()
    if policy == "oracle":
        # The one-step oracle: per env, the action whose next view gives the lowest δ.
        return peek_next_delta(model, env, state, views, visited, rig, device).argmin(dim=0).cpu().numpy()
    if policy == "sweep-oracle":
        # The one-step oracle between the two largest moves (+m first on a tie); evaluate_policy
        # keeps the move it picks at the first frame for the whole episode. Every action is
        # peeked, not just these two: the peek's batchnorm normalises over all of them, so the
        # two δ are exactly the ones the oracle compares.
        right, left = largest_moves(env.actions, f"policy {policy}")
        next_delta = peek_next_delta(model, env, state, views, visited, rig, device)
        return np.where((next_delta[right] <= next_delta[left]).cpu().numpy(), right, left)
    raise ValueError(
        f"unknown policy {policy!r}; choose from {POLICIES}, greedy-unvisited, {', '.join(SWEEPS)} or static±K"
    )


SWEEPS = ("sweep-oracle", "sweep-toward", "sweep-greedy")
"""Policies that choose their first move (±max, or greedy's) and then make it on every frame."""


def sweep_toward(preds: list[np.ndarray], right: int, left: int) -> np.ndarray:
    """``sweep-toward``'s first move per env: ``left`` where the objects the model enumerates
    ([P_b, 5] rows of shape, colour, x, y, z in the camera-base frame) lie left of the view
    axis on balance (summed x < 0), else ``right`` (+m takes the camera to its right, so toward
    positive x; no object or a balance of 0 also takes +m)."""
    return np.array([left if p[:, 2].sum() < 0 else right for p in preds], dtype=np.int64)


@torch.no_grad()
def evaluate_policy(
    model: SceneModel,
    env: cs.BatchEnv,
    policy: str,
    rounds: int,
    seed: int,
    tau: float,
    device: torch.device,
    progress: bool,
    taus: tuple[float, ...] = TAUS,
    keep_trajectories: int = 0,
    policy_seed: int | None = None,
    keep_frames: bool = False,
) -> dict[str, Any]:
    """Per-episode and per-frame success rate (at ``tau`` and every τ of ``taus``), δ, stream
    and enumerate metrics and actions of ``policy`` over ``rounds`` batches of the env's
    scenes from ``env.reset(seed=seed)`` on; the random policy draws from ``policy_seed``
    (default ``seed``). With ``keep_trajectories`` > 0, the views and the enumerated objects
    of that many first episodes are kept too; with ``keep_frames`` also their scene, every
    frame's observation (rgb, depth, mask), S and δ, and the actions (``record.py``)."""
    model.eval()
    model.use_batch_statistics()
    rig = rig_for(model.config, env, device)
    rng = np.random.default_rng(seed if policy_seed is None else policy_seed)
    steps, batch = env.steps, env.num_envs
    n = rounds * batch
    success = np.zeros((n, steps))
    success_at = {t: np.zeros((n, steps)) for t in taus}
    deltas = np.zeros_like(success)
    actions_taken = np.zeros((n, steps - 1), dtype=np.int64)
    metrics: dict[str, np.ndarray] = {}
    trajectories: list[dict[str, Any]] = []
    for r in progress_bar(range(rounds), desc=policy, disable=not progress, leave=False):
        obs, labels = env.reset(seed=seed) if r == 0 else env.reset()
        rows = slice(r * batch, (r + 1) * batch)
        state: ModelState | None = None
        previous: torch.Tensor | None = None
        visited: Visits | None = None
        kept = [
            {"scene_index": sc.index, "views": [], "predicted": [], "truth": []}
            | ({"scene": sc, "rgb": [], "depth": [], "mask": [], "success": [], "delta": [], "actions": []}
               if keep_frames else {})
            for sc in (env.scenes()[: max(0, keep_trajectories - r * batch)])
        ]  # fmt: skip
        for i in range(steps):
            lab = streams.frame_labels(labels, model.config.resolution, device)
            visited = visit(visited, labels, rig, obs)
            frame = frame_input(obs, labels, previous, rig, model.config.depth_scale_m, device, visited)
            views = torch.as_tensor(np.asarray(labels["view"]), device=device)
            out, state = model.step(frame, state)
            heads = model.heads(out.embedding, lab.queries, out.pairs)
            preds, truths = streams.enumerated_objects(heads), streams.true_objects(labels)
            success[rows, i] = cs.success_rate_batch(preds, truths, tau)
            for t in taus:
                success_at[t][rows, i] = cs.success_rate_batch(preds, truths, t)
            deltas[rows, i] = streams.delta(streams.stream_losses(heads, lab)).cpu().numpy()
            frame_metrics = streams.stream_metrics(heads, lab, model.config.resolution)
            frame_metrics |= streams.enumerate_metrics(preds, truths, tau)
            for name, value in frame_metrics.items():
                metrics.setdefault(name, np.zeros_like(success))[rows, i] = value
            for b, traj in enumerate(kept):
                traj["views"].append(int(labels["view"][b]))
                traj["predicted"].append(preds[b].tolist())
                traj["truth"].append(truths[b].tolist())
                if keep_frames:
                    for key in ("rgb", "depth", "mask"):
                        traj[key].append(np.array(obs[key][b]))
                    traj["success"].append(float(success[r * batch + b, i]))
                    traj["delta"].append(float(deltas[r * batch + b, i]))
            if i == steps - 1:
                break
            if policy in SWEEPS and i > 0:
                actions = actions_taken[rows, 0]  # a sweep: the first move, every frame
            elif policy == "sweep-toward":
                actions = sweep_toward(preds, *largest_moves(env.actions, f"policy {policy}"))
            else:
                actions = choose_actions(policy, out, env, model, state, views, visited, rig, rng, device)
            actions_taken[rows, i] = actions
            for b, traj in enumerate(kept if keep_frames else []):
                traj["actions"].append(int(actions[b]))
            obs, labels = env.step(actions)
            previous = views
        trajectories += kept
    return {
        "success": success,
        "success_at": success_at,
        "delta": deltas,
        "actions": actions_taken,
        "metrics": metrics,
        "trajectories": trajectories,
    }


def early_mean(values: np.ndarray) -> np.ndarray:
    """[N, T] per-episode values → [N] their mean over :data:`EARLY_FRAMES`."""
    first, last = EARLY_FRAMES
    return values[:, first - 1 : last].mean(axis=1)


def compare(
    per_episode: dict[str, dict[str, np.ndarray]], clusters: np.ndarray, replicates: int, seed: int = 0
) -> dict[str, Any]:
    """The greedy policy against every other policy: paired bootstrap intervals of the mean
    difference (greedy − other) of S (frames 2–6 mean, frame T, each frame) and of δ (frames
    2–6 mean, each frame; lower is better, so the difference is other − greedy), with Holm's
    correction across :data:`BASELINES` for the two early-frame summaries."""
    if "greedy" not in per_episode:
        return {}
    greedy = per_episode["greedy"]
    out: dict[str, Any] = {}
    for other, res in per_episode.items():
        if other == "greedy":
            continue

        def boot(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
            return stats.cluster_bootstrap(a, b, clusters, replicates=replicates, seed=seed).as_dict()

        out[other] = {
            "success_early": boot(early_mean(greedy["success"]), early_mean(res["success"])),
            "success_last": boot(greedy["success"][:, -1], res["success"][:, -1]),
            "delta_early": boot(early_mean(res["delta"]), early_mean(greedy["delta"])),
            "success_per_frame": [
                boot(greedy["success"][:, i], res["success"][:, i]) for i in range(greedy["success"].shape[1])
            ],
            "delta_per_frame": [
                boot(res["delta"][:, i], greedy["delta"][:, i]) for i in range(greedy["delta"].shape[1])
            ],
        }
    baselines = [b for b in BASELINES if b in out]
    for key in ("success_early", "delta_early"):
        corrected = stats.holm({b: out[b][key]["p_value"] for b in baselines})
        for b in baselines:
            out[b][key]["holm"] = corrected[b]
    return out


def write_results(results: dict[str, Any], per_episode: dict[str, dict[str, np.ndarray]], out_dir: Path) -> None:
    """episodes.csv, actions.csv, success.csv, streams.csv and eval.json under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    steps = results["steps"]
    moves = results["actions"]
    with (out_dir / "actions.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "episode", "frame", "action", "move"])
        for policy, res in per_episode.items():
            taken = res["actions"]
            for e in range(taken.shape[0]):
                for i in range(steps - 1):
                    writer.writerow([policy, e, i + 1, int(taken[e, i]), moves[int(taken[e, i])]])
    with (out_dir / "episodes.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "episode", "frame", "success", "delta"])
        for policy, res in per_episode.items():
            success, delta = res["success"], res["delta"]
            for e in range(success.shape[0]):
                for i in range(steps):
                    writer.writerow([policy, e, i + 1, f"{success[e, i]:.6g}", f"{delta[e, i]:.6g}"])
    with (out_dir / "success.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "tau_m", *[f"frame_{i + 1}" for i in range(steps)]])
        for policy, res in results["policies"].items():
            for tau, values in res["success_at"].items():
                writer.writerow([policy, tau, *[f"{v:.4f}" for v in values]])
    with (out_dir / "streams.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "metric", "mean_over_frames", "first_frame", "last_frame"])
        for policy, res in results["policies"].items():
            rows = {"delta": res["delta"], **res["streams"]}
            for metric, values in rows.items():
                arr = np.asarray(values, dtype=np.float64)
                mean = float(np.nanmean(arr)) if np.isfinite(arr).any() else float("nan")
                writer.writerow([policy, metric, f"{mean:.4f}", f"{arr[0]:.4f}", f"{arr[-1]:.4f}"])
    (out_dir / "eval.json").write_text(json.dumps(results, indent=2))


def batch_size(num_envs: int, episodes: int) -> int:
    """Envs per batch of an evaluation of ``episodes`` episodes asked to run ``num_envs`` at a
    time: at most ``episodes``, and at least 2 (batchnorm)."""
    return max(2, min(num_envs, episodes))


def episode_batches(episodes: int, batch: int) -> np.ndarray:
    """[episodes] the batch (bootstrap cluster) of every episode, run ``batch`` at a time."""
    return np.arange(episodes) // batch


def read_episodes(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """``episodes.csv`` (:func:`write_results`) → {policy: {"success": [N, T], "delta": [N, T]}}."""
    rows: dict[str, dict[int, dict[int, tuple[float, float]]]] = {}
    with path.open() as fh:
        for row in csv.DictReader(fh):
            rows.setdefault(row["policy"], {}).setdefault(int(row["episode"]), {})[int(row["frame"])] = (
                float(row["success"]),
                float(row["delta"]),
            )
    out = {}
    for policy, episodes in rows.items():
        table = np.array([[episodes[e][f] for f in sorted(episodes[e])] for e in sorted(episodes)])
        out[policy] = {"success": table[..., 0], "delta": table[..., 1]}
    return out


def _nanmean(values: np.ndarray) -> list[float]:
    """Per-frame means over the episodes (rows) of a metric that is NaN where an episode leaves
    it undefined (no matched object, say), and NaN for a frame where no episode defines it,
    without the warning ``np.nanmean`` gives there."""
    defined = ~np.isnan(values)
    counts = defined.sum(axis=0)
    sums = np.where(defined, values, 0.0).sum(axis=0)
    means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return [float(v) for v in means]


def summarise(run: dict[str, Any], clusters: np.ndarray, n_actions: int, replicates: int) -> dict[str, Any]:
    """Per-frame means (with 95 % bands of S and δ) of one policy's run of :func:`evaluate_policy`."""

    def band(values: np.ndarray) -> list[list[float]]:
        zeros = np.zeros(values.shape[0])
        cis = [
            stats.cluster_bootstrap(values[:, i], zeros, clusters, replicates=replicates)
            for i in range(values.shape[1])
        ]
        return [[c.low for c in cis], [c.high for c in cis]]

    actions = run["actions"]
    return {
        "success_rate": run["success"].mean(axis=0).tolist(),
        "success_band": band(run["success"]),
        "success_at": {str(t): v.mean(axis=0).tolist() for t, v in run["success_at"].items()},
        "delta": run["delta"].mean(axis=0).tolist(),
        "delta_band": band(run["delta"]),
        "success_early": float(early_mean(run["success"]).mean()),
        "delta_early": float(early_mean(run["delta"]).mean()),
        "streams": {name: _nanmean(values) for name, values in run["metrics"].items()},
        "action_histogram_per_frame": [
            np.bincount(actions[:, i], minlength=n_actions).tolist() for i in range(actions.shape[1])
        ],
    }


def _cell(value: float) -> str:
    """A table cell of width 6: as many decimals (3 at most) as leave a space before the value."""
    text = next((t for t in (f"{value:.{d}f}" for d in (3, 2, 1)) if len(t) <= 5), f"{value:.0f}")
    return f"{text:>6}"


def format_table(results: dict[str, Any]) -> str:
    """Per-frame S (τ = 0.1 m) and mean δ of every policy, and the greedy policy's paired
    differences against each baseline (95 % intervals), as aligned text."""
    steps = results["steps"]
    head = f"{'policy':<10}" + "".join(f"{i + 1:>6}" for i in range(steps)) + "   2-6"
    lines = []
    if "weights" in results:
        which = "their running average" if results["weights"] == "average" else "the last update's"
        lines.append(f"weights: {which}, after {results['trained_updates']} updates")
    for key, caption in (("success_rate", "success rate S (tau = 0.1 m)"), ("delta", "mean δ (sum of stream losses)")):
        lines += [f"{caption}, after each frame:", head]
        early = "success_early" if key == "success_rate" else "delta_early"
        for policy, res in results["policies"].items():
            lines.append(f"{policy:<10}" + "".join(_cell(v) for v in [*res[key], res[early]]))
    comparisons = results.get("comparisons", {})
    if comparisons:
        lines.append("greedy minus baseline, frames 2-6 mean [95% CI] (delta: baseline minus greedy), Holm-adjusted p:")
        for other, c in comparisons.items():
            s, d = c["success_early"], c["delta_early"]
            ps = f" p_holm {s['holm']['p_adjusted']:.3f}" if "holm" in s else ""
            pd = f" p_holm {d['holm']['p_adjusted']:.3f}" if "holm" in d else ""
            lines.append(
                f"  vs {other:<9} S {s['mean']:+.3f} [{s['low']:+.3f}, {s['high']:+.3f}]{ps}   "
                f"δ {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]{pd}"
            )
    return "\n".join(lines)


def evaluate(args: EvalArgs) -> dict[str, Any]:
    """Evaluate every policy of ``args`` and write the outputs; returns the results dict. One
    evaluation at a time writes to an ``--out`` directory (a second one fails at once)."""
    if args.random_seeds < 1:
        raise ValueError(f"random_seeds must be at least 1, got {args.random_seeds}")
    if args.record < 0:
        raise ValueError(f"record must be at least 0, got {args.record}")
    with output_lock.exclusive(Path(args.out), "circumspect-eval"):
        return _evaluate(args)


def load_trained(path: Path, device: torch.device, last_weights: bool = False) -> tuple[SceneModel, dict[str, Any]]:
    """The model of a ``circumspect-train`` checkpoint, on ``device``, and the checkpoint: with
    the running average of its weights where it has one (``--ema-decay``), unless
    ``last_weights``, else the last update's."""
    payload = checkpoint.load(path, map_location=device)
    model = SceneModel(checkpoint.model_config_of(payload)).to(device)
    checkpoint.load_model_state(model, payload, path, averaged=not last_weights)
    return model, payload


def trained_env(
    model: SceneModel,
    payload: dict[str, Any],
    setup: str,
    num_envs: int,
    seed: int,
    split: str,
    source: str = "live",
    backend: str | None = None,
    view_cache: int = cs.DEFAULT_VIEW_CACHE,
) -> cs.BatchEnv:
    """An env of the episodes a checkpoint was trained on (frames, resolution, object counts)
    over the ``split`` scenes of ``setup`` from ``seed``."""
    train_args: dict[str, Any] = payload["state"]["args"]
    return make_env(
        setup=setup,
        num_envs=num_envs,
        steps=train_args["steps"],
        resolution=model.config.resolution[0],
        min_objects=train_args["min_objects"],
        max_objects=model.config.max_objects,
        seed=seed,
        split=split,
        source=source,
        backend=backend,
        view_cache=view_cache,
    )


def _evaluate(args: EvalArgs) -> dict[str, Any]:
    """:func:`evaluate` once ``args.out`` is this process's to write."""
    torch.set_num_threads(args.threads)
    device = pick_device(args.device)
    ckpt_path = Path(args.checkpoint)
    model, payload = load_trained(ckpt_path, device, args.last_weights)
    if args.direction_hold is not None:
        if model.direction is None or args.direction_hold < 1:
            raise ValueError("direction_hold needs a checkpoint with the direction head, and a value of at least 1")
        model.config = replace(model.config, direction_hold=args.direction_hold)
    setup = args.setup or payload["state"]["args"]["setup"]
    num_envs = batch_size(args.num_envs, args.episodes)
    rounds = -(-args.episodes // num_envs)
    env = trained_env(
        model, payload, setup, num_envs, args.seed, args.split, args.source, args.backend, args.view_cache
    )
    clusters = episode_batches(rounds * num_envs, num_envs)
    results: dict[str, Any] = {
        "checkpoint": str(ckpt_path),
        "trained_updates": payload["state"]["update"],
        "weights": checkpoint.weights_kind(payload, averaged=not args.last_weights),
        "setup": setup,
        "split": args.split,
        "episodes": rounds * num_envs,
        "steps": env.steps,
        "tau": args.tau,
        "seed": args.seed,
        "actions": list(env.actions),
        "args": asdict(args),
        "policies": {},
        "seconds": {},
    }
    per_episode: dict[str, dict[str, np.ndarray]] = {}
    trajectories: dict[str, list[dict[str, Any]]] = {}
    write_recordings = _recorder(args, env, ckpt_path) if args.record else None
    for policy in args.policies:
        t0 = time.perf_counter()
        seeds = range(args.random_seeds) if policy == "random" else range(1)
        runs = [
            evaluate_policy(
                model,
                env,
                policy,
                rounds,
                args.seed,
                args.tau,
                device,
                args.progress,
                keep_trajectories=max(args.trajectories, args.record) if k == 0 else 0,
                policy_seed=args.seed + k,
                keep_frames=args.record > 0 and k == 0,
            )  # fmt: skip
            for k in seeds
        ]
        run = runs[0]
        if len(runs) > 1:  # the random policy: per-episode means over its seeds
            run = {
                "success": np.mean([r["success"] for r in runs], axis=0),
                "success_at": {t: np.mean([r["success_at"][t] for r in runs], axis=0) for t in runs[0]["success_at"]},
                "delta": np.mean([r["delta"] for r in runs], axis=0),
                "actions": np.concatenate([r["actions"] for r in runs]),
                "metrics": {k: np.mean([r["metrics"][k] for r in runs], axis=0) for k in runs[0]["metrics"]},
                "trajectories": runs[0]["trajectories"],
            }
        # actions.csv: the random policy's moves are its first seed's (its success and δ the mean)
        per_episode[policy] = {"success": run["success"], "delta": run["delta"], "actions": runs[0]["actions"]}
        results["policies"][policy] = summarise(run, clusters, env.n_actions, args.replicates)
        results["seconds"][policy] = time.perf_counter() - t0
        if write_recordings is not None:  # now, so that one policy's frames are held at a time
            write_recordings(policy, run["trajectories"])
        trajectories[policy] = run["trajectories"][: args.trajectories]
    results["comparisons"] = compare(per_episode, clusters, args.replicates)
    out_dir = Path(args.out)
    write_results(results, per_episode, out_dir)
    title = args.title or f"{setup} setup, {args.split} split"
    policies = results["policies"]
    plot_success(
        {p: (r["success_rate"], r["success_band"]) for p, r in policies.items()}, out_dir / "success.png", title
    )
    plot_delta({p: (r["delta"], r["delta_band"]) for p, r in policies.items()}, out_dir / "delta.png", title)
    if args.trajectories:
        scenes = env_scenes(env, args.seed, min(args.trajectories, num_envs))
        plot_trajectories(scenes, trajectories, env.config, out_dir / "trajectories.png", title)
    return results


def _recorder(args: EvalArgs, env: cs.BatchEnv, ckpt_path: Path) -> Callable[[str, list[dict[str, Any]]], Any]:
    """``write(policy, trajectories)``: that policy's ``--record`` files (``record.py``, which
    needs the mcap packages; imported only when recording, and before any episode runs)."""
    from circumspect_train import record

    meta = {"split": args.split, "seed": str(args.seed), "checkpoint": str(ckpt_path)}
    out = Path(args.out) / "recordings"
    return lambda policy, kept: record.write_recordings(
        out, {policy: kept}, args.record, env.config, env.actions, args.tau, meta
    )


def env_scenes(env: cs.BatchEnv, seed: int, count: int) -> list[cs.Scene]:
    """The first ``count`` scenes of the env's sequence from ``seed`` (the first batch)."""
    env.reset(seed=seed)
    return env.scenes()[:count]


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-eval``."""
    results = run_cli(lambda: evaluate(parse(EvalArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))
    print(format_table(results))


if __name__ == "__main__":
    main()
