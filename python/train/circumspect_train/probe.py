"""How much of each action's one-step gain the Q head's inputs can predict (docs/learning.md).

``circumspect-q-probe --checkpoint runs/<run>/checkpoint.pt`` collects states of the
checkpoint's setup, the train split's for fitting and the val split's for scoring (never the
test split's): episodes of the checkpoint's model under an ε-greedy behaviour around its own
Q, at frames 1..``frames``. At each it peeks every action (``envs.peek``: what the action would
show next, and the model's answers there) and keeps three one-step advantages per action, each
the action's gain minus the mean gain over actions: of δ (what the peek targets regress on),
of the enumerate loss alone, and of the success rate S at τ = 0.1 m (what the demo reports).
It then fits a fresh copy of the checkpoint's Q head on the train states' advantages of each
kind, and reports on the val states, for the checkpoint's own head and each fitted one: the
correlation of its advantages with each target, and the mean S and δ advantage of the action
it ranks first, beside the S-oracle's (the best S of the peeked actions, which reads the
labels) and the δ-oracle's. A head fitted on S that cannot pick better S than the
checkpoint's says that what the Q head reads does not tell which view will raise S next.

It trains nothing of the model and writes ``probe.json`` under ``--out``. It needs the
action-conditioned Q head (``--q-memory``, the default of the ``small`` preset).
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

import circumspect as cs
from circumspect_train import rl, streams
from circumspect_train.cli import parse, run_cli
from circumspect_train.envs import BatchArgs, frame_input, peek, pick_device, rig_for, visit
from circumspect_train.evaluate import load_trained, trained_env
from circumspect_train.geometry import Rig, Visits
from circumspect_train.model import ModelState, QHead, QInputs, SceneModel, cat_rows

TARGETS = ("delta", "enumerate", "success")
"""The one-step advantages a head is scored against (and fitted on)."""
PROBE_TAU = 0.1
"""Position tolerance of S in the success advantage, metres (the demo's τ)."""


@dataclass
class CheckpointProbeArgs(BatchArgs):
    """What every probe of a trained checkpoint takes (the Q probe here, ``directions.py``)."""

    seed: int = 0
    """Seed of the scene sequences and the fitting."""
    last_weights: bool = False
    """Probe the last update's weights, not their running average (a checkpoint trained with
    ``--ema-decay 0`` holds only those)."""
    device: str = "auto"
    """``auto`` (CUDA if available), ``cpu`` or ``cuda[:N]``."""
    progress: bool = True
    """Show progress bars."""


@dataclass
class ProbeArgs(CheckpointProbeArgs):
    """Arguments of the Q probe."""

    checkpoint: str = "runs/demo__plain__s1/checkpoint.pt"
    """Checkpoint written by ``circumspect-train`` (with the action-conditioned Q head)."""
    out: str = "results/probe"
    """Output directory (probe.json)."""
    train_episodes: int = 768
    """Train-split episodes whose states the fresh heads are fitted on."""
    val_episodes: int = 256
    """Val-split episodes whose states every head is scored on."""
    frames: int = 5
    """Decisions per episode that are peeked: after frames 1..FRAMES."""
    explore: float = 0.5
    """ε of the behaviour: the share of moves drawn at random instead of the checkpoint's argmax Q."""
    fit_steps: int = 1500
    """Adam steps of each fitted head."""
    fit_batch: int = 256
    """States per fitting step."""
    fit_lr: float = 1e-3
    """Learning rate of the fitted heads."""
    seed: int = 0
    """Seed of the scene sequences, the behaviour and the fitting."""


class ProbeStates(NamedTuple):
    """Peeked states: what the Q head read there, and every action's one-step advantages."""

    inputs: QInputs
    """The Q head's inputs at N states."""
    targets: dict[str, torch.Tensor]
    """[N, A] per name of :data:`TARGETS`: the action's gain minus the mean gain over actions."""
    frame: torch.Tensor
    """[N] the frame (1-based) after which the state's decision comes."""


def centred(gain: torch.Tensor) -> torch.Tensor:
    """[N, A] gains → their advantages: each minus the mean over the actions of its state."""
    return gain - gain.mean(dim=1, keepdim=True)


@torch.no_grad()
def peeked_outcomes(
    model: SceneModel,
    env: cs.BatchEnv,
    state: ModelState,
    views: torch.Tensor,
    visited: Visits | None,
    rig: Rig | None,
    device: torch.device,
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """What every action would lead to (:func:`envs.peek`): each stream's next-frame loss and
    S at τ = :data:`PROBE_TAU`, each [A·B] (action a's envs at rows a·B..)."""
    seen = peek(model, env, state, views, visited, rig, device)
    losses = streams.stream_losses(seen.heads, seen.labels)
    truths = [t for _, lab in seen.observations for t in streams.true_objects(lab)]
    success = cs.success_rate_batch(streams.enumerated_objects(seen.heads), truths, PROBE_TAU)
    return losses, torch.as_tensor(np.asarray(success), dtype=torch.float32, device=device)


@torch.no_grad()
def collect(
    model: SceneModel, env: cs.BatchEnv, rounds: int, frames: int, explore: float, seed: int, progress: bool = False
) -> ProbeStates:
    """The states after frames 1..``frames`` of ``rounds`` batches of ``env``'s episodes (from
    ``env.reset(seed=seed)`` on), under ε-greedy moves of ``model``'s Q, with every action
    peeked at each."""
    if not model.q_head.memory:
        raise ValueError("the probe reads the action-conditioned Q head: train with --q-memory")
    if not 1 <= frames < env.steps:
        raise ValueError(f"frames must be in 1..{env.steps - 1} (the decisions of an episode), got {frames}")
    model.eval()
    model.use_batch_statistics()
    device = next(model.parameters()).device
    config = model.config
    rig = rig_for(config, env, device)
    behaviour = torch.Generator().manual_seed(seed)
    batch, n_actions = env.num_envs, env.n_actions
    inputs: list[QInputs] = []
    gains: dict[str, list[torch.Tensor]] = {name: [] for name in TARGETS}
    frame_of: list[torch.Tensor] = []
    for r in tqdm(range(rounds), desc="probe states", disable=not progress, leave=False):
        obs, labels = env.reset(seed=seed) if r == 0 else env.reset()
        state = None
        previous: torch.Tensor | None = None
        visited = None
        for i in range(frames):
            visited = visit(visited, labels, rig, obs)
            frame = frame_input(obs, labels, previous, rig, config.depth_scale_m, device, visited)
            views = torch.as_tensor(np.asarray(labels["view"]), device=device)
            out, state = model.step(frame, state)
            inputs.append(model.q_head.inputs(out.embedding, out.pairs, frame.lookahead))
            losses, success = peeked_outcomes(model, env, state, views, visited, rig, device)
            per_action = {"delta": -streams.delta(losses), "enumerate": -losses["enumerate"], "success": success}
            for name, gain in per_action.items():
                gains[name].append(centred(gain.view(n_actions, batch).T).cpu())
            frame_of.append(torch.full((batch,), i + 1))
            greedy = model.policy_q(out).argmax(dim=1).cpu()
            drawn = torch.randint(0, n_actions, (batch,), generator=behaviour)
            actions = torch.where(torch.rand(batch, generator=behaviour) < explore, drawn, greedy)
            obs, labels = env.step(actions.numpy())
            previous = views
    cpu = cat_rows(inputs)
    return ProbeStates(
        QInputs(*(t.cpu() for t in cpu)),
        {name: torch.cat(parts) for name, parts in gains.items()},
        torch.cat(frame_of),
    )


def fresh_copy(head: QHead) -> QHead:
    """A copy of ``head`` with every layer initialised afresh."""
    new = copy.deepcopy(head)
    for module in new.modules():
        if module is not new and hasattr(module, "reset_parameters"):
            module.reset_parameters()
    return new


def fit_head(head: QHead, states: ProbeStates, target: str, steps: int, batch: int, lr: float, seed: int) -> QHead:
    """Regress ``head``'s advantages (Q minus its mean over actions) on ``states``' ``target``
    advantages, scaled to unit variance, with Adam for ``steps`` steps; returns ``head``."""
    y = states.targets[target]
    y = y / y.std().clamp_min(1e-12)
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(head.parameters(), lr=lr, fused=True)  # exact sqrt: numerics
    head.train()
    for _ in range(steps):
        rows = torch.randint(0, len(y), (min(batch, len(y)),), generator=generator)
        q = centred(head.score(QInputs(*(t[rows] for t in states.inputs))))
        loss = torch.nn.functional.mse_loss(q, y[rows])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    head.eval()
    return head


@torch.no_grad()
def score(advantages: torch.Tensor, states: ProbeStates) -> dict[str, Any]:
    """How [N, A] advantages (a head's, or any ranking's) fit ``states``: their correlation
    with each target, overall and per frame, and the mean target advantage of the action they
    rank first."""
    first = advantages.argmax(dim=1)
    rows = torch.arange(len(first))
    frames = sorted(int(f) for f in states.frame.unique())
    return {
        "correlation": {name: rl.correlation(advantages, t) for name, t in states.targets.items()},
        "correlation_per_frame": {
            name: [rl.correlation(advantages[states.frame == f], t[states.frame == f]) for f in frames]
            for name, t in states.targets.items()
        },
        "first_choice_advantage": {name: float(t[rows, first].mean()) for name, t in states.targets.items()},
    }


def probe(args: ProbeArgs) -> dict[str, Any]:
    """Collect, fit and score (the module doc); writes and returns ``probe.json``'s content."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    device = pick_device(args.device)
    model, payload = load_trained(Path(args.checkpoint), device, args.last_weights)
    setup = payload["state"]["args"]["setup"]
    num_envs = max(2, args.num_envs)

    envs = {split: trained_env(model, payload, setup, num_envs, args.seed, split) for split in ("train", "val")}

    def states_of(split: str, episodes: int) -> ProbeStates:
        rounds = -(-episodes // num_envs)
        return collect(model, envs[split], rounds, args.frames, args.explore, args.seed, args.progress)

    fit_on, score_on = states_of("train", args.train_episodes), states_of("val", args.val_episodes)
    with torch.no_grad():
        own = centred(model.q_head.score(QInputs(*(t.to(device) for t in score_on.inputs))).cpu())
    heads: dict[str, Any] = {"checkpoint": score(own, score_on)}
    for k, target in enumerate(TARGETS):
        head = fit_head(
            fresh_copy(model.q_head).cpu(), fit_on, target, args.fit_steps, args.fit_batch, args.fit_lr, args.seed + k
        )
        with torch.no_grad():
            heads[f"fit_{target}"] = score(centred(head.score(score_on.inputs)), score_on)
    oracles = {name: score(score_on.targets[name], score_on) for name in ("delta", "success")}
    moves = envs["val"].actions
    one_hot = torch.eye(len(moves))
    static = {
        f"static{m:+d}" if isinstance(m, int) else f"static{tuple(m)}": score(one_hot[k].expand_as(own), score_on)
        for k, m in enumerate(moves)
    }
    result = {
        "args": asdict(args),
        "setup": setup,
        "trained_updates": payload["state"]["update"],
        "states": {"train": len(fit_on.frame), "val": len(score_on.frame)},
        "heads": heads,
        "oracles": oracles,
        "static": static,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe.json").write_text(json.dumps(result, indent=2))
    print(format_probe(result))
    return result


def format_probe(result: dict[str, Any]) -> str:
    """The probe's table: per head, its correlation with each target and the S and δ advantage
    of its first choice (val states), then the oracles' and each fixed move's advantages."""
    lines = [
        f"{result['setup']} setup, {result['trained_updates']} updates: {result['states']['val']} val states "
        f"(heads fitted on {result['states']['train']} train states)",
        f"{'ranking':<19} {'corr δ':>8} {'corr enum':>10} {'corr S':>8} {'first: S adv':>13} {'first: δ adv':>13}",
    ]
    rows = {f"head {k}": v for k, v in result["heads"].items()}
    rows |= {f"{k}-oracle": v for k, v in result["oracles"].items()} | result["static"]
    for name, s in rows.items():
        c, f = s["correlation"], s["first_choice_advantage"]
        lines.append(
            f"{name:<19} {c['delta']:>+8.3f} {c['enumerate']:>+10.3f} {c['success']:>+8.3f} "
            f"{f['success']:>+13.4f} {f['delta']:>+13.3f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``circumspect-q-probe``."""
    run_cli(lambda: probe(parse(ProbeArgs, __doc__.splitlines()[0] if __doc__ else "", argv)))


if __name__ == "__main__":
    main()
