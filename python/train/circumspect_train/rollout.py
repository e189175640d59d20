"""One training episode: the ε-greedy rollout over the env groups, with the graph kept for
backpropagation through time, and the counterfactual peek targets (docs/learning.md).

:func:`run_episode` acts frame by frame (rendering overlaps the model on a worker thread),
peeks every action at the requested frames (:func:`peek_advantages`), and returns what the
losses need (:class:`Episode`). It does not compute the losses, step an optimiser, or build
envs and models: that is ``train.py``'s loop.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np
import torch

import circumspect as cs
from circumspect_train import rl, streams
from circumspect_train.envs import frame_input, largest_moves, peek_next_delta, peek_sweeps, visit
from circumspect_train.geometry import Rig, Visits
from circumspect_train.model import DirectionInputs, ModelState, QInputs, SceneModel, cat_rows
from circumspect_train.perception import DenseOutput, PairState, cat_states


def view_cache_hit_share(envs: list[cs.BatchEnv]) -> float:
    """The share of observed views that the envs copied from their view caches."""
    stats = [env.view_cache_stats() for env in envs]
    hits = sum(s["hits"] for s in stats)
    total = hits + sum(s["misses"] for s in stats)
    return hits / total if total else 0.0


def timed_step(env: cs.BatchEnv, actions: np.ndarray) -> tuple[tuple[Any, Any], float]:
    """``env.step(actions)`` and its wall time in seconds (run in the env thread)."""
    t0 = time.perf_counter()
    result = env.step(actions)
    return result, time.perf_counter() - t0


class Episode(NamedTuple):
    """What one training episode over all env groups gives the losses."""

    per_stream: dict[str, torch.Tensor]
    """Each stream's losses [T, B] (with graph)."""
    deltas: torch.Tensor
    """δ [T, B] (with graph)."""
    q_taken: torch.Tensor
    """Q of the taken actions [B, T−1]."""
    dense: torch.Tensor | None
    """The per-pair readout's dense loss [T, B], None without the readout."""
    metrics: dict[str, np.ndarray]
    """Stream metrics of the last frame, [B] each."""
    peek_q: torch.Tensor | None
    """Q of every action at the peeked frames [N, A] (``q_target=peek``), else None."""
    peek_targets: torch.Tensor | None
    """Their targets [N, A]: mean over actions of the next δ minus the action's next δ."""
    peek_inputs: QInputs | None = None
    """What the Q head read at the peeked frames (detached), with ``keep_peek_inputs``."""
    sweep_q: torch.Tensor | None = None
    """With sweep twins: Q of +m and −m at the first frame [B, 2], else None."""
    sweep_targets: torch.Tensor | None = None
    """Their targets [B, 2]: the two sweeps' mean δ (:func:`envs.peek_sweeps`), each below
    their mean."""
    direction: torch.Tensor | None = None
    """With the direction head: its predictions at the first frame [B] (with graph), else None."""
    direction_targets: torch.Tensor | None = None
    """With sweep twins, their targets [B]: the −m sweep's mean δ minus the +m sweep's."""
    direction_inputs: DirectionInputs | None = None
    """What the direction head read there (detached), for its replay."""


def peek_advantages(
    model: SceneModel,
    env: cs.BatchEnv,
    state: ModelState,
    views: torch.Tensor | None,
    visited: Visits | None,
    rig: Rig | None,
    device: torch.device,
    screen_uv_visible_only: bool,
    bootstrap: float = 0.0,
    reward_streams: tuple[str, ...] | None = None,
) -> torch.Tensor:
    """For every action, how much lower than the mean over actions the next frame's δ is
    (no gradient): ``env.peek`` shows each action's next view, and the model, from its current
    ``state``, answers on it. With ``bootstrap`` γ > 0, the next δ less γ times the best Q of
    the state the action leads to (:func:`envs.peek_next_delta`); δ sums the ``reward_streams``
    (default: all). Returns [B, A]."""
    stacked = peek_next_delta(
        model, env, state, views, visited, rig, device, screen_uv_visible_only, bootstrap, reward_streams
    ).T  # [B, A]
    return stacked.mean(dim=1, keepdim=True) - stacked


def run_episode(
    net: torch.nn.Module,
    model: SceneModel,
    envs: list[cs.BatchEnv],
    obs_labels: list[tuple[dict[str, Any], dict[str, Any]]],
    eps: float,
    action_rng: torch.Generator,
    device: torch.device,
    timer: dict[str, float],
    pool: ThreadPoolExecutor | None = None,
    rig: Rig | None = None,
    peek_at: frozenset[int] = frozenset(),
    screen_uv_visible_only: bool = False,
    keep_peek_inputs: bool = False,
    peek_bootstrap: float = 0.0,
    twins: list[cs.BatchEnv] | None = None,
    reward_streams: tuple[str, ...] | None = None,
) -> Episode:
    """One ε-greedy episode of T frames over the env groups ``envs``, keeping the graph for
    backpropagation through time.

    At each frame the model acts on the groups in turn; with a ``pool`` (one worker thread),
    a group's env step runs there while the model acts on the next group, so rendering
    overlaps model compute (the env releases the GIL). Results do not depend on thread
    timing: every group's actions are drawn in the same order either way. ``timer["env"]``
    gains the time the model waited for envs, ``timer["env_busy"]`` the envs' own wall time.
    At the frames in ``peek_at`` every action of every env is also peeked
    (:func:`peek_advantages`, with ``peek_bootstrap`` as its γ), before the action is drawn;
    with ``keep_peek_inputs`` the Q head's inputs there are kept too (for the Q replay). With
    ``twins`` (one sweep twin per group, :func:`envs.peek_sweeps`), the first frame's ±m
    moves also get sweep targets, and the direction head (if the model has one) its target
    and inputs. The actions are ε-greedy on :meth:`SceneModel.policy_q`. The peek and sweep
    targets' δ sums the ``reward_streams`` (default: all seven).

    Acting needs only s_i, the pair memory and Q per frame; the stream heads then run once on
    all T·B frames. Env b of group g is row g·(B / groups) + b.
    """
    config = model.config
    steps = envs[0].steps
    current = list(obs_labels)
    pending: list[Future[tuple[tuple[Any, Any], float]] | None] = [None] * len(envs)
    states: list[ModelState | None] = [None] * len(envs)
    previous_views: list[torch.Tensor | None] = [None] * len(envs)
    visited: list[Visits | None] = [None] * len(envs)
    embeddings: list[torch.Tensor] = []
    frame_labels: list[streams.FrameLabels] = []
    pair_states: list[PairState] = []
    dense_outputs: list[DenseOutput] = []
    q_taken: list[torch.Tensor] = []
    peek_q: list[torch.Tensor] = []
    peek_targets: list[torch.Tensor] = []
    peek_inputs: list[QInputs] = []
    sweep_q: list[torch.Tensor] = []
    sweep_targets: list[torch.Tensor] = []
    sweep_columns = list(largest_moves(envs[0].actions, "sweep twins")) if twins is not None else []
    directions: list[torch.Tensor] = []
    direction_targets: list[torch.Tensor] = []
    direction_inputs: list[DirectionInputs] = []
    for i in range(steps):
        group_s, group_labels, group_q, group_pairs, group_dense = [], [], [], [], []
        for g, env in enumerate(envs):
            future = pending[g]
            if future is not None:
                t0 = time.perf_counter()
                current[g], busy = future.result()
                timer["env"] += time.perf_counter() - t0
                timer["env_busy"] += busy
            obs, labels = current[g]
            mask = obs["mask"] if model.pairs else None
            group_labels.append(streams.frame_labels(labels, config.resolution, device, mask))
            visited[g] = visit(visited[g], labels, rig, obs)
            frame = frame_input(obs, labels, previous_views[g], rig, config.depth_scale_m, device, visited[g])
            if rig is not None:
                previous_views[g] = torch.as_tensor(np.asarray(labels["view"]), device=device)
            out, states[g] = net(frame, states[g])
            group_s.append(out.embedding)
            if out.pairs is not None:
                group_pairs.append(out.pairs)
            if out.dense is not None:
                group_dense.append(out.dense)
            if i == steps - 1:
                continue
            if i in peek_at:
                t0 = time.perf_counter()
                state = states[g]
                assert state is not None
                peek_targets.append(
                    peek_advantages(
                        model,
                        env,
                        state,
                        previous_views[g],
                        visited[g],
                        rig,
                        device,
                        screen_uv_visible_only,
                        peek_bootstrap,
                        reward_streams,
                    )
                )
                peek_q.append(out.q)
                if keep_peek_inputs:
                    peek_inputs.append(model.q_head.inputs(out.embedding, out.pairs, frame.lookahead))
                timer["peek"] += time.perf_counter() - t0
            if twins is not None and i == 0:
                t0 = time.perf_counter()
                state = states[g]
                assert state is not None
                swept = peek_sweeps(
                    model,
                    twins[g],
                    state,
                    previous_views[g],
                    visited[g],
                    rig,
                    device,
                    screen_uv_visible_only,
                    reward_streams,
                )  # [2, B]
                sweep_targets.append((swept.mean(dim=0, keepdim=True) - swept).T)
                sweep_q.append(out.q[:, sweep_columns])
                if out.direction is not None:
                    assert out.pairs is not None
                    direction_targets.append(swept[1] - swept[0])
                    moves = (sweep_columns[0], sweep_columns[1])
                    direction_inputs.append(
                        model.direction_inputs(out.embedding, out.q, out.pairs, frame.lookahead, moves)
                    )
                timer["peek"] += time.perf_counter() - t0
            if i == 0 and out.direction is not None:
                directions.append(out.direction)
            actions = rl.epsilon_greedy(model.policy_q(out), eps, action_rng)
            group_q.append(out.q.gather(1, actions.to(device)[:, None]).squeeze(1))
            if pool is not None:
                pending[g] = pool.submit(timed_step, env, actions.numpy())
            else:
                current[g], busy = timed_step(env, actions.numpy())
                timer["env"] += busy
                timer["env_busy"] += busy
        embeddings.append(torch.cat(group_s))
        frame_labels.append(streams.cat_labels(group_labels))
        if group_pairs:
            pair_states.append(cat_states(group_pairs))
        if group_dense:
            dense_outputs.append(DenseOutput(*(torch.cat([d[k] for d in group_dense]) for k in range(3))))
        if group_q:
            q_taken.append(torch.cat(group_q))
    batch = embeddings[0].shape[0]
    lab = streams.cat_labels(frame_labels)
    pairs = cat_states(pair_states) if pair_states else None
    out = model.heads(torch.cat(embeddings), lab.queries, pairs)
    losses = streams.stream_losses(out, lab, screen_uv_visible_only)
    per_stream = {name: value.view(steps, batch) for name, value in losses.items()}
    deltas = streams.delta(per_stream)
    dense = None
    if dense_outputs:
        all_dense = DenseOutput(*(torch.cat([d[k] for d in dense_outputs]) for k in range(3)))
        dense = streams.dense_loss(all_dense, lab).view(steps, batch)
    metrics = {k: v.reshape(steps, batch)[-1] for k, v in streams.stream_metrics(out, lab, config.resolution).items()}
    return Episode(
        per_stream,
        deltas,
        torch.stack(q_taken, dim=1),
        dense,
        metrics,
        torch.cat(peek_q) if peek_q else None,
        torch.cat(peek_targets) if peek_targets else None,
        cat_rows(peek_inputs) if peek_inputs else None,
        torch.cat(sweep_q) if sweep_q else None,
        torch.cat(sweep_targets) if sweep_targets else None,
        torch.cat(directions) if directions else None,
        torch.cat(direction_targets) if direction_targets else None,
        cat_rows(direction_inputs) if direction_inputs else None,
    )


def q_target_correlation(episode: Episode) -> float:
    """How well the Q head ranks the peeked actions: the correlation of its advantages (Q minus
    the mean over actions) with their targets, over the peeked states (0 without peeks)."""
    if episode.peek_q is None or episode.peek_targets is None:
        return 0.0
    q = episode.peek_q.detach()
    return rl.correlation(q - q.mean(dim=1, keepdim=True), episode.peek_targets)
