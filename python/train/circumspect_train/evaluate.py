"""Evaluate a trained model on held-out scenes under several camera policies (paper §IV-A).

For each policy — ``random``, ``static+1``, ``static+2``, ``static+5``, ``greedy`` (argmax Q)
and ``oracle`` (peek every action, take the one whose next frame gives the lowest true δ) —
every policy sees the same test scenes from the same start views. Batchnorm normalises
with the statistics of the current frame's batch of episodes, as in training
(:meth:`SceneModel.use_batch_statistics`). After each of the T frames
we record the enumerate stream's success rate (``circumspect.success_rate_batch``, positions
in the current camera-base frame) and every stream's accuracy or error. Written as
``success.csv``, ``streams.csv``, ``eval.json`` and the plots ``success.png`` (success rate) and
``delta.png`` (mean δ) against frames seen.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import circumspect as cs
from circumspect_train import checkpoint, streams
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import frame_tensor, make_env
from circumspect_train.model import HeadOutputs, LstmState, SceneModel
from circumspect_train.plots import plot_delta, plot_success

POLICIES = ("random", "static+1", "static+2", "static+5", "greedy", "oracle")


@dataclass
class EvalArgs:
    """Arguments of an evaluation."""

    checkpoint: str = "runs/circumspect__plain__s1/checkpoint.pt"
    """Checkpoint written by ``circumspect-train``."""
    out: str = "results"
    """Output directory for success.csv, streams.csv, eval.json, success.png and delta.png."""
    policies: tuple[str, ...] = POLICIES
    """Policies to evaluate (any of random, static+1, static+2, static+5, static+K, greedy, oracle)."""
    episodes: int = 64
    """Held-out episodes per policy (rounded up to whole batches)."""
    num_envs: int = 16
    """Episodes per batch."""
    seed: int = 0
    """Seed of the test scene sequence and of the random policy."""
    setup: str | None = None
    """Scene setup; default the one the checkpoint was trained on."""
    tau: float = 0.1
    """Position tolerance of a correct enumerated object, metres."""
    source: str = "live"
    """``live`` or a dataset directory."""
    backend: str | None = None
    """Renderer backend passed to the env."""
    view_cache: int = cs.DEFAULT_VIEW_CACHE
    """Views kept per env for revisits (``BatchEnv(view_cache=...)``); the oracle's lookahead
    and revisits are copied, not rendered again. 0 renders every frame."""
    device: str = "auto"
    """``auto`` (CUDA if available), ``cpu`` or ``cuda[:N]``."""
    threads: int = 2
    """Torch intra-op CPU threads."""
    title: str | None = None
    """Plot title; default names the setup."""
    progress: bool = True
    """Show a tqdm progress bar."""


def _static_move(policy: str) -> int:
    return int(policy.removeprefix("static"))


def choose_actions(
    policy: str,
    out: HeadOutputs,
    env: cs.BatchEnv,
    model: SceneModel,
    state: LstmState,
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
    if policy == "greedy":
        return out.q.argmax(dim=1).cpu().numpy()
    if policy == "oracle":
        next_delta = np.empty((env.n_actions, batch), dtype=np.float64)
        for a in range(env.n_actions):
            obs, labels = env.peek(np.full(batch, a, dtype=np.int64))
            lab = streams.frame_labels(labels, model.config.resolution, device)
            s, _ = model.step(frame_tensor(obs, model.config.depth_scale_m, device), state)
            peek_out = model.heads(s, lab.queries)
            next_delta[a] = streams.delta(streams.stream_losses(peek_out, lab)).cpu().numpy()
        return next_delta.argmin(axis=0)
    raise ValueError(f"unknown policy {policy!r}; choose from {POLICIES} or static+K")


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
) -> dict[str, Any]:
    """Per-frame success rate, δ and stream metrics of ``policy`` over ``rounds`` batches."""
    model.eval()
    model.use_batch_statistics()
    rng = np.random.default_rng(seed)
    steps = env.steps
    success = np.zeros((rounds * env.num_envs, steps))
    deltas = np.zeros_like(success)
    metrics: dict[str, np.ndarray] = {}
    actions_taken = np.zeros(env.n_actions, dtype=np.int64)
    for r in tqdm(range(rounds), desc=policy, disable=not progress, leave=False):
        obs, labels = env.reset(seed=seed) if r == 0 else env.reset()
        rows = slice(r * env.num_envs, (r + 1) * env.num_envs)
        state = None
        for i in range(steps):
            lab = streams.frame_labels(labels, model.config.resolution, device)
            s, next_state = model.step(frame_tensor(obs, model.config.depth_scale_m, device), state)
            out = model.heads(s, lab.queries)
            success[rows, i] = cs.success_rate_batch(streams.enumerated_objects(out), streams.true_objects(labels), tau)
            deltas[rows, i] = streams.delta(streams.stream_losses(out, lab)).cpu().numpy()
            for name, value in streams.stream_metrics(out, lab, model.config.resolution).items():
                metrics.setdefault(name, np.zeros_like(success))[rows, i] = value
            if i == steps - 1:
                break
            actions = choose_actions(policy, out, env, model, next_state, rng, device)
            actions_taken += np.bincount(actions, minlength=env.n_actions)
            obs, labels = env.step(actions)
            state = next_state
    with np.errstate(all="ignore"):
        stream_table = {
            name: [float(v) for v in (np.nanmean(values, axis=0) if np.isfinite(values).any() else values[0] * np.nan)]
            for name, values in metrics.items()
        }
    return {
        "success_rate": success.mean(axis=0).tolist(),
        "delta": deltas.mean(axis=0).tolist(),
        "streams": stream_table,
        "action_histogram": dict(zip([str(a) for a in env.actions], actions_taken.tolist(), strict=True)),
    }


def write_results(results: dict[str, Any], out_dir: Path, title: str) -> None:
    """success.csv, streams.csv, eval.json, success.png and delta.png under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    policies = results["policies"]
    steps = results["steps"]
    with (out_dir / "success.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", *[f"frame_{i + 1}" for i in range(steps)]])
        for policy, res in policies.items():
            writer.writerow([policy, *[f"{v:.4f}" for v in res["success_rate"]]])
    with (out_dir / "streams.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "metric", "mean_over_frames", "first_frame", "last_frame"])
        for policy, res in policies.items():
            rows = {"delta": res["delta"], **res["streams"]}
            for metric, values in rows.items():
                arr = np.asarray(values, dtype=np.float64)
                mean = float(np.nanmean(arr)) if np.isfinite(arr).any() else float("nan")
                writer.writerow([policy, metric, f"{mean:.4f}", f"{arr[0]:.4f}", f"{arr[-1]:.4f}"])
    (out_dir / "eval.json").write_text(json.dumps(results, indent=2))
    plot_success({p: r["success_rate"] for p, r in policies.items()}, out_dir / "success.png", title)
    plot_delta({p: r["delta"] for p, r in policies.items()}, out_dir / "delta.png", title)


def format_table(results: dict[str, Any]) -> str:
    """The success-rate and mean-δ tables (policies × frames) as aligned text."""
    steps = results["steps"]
    head = f"{'policy':<10}" + "".join(f"{i + 1:>6}" for i in range(steps))
    lines = []
    for key, caption in (("success_rate", "success rate"), ("delta", "mean δ (sum of stream losses)")):
        lines += [f"{caption}, after each frame:", head]
        for policy, res in results["policies"].items():
            lines.append(f"{policy:<10}" + "".join(f"{v:6.3f}" if v < 10 else f"{v:6.2f}" for v in res[key]))
    return "\n".join(lines)


def evaluate(args: EvalArgs) -> dict[str, Any]:
    """Evaluate every policy of ``args`` and write the outputs; returns the results dict."""
    torch.set_num_threads(args.threads)
    device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device)
    ckpt_path = Path(args.checkpoint)
    payload = checkpoint.load(ckpt_path, map_location=device)
    config = checkpoint.model_config_of(payload)
    model = SceneModel(config).to(device)
    checkpoint.load_model_state(model, payload, ckpt_path)
    train_args: dict[str, Any] = payload["state"]["args"]
    setup = args.setup or train_args["setup"]
    num_envs = max(2, min(args.num_envs, args.episodes))
    rounds = -(-args.episodes // num_envs)
    env = make_env(
        setup=setup,
        num_envs=num_envs,
        steps=train_args["steps"],
        resolution=config.resolution[0],
        min_objects=train_args["min_objects"],
        max_objects=config.max_objects,
        seed=args.seed,
        split="test",
        source=args.source,
        backend=args.backend,
        view_cache=args.view_cache,
    )
    results: dict[str, Any] = {
        "checkpoint": str(ckpt_path),
        "trained_updates": payload["state"]["update"],
        "setup": setup,
        "episodes": rounds * num_envs,
        "steps": env.steps,
        "tau": args.tau,
        "seed": args.seed,
        "args": asdict(args),
        "policies": {},
        "seconds": {},
    }
    for policy in args.policies:
        t0 = time.perf_counter()
        results["policies"][policy] = evaluate_policy(
            model, env, policy, rounds, args.seed, args.tau, device, args.progress
        )
        results["seconds"][policy] = time.perf_counter() - t0
    write_results(results, Path(args.out), args.title or f"{setup} setup")
    return results


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-eval``."""
    results = run_cli(lambda: evaluate(parse(EvalArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))
    print(format_table(results))


if __name__ == "__main__":
    main()
