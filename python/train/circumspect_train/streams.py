"""Per-env losses of the seven question streams, their sum δ, and the stream metrics.

Every loss here is a tensor [B] (one value per env) so that δ_i, the uncertainty of env b
after frame i (docs/spec.md), is the plain sum over streams. The enumerate stream has two
losses, one per design of its head (``ModelConfig.enumerate_head``):

- ``decoder`` (the paper's): the decoder's first G outputs are paired with the G true
  objects by the Hungarian method on position distance (``circumspect.linear_sum_assignment``),
  so the loss does not depend on the order in which the ground truth lists the objects.
- ``pairs``: each (shape, colour) pair occurs at most once, so no matching is needed: the
  binary cross-entropy of every pair's presence, plus the L1 position error of every pair
  that is present, both summed over pairs.

:func:`dense_loss` is the per-cell supervision of the per-pair readout from the instance
mask. It trains the model but is not a stream, so it is not part of δ.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch.nn import functional as F

import circumspect as cs
from circumspect_train.model import NUM_COLOURS, NUM_PAIRS, HeadOutputs, Queries
from circumspect_train.perception import DENSE_STRIDE, DenseOutput

STREAMS = ("enumerate", "count", "exists", "locate", "on_top", "below_shape", "screen")


class FrameLabels(NamedTuple):
    """The labels of one frame of a batch of B envs, as tensors on the model's device."""

    n_objects: torch.Tensor
    """[B] int64 number of objects (the count stream's answer)."""
    object_shape: torch.Tensor
    """[B, M] int64, -1 padding."""
    object_colour: torch.Tensor
    """[B, M] int64, -1 padding."""
    object_position: torch.Tensor
    """[B, M, 3] float, camera-base frame of the current view, metres."""
    queries: Queries
    exists_answer: torch.Tensor
    """[B] float 0/1."""
    locate_answer: torch.Tensor
    """[B, 3] float metres, camera-base frame."""
    on_top_class: torch.Tensor
    """[B] int64: 0 none, else 1 + shape·C + colour of the object resting on the query."""
    below_shape_class: torch.Tensor
    """[B] int64: 0 none, else 1 + shape the query rests on."""
    screen_uv: torch.Tensor
    """[B, 2] float, (u/W − 0.5, v/H − 0.5); 0 where not finite."""
    screen_visible: torch.Tensor
    """[B] float 0/1."""
    present_pairs: torch.Tensor
    """[B, S·C] float 0/1: which (shape, colour) pairs the scene holds (:func:`present_pairs`)."""
    pair_position: torch.Tensor
    """[B, S·C, 3] float: each present pair's position, camera-base frame, metres; 0 if absent."""
    cell_colour: torch.Tensor | None = None
    """Dense targets (with the mask): [B, h, w] int64, 0 background, else 1 + colour."""
    cell_shape: torch.Tensor | None = None
    """[B, h, w] int64 shape of the object a cell shows, -100 (ignored) elsewhere."""
    cell_centre: torch.Tensor | None = None
    """[B, 3, h, w] float centre of the object a cell shows, camera-base frame; 0 elsewhere."""
    cell_object: torch.Tensor | None = None
    """[B, h, w] float 0/1: the cell shows an object."""


def present_pairs(object_shape: torch.Tensor, object_colour: torch.Tensor) -> torch.Tensor:
    """[B, M] shape and colour indices (-1 padding) → [B, S·C] float: 1 where the scene holds an
    object of that (shape, colour) pair (index shape·C + colour), else 0."""
    valid = (object_shape >= 0).float()
    index = object_shape.clamp(min=0) * NUM_COLOURS + object_colour.clamp(min=0)
    pairs = torch.zeros(object_shape.shape[0], NUM_PAIRS, device=object_shape.device)
    return pairs.scatter_add_(1, index, valid).clamp_(max=1.0)


def pair_positions(object_shape: torch.Tensor, object_colour: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """[B, M] classes (-1 padding), [B, M, 3] positions → [B, S·C, 3]: each pair's position, 0 if absent."""
    valid = (object_shape >= 0).to(position.dtype)[..., None]
    index = (object_shape.clamp(min=0) * NUM_COLOURS + object_colour.clamp(min=0))[..., None].expand(-1, -1, 3)
    out = torch.zeros(object_shape.shape[0], NUM_PAIRS, 3, device=position.device, dtype=position.dtype)
    return out.scatter_add_(1, index, position * valid)


def dense_targets(
    mask: torch.Tensor, object_shape: torch.Tensor, object_colour: torch.Tensor, object_position: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The per-cell targets of the per-pair readout from the instance mask [B, H, W] (object
    ids + 1; 0, 254, 255 background): each cell is its pixel (stride/2, stride/2)."""
    o = DENSE_STRIDE // 2
    cells = mask[:, o::DENSE_STRIDE, o::DENSE_STRIDE].long()
    batch, h, w = cells.shape
    slots = object_shape.shape[1]
    is_object = (cells >= 1) & (cells <= slots)
    oid = (cells - 1).clamp(0, slots - 1).flatten(1)
    colour = torch.where(is_object, object_colour.gather(1, oid).view(batch, h, w) + 1, 0)
    shape = torch.where(is_object, object_shape.gather(1, oid).view(batch, h, w), -100)
    centre = object_position.gather(1, oid[..., None].expand(-1, -1, 3)).view(batch, h, w, 3).permute(0, 3, 1, 2)
    return {
        "cell_colour": colour,
        "cell_shape": shape,
        "cell_centre": centre * is_object[:, None],
        "cell_object": is_object.to(object_position.dtype),
    }


def frame_labels(
    labels: dict[str, np.ndarray],
    resolution: tuple[int, int],
    device: torch.device,
    mask: np.ndarray | None = None,
) -> FrameLabels:
    """Convert the env's label arrays of one frame into :class:`FrameLabels`; with the
    observation's instance ``mask``, also the dense targets of the per-pair readout."""

    def t(name: str, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.asarray(labels[name]), device=device).to(dtype)

    width, height = resolution
    on_top = t("on_top_answer", torch.int64)
    on_top_class = torch.where(on_top[:, 0] < 0, 0, 1 + on_top[:, 0] * NUM_COLOURS + on_top[:, 1])
    below = t("below_shape_answer", torch.int64)
    uv = t("screen_uv", torch.float32)
    uv = (uv / torch.tensor([width, height], dtype=torch.float32, device=device)) - 0.5
    uv = torch.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)
    object_shape, object_colour = t("object_shape", torch.int64), t("object_colour", torch.int64)
    object_position = t("object_position", torch.float32)
    dense = {}
    if mask is not None:
        mask_t = torch.as_tensor(np.asarray(mask), device=device)
        dense = dense_targets(mask_t, object_shape, object_colour, object_position)
    return FrameLabels(
        n_objects=t("count", torch.int64),
        object_shape=object_shape,
        object_colour=object_colour,
        object_position=object_position,
        queries=Queries(
            exists=t("exists_query", torch.int64),
            locate=t("locate_query", torch.int64),
            on_top=t("on_top_query", torch.int64),
            below_shape=t("below_shape_query", torch.int64),
            screen=t("screen_query", torch.int64),
        ),
        exists_answer=t("exists_answer", torch.float32),
        locate_answer=t("locate_answer", torch.float32),
        on_top_class=on_top_class,
        below_shape_class=torch.where(below < 0, 0, below + 1),
        screen_uv=uv,
        screen_visible=t("screen_visible", torch.float32),
        present_pairs=present_pairs(object_shape, object_colour),
        pair_position=pair_positions(object_shape, object_colour, object_position),
        **dense,
    )


def cat_labels(frames: list[FrameLabels]) -> FrameLabels:
    """Concatenate the labels of several frames along the batch axis (frame-major)."""

    def cat(parts: list[torch.Tensor | None]) -> torch.Tensor | None:
        return None if any(p is None for p in parts) else torch.cat(parts)  # type: ignore[arg-type]

    queries = Queries(*(cat([f.queries[k] for f in frames]) for k in range(len(Queries._fields))))
    fields = {name: cat([getattr(f, name) for f in frames]) for name in FrameLabels._fields if name != "queries"}
    return FrameLabels(queries=queries, **fields)


def match_objects(
    predicted_m: torch.Tensor, true_m: torch.Tensor, present: torch.Tensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair decoder slot k < G_b with true object j of env b, minimising total distance.

    ``predicted_m`` [B, M, 3], ``true_m`` [B, M, 3], ``present`` [B, M] bool (true objects).
    The first G_b slots are env b's emitted objects. One batched
    ``circumspect.linear_sum_assignment`` call solves every env: padding rows and columns
    may only pair with each other (+inf otherwise). Returns flat (env, slot, object) index
    arrays of the real pairs.
    """
    batch, slots, _ = predicted_m.shape
    g = present.sum(dim=1).cpu().numpy()
    dist = torch.cdist(predicted_m.detach().float(), true_m.detach().float()).cpu().numpy().astype(np.float64)
    slot_real = np.arange(slots)[None, :] < g[:, None]  # [B, M]
    obj_real = present.cpu().numpy()
    real_pair = slot_real[:, :, None] & obj_real[:, None, :]
    pad_pair = ~slot_real[:, :, None] & ~obj_real[:, None, :]
    costs = np.where(real_pair, dist, np.where(pad_pair, 0.0, np.inf))
    rows, cols = cs.linear_sum_assignment(costs)
    rows, cols = np.asarray(rows), np.asarray(cols)
    env = np.repeat(np.arange(batch), rows.shape[1])
    rows, cols = rows.reshape(-1), cols.reshape(-1)
    keep = slot_real[env, rows] & obj_real[env, cols]
    return env[keep], rows[keep], cols[keep]


def enumerate_loss(out: HeadOutputs, lab: FrameLabels) -> torch.Tensor:
    """Per-env enumerate loss [B] of either head design (module doc)."""
    if out.pair_presence is not None:
        return pairs_enumerate_loss(out, lab)
    return decoder_enumerate_loss(out, lab)


def pairs_enumerate_loss(out: HeadOutputs, lab: FrameLabels) -> torch.Tensor:
    """Per-env loss [B] of the per-pair readout: the BCE of the presence of every one of the S·C
    pairs, summed, plus the L1 position error (metres, over x, y, z) of every present pair,
    summed. Sums, like the decoder's loss over its objects, so that each object answered or
    missed counts in δ as an object, not as a 48th of one."""
    assert out.pair_presence is not None and out.pair_position is not None
    presence = F.binary_cross_entropy_with_logits(out.pair_presence, lab.present_pairs, reduction="none").sum(dim=1)
    error = (out.pair_position - lab.pair_position).abs().sum(dim=2)
    return presence + (error * lab.present_pairs).sum(dim=1)


def dense_loss(dense: DenseOutput, lab: FrameLabels) -> torch.Tensor:
    """Per-env dense loss [B] of the per-pair readout: per-cell CE of colour-or-background
    (object and background cells weighing half each), CE of the shape on object cells, and L1
    (metres) of the centre votes on object cells."""
    if lab.cell_colour is None or lab.cell_shape is None or lab.cell_centre is None or lab.cell_object is None:
        raise ValueError("dense_loss needs the dense targets: pass the observation's mask to frame_labels")
    n_object = lab.cell_object.flatten(1).sum(dim=1).clamp(min=1)
    n_background = (1 - lab.cell_object).flatten(1).sum(dim=1).clamp(min=1)
    colour_ce = F.cross_entropy(dense.colour_logits, lab.cell_colour, reduction="none").flatten(1)
    object_cells = lab.cell_object.flatten(1)
    # Object and background cells weigh half each: objects cover a few percent of the cells,
    # and with a plain mean "all background" was where training stayed.
    colour = 0.5 * (colour_ce * object_cells).sum(dim=1) / n_object
    colour = colour + 0.5 * (colour_ce * (1 - object_cells)).sum(dim=1) / n_background
    shape = F.cross_entropy(dense.shape_logits, lab.cell_shape, reduction="none", ignore_index=-100)
    shape = shape.flatten(1).sum(dim=1) / n_object
    vote = ((dense.votes - lab.cell_centre).abs().sum(dim=1) * lab.cell_object).flatten(1).sum(dim=1) / n_object
    return colour + shape + vote


def decoder_enumerate_loss(out: HeadOutputs, lab: FrameLabels) -> torch.Tensor:
    """Per-env loss [B] of the paper's decoder: over matched pairs mean CE(shape) + CE(colour)
    + L1(xyz), plus the mean BCE of the continue flag against "slot k < G"."""
    assert out.enum_position is not None and out.enum_shape is not None
    assert out.enum_colour is not None and out.enum_continue is not None
    present = lab.object_shape >= 0
    env, slot, obj = match_objects(out.enum_position, lab.object_position, present)
    dev = out.enum_position.device
    env_t, slot_t, obj_t = (torch.as_tensor(a, device=dev, dtype=torch.int64) for a in (env, slot, obj))
    pair_loss = (
        F.cross_entropy(out.enum_shape[env_t, slot_t], lab.object_shape[env_t, obj_t], reduction="none")
        + F.cross_entropy(out.enum_colour[env_t, slot_t], lab.object_colour[env_t, obj_t], reduction="none")
        + (out.enum_position[env_t, slot_t] - lab.object_position[env_t, obj_t]).abs().sum(dim=1)
    )
    batch, slots = out.enum_continue.shape
    per_env = torch.zeros(batch, device=dev, dtype=pair_loss.dtype).index_add(0, env_t, pair_loss)
    g = present.sum(dim=1)
    per_env = per_env / g.clamp(min=1)
    target = (torch.arange(slots, device=dev)[None, :] < g[:, None]).float()
    cont = F.binary_cross_entropy_with_logits(out.enum_continue, target, reduction="none").mean(dim=1)
    return per_env + cont


def balanced_pair_mean(values: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """Per env [B]: the mean of ``values`` [B, S·C] over present pairs and the mean over
    absent pairs, averaged (each half weighs ½); an env with no objects has absent pairs only."""
    n_present = present.sum(dim=1)
    n_absent = present.shape[1] - n_present
    on_present = (values * present).sum(dim=1) / n_present.clamp(min=1)
    on_absent = (values * (1 - present)).sum(dim=1) / n_absent.clamp(min=1)
    return torch.where(n_present > 0, 0.5 * (on_present + on_absent), on_absent)


def exists_loss(out: HeadOutputs, lab: FrameLabels) -> torch.Tensor:
    """Per-env ``exists`` loss [B]: the mean of (1) the BCE of the env's own question and (2) the
    BCE over every (shape, colour) pair, present and absent pairs weighing half each
    (:func:`balanced_pair_mean`), the balance of the env's own questions.

    The env asks one question per episode. With only that, 16 answers per update, the small
    model's exists loss stayed at ln 2 and its scene embedding held no colour at all (a
    probe on it did not beat chance); the enumerate stream does not teach colour either
    while its position matching is still poor. All pairs come from the same ground truth,
    so they add supervision, not information the stream would not have.
    """
    own = F.binary_cross_entropy_with_logits(out.exists, lab.exists_answer, reduction="none")
    pairs = F.binary_cross_entropy_with_logits(out.exists_pairs, lab.present_pairs, reduction="none")
    return 0.5 * (own + balanced_pair_mean(pairs, lab.present_pairs))


def stream_losses(out: HeadOutputs, lab: FrameLabels, screen_uv_visible_only: bool = False) -> dict[str, torch.Tensor]:
    """Every stream's per-env loss [B] for one frame, keyed by :data:`STREAMS`.

    The screen stream's uv error counts whether or not the queried object is visible (its
    projected centre is defined either way). With ``screen_uv_visible_only`` (the earlier
    definition) it counts only where the object is visible, and then a view that hides the
    queried object lowers δ, so the reward pays for hiding it.
    """
    visible = lab.screen_visible
    screen_uv = (out.screen_uv - lab.screen_uv).abs().sum(dim=1)
    if screen_uv_visible_only:
        screen_uv = screen_uv * visible
    return {
        "enumerate": enumerate_loss(out, lab),
        "count": F.cross_entropy(out.count_logits, lab.n_objects, reduction="none"),
        "exists": exists_loss(out, lab),
        "locate": (out.locate - lab.locate_answer).abs().sum(dim=1),
        "on_top": F.cross_entropy(out.on_top, lab.on_top_class, reduction="none"),
        "below_shape": F.cross_entropy(out.below_shape, lab.below_shape_class, reduction="none"),
        "screen": screen_uv + F.binary_cross_entropy_with_logits(out.screen_visible, visible, reduction="none"),
    }


def delta(losses: dict[str, torch.Tensor], only: tuple[str, ...] | None = None) -> torch.Tensor:
    """δ [B]: the sum of the stream losses of each env (docs/spec.md); with ``only``, of those
    streams alone (``circumspect-train --reward-streams``). An ``only`` that names every stream
    gives δ itself, summed in the same order (the paper's δ, bit for bit)."""
    names = list(losses) if only is None or set(only) == set(losses) else only
    return torch.stack([losses[name] for name in names], dim=0).sum(dim=0)


def check_reward_streams(names: tuple[str, ...] | None) -> None:
    """A clear error for a ``--reward-streams`` list that names no stream, an unknown one or one twice."""
    if names is None:
        return
    unknown = [n for n in names if n not in STREAMS]
    if not names or unknown or len(set(names)) != len(names):
        raise ValueError(f"reward_streams must name each of some of the streams {STREAMS} at most once, got {names}")


PRESENCE_THRESHOLD = 0.2
"""A pair is reported when its presence probability is above this (the per-pair decoding).

Chosen on the validation split (256 episodes of the static +5 policy, both setups, the demo's
checkpoints, thresholds 0.2 to 0.6): S at frames 2–6 rises from 0.40 at ½ to 0.58 at 0.2 on
the plain setup (0.32 to 0.48 with the occluder) while S at frame 14 stays within ±0.01,
because early in an episode the memory is rightly unsure of objects it has only glimpsed,
and a glimpsed object counts for success only if it is reported."""

NMS_RADIUS_M = 0.25
"""Pairs of one colour closer than this are taken for one object (the per-pair decoding);
chosen on the validation split with :data:`PRESENCE_THRESHOLD` (0.1 to 0.25 m)."""


def enumerated_objects(
    out: HeadOutputs, presence_threshold: float | None = None, nms_radius_m: float | None = None
) -> list[np.ndarray]:
    """Decode the enumerate head into one [P_b, 5] array (shape, colour, x, y, z) per env,
    the format ``circumspect.success_rate`` takes.

    Decoder: it emits objects while its continue flag says so: P_b is the number of leading
    steps with probability > 0.5. Pairs: every pair with presence probability above
    ``presence_threshold`` (default :data:`PRESENCE_THRESHOLD`), except that of several pairs
    of one colour within ``nms_radius_m`` (default :data:`NMS_RADIUS_M`) of a more probable one
    only the most probable is kept (they are one object whose shape the model is unsure of).
    """
    if out.pair_presence is not None:
        assert out.pair_position is not None
        threshold = PRESENCE_THRESHOLD if presence_threshold is None else presence_threshold
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"presence_threshold must be in (0, 1), got {threshold}")
        radius = NMS_RADIUS_M if nms_radius_m is None else nms_radius_m
        logit = math.log(threshold / (1.0 - threshold))
        return _decode_pairs(out.pair_presence - logit, out.pair_position, radius)
    assert out.enum_continue is not None and out.enum_shape is not None
    assert out.enum_colour is not None and out.enum_position is not None
    cont = (out.enum_continue.detach() > 0).cpu().numpy()
    emitted = np.cumprod(cont, axis=1).sum(axis=1)
    shape = out.enum_shape.detach().argmax(dim=2).cpu().numpy()
    colour = out.enum_colour.detach().argmax(dim=2).cpu().numpy()
    pos = out.enum_position.detach().float().cpu().numpy()
    table = np.concatenate([shape[..., None], colour[..., None], pos], axis=2).astype(np.float64)
    return [table[b, : emitted[b]] for b in range(table.shape[0])]


def _decode_pairs(presence: torch.Tensor, position: torch.Tensor, nms_radius_m: float) -> list[np.ndarray]:
    logits = presence.detach().float().cpu().numpy()
    pos = position.detach().float().cpu().numpy().astype(np.float64)
    out = []
    for b in range(logits.shape[0]):
        candidates = [int(k) for k in np.argsort(-logits[b]) if logits[b, k] > 0]
        kept: list[int] = []
        for k in candidates:
            same_colour = [j for j in kept if j % NUM_COLOURS == k % NUM_COLOURS]
            if all(np.linalg.norm(pos[b, k] - pos[b, j]) >= nms_radius_m for j in same_colour):
                kept.append(k)
        rows = [[k // NUM_COLOURS, k % NUM_COLOURS, *pos[b, k]] for k in kept]
        out.append(np.asarray(rows, dtype=np.float64).reshape(-1, 5))
    return out


def enumerate_metrics(preds: list[np.ndarray], truths: list[np.ndarray], tau: float) -> dict[str, np.ndarray]:
    """Per-env [B] metrics of the enumerated objects against the truth, paired as
    ``success_rate`` pairs them (Hungarian on position distance): the matched pairs' mean
    position error (metres) and shape and colour accuracy (NaN with no pairs), precision C/P
    and recall C/G at ``tau`` (C correct pairs; precision 1 with nothing predicted, recall 1
    with nothing to find), and the number of predictions."""
    names = ("enum_position_err_m", "enum_shape_acc", "enum_colour_acc", "enum_precision", "enum_recall")
    result = {name: np.full(len(preds), np.nan) for name in names}
    result["enum_predicted"] = np.array([len(p) for p in preds], dtype=np.float64)
    for b, (p, g) in enumerate(zip(preds, truths, strict=True)):
        correct = 0
        if len(p) and len(g):
            dist = np.linalg.norm(p[:, None, 2:5] - g[None, :, 2:5], axis=2)
            transposed = dist.shape[0] > dist.shape[1]
            rows, cols = cs.linear_sum_assignment((dist.T if transposed else dist)[None])
            rows, cols = np.asarray(rows)[0], np.asarray(cols)[0]
            pi, gi = (cols, rows) if transposed else (rows, cols)
            err = dist[pi, gi]
            same_shape = p[pi, 0] == g[gi, 0]
            same_colour = p[pi, 1] == g[gi, 1]
            correct = int((same_shape & same_colour & (err < tau)).sum())
            result["enum_position_err_m"][b] = err.mean()
            result["enum_shape_acc"][b] = same_shape.mean()
            result["enum_colour_acc"][b] = same_colour.mean()
        result["enum_precision"][b] = correct / len(p) if len(p) else 1.0
        result["enum_recall"][b] = correct / len(g) if len(g) else 1.0
    return result


def true_objects(labels: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Ground truth of one frame as one [G_b, 5] array (shape, colour, x, y, z) per env."""
    shape = np.asarray(labels["object_shape"])
    colour = np.asarray(labels["object_colour"])
    pos = np.asarray(labels["object_position"], dtype=np.float64)
    out = []
    for b in range(shape.shape[0]):
        keep = shape[b] >= 0
        out.append(
            np.concatenate([shape[b, keep, None], colour[b, keep, None], pos[b, keep]], axis=1).astype(np.float64)
        )
    return out


def stream_metrics(out: HeadOutputs, lab: FrameLabels, resolution: tuple[int, int]) -> dict[str, np.ndarray]:
    """Per-env accuracy or error of each stream for one frame, each a float array [B].

    ``screen_uv_err_px`` is NaN where the queried object is not visible (no target).
    """
    with torch.no_grad():
        visible = lab.screen_visible > 0.5
        scale = out.screen_uv.new_tensor(resolution)
        uv_err = ((out.screen_uv - lab.screen_uv) * scale).norm(dim=1)
        metrics = {
            "count_acc": out.count_logits.argmax(dim=1) == lab.n_objects,
            "exists_acc": (out.exists > 0) == (lab.exists_answer > 0.5),
            "exists_pairs_acc": balanced_pair_mean(
                ((out.exists_pairs > 0) == (lab.present_pairs > 0.5)).float(), lab.present_pairs
            ),
            "locate_err_m": (out.locate - lab.locate_answer).norm(dim=1),
            "on_top_acc": out.on_top.argmax(dim=1) == lab.on_top_class,
            "below_shape_acc": out.below_shape.argmax(dim=1) == lab.below_shape_class,
            "screen_visible_acc": (out.screen_visible > 0) == visible,
            "screen_uv_err_px": torch.where(visible, uv_err, torch.nan),
        }
        return {k: v.float().cpu().numpy() for k, v in metrics.items()}
