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
  (``rollout.peek_advantages``). No other env and no later frame adds noise to it.

With peek targets the Q head (detached from the trunk) can also learn from the peeked states
of recent updates: :class:`QReplay` keeps their inputs and targets for extra Q-only steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

import circumspect as cs
from circumspect_train.model import QInputs, cat_rows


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


def correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """Pearson's correlation over every entry of two tensors of one shape (0 when either is
    constant): how well Q advantages rank actions as their targets do."""
    a, b = a.detach().flatten().double(), b.detach().flatten().double()
    a, b = a - a.mean(), b - b.mean()
    denominator = float(a.norm() * b.norm())
    return float(a @ b) / denominator if denominator > 0 else 0.0


def q_loss(q: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean squared error between Q values and their targets (any matching shape)."""
    return ((q - targets) ** 2).mean()


class Replay:
    """The kept states of the last ``updates`` updates: a head's inputs (a NamedTuple of
    tensors of type ``kind``, detached, on the CPU) and their targets, for extra steps of that
    head alone (``train.Args.q_replay_updates``, ``direction_replay_updates``). Sampling is
    seeded by the caller, and :meth:`state` / :meth:`load` carry the buffer through a
    checkpoint, so a resumed run replays what an unbroken one would."""

    def __init__(self, updates: int, kind: Any) -> None:
        if updates < 1:
            raise ValueError(f"a replay keeps at least 1 update, got {updates}")
        self.updates = updates
        self.kind = kind
        self.parts: list[tuple[Any, torch.Tensor]] = []
        self._all: tuple[Any, torch.Tensor] | None = None
        """Every kept state as one batch, made once per change of ``parts``."""

    def __len__(self) -> int:
        return sum(len(targets) for _, targets in self.parts)

    def add(self, inputs: Any, targets: torch.Tensor) -> None:
        """Keep one update's states (dropping the oldest update beyond ``updates``)."""
        if inputs[0].shape[0] != targets.shape[0]:
            raise ValueError(f"{inputs[0].shape[0]} states but {targets.shape[0]} target rows")
        cpu = self.kind(*(x.detach().cpu() for x in inputs))
        self._keep([*self.parts, (cpu, targets.detach().cpu())])

    def sample(self, size: int, generator: torch.Generator, device: torch.device) -> tuple[Any, torch.Tensor]:
        """``size`` states drawn without replacement (all of them when fewer are kept)."""
        if not self.parts:
            raise ValueError("the replay is empty")
        if self._all is None:
            self._all = cat_rows([p[0] for p in self.parts]), torch.cat([p[1] for p in self.parts])
        inputs, targets = self._all
        rows = torch.randperm(len(targets), generator=generator)[:size]
        return self.kind(*(x[rows].to(device) for x in inputs)), targets[rows].to(device)

    def state(self) -> list[tuple[tuple[torch.Tensor, ...], torch.Tensor]]:
        """The kept states, for a checkpoint."""
        return [(tuple(inputs), targets) for inputs, targets in self.parts]

    def load(self, state: list[tuple[tuple[torch.Tensor, ...], torch.Tensor]]) -> None:
        """Restore what :meth:`state` returned."""
        self._keep([(self.kind(*(x.cpu() for x in inputs)), targets.cpu()) for inputs, targets in state])

    def _keep(self, parts: list[tuple[Any, torch.Tensor]]) -> None:
        self.parts = parts[-self.updates :]
        self._all = None


class QReplay(Replay):
    """The Q head's replay: :class:`Replay` of its :class:`model.QInputs`."""

    def __init__(self, updates: int) -> None:
        super().__init__(updates, QInputs)
