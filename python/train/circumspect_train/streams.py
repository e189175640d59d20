"""Per-env losses of the seven question streams, their sum δ, and the stream metrics.

Every loss here is a tensor [B] (one value per env) so that δ_i, the uncertainty of env b
after frame i (paper §III-C), is the plain sum over streams. The enumerate stream pairs the
decoder's first G outputs with the G true objects by the Hungarian method on position
distance (``circumspect.linear_sum_assignment``), so its loss does not depend on the order
in which the ground truth lists the objects.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch.nn import functional as F

import circumspect as cs
from circumspect_train.model import NUM_COLOURS, NUM_PAIRS, HeadOutputs, Queries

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


def present_pairs(object_shape: torch.Tensor, object_colour: torch.Tensor) -> torch.Tensor:
    """[B, M] shape and colour indices (-1 padding) → [B, S·C] float: 1 where the scene holds an
    object of that (shape, colour) pair (index shape·C + colour), else 0."""
    valid = (object_shape >= 0).float()
    index = object_shape.clamp(min=0) * NUM_COLOURS + object_colour.clamp(min=0)
    pairs = torch.zeros(object_shape.shape[0], NUM_PAIRS, device=object_shape.device)
    return pairs.scatter_add_(1, index, valid).clamp_(max=1.0)


def frame_labels(labels: dict[str, np.ndarray], resolution: tuple[int, int], device: torch.device) -> FrameLabels:
    """Convert the env's label arrays of one frame into :class:`FrameLabels`."""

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
    return FrameLabels(
        n_objects=t("count", torch.int64),
        object_shape=object_shape,
        object_colour=object_colour,
        object_position=t("object_position", torch.float32),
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
    """Per-env enumerate loss [B]: over matched pairs mean CE(shape) + CE(colour) + L1(xyz),
    plus the mean BCE of the continue flag against "slot k < G"."""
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


def stream_losses(out: HeadOutputs, lab: FrameLabels) -> dict[str, torch.Tensor]:
    """Every stream's per-env loss [B] for one frame, keyed by :data:`STREAMS`."""
    visible = lab.screen_visible
    screen_uv = (out.screen_uv - lab.screen_uv).abs().sum(dim=1) * visible
    return {
        "enumerate": enumerate_loss(out, lab),
        "count": F.cross_entropy(out.count_logits, lab.n_objects, reduction="none"),
        "exists": exists_loss(out, lab),
        "locate": (out.locate - lab.locate_answer).abs().sum(dim=1),
        "on_top": F.cross_entropy(out.on_top, lab.on_top_class, reduction="none"),
        "below_shape": F.cross_entropy(out.below_shape, lab.below_shape_class, reduction="none"),
        "screen": screen_uv + F.binary_cross_entropy_with_logits(out.screen_visible, visible, reduction="none"),
    }


def delta(losses: dict[str, torch.Tensor]) -> torch.Tensor:
    """δ [B]: the sum of the stream losses of each env (paper §III-C)."""
    return torch.stack(list(losses.values()), dim=0).sum(dim=0)


def enumerated_objects(out: HeadOutputs) -> list[np.ndarray]:
    """Decode the enumerate head into one [P_b, 5] array (shape, colour, x, y, z) per env.

    The decoder emits objects while its continue flag says so: P_b is the number of leading
    steps with probability > 0.5.
    """
    cont = (out.enum_continue.detach() > 0).cpu().numpy()
    emitted = np.cumprod(cont, axis=1).sum(axis=1)
    shape = out.enum_shape.detach().argmax(dim=2).cpu().numpy()
    colour = out.enum_colour.detach().argmax(dim=2).cpu().numpy()
    pos = out.enum_position.detach().float().cpu().numpy()
    table = np.concatenate([shape[..., None], colour[..., None], pos], axis=2).astype(np.float64)
    return [table[b, : emitted[b]] for b in range(table.shape[0])]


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
