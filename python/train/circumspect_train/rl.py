"""Where to look next: the ε schedule, ε-greedy actions, and the Q head's Monte-Carlo targets.

Paper §III-C: ε_j = decay · ε_{j−1}, ε_0 = 1, with j counting training episodes (each env
of a batch runs one episode per update, so after j updates every env has run j episodes
and all envs share ε_j). The action taken after frame i earns r_i = δ_i − δ_{i+1}; the Q
head is regressed with a squared error on G_i = Σ_t γ^t r_{i+t}, which
``circumspect.mc_returns`` computes from δ [B, T].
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


def q_loss(q_taken: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """Mean squared error between Q(s_i, u_i) [B, T−1] and the returns G_i [B, T−1]."""
    return ((q_taken - returns) ** 2).mean()
