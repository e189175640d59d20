"""The per-pair readout: dense per-cell answers from the CNN, read out per (shape, colour) pair,
and a memory of every pair across the frames of an episode.

Every object of a scene has a unique (shape, colour) pair, so "enumerate the objects" is
"for each of the 48 pairs: is it there, and where". That needs no matching, and each pair's
answer can be supervised densely from what the simulator renders:

- :class:`PairReadout` runs two dilated convolutions on the CNN's stride-4 feature map and
  predicts, for every cell, its colour (or background), its shape, and a vote for the centre
  of the object it shows (the cell's surface point, from depth, plus a learned offset). The
  instance mask supervises all three per cell (``streams.dense_loss``).
- A cell's log-probability of showing pair k is log p(colour) + log p(shape). Per frame and
  pair the readout keeps the best cell's probability (the evidence), the sum of the cells'
  probabilities (the expected number of cells showing it), and a position: the votes
  averaged with a sharpened softmax of those log-probabilities over the cells.
- :class:`PairMemory` carries each pair's position from frame to frame through the ego-motion
  (``geometry.Motion``), averages it with each new sighting weighted by the evidence, and
  keeps the summed and the best evidence and the summed expected cells. Its presence logit
  is a small learned function of those (shared by all pairs), plus a per-pair bias and a
  projection of the LSTM's scene embedding.

It does not decide which objects to report: ``streams.enumerated_objects`` thresholds the
presence logits and, per colour, keeps one of any pairs that sit within ``nms_radius_m``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from circumspect_train.geometry import Motion

NUM_SHAPES = 6
NUM_COLOURS = 8
NUM_PAIRS = NUM_SHAPES * NUM_COLOURS
DENSE_OUTPUTS = (NUM_COLOURS + 1) + NUM_SHAPES + 3  # colour-or-background, shape, centre offset
DENSE_STRIDE = 4
"""Cells of the dense map are DENSE_STRIDE × DENSE_STRIDE pixels; a cell stands for its pixel
(DENSE_STRIDE // 2, DENSE_STRIDE // 2)."""
MEMORY_FEATURES = 6
"""Per pair: logit of its best evidence, log of its summed evidence, log frames seen, log of
its expected cells, and its shares of the expected cells and of the best evidence among the
pairs of its colour (the first is the mean probability of its shape over the colour's cells)."""


def cell_points(points: torch.Tensor) -> torch.Tensor:
    """Any per-pixel map [B, K, H, W] (the point map, the input) → its values at the dense
    cells' pixels [B, K, H/stride, W/stride]."""
    o = DENSE_STRIDE // 2
    return points[:, :, o::DENSE_STRIDE, o::DENSE_STRIDE]


class DenseOutput(NamedTuple):
    """Per-cell outputs of one frame: the dense loss's input."""

    colour_logits: torch.Tensor
    """[B, C+1, h, w]: background (0), or colour c (c + 1)."""
    shape_logits: torch.Tensor
    """[B, S, h, w]."""
    votes: torch.Tensor
    """[B, 3, h, w]: the centre of the object the cell shows, camera-base frame, metres."""


class FramePairs(NamedTuple):
    """What one frame says about every pair k = shape·C + colour."""

    evidence: torch.Tensor
    """[B, P]: probability of the pair's best cell."""
    cells: torch.Tensor
    """[B, P]: expected number of cells that show the pair (the sum of their probabilities)."""
    position: torch.Tensor
    """[B, P, 3]: the pair's centre from this frame's votes, camera-base frame, metres."""


class PairState(NamedTuple):
    """The pair memory after some frames of an episode (positions in the current camera-base frame)."""

    position: torch.Tensor
    """[B, P, 3] evidence-weighted mean of the sightings, moved along with the camera."""
    weight: torch.Tensor
    """[B, P] summed evidence."""
    best: torch.Tensor
    """[B, P] best single-frame evidence."""
    cells: torch.Tensor
    """[B, P] expected cells showing the pair, summed over frames."""
    frames: torch.Tensor
    """[B] frames seen."""

    def features(self) -> torch.Tensor:
        """[B, P, MEMORY_FEATURES] (see :data:`MEMORY_FEATURES`). The shares let the presence
        logit weigh the shapes of one colour against each other: the cells of one object give
        evidence to every shape, most to the one the CNN believes."""
        best = self.best.clamp(1e-4, 1 - 1e-4)
        batch = best.shape[0]
        by_colour = self.cells.view(batch, NUM_SHAPES, NUM_COLOURS)
        cell_share = by_colour / by_colour.sum(dim=1, keepdim=True).clamp(min=1e-6)
        best_by_colour = best.view(batch, NUM_SHAPES, NUM_COLOURS)
        best_share = best_by_colour / best_by_colour.amax(dim=1, keepdim=True)
        return torch.stack(
            [
                torch.log(best) - torch.log1p(-best),
                torch.log(self.weight + 1e-4),
                torch.log(self.frames)[:, None].expand_as(self.weight),
                torch.log(self.cells + 1e-3),
                torch.log(cell_share.reshape(batch, NUM_PAIRS).clamp(min=1e-4)),
                torch.log(best_share.reshape(batch, NUM_PAIRS)),
            ],
            dim=2,
        )


def _conv(in_channels: int, out_channels: int, dilation: int) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, 3, padding=dilation, dilation=dilation)


class PairReadout(nn.Module):
    """Dense head on the stride-4 CNN map, and its per-pair reading of one frame (module doc)."""

    def __init__(self, in_channels: int, channels: int, hidden: int, pixel_channels: int) -> None:
        super().__init__()
        self.convs = nn.ModuleList([_conv(in_channels, channels, 2), _conv(channels, channels, 4)])
        # The 1×1 head also sees the normalised input pixel each cell stands for: a cell's
        # colour is nearly a linear function of it, which the stride-4 features learnt slowly.
        self.hidden = nn.Conv2d(channels + pixel_channels, hidden, 1)
        self.out = nn.Conv2d(hidden, DENSE_OUTPUTS, 1)
        # Softmax sharpness of the per-pair pooling of votes over cells, learned (starts at 4).
        self.log_sharpness = nn.Parameter(torch.tensor(math.log(4.0)))

    def forward(
        self, feature_map: torch.Tensor, pixels: torch.Tensor, points: torch.Tensor
    ) -> tuple[DenseOutput, FramePairs]:
        """Stride-4 features [B, F, h, w], the normalised input at the cells' pixels
        [B, pixel_channels, h, w] and the cells' points [B, 3, h, w] → dense output and pairs."""
        x = feature_map
        for conv in self.convs:
            x = F.leaky_relu(conv(x), 0.1)
        y = self.out(F.leaky_relu(self.hidden(torch.cat([x, pixels], dim=1)), 0.1))
        colour = y[:, : NUM_COLOURS + 1]
        shape = y[:, NUM_COLOURS + 1 : NUM_COLOURS + 1 + NUM_SHAPES]
        votes = points + y[:, NUM_COLOURS + 1 + NUM_SHAPES :]
        dense = DenseOutput(colour, shape, votes)
        batch = y.shape[0]
        log_colour = F.log_softmax(colour, dim=1)[:, 1:].flatten(2)  # [B, C, hw]
        log_shape = F.log_softmax(shape, dim=1).flatten(2)  # [B, S, hw]
        log_pair = (log_shape[:, :, None] + log_colour[:, None]).reshape(batch, NUM_PAIRS, -1)
        evidence = log_pair.amax(dim=2).exp()
        cells = log_pair.exp().sum(dim=2)
        attention = torch.softmax(self.log_sharpness.exp() * log_pair, dim=2)
        position = attention @ votes.flatten(2).transpose(1, 2)  # [B, P, 3]
        return dense, FramePairs(evidence, cells, position)


class PairMemory(nn.Module):
    """Carries :class:`PairState` across frames and turns it into presence logits (module doc)."""

    def __init__(self, embedding: int, hidden: int = 16) -> None:
        super().__init__()
        self.presence = nn.Sequential(nn.Linear(MEMORY_FEATURES, hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, 1))
        self.pair_bias = nn.Parameter(torch.zeros(NUM_PAIRS))
        self.from_embedding = nn.Linear(embedding, NUM_PAIRS)
        nn.init.zeros_(self.from_embedding.weight)
        nn.init.zeros_(self.from_embedding.bias)

    @staticmethod
    def update(state: PairState | None, frame: FramePairs, motion: Motion | None) -> PairState:
        """Fold one frame's pairs into the memory; ``motion`` moves the old positions into the
        new camera-base frame (None on an episode's first frame)."""
        w = frame.evidence
        if state is None:
            ones = torch.ones(w.shape[0], device=w.device, dtype=w.dtype)
            return PairState(frame.position, w, w, frame.cells, ones)
        if motion is None:
            raise ValueError("the pair memory needs the camera motion between frames after the first")
        old = motion.apply(state.position)
        weight = state.weight + w
        position = (state.weight[..., None] * old + w[..., None] * frame.position) / weight[..., None].clamp(min=1e-6)
        return PairState(position, weight, torch.maximum(state.best, w), state.cells + frame.cells, state.frames + 1)

    def presence_logits(self, state: PairState, embedding: torch.Tensor) -> torch.Tensor:
        """[N, P] logit that each pair is in the scene, from the memory and the scene embedding."""
        return self.presence(state.features()).squeeze(2) + self.pair_bias + self.from_embedding(embedding)


def cat_states(states: list[PairState]) -> PairState:
    """Concatenate the memories of several frames (or env groups) along the batch axis."""
    return PairState(*(torch.cat([s[k] for s in states]) for k in range(len(PairState._fields))))
