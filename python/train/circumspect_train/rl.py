"""Where to look next: the ε schedule, ε-greedy actions, and the Q head's targets.

As defined in docs/spec.md: ε_j = decay · ε_{j−1}, ε_0 = 1, with j counting training episodes (each env
of a batch runs one episode per update, so after j updates every env has run j episodes
and all envs share ε_j). The action taken after frame i earns r_i = δ_i − δ_{i+1}. The Q
head is regressed with a squared error on one of three targets (:data:`Q_TARGETS`):

- ``mc`` (the paper's): G_i = Σ_t γ^t r_{i+t}, which ``circumspect.mc_returns`` computes
  from δ [B, T]. It telescopes to about δ_i − δ_T, so most of it is δ_i, which no action
  changes.
- ``advantage``: G_i minus the mean of G_i over the batch's envs at frame i
  (:func:`advantage_targets`), a baseline that removes what frame i has in common.
- ``peek``: counterfactual one-step targets for every action at a few frames of each
  episode: the env's ``peek`` shows what each action would see next, the model answers on
  it, and action a's target is the mean over actions of the next δ minus its own next δ
  (``train.peek_advantages``). No other env and no later frame adds noise to it.
"""

from __future__ import annotations

import numpy as np
import torch

import circumspect as cs


def epsilon(episode: int, decay: float = 0.9999, start: float = 1.0, floor: float = 0.0) -> float:
    """ε after ``episode`` training episodes: ``max(floor, start · decay**episode)``."""
    if episode < 0:
        raise ValueError(f"episode must be >= 0, got {episode}")
    return max(floor, start * decay**episode)


def epsilon_greedy(q: torch.Tensor, eps: float, generator: torch.Generator) -> torch.Tensor:
    """Per env: a uniformly random action with probability ``eps``, else ``argmax q``.

    ``q`` [B, A]; returns int64 [B] on the CPU. ``generator`` is a CPU generator, so runs
    are reproducible on any device.
    """
    batch, n_actions = q.shape
    greedy = q.detach().argmax(dim=1).cpu()
    explore = torch.rand(batch, generator=generator) < eps
    random = torch.randint(n_actions, (batch,), generator=generator)
    return torch.where(explore, random, greedy)


def q_targets(deltas: np.ndarray, gamma: float) -> np.ndarray:
    """Monte-Carlo returns G [B, T−1] from the per-env uncertainties δ [B, T]."""
    return np.asarray(cs.mc_returns(np.ascontiguousarray(deltas, dtype=np.float32), gamma))


Q_TARGETS = ("mc", "advantage", "peek")


def advantage_targets(returns: torch.Tensor) -> torch.Tensor:
    """[B, T−1] returns → each minus the mean over the B envs of the same frame."""
    return returns - returns.mean(dim=0, keepdim=True)


def q_loss(q: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean squared error between Q values and their targets (any matching shape)."""
    return ((q - targets) ** 2).mean()
