"""The CNN-LSTM scene model with its seven stream heads and the Q head (docs/learning.md).

One call of :meth:`SceneModel.step` consumes one RGB-D frame per env, advances the LSTM
state (and, with the per-pair readout, the pair memory of ``perception.py``) and returns the
scene embedding s_i and the Q values; :meth:`SceneModel.heads` turns embeddings (of one
frame, or of every frame of an episode at once) into every head's output. The model knows
nothing about losses, rewards or environments: that is ``streams.py`` and ``rl.py``.

The enumerate stream has two designs (``ModelConfig.enumerate_head``): the paper's LSTM
decoder, whose slots are matched to the objects by the Hungarian method, and the per-pair
readout with its memory across frames (``perception.py``), which uses the depth channel's
geometry and the camera's ego-motion (``geometry.py``).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, NamedTuple, TypeVar

import torch
from torch import nn

from circumspect_train.geometry import Lookahead, Motion
from circumspect_train.perception import (
    MEMORY_FEATURES,
    NUM_COLOURS,
    NUM_PAIRS,
    NUM_SHAPES,
    DenseOutput,
    PairMemory,
    PairReadout,
    PairState,
    cell_points,
)

QUERY_DIM = NUM_SHAPES + NUM_COLOURS
ON_TOP_CLASSES = 1 + NUM_SHAPES * NUM_COLOURS  # none, or one (shape, colour) pair
BELOW_SHAPE_CLASSES = 1 + NUM_SHAPES  # none, or one shape
ENUM_OUTPUTS = NUM_SHAPES + NUM_COLOURS + 3 + 1  # shape logits, colour logits, xyz, continue
ENUMERATE_HEADS = ("pairs", "decoder")


@dataclass(frozen=True)
class ModelConfig:
    """Every size of the network. ``paper`` and ``small`` are two presets of it."""

    resolution: tuple[int, int] = (64, 64)
    """Input image (width, height) in pixels."""
    max_objects: int = 6
    """Most objects a scene holds (M): count classes 0..M, enumerate decoder steps."""
    n_actions: int = 7
    """Outputs of the Q head, one per action."""
    n_views: int = 36
    """Views per ring of the camera rig (the Q head's view-visit counts)."""
    n_rings: int = 1
    """Rings of the camera rig."""
    cnn_channels: tuple[int, ...] = (16, 32, 32, 64, 64)
    """Output channels of the five stride-2 conv layers."""
    lstm_hidden: int = 256
    """Units of the one LSTM layer."""
    fc_width: int = 256
    """Width of the inner layers of the 4-layer fully connected block."""
    embedding: int = 256
    """Size of the scene embedding s_i."""
    head_hidden: int = 128
    """Hidden width of each stream head's MLP and of the Q head."""
    decoder_hidden: int = 128
    """Hidden units of the enumerate head's LSTM decoder."""
    depth_scale_m: float = 3.0
    """Depth in metres is divided by this before entering the CNN (``envs.frame_tensor``)."""
    input_mean: tuple[float, float, float, float] = (0.46, 0.46, 0.46, 0.70)
    """Per-channel (r, g, b, depth) mean subtracted from the frame inside the model."""
    input_std: tuple[float, float, float, float] = (0.09, 0.09, 0.10, 0.35)
    """Per-channel std the frame is divided by after that. Frames are mostly grey ground, so
    raw colour varies by only ≈ 0.07–0.11; without this the CNN learnt colour slowly (a CNN
    of these layers told which colours a frame shows: 0.71 after 800 steps on raw input, 0.85
    normalised). Defaults are the statistics of both setups at 64²."""
    pooled_features: bool = True
    """Add each of the last three conv layers' channel-wise global max to the flattened
    CNN output: position-free "is there such a patch anywhere" features for the questions
    about what the scene holds."""
    enumerate_head: str = "pairs"
    """``decoder``: the paper's LSTM decoder, one object per step, matched to the objects by
    the Hungarian method on position. ``pairs``: the per-pair readout of the CNN's dense map
    with a memory across frames (``perception.py``), no matching needed."""
    geometry_input: bool = True
    """Give the CNN each pixel's surface point in the camera-base frame (from depth and the
    camera's intrinsics) as three more input channels. ``pairs`` needs the point map anyway."""
    point_mean: tuple[float, float, float] = (0.0, 1.6, 0.1)
    """Mean subtracted from the point-map channels (x, y, z metres; y is about the ring radius)."""
    point_std: tuple[float, float, float] = (0.5, 0.5, 0.15)
    """Std the point-map channels are divided by."""
    dense_channels: int = 32
    """Channels of the two dilated convolutions of the per-pair readout."""
    dense_hidden: int = 48
    """Hidden channels of the per-pair readout's 1×1 head."""
    query_from_pairs: bool = True
    """With ``pairs``: the exists stream answers with the pair memory's presence logit and the
    locate stream with its position, instead of heads of their own on s_i."""
    q_memory: bool = True
    """With ``pairs``: the Q head also reads the pair memory (its features and position per
    pair), so it can tell which objects are still uncertain and where they are."""
    q_detach: bool = True
    """Stop the Q loss's gradient at the Q head's inputs, so that it does not train the shared
    CNN-LSTM (whose features the stream losses shape)."""
    dueling: bool = True
    """Q = V + A − mean(A): a state value and per-action advantages (Wang et al., 2016)."""
    q_coverage: bool = True
    """With ``q_memory``: the Q head also reads, per action, the share of the placement area
    that the view it leads to would show for the first time (``geometry.Visits``)."""
    q_mirror: bool = False
    """With ``q_memory``: the Q head tells the actions apart only by what they would lead to,
    in a form that a mirror image of the scene leaves as it is (each pair's lateral position
    after the move as its distance from the view axis, the visit counts of the views on either
    side of each action's view added together), so that it cannot learn to prefer a direction
    for itself. Off in a config that does not name it (checkpoints from before it existed)."""
    q_mirror_signed: bool = False
    """With ``q_mirror``: each pair's lateral position after a move enters multiplied by the
    move's direction (the sign of its lateral translation) instead of as |x|, and the move's
    view-visit counts oriented along it (the views ahead of its view and those behind)
    instead of the two sides added; a move without lateral translation (stay) keeps |x| and
    the mean of the two sides. The head still sees the same inputs for a move and for the
    opposite move in the mirror image, but it can tell whether a move heads toward the
    objects and toward views not yet seen. Off in a config that does not name it."""
    direction_head: bool = False
    """With ``pairs``: a head of its own for the first move's direction (:class:`DirectionHead`).
    At the first frame of an episode it reads each pair's presence and position and the Q
    head's and the coverage input's ±m differences, and predicts how much lower the δ of a
    sweep of +m is than that of −m; the policies act on the Q head's values with the ±m pair's
    difference set to that prediction (:meth:`SceneModel.policy_q`). Trained on sweep twins'
    δ (``train.Args.sweep_frames``). Off in every preset and in a config that does not name
    it; a training run of the ``small`` preset turns it on (``train.with_preset_defaults``)."""
    direction_hidden: int = 32
    """Width of the direction head's per-pair MLP."""
    direction_hold: int = 1
    """With the direction head: the decisions of an episode, from the first on, whose ±m
    difference the first frame's prediction sets (it predicts a sweep of that many frames or
    more, ``train.Args.sweep_frames``); 1: the first decision only."""
    direction_moves: tuple[int, int] | None = None
    """The action indices of +m and −m, the moves whose difference the direction head sets
    (set from the env's action set where the head is on)."""


PAPER_DESIGN = {
    "enumerate_head": "decoder",
    "geometry_input": False,
    "query_from_pairs": False,
    "q_memory": False,
    "q_detach": False,
    "dueling": False,
}
"""The fields that make a preset the paper's design rather than ours (docs/learning.md)."""

PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(
        resolution=(128, 128),
        cnn_channels=(32, 64, 128, 256, 256),
        lstm_hidden=2048,
        fc_width=2048,
        embedding=2048,
        head_hidden=512,
        decoder_hidden=512,
        dense_channels=64,
        dense_hidden=96,
        **PAPER_DESIGN,  # type: ignore[arg-type]
    ),
    "small": ModelConfig(q_mirror=True),
    "small-paper": ModelConfig(**PAPER_DESIGN),  # type: ignore[arg-type]
}


def model_config(preset: str, **overrides: Any) -> ModelConfig:
    """The preset (``paper``, ``small`` or ``small-paper``) with the non-``None`` ``overrides`` applied."""
    if preset not in PRESETS:
        raise ValueError(f"unknown model preset {preset!r}; choose one of {sorted(PRESETS)}")
    known = {f.name for f in fields(ModelConfig)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown model size field(s) {sorted(unknown)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    if "cnn_channels" in given:
        given["cnn_channels"] = tuple(given["cnn_channels"])
    if "resolution" in given:
        given["resolution"] = tuple(given["resolution"])
    for key in ("point_mean", "point_std"):
        if key in given:
            given[key] = tuple(given[key])
    config = replace(PRESETS[preset], **given)
    if config.enumerate_head not in ENUMERATE_HEADS:
        raise ValueError(f"unknown enumerate head {config.enumerate_head!r}; choose one of {ENUMERATE_HEADS}")
    return config


def config_to_dict(config: ModelConfig) -> dict[str, Any]:
    """Plain-data form of ``config`` (for checkpoints and JSON)."""
    return asdict(config)


def config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Inverse of :func:`config_to_dict`."""
    data = dict(data)
    data["resolution"] = tuple(data["resolution"])
    for key in ("cnn_channels", "input_mean", "input_std", "point_mean", "point_std", "direction_moves"):
        if data.get(key) is not None:
            data[key] = tuple(data[key])
    return ModelConfig(**data)


class HeadOutputs(NamedTuple):
    """Every head's raw output for one frame of a batch of B envs."""

    embedding: torch.Tensor
    """[B, E] scene embedding s_i."""
    count_logits: torch.Tensor
    """[B, M+1] logits over 0..M objects."""
    exists: torch.Tensor
    """[B] logit that the queried object is present."""
    exists_pairs: torch.Tensor
    """[B, S·C] logit that each (shape, colour) pair is present, pair index shape·C + colour."""
    locate: torch.Tensor
    """[B, 3] position of the queried object, camera-base frame, metres."""
    on_top: torch.Tensor
    """[B, 1 + S·C] logits: none, or the (shape, colour) resting on the queried object."""
    below_shape: torch.Tensor
    """[B, 1 + S] logits: none, or the shape the queried object rests on."""
    screen_uv: torch.Tensor
    """[B, 2] queried object's image position as a fraction of (width, height), minus 0.5."""
    screen_visible: torch.Tensor
    """[B] logit that the queried object is visible in the current image."""
    enum_shape: torch.Tensor | None = None
    """Decoder: [B, M, S] per decoder step shape logits."""
    enum_colour: torch.Tensor | None = None
    """Decoder: [B, M, C] per decoder step colour logits."""
    enum_position: torch.Tensor | None = None
    """Decoder: [B, M, 3] per decoder step position, camera-base frame, metres."""
    enum_continue: torch.Tensor | None = None
    """Decoder: [B, M] per decoder step logit that step k emits an object."""
    pair_presence: torch.Tensor | None = None
    """Pairs: [B, S·C] logit that each pair is in the scene."""
    pair_position: torch.Tensor | None = None
    """Pairs: [B, S·C, 3] each pair's position, camera-base frame, metres."""


class FrameInput(NamedTuple):
    """One frame of a batch as the model takes it (``envs.frame_input``)."""

    image: torch.Tensor
    """[B, 4, H, W]: rgb / 255 and depth / ``depth_scale_m``."""
    points: torch.Tensor | None = None
    """[B, 3, H, W] surface point of each pixel, camera-base frame, metres (``geometry_input``)."""
    motion: Motion | None = None
    """The camera-base transform from the previous frame to this one (None on the first)."""
    lookahead: Lookahead | None = None
    """Odometry of the moves the agent could make next (``q_memory``)."""


def cat_frames(frames: list[FrameInput]) -> FrameInput:
    """Several frames' inputs as one batch (rows of ``frames[0]`` first)."""
    points = [f.points for f in frames if f.points is not None]
    motions = [f.motion for f in frames if f.motion is not None]
    lookaheads = [f.lookahead for f in frames if f.lookahead is not None]
    return FrameInput(
        torch.cat([f.image for f in frames]),
        torch.cat(points) if len(points) == len(frames) else None,
        Motion(torch.cat([m.rotation for m in motions]), torch.cat([m.translation for m in motions]))
        if len(motions) == len(frames)
        else None,
        Lookahead(
            torch.cat([x.visits for x in lookaheads]),
            torch.cat([x.next_visits for x in lookaheads]),
            Motion(*(torch.cat([x.motion[k] for x in lookaheads]) for k in range(2))),
            torch.cat([x.unseen for x in lookaheads]),
            torch.cat([x.next_unseen for x in lookaheads]),
        )
        if len(lookaheads) == len(frames)
        else None,
    )


class ModelState(NamedTuple):
    """What the model carries from one frame of an episode to the next."""

    lstm: tuple[torch.Tensor, torch.Tensor]
    pairs: PairState | None = None
    direction: torch.Tensor | None = None
    """[B] the direction head's prediction at the episode's first frame, while it still sets
    the ±m difference (``direction_hold``), else None."""
    held: int = 0
    """Decisions that ``direction`` has set so far."""

    def repeat(self, n: int) -> ModelState:
        """The state of every env, ``n`` times over (rows of copy 0 first), to step several
        candidate frames of each env at once."""

        def rows(x: torch.Tensor) -> torch.Tensor:
            return x.repeat((n,) + (1,) * (x.dim() - 1))

        h, c = self.lstm
        pairs = None if self.pairs is None else PairState(*(rows(x) for x in self.pairs))
        direction = None if self.direction is None else rows(self.direction)
        return ModelState((rows(h), rows(c)), pairs, direction, self.held)


class StepOutput(NamedTuple):
    """What one frame gives: the embedding, Q values, and (pairs) the memory and dense map."""

    embedding: torch.Tensor
    """[B, E] s_i."""
    q: torch.Tensor
    """[B, A]."""
    pairs: PairState | None = None
    dense: DenseOutput | None = None
    direction: torch.Tensor | None = None
    """[B] with the direction head, at the episode's first ``direction_hold`` frames: its
    prediction at the first frame of how much lower +m's sweep's δ is than −m's (else None)."""


class Queries(NamedTuple):
    """The (shape, colour) of each query stream, [B, 2] int64 each."""

    exists: torch.Tensor
    locate: torch.Tensor
    on_top: torch.Tensor
    below_shape: torch.Tensor
    screen: torch.Tensor


def _mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, out_dim))


def one_hot_query(query: torch.Tensor) -> torch.Tensor:
    """[B, 2] (shape, colour) indices → [B, S + C] concatenated one-hots."""
    shape = nn.functional.one_hot(query[:, 0].clamp(min=0), NUM_SHAPES)
    colour = nn.functional.one_hot(query[:, 1].clamp(min=0), NUM_COLOURS)
    return torch.cat([shape, colour], dim=1).float()


def queried_pair(pair_logits: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """[B, S·C] logits of every pair, [B, 2] queries → [B] logit of each queried pair."""
    index = query[:, 0].clamp(min=0) * NUM_COLOURS + query[:, 1].clamp(min=0)
    return pair_logits.gather(1, index[:, None]).squeeze(1)


class QueryHead(nn.Module):
    """A query stream's head: an MLP on s_i, the query's one-hots, and s_i gated by a learned
    projection of the query (s ⊙ W·q). The gate lets the head pick out the part of the
    embedding that concerns the named (shape, colour) pair instead of learning that
    conjunction in its hidden layer."""

    def __init__(self, embedding: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.gate = nn.Linear(QUERY_DIM, embedding)
        self.mlp = _mlp(2 * embedding + QUERY_DIM, hidden, out_dim)

    def forward(self, s: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        q = one_hot_query(query)
        return self.mlp(torch.cat([s, q, s * self.gate(q)], dim=1))


class PairScoreHead(nn.Module):
    """The ``exists`` head: the dot product of an MLP of s_i with a learned vector of the
    queried (shape, colour) pair, plus that pair's bias.

    The query enters only through its pair's vector, so one matrix product scores every pair
    at once (:meth:`all_pairs`): training asks about all S·C pairs at every frame for the
    cost of one question (``streams.exists_loss``). Presence of a pair is a conjunction of
    shape and colour, which a pair vector states directly; the one-hot MLP of
    :class:`QueryHead` had to learn it, and with one question per episode it did not.
    """

    def __init__(self, embedding: int, hidden: int) -> None:
        super().__init__()
        self.scene = _mlp(embedding, hidden, hidden)
        self.pairs = nn.Parameter(torch.randn(NUM_PAIRS, hidden) * hidden**-0.5)
        self.bias = nn.Parameter(torch.zeros(NUM_PAIRS))

    def all_pairs(self, s: torch.Tensor) -> torch.Tensor:
        """[N, E] → [N, S·C] logit of every pair."""
        return self.scene(s) @ self.pairs.T + self.bias

    def forward(self, s: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        """[N, E], [N, 2] → [N] logit of the queried pair."""
        return queried_pair(self.all_pairs(s), query)


class EnumerateDecoder(nn.Module):
    """LSTM decoder that unrolls M steps from s_i, each emitting one object and a continue flag."""

    def __init__(self, embedding: int, hidden: int, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.init_state = nn.Linear(embedding, 2 * hidden)
        self.step_embedding = nn.Embedding(steps, hidden)
        self.input_proj = nn.Linear(embedding, hidden)
        self.cell = nn.LSTMCell(2 * hidden, hidden)
        self.out = nn.Linear(hidden, ENUM_OUTPUTS)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """[B, E] → [B, M, ENUM_OUTPUTS]."""
        h, c = torch.tanh(self.init_state(s)).chunk(2, dim=1)
        context = self.input_proj(s)
        outputs = []
        for k in range(self.steps):
            step = self.step_embedding.weight[k].expand_as(context)
            h, c = self.cell(torch.cat([context, step], dim=1), (h, c))
            outputs.append(self.out(h))
        return torch.stack(outputs, dim=1)


class FrameEncoder(nn.Module):
    """The 5-layer CNN: stride-2 3×3 convolutions with LeakyReLU on the normalised RGB-D frame
    (plus, with ``geometry_input``, its point map), flattened, plus (``pooled_features``) the
    global channel maxima of the last three layers. Also returns the stride-4 map of the
    second layer, which the per-pair readout reads."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(config.input_mean).view(1, 4, 1, 1))
        self.register_buffer("std", torch.tensor(config.input_std).view(1, 4, 1, 1))
        self.register_buffer("point_mean", torch.tensor(config.point_mean).view(1, 3, 1, 1))
        self.register_buffer("point_std", torch.tensor(config.point_std).view(1, 3, 1, 1))
        self.pooled = config.pooled_features
        self.geometry = config.geometry_input
        convs, in_channels = [], 4 + (3 if config.geometry_input else 0)
        for out_channels in config.cnn_channels:
            convs.append(nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1))
            in_channels = out_channels
        self.convs = nn.ModuleList(convs)

    def forward(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """→ (features [B, F], stride-4 map [B, cnn_channels[1], H/4, W/4], the normalised
        input [B, 4 or 7, H, W])."""
        x = (frame.image - self.mean) / self.std
        if self.geometry:
            if frame.points is None:
                raise ValueError("this model takes the point map (geometry_input): build frames with envs.frame_input")
            x = torch.cat([x, (frame.points - self.point_mean) / self.point_std], dim=1)
        pooled, stride4, normalised = [], x, x
        for i, conv in enumerate(self.convs):
            x = nn.functional.leaky_relu(conv(x), 0.1)
            if i == 1:
                stride4 = x
            if self.pooled and i >= len(self.convs) - 3:
                pooled.append(x.amax(dim=(2, 3)))
        return torch.cat([x.flatten(1), *pooled], dim=1), stride4, normalised


class QInputs(NamedTuple):
    """What the action-conditioned Q head reads for B states (:meth:`QHead.inputs`); kept,
    detached, by the Q replay (``rl.QReplay``)."""

    s: torch.Tensor
    """[B, E] scene embedding."""
    features: torch.Tensor
    """[B, P, MEMORY_FEATURES] the pair memory's features."""
    position: torch.Tensor
    """[B, P, 3] the pair memory's positions, camera-base frame."""
    visits: torch.Tensor
    """[B, V] view visits relative to the current view."""
    next_visits: torch.Tensor
    """[B, A, V] view visits relative to each action's view."""
    rotation: torch.Tensor
    """[B, A, 3, 3] each action's camera-base rotation."""
    translation: torch.Tensor
    """[B, A, 3] each action's camera-base translation."""
    unseen: torch.Tensor
    """[B] unseen share of the area in the current field of view."""
    next_unseen: torch.Tensor
    """[B, A] the share of the area each action's view would show for the first time."""


Rows = TypeVar("Rows", bound=tuple)


def cat_rows(parts: list[Rows]) -> Rows:
    """Several batches of a NamedTuple of tensors (:class:`QInputs`, :class:`DirectionInputs`)
    as one, field by field (rows of ``parts[0]`` first)."""
    return type(parts[0])(*(torch.cat([p[k] for p in parts]) for k in range(len(parts[0]))))


def _axis_distance(position: torch.Tensor) -> torch.Tensor:
    """[..., 3] camera-base positions with x (lateral) replaced by |x|: what a mirror image of
    the scene in the view's vertical plane leaves as it is."""
    return torch.cat([position[..., :1].abs(), position[..., 1:]], dim=-1)


SIDEWAYS_M = 1e-4
"""A move whose lateral translation is smaller than this (metres) has no direction (stay):
``q_mirror_signed`` reads it as |x| and both sides' visit counts."""


class QHead(nn.Module):
    """The Q values of the actions.

    Plain (the paper's): an MLP of s_i with one output per action. With ``q_memory`` (and the
    per-pair readout) it is action-conditioned: for each action a, every pair's memory
    features and its position as it would be after the move (the action's ego-motion) go
    through one shared MLP and are summed over pairs (a set encoding, the same for any order
    of pairs); with s_i and how often the view that a leads to and its neighbours were seen
    already, an MLP scores a. The state value V reads the same encoding of the current frame.
    ``dueling``: Q = V + A − mean(A); else Q = V + A. ``q_mirror``: the pairs' lateral
    positions enter as |x| and each action's view-visit counts as the sum of the two sides, so
    the head sees the same inputs for a move in a scene and for the opposite move in its mirror
    image, and can prefer a move only for what it would show. ``q_mirror_signed``: the lateral
    position and the visit counts enter oriented along each move instead (the same symmetry,
    without losing which side of the move the pairs and the seen views lie on).
    """

    SET_WIDTH = 32

    def __init__(self, config: ModelConfig, total_views: int) -> None:
        super().__init__()
        self.memory = config.q_memory and config.enumerate_head == "pairs"
        self.detach = config.q_detach
        self.dueling = config.dueling
        self.coverage = self.memory and config.q_coverage
        self.mirror = self.memory and config.q_mirror
        self.signed = self.mirror and config.q_mirror_signed
        if self.mirror:
            # mirror_offset[j]: the relative view offset j mirrored (the azimuth offset negated, the ring kept)
            n, offset = config.n_views, torch.arange(total_views)
            self.register_buffer("mirror_offset", (offset // n) * n + (-(offset % n)) % n, persistent=False)
        e, hh = config.embedding, config.head_hidden
        if self.memory:
            w = self.SET_WIDTH
            self.pair_encoder = nn.Sequential(
                nn.Linear(MEMORY_FEATURES + 3, w), nn.LeakyReLU(0.1), nn.Linear(w, w), nn.LeakyReLU(0.1)
            )
            extra = 1 if self.coverage else 0
            self.value = _mlp(e + w + total_views + extra, hh, 1)
            self.advantage = _mlp(e + w + total_views + extra, hh, 1)
        elif self.dueling:
            self.value = _mlp(e, hh, 1)
            self.advantage = _mlp(e, hh, config.n_actions)
        else:
            self.q = _mlp(e, hh, config.n_actions)

    def forward(self, s: torch.Tensor, pairs: PairState | None, lookahead: Lookahead | None) -> torch.Tensor:
        """[B, E] (+ memory and lookahead) → [B, A]."""
        if not self.memory:
            x = s.detach() if self.detach else s
            if not self.dueling:
                return self.q(x)
            advantage = self.advantage(x)
            return self.value(x) + advantage - advantage.mean(dim=1, keepdim=True)
        return self.score(self.inputs(s, pairs, lookahead))

    def inputs(self, s: torch.Tensor, pairs: PairState | None, lookahead: Lookahead | None) -> QInputs:
        """What the action-conditioned head reads (``q_memory``), detached with ``q_detach``."""
        if pairs is None or lookahead is None:
            raise ValueError("this Q head reads the pair memory and the lookahead (q_memory): build frames with them")
        features = pairs.features()
        position = pairs.position
        if self.detach:
            s, features, position = s.detach(), features.detach(), position.detach()
        rotation, translation = lookahead.motion
        return QInputs(
            s, features, position, lookahead.visits, lookahead.next_visits, rotation, translation,
            lookahead.unseen, lookahead.next_unseen,
        )  # fmt: skip

    def score(self, x: QInputs) -> torch.Tensor:
        """The action-conditioned head's Q [B, A] from its :meth:`inputs`."""
        position = _axis_distance(x.position) if self.mirror else x.position
        now = self.pair_encoder(torch.cat([x.features, position], dim=2)).sum(dim=1)  # [B, W]
        value_in = [x.s, now, torch.log1p(x.visits)] + ([x.unseen[:, None]] if self.coverage else [])
        value = self.value(torch.cat(value_in, dim=1))  # [B, 1]
        moved = torch.einsum("baij,bpj->bapi", x.rotation, x.position) + x.translation[:, :, None, :]  # [B, A, P, 3]
        next_visits = x.next_visits
        if self.signed:
            moved, next_visits = self._along_move(moved, next_visits, x.translation)
        elif self.mirror:
            moved = _axis_distance(moved)
            next_visits = next_visits + next_visits[..., self.mirror_offset]
        n_actions = moved.shape[1]
        per_pair = torch.cat([x.features[:, None].expand(-1, n_actions, -1, -1), moved], dim=3)
        after = self.pair_encoder(per_pair).sum(dim=2)  # [B, A, W]
        context = x.s[:, None].expand(-1, n_actions, -1)
        advantage_in = [context, after, torch.log1p(next_visits)] + (
            [x.next_unseen[..., None]] if self.coverage else []
        )
        advantage = self.advantage(torch.cat(advantage_in, dim=2)).squeeze(2)
        if self.dueling:
            advantage = advantage - advantage.mean(dim=1, keepdim=True)
        return value + advantage

    def _along_move(
        self, moved: torch.Tensor, next_visits: torch.Tensor, translation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_mirror_signed``: the pairs' positions after each move [B, A, P, 3] with x times the
        move's direction, and its visit counts [B, A, V] read along the move (mirrored for a
        move to the other side); for a move with no lateral translation, |x| and the mean of
        the counts and their mirror image."""
        lateral = translation[..., 0]  # [B, A]
        side = torch.sign(lateral) * (lateral.abs() > SIDEWAYS_M)
        x = torch.where(side[..., None] == 0, moved[..., 0].abs(), side[..., None] * moved[..., 0])
        moved = torch.cat([x[..., None], moved[..., 1:]], dim=-1)
        mirrored = next_visits[..., self.mirror_offset]
        turn = side[..., None]
        next_visits = torch.where(
            turn > 0, next_visits, torch.where(turn < 0, mirrored, 0.5 * (next_visits + mirrored))
        )
        return moved, next_visits


DIRECTION_PAIR_FEATURES = 4
"""Per pair, what the direction head reads: presence probability and camera-base x, y, z."""


class DirectionInputs(NamedTuple):
    """What the direction head reads for B states (detached)."""

    pairs: torch.Tensor
    """[B, 48, 4] each pair's presence probability and camera-base x, y, z."""
    cues: torch.Tensor
    """[B, 2] of +m minus −m: the Q head's value and the coverage input's share (0 without one)."""


def mirrored(x: DirectionInputs) -> DirectionInputs:
    """The same inputs seen in the scene's mirror image: x → −x, and +m and −m swap places."""
    flipped = x.pairs.clone()
    flipped[..., 1] = -flipped[..., 1]
    return DirectionInputs(flipped, -x.cues)


class DirectionHead(nn.Module):
    """A predictor of how much better +m's sweep is than −m's: a per-pair MLP (the pair's
    features and identity) summed over pairs, plus a linear term of the cues, minus the same of
    the mirror image, so that the mirror image gives exactly the negated prediction (it has no
    direction of its own). ``use_pairs=False`` keeps the cues' term alone."""

    def __init__(self, hidden: int = 32, use_pairs: bool = True) -> None:
        super().__init__()
        self.use_pairs = use_pairs
        self.per_pair = nn.Sequential(
            nn.Linear(DIRECTION_PAIR_FEATURES + NUM_PAIRS, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )
        self.cue = nn.Linear(2, 1, bias=False)
        self.register_buffer("identity", torch.eye(NUM_PAIRS), persistent=False)

    def _half(self, x: DirectionInputs) -> torch.Tensor:
        out = self.cue(x.cues)[:, 0]
        if self.use_pairs:
            ident = self.identity.expand(x.pairs.shape[0], -1, -1)
            out = out + self.per_pair(torch.cat([x.pairs, ident], dim=2))[..., 0].sum(dim=1)
        return out

    def forward(self, x: DirectionInputs) -> torch.Tensor:
        """[B] predicted δ(sweep −m) − δ(sweep +m)."""
        return self._half(x) - self._half(mirrored(x))


class SceneModel(nn.Module):
    """5-layer CNN → 1 LSTM layer → BN, 4 FC layers, BN → s_i → seven stream heads and Q.

    With ``enumerate_head = "pairs"`` the CNN's stride-4 map also feeds the per-pair readout
    and its memory (``perception.py``), which the enumerate stream (and, with
    ``query_from_pairs``, exists and locate) answer from."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        total_views = config.n_views * max(1, config.n_rings)
        if config.enumerate_head not in ENUMERATE_HEADS:
            raise ValueError(f"unknown enumerate head {config.enumerate_head!r}; choose one of {ENUMERATE_HEADS}")
        self.config = config
        width, height = config.resolution
        self.cnn = FrameEncoder(config)
        with torch.no_grad():
            probe = FrameInput(torch.zeros(1, 4, height, width), torch.zeros(1, 3, height, width))
            cnn_features, stride4, normalised = self.cnn(probe)
        self.lstm = nn.LSTMCell(cnn_features.shape[1], config.lstm_hidden)
        fc: list[nn.Module] = [nn.BatchNorm1d(config.lstm_hidden)]
        dims = [config.lstm_hidden, config.fc_width, config.fc_width, config.fc_width, config.embedding]
        for d_in, d_out in itertools.pairwise(dims):
            fc += [nn.Linear(d_in, d_out), nn.LeakyReLU(0.1)]
        fc.append(nn.BatchNorm1d(config.embedding))
        self.embed = nn.Sequential(*fc)

        e, hh, m = config.embedding, config.head_hidden, config.max_objects
        self.pairs = config.enumerate_head == "pairs"
        self.count_head = _mlp(e, hh, m + 1)
        self.on_top_head = QueryHead(e, hh, ON_TOP_CLASSES)
        self.below_shape_head = QueryHead(e, hh, BELOW_SHAPE_CLASSES)
        self.screen_head = QueryHead(e, hh, 3)
        if self.pairs:
            self.readout = PairReadout(
                stride4.shape[1], config.dense_channels, config.dense_hidden, normalised.shape[1]
            )
            self.memory = PairMemory(e)
        else:
            self.enumerate_head = EnumerateDecoder(e, config.decoder_hidden, m)
        self.query_from_pairs = self.pairs and config.query_from_pairs
        if not self.query_from_pairs:
            self.exists_head = PairScoreHead(e, hh)
            self.locate_head = QueryHead(e, hh, 3)
        self.q_head = QHead(config, total_views)
        self.direction: DirectionHead | None = None
        if config.direction_head:
            if not self.pairs or config.direction_moves is None:
                raise ValueError(
                    "the direction head needs the per-pair readout and the ±m action indices (direction_moves)"
                )
            if config.direction_hold < 1:
                raise ValueError(f"direction_hold must be at least 1, got {config.direction_hold}")
            self.direction = DirectionHead(config.direction_hidden)

    def step(self, frame: FrameInput, state: ModelState | None) -> tuple[StepOutput, ModelState]:
        """One frame (``envs.frame_input``) → its :class:`StepOutput` and the next state."""
        features, stride4, normalised = self.cnn(frame)
        h, c = self.lstm(features, None if state is None else state.lstm)
        s = self.embed(h)
        pairs, dense = None, None
        if self.pairs:
            if frame.points is None:
                raise ValueError("the per-pair readout needs the point map: build frames with envs.frame_input")
            dense, seen = self.readout(stride4, cell_points(normalised), cell_points(frame.points))
            pairs = PairMemory.update(None if state is None else state.pairs, seen, frame.motion)
        q = self.q_head(s, pairs, frame.lookahead)
        direction, held = None, 0
        if self.direction is not None and state is None:
            assert pairs is not None and self.config.direction_moves is not None
            direction = self.direction(self.direction_inputs(s, q, pairs, frame.lookahead, self.config.direction_moves))
            held = 1
        elif state is not None and state.direction is not None and state.held < self.config.direction_hold:
            direction, held = state.direction, state.held + 1
        return StepOutput(s, q, pairs, dense, direction), ModelState((h, c), pairs, direction, held)

    def direction_inputs(
        self, s: torch.Tensor, q: torch.Tensor, pairs: PairState, lookahead: Lookahead | None, moves: tuple[int, int]
    ) -> DirectionInputs:
        """What the direction head reads of a state (detached): each pair's presence probability
        and position, and the ±m differences (``moves``: the indices of +m and −m) of the Q
        values ``q`` and of the coverage input."""
        plus, minus = moves
        with torch.no_grad():
            presence = self.memory.presence_logits(pairs, s).sigmoid()
            per_pair = torch.cat([presence[..., None], pairs.position], dim=2).float()
            coverage = torch.zeros_like(q)
            if lookahead is not None and lookahead.next_unseen is not None:
                coverage = lookahead.next_unseen.to(q.dtype)
            cues = torch.stack([q[:, plus] - q[:, minus], coverage[:, plus] - coverage[:, minus]], dim=1).float()
        return DirectionInputs(per_pair.detach(), cues.detach())

    def policy_q(self, out: StepOutput) -> torch.Tensor:
        """The values the policies act on: the Q head's, except that at an episode's first frame
        with the direction head the ±m pair keeps its mean and takes the head's prediction as its
        difference (Q(+m) − Q(−m) estimates the same δ difference, in the same units, under the
        sweep targets). Detached."""
        q = out.q.detach()
        if out.direction is None:
            return q
        assert self.config.direction_moves is not None
        plus, minus = self.config.direction_moves
        q = q.clone()
        mean = 0.5 * (q[:, plus] + q[:, minus])
        half = 0.5 * out.direction.detach().to(q.dtype)
        q[:, plus], q[:, minus] = mean + half, mean - half
        return q

    def heads(self, s: torch.Tensor, queries: Queries, pairs: PairState | None = None) -> HeadOutputs:
        """Every head's output from scene embeddings ``s`` [N, E], their queries (each [N, 2])
        and, with the per-pair readout, the pair memory of the same N frames."""
        if self.pairs and pairs is None:
            raise ValueError("this model's enumerate stream reads the pair memory: pass `pairs`")
        screen = self.screen_head(s, queries.screen)
        extra: dict[str, torch.Tensor] = {}
        if self.pairs:
            assert pairs is not None
            extra["pair_presence"] = self.memory.presence_logits(pairs, s)
            extra["pair_position"] = pairs.position
        else:
            enum = self.enumerate_head(s)
            extra["enum_shape"] = enum[..., :NUM_SHAPES]
            extra["enum_colour"] = enum[..., NUM_SHAPES : NUM_SHAPES + NUM_COLOURS]
            extra["enum_position"] = enum[..., NUM_SHAPES + NUM_COLOURS : NUM_SHAPES + NUM_COLOURS + 3]
            extra["enum_continue"] = enum[..., -1]
        if self.query_from_pairs:
            exists_pairs = extra["pair_presence"]
            index = queries.locate[:, 0].clamp(min=0) * NUM_COLOURS + queries.locate[:, 1].clamp(min=0)
            locate = extra["pair_position"][torch.arange(s.shape[0], device=s.device), index]
        else:
            exists_pairs = self.exists_head.all_pairs(s)
            locate = self.locate_head(s, queries.locate)
        return HeadOutputs(
            embedding=s,
            count_logits=self.count_head(s),
            exists=queried_pair(exists_pairs, queries.exists),
            exists_pairs=exists_pairs,
            locate=locate,
            on_top=self.on_top_head(s, queries.on_top),
            below_shape=self.below_shape_head(s, queries.below_shape),
            screen_uv=screen[:, :2],
            screen_visible=screen[:, 2],
            **extra,
        )

    def use_batch_statistics(self) -> None:
        """Let batchnorm normalise with each batch's own statistics, also outside training.

        Frame i of an episode batch is normalised over the envs of that batch, in training and
        in evaluation alike. The running averages that ``eval()`` would use mix the statistics
        of every frame of a recurrent rollout and fit none of them (on a trained ``small``
        model they raised δ from about 10 to over 100), so evaluation uses this instead. The
        running averages are frozen (momentum 0), so evaluating does not change the model.
        """
        for module in self.modules():
            if isinstance(module, nn.BatchNorm1d):
                module.train()
                module.momentum = 0.0

    def forward(self, frame: FrameInput, state: ModelState | None = None) -> tuple[StepOutput, ModelState]:
        """:meth:`step`: what acting needs (the call DistributedDataParallel wraps). The stream
        heads, which only the losses need, run once per episode on every frame's s_i together
        (:meth:`heads`)."""
        return self.step(frame, state)
