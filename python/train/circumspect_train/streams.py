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
from circumspect_train.model import NUM_COLOURS, NUM_SHAPES, HeadOutputs, Queries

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
    exists_extra_answer: torch.Tensor | None = None
    """[B, K] float 0/1 answers of ``queries.exists_extra`` (None without extra queries)."""


def draw_exists_queries(
    object_shape: torch.Tensor, object_colour: torch.Tensor, k: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """``k`` more ``exists`` queries per env from its ground-truth object list ([B, M], -1
    padding): each names one of the env's objects with probability ½, else a uniform
    (shape, colour) pair, and its answer is whether the list holds that pair. Returns
    queries [B, k, 2] int64 and answers [B, k] float.

    The env asks one ``exists`` question per episode; that is 16 answers per update, too few
    for a small model to learn the (shape, colour) conjunction in minutes of CPU training.
    These extra questions come from the same ground truth, so they add supervision, not
    information the stream would not have.
    """
    batch, _ = object_shape.shape
    dev = object_shape.device

    def uniform(shape: tuple[int, int], high: int | torch.Tensor) -> torch.Tensor:
        return (torch.rand(shape, generator=generator).to(dev) * high).long()

    n = (object_shape >= 0).sum(dim=1).clamp(min=1)
    pick = uniform((batch, k), n[:, None]).clamp(max=object_shape.shape[1] - 1)
    present = torch.rand((batch, k), generator=generator).to(dev) < 0.5
    shape = torch.where(present, object_shape.gather(1, pick), uniform((batch, k), NUM_SHAPES))
    colour = torch.where(present, object_colour.gather(1, pick), uniform((batch, k), NUM_COLOURS))
    # A scene with no objects has only -1 padding: ask about pair (0, 0), answer no.
    shape, colour = shape.clamp(min=0), colour.clamp(min=0)
    answer = ((object_shape[:, None, :] == shape[..., None]) & (object_colour[:, None, :] == colour[..., None])).any(-1)
    return torch.stack([shape, colour], dim=-1), answer.float()


def frame_labels(
    labels: dict[str, np.ndarray],
    resolution: tuple[int, int],
    device: torch.device,
    extra_exists: int = 0,
    generator: torch.Generator | None = None,
) -> FrameLabels:
    """Convert the env's label arrays of one frame into :class:`FrameLabels`, with
    ``extra_exists`` more ``exists`` queries per env drawn by :func:`draw_exists_queries`
    (training; needs ``generator``)."""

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
    extra_query = extra_answer = None
    if extra_exists > 0:
        if generator is None:
            raise ValueError("extra exists queries need a generator")
        extra_query, extra_answer = draw_exists_queries(object_shape, object_colour, extra_exists, generator)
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
            exists_extra=extra_query,
        ),
        exists_answer=t("exists_answer", torch.float32),
        locate_answer=t("locate_answer", torch.float32),
        on_top_class=on_top_class,
        below_shape_class=torch.where(below < 0, 0, below + 1),
        screen_uv=uv,
        screen_visible=t("screen_visible", torch.float32),
        exists_extra_answer=extra_answer,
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


def exists_loss(out: HeadOutputs, lab: FrameLabels) -> torch.Tensor:
    """Per-env BCE [B] of the env's ``exists`` query, averaged with the extra queries' when
    there are any (each query weighs the same)."""
    own = F.binary_cross_entropy_with_logits(out.exists, lab.exists_answer, reduction="none")
    if out.exists_extra is None or lab.exists_extra_answer is None:
        return own
    k = out.exists_extra.shape[1]
    extra = F.binary_cross_entropy_with_logits(out.exists_extra, lab.exists_extra_answer, reduction="none")
    return (own + k * extra.mean(dim=1)) / (1 + k)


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
            "locate_err_m": (out.locate - lab.locate_answer).norm(dim=1),
            "on_top_acc": out.on_top.argmax(dim=1) == lab.on_top_class,
            "below_shape_acc": out.below_shape.argmax(dim=1) == lab.below_shape_class,
            "screen_visible_acc": (out.screen_visible > 0) == visible,
            "screen_uv_err_px": torch.where(visible, uv_err, torch.nan),
        }
        return {k: v.float().cpu().numpy() for k, v in metrics.items()}
