"""Which streams' one-step losses make the learned policy turn back (docs/learning.md).

``python -m circumspect_train.turning --checkpoint runs/<run>/checkpoint.pt`` follows the
checkpoint's greedy policy (``SceneModel.policy_q``) on val-split episodes (never the test
split's), and at every decision 2..``frames`` that follows a ±m move (m the largest move) it
peeks both the move that continues the sweep and the one that reverses it. For each it keeps,
per stream, how much lower the next frame's loss is after reversing than after continuing
(positive: that stream's part of the one-step reward pays for turning back), the same for δ
(their sum, what the peek targets rank by) and S at τ = 0.1 m (what the demo reports), and
groups the decisions by what greedy did there: reversed, continued, or another move. It
writes ``turning.json`` under ``--out`` and prints the table; it trains nothing.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import circumspect as cs
from circumspect_train import streams
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import frame_input, largest_moves, pick_device, rig_for, visit
from circumspect_train.evaluate import batch_size, load_trained, trained_env
from circumspect_train.model import SceneModel
from circumspect_train.probe import CheckpointProbeArgs, peeked_outcomes

MEASURES = ("delta", "success", *streams.STREAMS)
"""Per decision: δ, S and each stream's loss, as reversing's gain over continuing."""
GROUPS = ("reverses", "continues", "other")
"""What greedy did at the decision."""


@dataclass
class TurningArgs(CheckpointProbeArgs):
    """Arguments of the turning-back probe."""

    checkpoint: str = "runs/demo__occluder__s1/checkpoint.pt"
    """Checkpoint written by ``circumspect-train``."""
    out: str = "results/turning"
    """Output directory (turning.json)."""
    episodes: int = 256
    """Val-split episodes whose greedy paths are followed."""
    frames: int = 6
    """Decisions per episode looked at: after frames 2..FRAMES (each follows a move)."""


@torch.no_grad()
def collect(model: SceneModel, env: cs.BatchEnv, rounds: int, frames: int, seed: int, progress: bool) -> dict:
    """Along ``rounds`` batches of greedy episodes of ``env`` (from ``env.reset(seed=seed)`` on),
    at each decision after frames 2..``frames`` whose previous move was ±m: reversing's gain
    over continuing in every measure (:data:`MEASURES`), grouped by greedy's move
    (:data:`GROUPS`). Returns {group: {measure: [values]}}."""
    if not 2 <= frames < env.steps:
        raise ValueError(f"frames must be in 2..{env.steps - 1}, got {frames}")
    plus, minus = largest_moves(env.actions, "the turning-back probe")
    model.eval()
    model.use_batch_statistics()
    device = next(model.parameters()).device
    config = model.config
    rig = rig_for(config, env, device)
    batch, n_actions = env.num_envs, env.n_actions
    found: dict[str, dict[str, list[float]]] = {g: {m: [] for m in MEASURES} for g in GROUPS}
    for r in tqdm(range(rounds), desc="turning", disable=not progress, leave=False):
        obs, labels = env.reset(seed=seed) if r == 0 else env.reset()
        state, previous, visited, last = None, None, None, None
        for _ in range(frames):
            visited = visit(visited, labels, rig, obs)
            frame = frame_input(obs, labels, previous, rig, config.depth_scale_m, device, visited)
            views = torch.as_tensor(np.asarray(labels["view"]), device=device)
            out, state = model.step(frame, state)
            act = model.policy_q(out).argmax(dim=1).cpu().numpy()
            if last is not None:
                peeked, peeked_success = peeked_outcomes(model, env, state, views, visited, rig, device)
                peeked["delta"] = streams.delta(peeked)
                losses = {k: v.view(n_actions, batch).cpu().numpy() for k, v in peeked.items()}
                success = peeked_success.view(n_actions, batch).cpu().numpy()
                for b in range(batch):
                    if last[b] not in (plus, minus):
                        continue
                    cont = int(last[b])
                    rev = minus if cont == plus else plus
                    group = "reverses" if act[b] == rev else "continues" if act[b] == cont else "other"
                    for k in (*streams.STREAMS, "delta"):
                        found[group][k].append(float(losses[k][cont, b] - losses[k][rev, b]))
                    found[group]["success"].append(float(success[rev, b] - success[cont, b]))
            last, previous = act, views
            obs, labels = env.step(act)
    return found


def summarise(found: dict) -> dict[str, Any]:
    """Per group (and over all of them): the decisions and each measure's mean."""
    groups = {**found, "all": {m: [v for g in GROUPS for v in found[g][m]] for m in MEASURES}}
    return {
        name: {
            "decisions": len(values["delta"]),
            **{m: float(np.mean(values[m])) if values[m] else None for m in MEASURES},
        }
        for name, values in groups.items()
    }


def probe(args: TurningArgs) -> dict[str, Any]:
    """Collect, summarise, write and print."""
    torch.set_num_threads(args.threads)
    device = pick_device(args.device)
    model, payload = load_trained(Path(args.checkpoint), device, args.last_weights)
    setup = payload["state"]["args"]["setup"]
    num_envs = batch_size(args.num_envs, args.episodes)
    env = trained_env(model, payload, setup, num_envs, args.seed, "val")
    found = collect(model, env, -(-args.episodes // num_envs), args.frames, args.seed, args.progress)
    result = {
        "args": asdict(args),
        "setup": setup,
        "trained_updates": payload["state"]["update"],
        "groups": summarise(found),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "turning.json").write_text(json.dumps(result, indent=2))
    print(format_result(result))
    return result


def format_result(result: dict[str, Any]) -> str:
    """The probe's table: per group of decisions, reversing's mean gain over continuing."""
    lines = [
        f"{result['setup']} setup, {result['trained_updates']} updates: reversing's gain over continuing "
        "(losses: continue − reverse; S: reverse − continue)",
        f"{'greedy':<10} {'n':>5} " + " ".join(f"{m:>11}" for m in MEASURES),
    ]
    for name, row in result["groups"].items():
        cells = " ".join(f"{row[m]:>+11.4f}" if row[m] is not None else f"{'':>11}" for m in MEASURES)
        lines.append(f"{name:<10} {row['decisions']:>5} {cells}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``python -m circumspect_train.turning``."""
    run_cli(lambda: probe(parse(TurningArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
