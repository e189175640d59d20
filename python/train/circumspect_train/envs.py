"""Building the batched environment, and turning its observations into network input.

Scene disjointness. A ``BatchEnv`` draws the scenes of a ``reset`` from its generator seed
(scene *i* of a seed is a pure function of (config, seed, i)). Training reseeds every batch
with :func:`scene_seed`, which is unique per (run seed, update, rank), so two ranks of a
``torchrun`` job, or two updates of one rank, never see the same (seed, index) key, and a
resumed run sees exactly the scenes it would have seen without the interruption. Every rank
uses the same scene config, hence the same scene distribution. Evaluation uses the env's
``split="test"`` scenes, which the env keeps disjoint from the train split.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

# Mesa's software rasteriser (llvmpipe, behind lavapipe and the GL fallback) splits every
# render pass over LP_NUM_THREADS worker threads, by default one per core. Training runs torch
# on those same cores, and our passes are small (a 64×64 view per env), so the hand-offs cost
# more than they bring: rendering in the submitting thread made reset + 13 steps of 16 envs
# 1.7× faster on the 2-core VM (docs/benchmarks.md, "Training"). Mesa reads the variable
# when the driver loads, so it must be set before the first env; a value the user set wins.
# Hardware adapters ignore it.
os.environ.setdefault("LP_NUM_THREADS", "0")
# The renderer opens one software device per core ("lanes") and draws a batch on all of them
# in parallel threads. Training alternates torch and the env on the same two cores, and
# torch's OpenMP workers keep spinning for a while after each op, so a second render lane
# only fights them: with 2 lanes the demo trained several times slower on the 2-core VM
# (docs/benchmarks.md, "Training"). One lane, unless the user says otherwise.
os.environ.setdefault("CIRCUMSPECT_RENDER_LANES", "1")

import circumspect as cs
from circumspect_train import streams
from circumspect_train.geometry import Rig, Visits
from circumspect_train.model import FrameInput, HeadOutputs, ModelConfig, ModelState, SceneModel, cat_frames


@dataclass
class BatchArgs:
    """The arguments of every command that runs batches of episodes (training, evaluation,
    the benchmark, the demo and the experiment): one flag each, the same name, default and
    meaning everywhere."""

    num_envs: int = 16
    """Episodes per batch (per rank when training). At least 2: batchnorm normalises over the
    batch, and evaluation's bootstrap resamples whole batches."""
    threads: int = 2
    """Torch intra-op CPU threads per process: per rank when training, per job in the demo
    and the experiment (which default to 1). The numbers depend on it."""


@dataclass
class EnvArgs(BatchArgs):
    """:class:`BatchArgs` and the shape of an episode, for the commands that build their envs
    and model from scratch (evaluation reads these from the checkpoint)."""

    steps: int = 14
    """Frames per episode (T)."""
    resolution: int = 64
    """Square image side in pixels."""
    max_objects: int = 6
    """Most objects per scene (M)."""


DEFAULT_ACTIONS = (-5, -2, -1, 0, 1, 2, 5)
_SEED_STRIDE = 1 << 32


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` → CUDA (this rank's GPU) if available, else CPU; anything else as given."""
    if name == "auto":
        name = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def scene_seed(run_seed: int, update: int, rank: int = 0, world_size: int = 1) -> int:
    """The generator seed of training batch ``update`` on ``rank``: unique per (seed, update, rank)."""
    slot = update * world_size + rank
    if not 0 <= slot < _SEED_STRIDE:
        raise ValueError(f"update {update} × world size {world_size} exceeds the seed stride")
    return run_seed * _SEED_STRIDE + slot


def make_env(
    *,
    setup: str,
    num_envs: int,
    steps: int,
    resolution: int,
    min_objects: int,
    max_objects: int,
    seed: int,
    split: str,
    source: str = "live",
    backend: str | None = None,
    actions: tuple[int, ...] = DEFAULT_ACTIONS,
    view_cache: int = cs.DEFAULT_VIEW_CACHE,
) -> cs.BatchEnv:
    """A ``circumspect.BatchEnv`` of ``num_envs`` square ``resolution``² episodes of ``steps`` frames,
    keeping ``view_cache`` views per env so that revisited views are copied, not rendered again."""
    config = cs.SceneConfig(
        setup=setup, min_objects=min_objects, max_objects=max_objects, resolution=(resolution, resolution)
    )
    return cs.BatchEnv(
        num_envs,
        config=config,
        steps=steps,
        actions=actions,
        seed=seed,
        split=split,
        source=source,
        backend=backend,
        view_cache=view_cache,
    )


def frame_tensor(obs: dict[str, np.ndarray], depth_scale_m: float, device: torch.device) -> torch.Tensor:
    """Observation dict → [B, 4, H, W] float: rgb / 255 and depth / ``depth_scale_m``."""
    rgb = torch.as_tensor(np.asarray(obs["rgb"]), device=device)
    depth = torch.as_tensor(np.asarray(obs["depth"]), device=device)
    colour = rgb.permute(0, 3, 1, 2).float() / 255.0
    return torch.cat([colour, (depth.float() / depth_scale_m).unsqueeze(1)], dim=1)


def rig_for(config: ModelConfig, env: cs.BatchEnv, device: torch.device) -> Rig | None:
    """The camera rig of ``env`` (and its action set) as tensors, if the model uses geometry
    (point maps, ego-motion, lookahead)."""
    if config.geometry_input or config.enumerate_head == "pairs":
        return Rig(env.config, device, env.view_table(), coverage=config.q_memory and config.q_coverage)
    return None


def visit(
    visited: Visits | None,
    labels: dict[str, np.ndarray],
    rig: Rig | None,
    obs: dict[str, np.ndarray] | None = None,
) -> Visits | None:
    """What the episode has seen after this frame (None starts an episode): the absolute
    view-visit counts, and with ``obs`` the coverage grid's cells that its depth shows
    (without ``obs``, or with a rig that keeps no coverage, it stays as it was); None without
    a rig."""
    if rig is None:
        return None
    views = torch.as_tensor(np.asarray(labels["view"]), device=rig.device)
    if visited is None:
        cells = rig.area_cells.shape[0]
        visited = Visits(
            torch.zeros(views.shape[0], rig.n_views, device=rig.device),
            torch.zeros(views.shape[0], cells, device=rig.device),
            torch.zeros(views.shape[0], cells, device=rig.device),
        )
    counts = visited.counts.scatter_add(1, views[:, None], torch.ones(views.shape[0], 1, device=rig.device))
    seen, height = visited.seen, visited.height
    if obs is not None and rig.coverage:
        depth = torch.as_tensor(np.asarray(obs["depth"]), device=rig.device).float()
        now_seen, now_height = rig.seen_cells(depth, views)
        seen, height = torch.maximum(seen, now_seen), torch.maximum(height, now_height)
    return Visits(counts, seen, height)


def frame_input(
    obs: dict[str, np.ndarray],
    labels: dict[str, np.ndarray],
    previous_views: torch.Tensor | None,
    rig: Rig | None,
    depth_scale_m: float,
    device: torch.device,
    visited: Visits | None = None,
) -> FrameInput:
    """One observation as model input: the image (:func:`frame_tensor`) and, with a ``rig``, the
    point map and the ego-motion from ``previous_views`` (None on an episode's first frame) to
    this frame's views (``labels["view"]``); with ``visited`` (:func:`visit`, this frame
    included), the lookahead of the next moves."""
    image = frame_tensor(obs, depth_scale_m, device)
    if rig is None:
        return FrameInput(image)
    views = torch.as_tensor(np.asarray(labels["view"]), device=device)
    depth = torch.as_tensor(np.asarray(obs["depth"]), device=device).float()
    motion = None if previous_views is None else rig.motion(previous_views, views)
    lookahead = None if visited is None else rig.lookahead(visited, views)
    return FrameInput(image, rig.point_map(depth, views), motion, lookahead)


class Peek(NamedTuple):
    """Every action's next frame of a batch, as :func:`peek` shows it: A·B rows, action-major
    (row a·B + b is env b after action a)."""

    heads: HeadOutputs
    """The model's answers on each action's next frame, from the current state."""
    labels: streams.FrameLabels
    """Their labels."""
    q: torch.Tensor
    """[A·B, A] the Q head's values at each action's next state."""
    observations: list[tuple[dict[str, np.ndarray], dict[str, np.ndarray]]]
    """Each action's (observation, labels) from ``env.peek``."""


@torch.no_grad()
def peek(
    model: SceneModel,
    env: cs.BatchEnv,
    state: ModelState,
    previous_views: torch.Tensor | None,
    visited: Visits | None,
    rig: Rig | None,
    device: torch.device,
) -> Peek:
    """What every action would show next, and the model's answers there, with no gradient:
    ``env.peek`` shows each action's next view (the env does not move), and the model answers
    on it from its current ``state``. All actions go through one forward pass of A·B rows, so
    batchnorm normalises over every action's next frame together, the same for all of them."""
    config = model.config
    peeks = [env.peek(np.full(env.num_envs, a, dtype=np.int64)) for a in range(env.n_actions)]
    frames = [
        frame_input(obs, labels, previous_views, rig, config.depth_scale_m, device, visit(visited, labels, rig, obs))
        for obs, labels in peeks
    ]
    out, _ = model.step(cat_frames(frames), state.repeat(env.n_actions))
    lab = streams.cat_labels([streams.frame_labels(labels, config.resolution, device) for _, labels in peeks])
    return Peek(model.heads(out.embedding, lab.queries, out.pairs), lab, out.q, peeks)


def peek_next_delta(
    model: SceneModel,
    env: cs.BatchEnv,
    state: ModelState,
    previous_views: torch.Tensor | None,
    visited: Visits | None,
    rig: Rig | None,
    device: torch.device,
    screen_uv_visible_only: bool = False,
    bootstrap: float = 0.0,
    reward_streams: tuple[str, ...] | None = None,
) -> torch.Tensor:
    """δ of the next frame under every action, [A, B], with no gradient (:func:`peek`).

    With ``bootstrap`` γ > 0, each action's next δ minus γ times the best Q of the state it
    leads to (the Q head's own estimate of what the following move would gain there). δ sums
    the ``reward_streams`` (default: all)."""
    seen = peek(model, env, state, previous_views, visited, rig, device)
    losses = streams.stream_losses(seen.heads, seen.labels, screen_uv_visible_only)
    next_delta = streams.delta(losses, reward_streams)
    if bootstrap:
        next_delta = next_delta - bootstrap * seen.q.max(dim=1).values
    return next_delta.view(env.n_actions, env.num_envs)


def largest_moves(actions: tuple[int, ...] | tuple[tuple[int, int], ...], what: str) -> tuple[int, int]:
    """The indices of +m and −m in a one-ring action set, m its largest move either way (the
    moves a sweep makes); a clear error naming ``what`` for any other action set."""
    moves = [a for a in actions if isinstance(a, int)]
    reach = max((abs(a) for a in moves), default=0)
    if len(moves) != len(actions) or reach not in moves or -reach not in moves:
        raise ValueError(f"{what}: the action set {actions} lacks +{reach} or -{reach} (one ring's moves)")
    return moves.index(reach), moves.index(-reach)


def sweep_actions(reach: int, frames: int) -> tuple[int, ...]:
    """The action set of a sweep twin (:func:`peek_sweeps`): +reach·k for k = 1..``frames``, then
    −reach·k: from the current view, every view of the two sweeps' next ``frames`` frames."""
    if reach < 1 or frames < 1:
        raise ValueError(f"reach and frames must be at least 1, got {reach}, {frames}")
    return tuple(sign * reach * k for sign in (1, -1) for k in range(1, frames + 1))


@torch.no_grad()
def peek_sweeps(
    model: SceneModel,
    twin: cs.BatchEnv,
    state: ModelState,
    previous_views: torch.Tensor | None,
    visited: Visits | None,
    rig: Rig | None,
    device: torch.device,
    screen_uv_visible_only: bool = False,
    reward_streams: tuple[str, ...] | None = None,
) -> torch.Tensor:
    """The mean δ over the K frames of a sweep of +m moves and of one of −m moves from here,
    [2, B], with no gradient. ``twin`` is an env in the episode's state (reset with the same
    seed: the same scenes, views and queries) whose actions are :func:`sweep_actions` (m, K):
    its ``peek`` shows every frame of both sweeps at once, and the model steps through each
    sweep from its current ``state``, both sweeps in one forward pass per frame (2·B rows)."""
    config = model.config
    frames = twin.n_actions // 2
    peeks = [twin.peek(np.full(twin.num_envs, a, dtype=np.int64)) for a in range(twin.n_actions)]
    sweep_state = state.repeat(2)
    previous = [previous_views, previous_views]
    seen = [visited, visited]
    total = torch.zeros(2 * twin.num_envs, device=device)
    for k in range(frames):
        inputs, labs = [], []
        for d in range(2):
            obs, labels = peeks[d * frames + k]
            seen[d] = visit(seen[d], labels, rig, obs)
            inputs.append(frame_input(obs, labels, previous[d], rig, config.depth_scale_m, device, seen[d]))
            labs.append(streams.frame_labels(labels, config.resolution, device))
            if rig is not None:
                previous[d] = torch.as_tensor(np.asarray(labels["view"]), device=device)
        out, sweep_state = model.step(cat_frames(inputs), sweep_state)
        lab = streams.cat_labels(labs)
        heads = model.heads(out.embedding, lab.queries, out.pairs)
        total += streams.delta(streams.stream_losses(heads, lab, screen_uv_visible_only), reward_streams)
    return (total / frames).view(2, twin.num_envs)
