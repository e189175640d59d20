"""The CNN-LSTM scene model with its seven stream heads and the Q head (paper §III-B).

One call of :meth:`SceneModel.step` consumes one RGB-D frame per env, advances the LSTM
state and returns the scene embedding s_i; :meth:`SceneModel.heads` turns embeddings (of one
frame, or of every frame of an episode at once) into every head's output. The model knows nothing about
losses, rewards or environments: that is ``streams.py`` and ``rl.py``.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, NamedTuple

import torch
from torch import nn

NUM_SHAPES = 6
NUM_COLOURS = 8
QUERY_DIM = NUM_SHAPES + NUM_COLOURS
NUM_PAIRS = NUM_SHAPES * NUM_COLOURS
ON_TOP_CLASSES = 1 + NUM_SHAPES * NUM_COLOURS  # none, or one (shape, colour) pair
BELOW_SHAPE_CLASSES = 1 + NUM_SHAPES  # none, or one shape
ENUM_OUTPUTS = NUM_SHAPES + NUM_COLOURS + 3 + 1  # shape logits, colour logits, xyz, continue


@dataclass(frozen=True)
class ModelConfig:
    """Every size of the network. ``paper`` and ``small`` are two presets of it."""

    resolution: tuple[int, int] = (64, 64)
    """Input image (width, height) in pixels."""
    max_objects: int = 6
    """Most objects a scene holds (M): count classes 0..M, enumerate decoder steps."""
    n_actions: int = 7
    """Outputs of the Q head, one per action."""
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
    raw colour varies by only ≈ 0.07–0.11; without this the CNN learnt colour slowly
    (docs/benchmarks.md, "Training"). Defaults are the statistics of both setups at 64²."""
    pooled_features: bool = True
    """Add each of the last three conv layers' channel-wise global max to the flattened
    CNN output: position-free "is there such a patch anywhere" features for the questions
    about what the scene holds."""


PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(
        resolution=(128, 128),
        cnn_channels=(32, 64, 128, 256, 256),
        lstm_hidden=2048,
        fc_width=2048,
        embedding=2048,
        head_hidden=512,
        decoder_hidden=512,
    ),
    "small": ModelConfig(),
}


def model_config(preset: str, **overrides: Any) -> ModelConfig:
    """The preset ``paper`` or ``small`` with the non-``None`` ``overrides`` applied."""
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
    return replace(PRESETS[preset], **given)


def config_to_dict(config: ModelConfig) -> dict[str, Any]:
    """Plain-data form of ``config`` (for checkpoints and JSON)."""
    return asdict(config)


def config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """Inverse of :func:`config_to_dict`."""
    data = dict(data)
    data["resolution"] = tuple(data["resolution"])
    for key in ("cnn_channels", "input_mean", "input_std"):
        if key in data:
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
    enum_shape: torch.Tensor
    """[B, M, S] per decoder step shape logits."""
    enum_colour: torch.Tensor
    """[B, M, C] per decoder step colour logits."""
    enum_position: torch.Tensor
    """[B, M, 3] per decoder step position, camera-base frame, metres."""
    enum_continue: torch.Tensor
    """[B, M] per decoder step logit that step k emits an object."""
    q: torch.Tensor
    """[B, A] Q value of each action."""


class Queries(NamedTuple):
    """The (shape, colour) of each query stream, [B, 2] int64 each."""

    exists: torch.Tensor
    locate: torch.Tensor
    on_top: torch.Tensor
    below_shape: torch.Tensor
    screen: torch.Tensor


LstmState = tuple[torch.Tensor, torch.Tensor]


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
    """The 5-layer CNN: stride-2 3×3 convolutions with LeakyReLU on the normalised RGB-D frame,
    flattened, plus (``pooled_features``) the global channel maxima of the last three layers."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(config.input_mean).view(1, 4, 1, 1))
        self.register_buffer("std", torch.tensor(config.input_std).view(1, 4, 1, 1))
        self.pooled = config.pooled_features
        convs, in_channels = [], 4
        for out_channels in config.cnn_channels:
            convs.append(nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1))
            in_channels = out_channels
        self.convs = nn.ModuleList(convs)

    def forward(self, frame: torch.Tensor) -> torch.Tensor:
        """[B, 4, H, W] → [B, features]."""
        x = (frame - self.mean) / self.std
        pooled = []
        for i, conv in enumerate(self.convs):
            x = nn.functional.leaky_relu(conv(x), 0.1)
            if self.pooled and i >= len(self.convs) - 3:
                pooled.append(x.amax(dim=(2, 3)))
        return torch.cat([x.flatten(1), *pooled], dim=1)


class SceneModel(nn.Module):
    """5-layer CNN → 1 LSTM layer → BN, 4 FC layers, BN → s_i → seven stream heads and Q."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        width, height = config.resolution
        self.cnn = FrameEncoder(config)
        with torch.no_grad():
            cnn_features = self.cnn(torch.zeros(1, 4, height, width)).shape[1]
        self.lstm = nn.LSTMCell(cnn_features, config.lstm_hidden)
        fc: list[nn.Module] = [nn.BatchNorm1d(config.lstm_hidden)]
        dims = [config.lstm_hidden, config.fc_width, config.fc_width, config.fc_width, config.embedding]
        for d_in, d_out in itertools.pairwise(dims):
            fc += [nn.Linear(d_in, d_out), nn.LeakyReLU(0.1)]
        fc.append(nn.BatchNorm1d(config.embedding))
        self.embed = nn.Sequential(*fc)

        e, hh, m = config.embedding, config.head_hidden, config.max_objects
        self.count_head = _mlp(e, hh, m + 1)
        self.exists_head = PairScoreHead(e, hh)
        self.locate_head = QueryHead(e, hh, 3)
        self.on_top_head = QueryHead(e, hh, ON_TOP_CLASSES)
        self.below_shape_head = QueryHead(e, hh, BELOW_SHAPE_CLASSES)
        self.screen_head = QueryHead(e, hh, 3)
        self.enumerate_head = EnumerateDecoder(e, config.decoder_hidden, m)
        self.q_head = _mlp(e, hh, config.n_actions)

    def step(self, frame: torch.Tensor, state: LstmState | None) -> tuple[torch.Tensor, LstmState]:
        """One frame [B, 4, H, W] (``envs.frame_tensor``) → embedding s_i [B, E] and the next LSTM state."""
        features = self.cnn(frame)
        h, c = self.lstm(features, state)
        return self.embed(h), (h, c)

    def heads(self, s: torch.Tensor, queries: Queries) -> HeadOutputs:
        """Every head's output from scene embeddings ``s`` [N, E] and their queries (each [N, 2])."""

        screen = self.screen_head(s, queries.screen)
        enum = self.enumerate_head(s)
        exists_pairs = self.exists_head.all_pairs(s)
        return HeadOutputs(
            embedding=s,
            count_logits=self.count_head(s),
            exists=queried_pair(exists_pairs, queries.exists),
            exists_pairs=exists_pairs,
            locate=self.locate_head(s, queries.locate),
            on_top=self.on_top_head(s, queries.on_top),
            below_shape=self.below_shape_head(s, queries.below_shape),
            screen_uv=screen[:, :2],
            screen_visible=screen[:, 2],
            enum_shape=enum[..., :NUM_SHAPES],
            enum_colour=enum[..., NUM_SHAPES : NUM_SHAPES + NUM_COLOURS],
            enum_position=enum[..., NUM_SHAPES + NUM_COLOURS : NUM_SHAPES + NUM_COLOURS + 3],
            enum_continue=enum[..., -1],
            q=self.q_head(s),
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

    def forward(
        self, frame: torch.Tensor, state: LstmState | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, LstmState]:
        """One frame → (s_i [B, E], Q values [B, A], next LSTM state): what acting needs.

        The stream heads, which only the losses need, run once per episode on every frame's
        s_i together (:meth:`heads`); this is the call DistributedDataParallel wraps.
        """
        s, state = self.step(frame, state)
        return s, self.q_head(s), state
