"""How much of the better sweep's direction the model's own first answer can tell (docs/learning.md).

``python -m circumspect_train.directions --checkpoint runs/<run>/checkpoint.pt`` runs, on
train-split episodes (for fitting) and val-split episodes (for scoring; never the test
split's), both sweeps of the checkpoint's largest move, static +m and static −m, from the
same start views, and keeps each one's S (τ = 0.1 m) and δ over frames 2–6. It also keeps
what the model knows after frame 1: each of the 48 pairs' presence probability and
camera-base position, the Q head's values of ±m, the coverage input's share of the area that
±m would show first, and the summed x of the objects it enumerates. On the train episodes it
fits a small predictor of which sweep has the lower δ (the reward's own measure; and, for
comparison, the higher S, which reads the labels), antisymmetric under the mirror image
(x → −x swaps the sweeps, so it has no direction of its own). On the val episodes it reports
each rule's S gain over static +m from sweeping the way it says, with a 95 % cluster-bootstrap
interval (the env batches as clusters), and how often it picks the better sweep: the Q head's
first choice between ±m, ``sweep-toward``'s rule, the coverage input, the two fits, always −m,
and the hindsight bounds.

A fitted predictor that gains no more than the Q head says that the Q head already takes what
the first answer tells about the direction; one that gains more says how much a better learner
of the same inputs could take. It trains nothing of the model and writes ``directions.json``
under ``--out``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

import circumspect as cs
from circumspect_train import stats, streams
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import frame_input, largest_moves, pick_device, rig_for, visit
from circumspect_train.evaluate import (
    EARLY_FRAMES,
    batch_size,
    early_mean,
    episode_batches,
    evaluate_policy,
    load_trained,
    trained_env,
)
from circumspect_train.model import DirectionHead, DirectionInputs, SceneModel
from circumspect_train.probe import PROBE_TAU, CheckpointProbeArgs


@dataclass
class DirectionArgs(CheckpointProbeArgs):
    """Arguments of the direction probe."""

    checkpoint: str = "runs/demo__occluder__s1/checkpoint.pt"
    """Checkpoint written by ``circumspect-train`` (with the per-pair readout)."""
    out: str = "results/directions"
    """Output directory (directions.json)."""
    train_episodes: int = 3072
    """Train-split episodes the predictors are fitted on."""
    val_episodes: int = 512
    """Val-split episodes every rule is scored on."""
    fit_steps: int = 1500
    """Full-batch Adam steps of each fit."""
    fit_lr: float = 3e-3
    """Learning rate of the fits."""
    weight_decay: float = 1e-3
    """Adam weight decay of the fits."""
    hidden: int = 32
    """Width of the fitted per-pair MLP."""


class Sweeps(NamedTuple):
    """N episodes: what the model knows after frame 1, and how both sweeps went from there."""

    pairs: torch.Tensor
    """[N, 48, 4] each pair's presence probability and camera-base x, y, z after frame 1."""
    cues: torch.Tensor
    """[N, 2] of +m minus −m: the Q head's value and the coverage input's share (0 without one)."""
    enumerated_x: np.ndarray
    """[N] the summed camera-base x of the objects enumerated after frame 1 (sweep-toward's cue)."""
    success: np.ndarray
    """[N, 2] S at τ = 0.1 m of static +m and static −m, mean of frames 2–6."""
    delta: np.ndarray
    """[N, 2] δ of static +m and static −m, mean of frames 2–6."""
    clusters: np.ndarray
    """[N] each episode's env batch."""


@torch.no_grad()
def collect(model: SceneModel, env: cs.BatchEnv, rounds: int, seed: int, progress: bool) -> Sweeps:
    """Both sweeps of ``rounds`` batches of ``env``'s episodes from ``env.reset(seed=seed)`` on,
    and the model's state after frame 1 of each (the batches that ``evaluate_policy`` sees)."""
    if model.config.enumerate_head != "pairs":
        raise ValueError("the direction probe needs the per-pair readout (--enumerate-head pairs)")
    plus, minus = largest_moves(env.actions, "the direction probe")
    move = int(env.actions[plus])  # type: ignore[arg-type]
    device = next(model.parameters()).device
    model.eval()
    model.use_batch_statistics()
    rig = rig_for(model.config, env, device)
    pairs, cues, enumerated_x = [], [], []
    for r in range(rounds):
        obs, labels = env.reset(seed=seed) if r == 0 else env.reset()
        visited = visit(None, labels, rig, obs)
        frame = frame_input(obs, labels, None, rig, model.config.depth_scale_m, device, visited)
        out, _ = model.step(frame, None)
        queries = streams.frame_labels(labels, model.config.resolution, device).queries
        heads = model.heads(out.embedding, queries, out.pairs)
        assert out.pairs is not None
        inputs = model.direction_inputs(out.embedding, out.q, out.pairs, frame.lookahead, (plus, minus))
        pairs.append(inputs.pairs.cpu())
        cues.append(inputs.cues.cpu())
        enumerated_x += [float(p[:, 2].sum()) for p in streams.enumerated_objects(heads)]
    runs = [
        evaluate_policy(model, env, f"static{m:+d}", rounds, seed, PROBE_TAU, device, progress) for m in (move, -move)
    ]
    return Sweeps(
        torch.cat(pairs),
        torch.cat(cues),
        np.array(enumerated_x),
        np.stack([early_mean(run["success"]) for run in runs], axis=1),
        np.stack([early_mean(run["delta"]) for run in runs], axis=1),
        episode_batches(rounds * env.num_envs, env.num_envs),
    )


def fit(
    sweeps: Sweeps, target: np.ndarray, steps: int, lr: float, weight_decay: float, hidden: int, use_pairs: bool,
    seed: int,
) -> DirectionHead:  # fmt: skip
    """A :class:`model.DirectionHead` regressed (mean squared error, full batch) on ``target`` [N]
    scaled to unit spread."""
    torch.manual_seed(seed)
    y = torch.as_tensor(target, dtype=torch.float32)
    y = y / y.std().clamp_min(1e-12)
    net = DirectionHead(hidden, use_pairs)
    inputs = DirectionInputs(sweeps.pairs, sweeps.cues)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    for _ in range(steps):
        opt.zero_grad()
        loss = (net(inputs) - y).pow(2).mean()
        loss.backward()
        opt.step()
    return net


def better_plus(sweeps: Sweeps, measure: str) -> np.ndarray:
    """[N] how much better static +m's sweep was than static −m's: in S, or in δ (lower is better)."""
    if measure == "success":
        return sweeps.success[:, 0] - sweeps.success[:, 1]
    return sweeps.delta[:, 1] - sweeps.delta[:, 0]


def score(choose_plus: np.ndarray, sweeps: Sweeps, replicates: int = 4000) -> dict[str, Any]:
    """A rule's sweeps (``choose_plus`` [N] bool): their S gain over static +m, mean of frames
    2–6, with a 95 % cluster-bootstrap interval, and the share of the episodes whose sweeps
    differ in S in which it chose the better one."""
    chosen = np.where(choose_plus, sweeps.success[:, 0], sweeps.success[:, 1])
    gain = stats.cluster_bootstrap(chosen, sweeps.success[:, 0], sweeps.clusters, replicates=replicates)
    diff = better_plus(sweeps, "success")
    differ = diff != 0
    agrees = float(np.mean(choose_plus[differ] == (diff[differ] > 0))) if differ.any() else float("nan")
    return {"gain": [gain.mean, gain.low, gain.high], "agrees": agrees, "plus_share": float(np.mean(choose_plus))}


def probe(args: DirectionArgs) -> dict[str, Any]:
    """Collect both splits' sweeps, fit, score every rule on the val episodes, write and print."""
    torch.set_num_threads(args.threads)
    device = pick_device(args.device)
    model, payload = load_trained(Path(args.checkpoint), device, args.last_weights)
    setup = payload["state"]["args"]["setup"]
    data = {}
    for split, episodes in (("train", args.train_episodes), ("val", args.val_episodes)):
        num_envs = batch_size(args.num_envs, episodes)
        env = trained_env(model, payload, setup, num_envs, args.seed, split)
        data[split] = collect(model, env, -(-episodes // num_envs), args.seed, args.progress)
    fit_on, val = data["train"], data["val"]
    rules: dict[str, np.ndarray] = {
        "Q head (+m vs −m)": val.cues[:, 0].numpy() >= 0,
        "sweep-toward": val.enumerated_x >= 0,
        "coverage input": val.cues[:, 1].numpy() >= 0,
        "always −m": np.zeros(len(val.clusters), dtype=bool),
    }
    for k, (measure, use_pairs) in enumerate((("delta", False), ("delta", True), ("success", True))):
        net = fit(
            fit_on, better_plus(fit_on, measure), args.fit_steps, args.fit_lr, args.weight_decay, args.hidden,
            use_pairs, args.seed + k,
        )  # fmt: skip
        with torch.no_grad():
            rules[f"fit on {'δ' if measure == 'delta' else 'S'}, {'pairs + cues' if use_pairs else 'cues'}"] = (
                net(DirectionInputs(val.pairs, val.cues)).numpy() >= 0
            )
    rules["hindsight on δ"] = better_plus(val, "delta") >= 0
    rules["hindsight on S"] = better_plus(val, "success") >= 0
    result = {
        "args": asdict(args),
        "setup": setup,
        "trained_updates": payload["state"]["update"],
        "episodes": {"train": len(fit_on.clusters), "val": len(val.clusters)},
        "frames": list(EARLY_FRAMES),
        "static_plus": float(val.success[:, 0].mean()),
        "rules": {name: score(choice, val) for name, choice in rules.items()},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "directions.json").write_text(json.dumps(result, indent=2))
    print(format_result(result))
    return result


def format_result(result: dict[str, Any]) -> str:
    """The probe's table: per rule, its S gain over static +m on the val episodes, its
    agreement with the better sweep and how often it chose +m."""
    lines = [
        f"{result['setup']} setup, {result['trained_updates']} updates: {result['episodes']['val']} val episodes "
        f"(fits on {result['episodes']['train']} train episodes); static +m S {result['static_plus']:.3f} "
        f"(frames {result['frames'][0]}–{result['frames'][1]})",
        f"{'rule':<24} {'S gain over static +m':>30} {'agrees':>7} {'+m':>5}",
    ]
    for name, s in result["rules"].items():
        mean, low, high = s["gain"]
        agrees, plus = 100 * s["agrees"], 100 * s["plus_share"]
        lines.append(f"{name:<24} {mean:>+9.4f} [{low:+.4f}, {high:+.4f}] {agrees:>6.0f}% {plus:>4.0f}%")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``python -m circumspect_train.directions``."""
    run_cli(lambda: probe(parse(DirectionArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
