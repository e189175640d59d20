"""Frames for your own PyTorch models: every (scene, view) of a dump directory, or of scenes
generated and rendered live, as a ``torch.utils.data.IterableDataset``.

:class:`SceneViews` yields one dict per (scene, view): the stored or rendered RGB, depth and
instance mask, the camera's pose and intrinsics, and the scene's ground truth and per-view
labels padded to the config's ``max_objects`` (:func:`layout` gives every key's dtype and
shape; docs/pytorch.md describes them). It shards by scene across DataLoader workers and DDP
ranks, so that each scene of an epoch goes to exactly one (rank, worker), and it orders the
scenes by index or by a shuffle that is a pure function of (``shuffle_seed``, epoch).

What it does not do: active-vision episodes (camera moves, question queries and answers,
rewards: that is ``circumspect.BatchEnv``), train/test splits (give disjoint seeds or index
ranges), augmentation or normalisation, and evening out the ranks by repeating scenes
(``drop_last`` drops the remainder instead; the default keeps every scene).
"""

from __future__ import annotations

import operator
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch.distributed as dist
from torch.utils.data import IterableDataset, get_worker_info

# Each DataLoader worker is a process with its own renderer: one render lane and Mesa in the
# calling thread, as the training package sets them (envs.py says why); a value the user set
# wins. Only live mode renders, and hardware adapters ignore both.
os.environ.setdefault("LP_NUM_THREADS", "0")
os.environ.setdefault("CIRCUMSPECT_RENDER_LANES", "1")

import circumspect as cs  # noqa: E402

__all__ = ["Frame", "SceneViews", "epoch_order", "layout", "shard_of"]

#: One (scene, view): key → numpy array or numpy scalar (see :func:`layout`).
Frame = dict[str, Any]

_SHAPE_INDEX = {name: i for i, name in enumerate(cs.SHAPES)}
_COLOUR_INDEX = {name: i for i, name in enumerate(cs.COLOURS)}


def layout(config: cs.SceneConfig) -> dict[str, tuple[np.dtype[Any], tuple[int, ...]]]:
    """Every key of a :class:`SceneViews` frame of ``config``, with its dtype and shape.

    ``M = config.max_objects``; ``(W, H) = config.resolution``. Object slots ``count..M-1``
    hold ``-1`` (classes and ids), ``0`` (numbers) and ``False``."""
    width, height = config.resolution
    m = config.max_objects
    i64, f32, u8 = np.dtype(np.int64), np.dtype(np.float32), np.dtype(np.uint8)
    return {
        "scene": (i64, ()),
        "view": (i64, ()),
        "rgb": (u8, (height, width, 3)),
        "depth": (f32, (height, width)),
        "mask": (u8, (height, width)),
        "world_from_camera": (f32, (4, 4)),
        "world_from_camera_base": (f32, (4, 4)),
        "K": (f32, (3, 3)),
        "count": (i64, ()),
        "object_shape": (i64, (m,)),
        "object_colour": (i64, (m,)),
        "object_size": (f32, (m,)),
        "object_position_world": (f32, (m, 3)),
        "object_rotation": (f32, (m, 4)),
        "object_rests_on": (i64, (m,)),
        "object_position": (f32, (m, 3)),
        "object_uv": (f32, (m, 2)),
        "object_in_frame": (np.dtype(np.bool_), (m,)),
        "object_visible_pixels": (i64, (m,)),
        "occluder_position": (f32, (3,)),
        "occluder_half_extents": (f32, (3,)),
    }


def epoch_order(scenes: Sequence[int], epoch: int, shuffle: bool, shuffle_seed: int) -> list[int]:
    """The scene order of one epoch, the same on every rank and worker: ``scenes`` as given,
    or permuted by a generator seeded with (``shuffle_seed``, ``epoch``)."""
    if not shuffle:
        return list(scenes)
    permutation = np.random.default_rng([shuffle_seed, epoch]).permutation(len(scenes))
    return [scenes[i] for i in permutation]


def shard_of(order: Sequence[int], rank: int, world_size: int, worker: int, num_workers: int) -> list[int]:
    """The scenes of (``rank``, ``worker``): every ``world_size``-th scene of the epoch's order
    from position ``rank`` (the rank's share, which does not depend on ``num_workers``), then
    every ``num_workers``-th scene of that share from position ``worker``."""
    return list(order[rank::world_size][worker::num_workers])


def _whole(value: object, name: str, minimum: int = 0) -> int:
    try:
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise cs.InvalidInputError(f"`{name}` must be an integer, got {value!r}") from None
    if number < minimum:
        raise cs.InvalidInputError(f"`{name}` must be at least {minimum}, got {number}")
    return number


class SceneViews(IterableDataset[Frame]):
    """Every (scene, view) frame of a dump directory or of live-generated scenes.

    ``SceneViews(DIR)`` reads the dump written by ``circumspect dump`` (its config and seed;
    ``config=``/``seed=``, if given, must match them). ``SceneViews("live", config=...,
    seed=..., first=..., count=...)`` generates scene ``first + k`` of ``seed`` for ``k <
    count`` and renders it, byte-identical to a dump of the same config and seed, the
    config's depth noise included (a directory
    named ``live`` is ``Path("live")``). In both
    modes ``first``/``count`` pick the index range (a dump defaults to every scene it holds,
    and a requested scene it lacks raises ``DatasetError``) and ``views`` the rig views of
    each scene (default: all, in rig order).

    Sharding: each epoch's scene order (:func:`epoch_order`) is split by :func:`shard_of`
    over the DDP ranks (``rank``/``world_size`` if given, else ``torch.distributed`` if it is
    initialised, else one rank) and the DataLoader workers, so that every scene goes to
    exactly one (rank, worker). ``drop_last=True`` first drops the last ``len % world_size``
    scenes of the epoch's order, so that every rank gets as many. A worker yields its scenes
    one after the other, each scene's views in ``views`` order (shuffled per scene when
    ``shuffle``); the DataLoader takes one item (or batch) from each worker in turn.

    ``shuffle=True`` permutes the scenes, and the views within each scene, as a pure function
    of (``shuffle_seed``, epoch); call :meth:`set_epoch` before each epoch, with the
    DataLoader's default ``persistent_workers=False`` (persistent workers keep the epoch they
    started with).
    """

    def __init__(
        self,
        source: str | os.PathLike[str] = "live",
        *,
        config: cs.SceneConfig | None = None,
        seed: int | None = None,
        first: int = 0,
        count: int | None = None,
        views: Sequence[int] | None = None,
        shuffle: bool = False,
        shuffle_seed: int = 0,
        drop_last: bool = False,
        rank: int | None = None,
        world_size: int | None = None,
        backend: str | None = None,
    ) -> None:
        super().__init__()
        first = _whole(first, "first")
        self.live = isinstance(source, str) and source == "live"
        self.backend = backend
        self._handle: tuple[int, Any] | None = None
        if self.live:
            if count is None:
                raise cs.InvalidInputError('`count` is required with source="live": how many scenes from `first`')
            count = _whole(count, "count", 1)
            self.source = "live"
            self.config = cs.SceneConfig() if config is None else config
            self.seed = 0 if seed is None else _whole(seed, "seed")
            self.scene_indices = list(range(first, first + count))
        else:
            self.source = os.fspath(Path(source))
            dataset = cs.Dataset(self.source)
            self._handle = (os.getpid(), dataset)
            self.config, self.seed = dataset.config, dataset.seed
            if config is not None and config != self.config:
                raise cs.DatasetError(f"{self.source} holds scenes of another config: {self.config!r}")
            if seed is not None and seed != self.seed:
                raise cs.DatasetError(f"{self.source} holds scenes of seed {self.seed}, not {seed}")
            held = dataset.scene_indices
            if count is None:
                self.scene_indices = [i for i in held if i >= first]
            else:
                count = _whole(count, "count", 1)
                wanted = range(first, first + count)
                missing = sorted(set(wanted).difference(held))
                if missing:
                    shown = ", ".join(map(str, missing[:8])) + (", ..." if len(missing) > 8 else "")
                    raise cs.DatasetError(f"{self.source} lacks {len(missing)} of the scenes asked for: {shown}")
                self.scene_indices = list(wanted)
        total = self.config.total_views
        self.views = list(range(total)) if views is None else [_whole(v, "views[]") for v in views]
        if not self.views or any(v >= total for v in self.views) or len(set(self.views)) != len(self.views):
            raise cs.InvalidInputError(f"`views` must be distinct views of the rig's {total}, got {views!r}")
        if (rank is None) != (world_size is None):
            raise cs.InvalidInputError("give both `rank` and `world_size`, or neither")
        if world_size is not None:
            world_size = _whole(world_size, "world_size", 1)
            rank = _whole(rank, "rank")
            if rank >= world_size:
                raise cs.InvalidInputError(f"`rank` must be below `world_size` {world_size}, got {rank}")
        self.rank, self.world_size = rank, world_size
        self.shuffle, self.shuffle_seed = bool(shuffle), _whole(shuffle_seed, "shuffle_seed")
        self.drop_last = bool(drop_last)
        self.epoch = 0
        self._poses = self.config.camera_poses()
        self._base_poses = self.config.camera_base_poses()
        self._k = self.config.intrinsics()

    # --- the plan: which scenes and views, in which order -------------------------------

    def set_epoch(self, epoch: int) -> None:
        """Use epoch ``epoch``'s order (only matters with ``shuffle`` or ``drop_last``)."""
        self.epoch = _whole(epoch, "epoch")

    def rank_and_world_size(self) -> tuple[int, int]:
        """This process's (rank, world size): as given, else ``torch.distributed``'s, else (0, 1)."""
        if self.rank is not None and self.world_size is not None:
            return self.rank, self.world_size
        if dist.is_available() and dist.is_initialized():
            return dist.get_rank(), dist.get_world_size()
        return 0, 1

    def epoch_scenes(self) -> list[int]:
        """The current epoch's scene order over all ranks (after ``drop_last``)."""
        order = epoch_order(self.scene_indices, self.epoch, self.shuffle, self.shuffle_seed)
        if self.drop_last:
            _, world_size = self.rank_and_world_size()
            order = order[: len(order) - len(order) % world_size]
        return order

    def shard(self, worker: int = 0, num_workers: int = 1) -> list[int]:
        """The scenes that DataLoader worker ``worker`` of ``num_workers`` of this rank yields
        this epoch, in order (``shard(0, 1)``: every scene of this rank)."""
        rank, world_size = self.rank_and_world_size()
        return shard_of(self.epoch_scenes(), rank, world_size, worker, num_workers)

    def view_order(self, scene: int) -> list[int]:
        """The order in which scene ``scene``'s views are yielded this epoch."""
        if not self.shuffle:
            return list(self.views)
        permutation = np.random.default_rng([self.shuffle_seed, self.epoch, scene, 1]).permutation(len(self.views))
        return [self.views[i] for i in permutation]

    def frames_of_rank(self) -> int:
        """How many frames this rank yields this epoch, over all its workers."""
        return len(self.shard()) * len(self.views)

    # --- iteration ------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Frame]:
        info = get_worker_info()
        worker, num_workers = (0, 1) if info is None else (info.id, info.num_workers)
        for scene in self.shard(worker, num_workers):
            yield from self.scene_frames(scene)

    def scene_frames(self, index: int) -> Iterator[Frame]:
        """The frames of scene ``index``, in :meth:`view_order`."""
        order = self.view_order(index)
        handle = self._open()
        if self.live:
            scene = cs.generate_scene(self.config, seed=self.seed, index=index)
            images = handle.render(scene, views=order, depth_noise=True)
        else:
            scene = handle.scene(index)
            images = handle.views(index, views=order)
        yield from self._frames(scene, order, images)

    def _open(self) -> Any:
        """This process's dataset reader or renderer (each worker opens its own)."""
        if self._handle is None or self._handle[0] != os.getpid():
            opened = cs.Renderer(self.backend) if self.live else cs.Dataset(self.source)
            self._handle = (os.getpid(), opened)
        return self._handle[1]

    def _frames(self, scene: cs.Scene, order: list[int], images: dict[str, np.ndarray]) -> Iterator[Frame]:
        m, n = self.config.max_objects, scene.count
        if n > m:
            raise cs.InvalidInputError(f"scene {scene.index} has {n} objects, more than max_objects {m}")
        objects = scene.objects
        shape = np.full(m, -1, np.int64)
        colour = np.full(m, -1, np.int64)
        size = np.zeros(m, np.float32)
        position_world = np.zeros((m, 3), np.float32)
        rotation = np.zeros((m, 4), np.float32)
        rests_on = np.full(m, -1, np.int64)
        for o in objects:
            i = o["id"]
            shape[i], colour[i] = _SHAPE_INDEX[o["shape"]], _COLOUR_INDEX[o["colour"]]
            size[i] = o["size"]
            position_world[i] = o["position_world"]
            rotation[i] = o["rotation"]
        for top, base in scene.rests_on:
            rests_on[top] = base
        occluder = scene.occluder
        occluder_position = np.zeros(3, np.float32)
        occluder_half_extents = np.zeros(3, np.float32)
        if occluder is not None:
            occluder_position[:] = occluder["position_world"]
            occluder_half_extents[:] = occluder["half_extents_m"]
        for k, view in enumerate(order):
            mask = images["mask"][k].copy()
            position = np.zeros((m, 3), np.float32)
            uv = np.zeros((m, 2), np.float32)
            in_frame = np.zeros(m, np.bool_)
            for label in scene.view_labels(view):
                i = label["id"]
                position[i] = label["position_camera_base"]
                uv[i] = label["uv"]
                in_frame[i] = label["in_frame"]
            visible = np.zeros(m, np.int64)
            visible[:n] = np.bincount(mask.ravel(), minlength=256)[1 : n + 1]
            yield {
                "scene": np.int64(scene.index),
                "view": np.int64(view),
                "rgb": images["rgb"][k].copy(),
                "depth": images["depth"][k].copy(),
                "mask": mask,
                "world_from_camera": self._poses[view].copy(),
                "world_from_camera_base": self._base_poses[view].copy(),
                "K": self._k.copy(),
                "count": np.int64(n),
                "object_shape": shape.copy(),
                "object_colour": colour.copy(),
                "object_size": size.copy(),
                "object_position_world": position_world.copy(),
                "object_rotation": rotation.copy(),
                "object_rests_on": rests_on.copy(),
                "object_position": position,
                "object_uv": uv,
                "object_in_frame": in_frame,
                "object_visible_pixels": visible,
                "occluder_position": occluder_position.copy(),
                "occluder_half_extents": occluder_half_extents.copy(),
            }

    # --- pickling (spawn / forkserver workers) ----------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """Without the open reader or renderer (not picklable; each process opens its own), and
        with the rank resolved here, in the process that starts the workers: a spawned worker
        has no process group."""
        state = dict(self.__dict__)
        state["_handle"] = None
        state["rank"], state["world_size"] = self.rank_and_world_size()
        return state

    def __repr__(self) -> str:
        scenes = self.scene_indices
        span = f"{scenes[0]}..{scenes[-1]}" if scenes else "none"
        return (
            f"SceneViews({self.source!r}, seed={self.seed}, scenes={len(scenes)} ({span}), "
            f"views={len(self.views)}, shuffle={self.shuffle}, epoch={self.epoch})"
        )
