"""The agent's own camera as tensors: point maps from depth, and the ego-motion between frames.

Everything here is a function of the scene config's camera rig (intrinsics, the camera and
camera-base poses of every view), which an agent knows about its own camera. From an
episode it takes only the view index of each frame, and only through differences: the
relative transform ``camera_base_new_from_camera_base_old`` between consecutive frames is
the odometry of the move the agent itself chose. The camera-base frame (origin at the
camera's ground projection, +y the horizontal viewing direction, +z up) is the frame that
every position answer is given in; a point map gives each pixel's surface point in it.

Coverage (``Visits``) is kept on a grid of cells over the placement area: a cell is seen
once a pixel's surface point of this episode fell in it, or the pixel its centre projects to
shows a surface within a cell of it (the ground there, or an object standing on it), so the
cells behind an occluder or an object stay unseen until a view shows them; each cell also
keeps the highest surface point seen in it (a height map). The lookahead counts, per action,
the unseen cells that the view it leads to would show: in its field of view, with no known
surface (the height map) between the camera and the cell. These counts are the same for any
rotation of the rig about the area's centre: they carry the geometry of the moves, not an
absolute pose.

The paper gives its model no pose information at all; the models that use this module
(``ModelConfig.enumerate_head = "pairs"``) go beyond it, as a robot that knows its own
motion does.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

import circumspect as cs


class Motion(NamedTuple):
    """A rigid transform per env: ``p_new = rotation @ p_old + translation``."""

    rotation: torch.Tensor
    """[B, 3, 3]."""
    translation: torch.Tensor
    """[B, 3]."""

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """[B, N, 3] points in the old frame → the same points in the new frame."""
        return points @ self.rotation.transpose(1, 2) + self.translation[:, None, :]


COVERAGE_GRID = 24
"""Cells per side of the coverage grid, which spans the placement area plus a margin."""
COVERAGE_MARGIN_M = 0.1
"""How far beyond the placement radius the coverage grid reaches, metres."""
COVERAGE_RAY_SAMPLES = 16
"""Points along the line of sight from a camera to a cell at which the height map is checked."""


class Visits(NamedTuple):
    """What an episode has seen so far (:func:`envs.visit`)."""

    counts: torch.Tensor
    """[B, V] how often each view has been seen (absolute view index)."""
    seen: torch.Tensor
    """[B, G] 1 where a cell of the coverage grid has been seen, else 0."""
    height: torch.Tensor
    """[B, G] the highest surface point seen in each cell, metres above the ground (0 if none)."""


class Lookahead(NamedTuple):
    """What the agent knows, from odometry alone, about where each action would take it."""

    visits: torch.Tensor
    """[B, V] how often each view has been seen this episode, the current one included,
    indexed relative to the current view (azimuth offset along the ring, ring as is)."""
    next_visits: torch.Tensor
    """[B, A, V] the same counts relative to the view each action leads to."""
    motion: Motion
    """The camera-base transform of each action: rotation [B, A, 3, 3], translation [B, A, 3]."""
    unseen: torch.Tensor
    """[B] the share of the area's cells in the current view's field of view that are unseen."""
    next_unseen: torch.Tensor
    """[B, A] the share of the area's cells that the view each action leads to would show
    for the first time (in its field of view and unseen so far)."""


class Rig:
    """Point maps, ego-motion and lookahead for the camera rig of one :class:`circumspect.SceneConfig`
    (with ``view_table``, ``BatchEnv.view_table()``, also for its action set). With
    ``coverage`` an episode's :class:`Visits` keep the coverage grid and the lookahead counts
    what each action would reveal; without it those stay 0 (and cost nothing)."""

    def __init__(
        self,
        config: cs.SceneConfig,
        device: torch.device | str = "cpu",
        view_table: np.ndarray | None = None,
        coverage: bool = False,
    ) -> None:
        k = np.asarray(config.intrinsics(), dtype=np.float64)
        world_from_camera = np.asarray(config.camera_poses(), dtype=np.float64)
        world_from_base = np.asarray(config.camera_base_poses(), dtype=np.float64)
        base_from_world = np.linalg.inv(world_from_base)
        base_from_camera = base_from_world @ world_from_camera  # [V, 4, 4]
        # new_from_old[a, b] maps camera-base points of view b into camera-base points of view a.
        new_from_old = base_from_world[:, None] @ world_from_base[None, :]  # [V, V, 4, 4]
        width, height = config.resolution
        v, u = np.mgrid[0:height, 0:width]
        rays = np.stack([(u + 0.5 - k[0, 2]) / k[0, 0], (v + 0.5 - k[1, 2]) / k[1, 1], np.ones((height, width))])
        self.device = torch.device(device)
        f32 = {"dtype": torch.float32, "device": self.device}
        self.resolution = (width, height)
        self.n_views = int(world_from_camera.shape[0])
        self.rays = torch.as_tensor(rays, **f32)  # [3, H, W] camera-frame direction with z = 1
        self.base_from_camera = torch.as_tensor(base_from_camera, **f32)
        self.new_from_old = torch.as_tensor(new_from_old, **f32)
        self.views_per_ring = int(config.n_views)
        # relative[v, j]: the view at offset j (azimuth offset j % n on ring j // n) from view v.
        n = self.views_per_ring
        view = np.arange(self.n_views)
        offset = np.arange(self.n_views)
        relative = (offset[None] // n) * n + ((view[:, None] % n) + offset[None] % n) % n
        self.relative = torch.as_tensor(relative, dtype=torch.int64, device=self.device)
        self.view_table = (
            None if view_table is None else torch.as_tensor(view_table, dtype=torch.int64, device=self.device)
        )
        self.coverage = coverage
        self._coverage_grid(config, k, world_from_camera)

    def _coverage_grid(self, config: cs.SceneConfig, k: np.ndarray, world_from_camera: np.ndarray) -> None:
        """The coverage grid's cells over the placement area, and which of them each view has
        in its field of view (the cell's centre on the ground projects into the image)."""
        width, height = config.resolution
        reach = float(config.area_radius_m) + COVERAGE_MARGIN_M
        size = 2 * reach / COVERAGE_GRID
        centres = (np.arange(COVERAGE_GRID) + 0.5) * size - reach
        x, y = np.meshgrid(centres, centres, indexing="ij")
        in_area = (x**2 + y**2 <= reach**2).reshape(-1)
        ground = np.stack([x.reshape(-1), y.reshape(-1), np.zeros(x.size), np.ones(x.size)])  # [4, G]
        camera = np.linalg.inv(world_from_camera) @ ground  # [V, 4, G]
        z = camera[:, 2]
        u = k[0, 0] * camera[:, 0] / np.maximum(z, 1e-9) + k[0, 2]
        v = k[1, 1] * camera[:, 1] / np.maximum(z, 1e-9) + k[1, 2]
        in_view = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height) & in_area[None]
        # The line of sight from each camera to each cell's centre on the ground, sampled: the
        # cell each sample lies in (the padding cell G outside the grid or in the target cell
        # itself) and its height.
        t = (np.arange(COVERAGE_RAY_SAMPLES) + 0.5) / COVERAGE_RAY_SAMPLES
        eye = world_from_camera[:, :3, 3]  # [V, 3]
        target = ground[:3].T  # [G, 3]
        along = eye[:, None, None] + t[None, None, :, None] * (target[None, :, None] - eye[:, None, None])  # [V,G,K,3]
        sample_cell = np.floor((along[..., :2] + reach) / size).astype(np.int64)
        outside = ((sample_cell < 0) | (sample_cell >= COVERAGE_GRID)).any(axis=-1)
        flat = sample_cell[..., 0] * COVERAGE_GRID + sample_cell[..., 1]
        flat[outside | (flat == np.arange(x.size)[None, :, None])] = x.size  # a padding cell, never higher
        pixel = np.clip(v.astype(np.int64), 0, height - 1) * width + np.clip(u.astype(np.int64), 0, width - 1)
        f32 = {"dtype": torch.float32, "device": self.device}
        self.cell_pixel = torch.as_tensor(pixel, dtype=torch.int64, device=self.device)  # [V, G]
        self.cell_centres = torch.as_tensor(ground[:2].T, **f32)  # [G, 2]
        self.coverage_reach_m = reach
        self.coverage_cell_m = size
        self.area_cells = torch.as_tensor(in_area, **f32)  # [G]
        self.area_cell_count = int(in_area.sum())
        self.cells_in_view = torch.as_tensor(in_view, **f32)  # [V, G]
        self.sight_cells = torch.as_tensor(flat, dtype=torch.int64, device=self.device)  # [V, G, K]
        self.sight_height = torch.as_tensor(along[..., 2], **f32)  # [V, G, K]
        self.world_from_camera = torch.as_tensor(world_from_camera, **f32)

    def seen_cells(self, depth_m: torch.Tensor, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth [B, H, W] (0 = no hit) seen from ``views`` [B] → ([B, G] 1 for each area cell
        that a pixel's surface point falls in, [B, G] the highest such point per cell)."""
        world = self._surface_points(depth_m, self.world_from_camera[views]).flatten(2)  # [B, 3, HW]
        cell = ((world[:, :2] + self.coverage_reach_m) / self.coverage_cell_m).floor().long()  # [B, 2, HW]
        inside = (depth_m.flatten(1) > 0) & (cell >= 0).all(dim=1) & (cell < COVERAGE_GRID).all(dim=1)
        index = (cell[:, 0] * COVERAGE_GRID + cell[:, 1]).clamp(0, COVERAGE_GRID**2 - 1)
        hits = torch.zeros(depth_m.shape[0], COVERAGE_GRID**2, device=self.device)
        hits.scatter_add_(1, index, inside.float())
        top = torch.zeros(depth_m.shape[0], COVERAGE_GRID**2, device=self.device)
        top.scatter_reduce_(1, index, torch.where(inside, world[:, 2], 0.0), reduce="amax")
        # Far cells can fall between two rows of pixels: also look at the pixel each cell's centre
        # projects to, and count the cell seen if that pixel's surface point is within a cell of it.
        pixel = self.cell_pixel[views]  # [B, G]
        at_pixel = world.gather(2, pixel[:, None].expand(-1, 3, -1))  # [B, 3, G]
        distance = (at_pixel[:, :2].transpose(1, 2) - self.cell_centres[None]).norm(dim=2)
        shown = (depth_m.flatten(1).gather(1, pixel) > 0) & (distance <= self.coverage_cell_m)
        seen = ((hits > 0) | (shown & (self.cells_in_view[views] > 0))).float()
        return seen * self.area_cells, top * self.area_cells

    def revealed(self, visited: Visits, views: torch.Tensor) -> torch.Tensor:
        """[B, N] views (``views`` [B, N]) → the share of the area's cells each would show for
        the first time: unseen, in its field of view, and with no known surface (the height
        map) above its line of sight."""
        candidate = self.cells_in_view[views] * (1.0 - visited.seen)[:, None]  # [B, N, G], 0 or 1
        # Lines of sight only for the candidate cells (unseen, in view): most are not.
        b, n, g = candidate.nonzero(as_tuple=True)
        view = views[b, n]
        cells = self.sight_cells[view, g]  # [M, K]; index G is a padding cell
        padded = torch.cat([visited.height, torch.full_like(visited.height[:, :1], -1.0)], dim=1)
        blocked = (padded[b[:, None], cells] >= self.sight_height[view, g]).any(dim=1)  # [M]
        shown = torch.zeros_like(candidate)
        shown[b, n, g] = (~blocked).to(shown.dtype)
        return shown.sum(dim=2) / self.area_cell_count

    def point_map(self, depth_m: torch.Tensor, views: torch.Tensor) -> torch.Tensor:
        """Depth [B, H, W] (0 = no hit) seen from ``views`` [B] → [B, 3, H, W] surface points
        in each view's camera-base frame, metres; 0 where nothing was hit."""
        points = self._surface_points(depth_m, self.base_from_camera[views])
        return points * (depth_m[:, None] > 0)

    def _surface_points(self, depth_m: torch.Tensor, transform: torch.Tensor) -> torch.Tensor:
        """Depth [B, H, W] → [B, 3, H, W] each pixel's surface point moved by ``transform``
        [B, 4, 4] (a ``*_from_camera``), metres; pixels with no hit land on the camera centre."""
        in_camera = self.rays[None] * depth_m[:, None]
        points = torch.einsum("bij,bjhw->bihw", transform[:, :3, :3], in_camera)
        return points + transform[:, :3, 3, None, None]

    def motion(self, previous_views: torch.Tensor, views: torch.Tensor) -> Motion:
        """The camera-base transform of each env's move from ``previous_views`` to ``views``."""
        transform = self.new_from_old[views, previous_views]
        return Motion(transform[:, :3, :3], transform[:, :3, 3])

    def lookahead(self, visited: Visits, views: torch.Tensor) -> Lookahead:
        """From what the episode has seen (this frame included) and the current ``views`` [B]:
        the relative visit counts, those seen from each action's view, each action's motion,
        and the unseen share of the area in the current and each action's field of view."""
        if self.view_table is None:
            raise ValueError("lookahead needs the env's view table: Rig(config, view_table=env.view_table())")
        counts = visited.counts
        visits = counts.gather(1, self.relative[views])
        next_views = self.view_table[views]  # [B, A]
        batch, actions = next_views.shape
        next_visits = counts[:, None, :].expand(-1, actions, -1).gather(2, self.relative[next_views])
        transform = self.new_from_old[next_views, views[:, None].expand(-1, actions)]
        if self.coverage:
            unseen = (self.cells_in_view[views] * (1.0 - visited.seen)).sum(dim=1) / self.area_cell_count
            next_unseen = self.revealed(visited, next_views)
        else:
            unseen, next_unseen = counts.new_zeros(batch), counts.new_zeros(batch, actions)
        motion = Motion(transform[..., :3, :3], transform[..., :3, 3])
        return Lookahead(visits, next_visits, motion, unseen, next_unseen)
