"""The agent's own camera as tensors: point maps from depth, and the ego-motion between frames.

Everything here is a function of the scene config's camera rig (intrinsics, the camera and
camera-base poses of every view), which an agent knows about its own camera. From an
episode it takes only the view index of each frame, and only through differences: the
relative transform ``camera_base_new_from_camera_base_old`` between consecutive frames is
the odometry of the move the agent itself chose. The camera-base frame (origin at the
camera's ground projection, +y the horizontal viewing direction, +z up) is the frame that
every position answer is given in; a point map gives each pixel's surface point in it.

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


class Lookahead(NamedTuple):
    """What the agent knows, from odometry alone, about where each action would take it."""

    visits: torch.Tensor
    """[B, V] how often each view has been seen this episode, the current one included,
    indexed relative to the current view (azimuth offset along the ring, ring as is)."""
    next_visits: torch.Tensor
    """[B, A, V] the same counts relative to the view each action leads to."""
    motion: Motion
    """The camera-base transform of each action: rotation [B, A, 3, 3], translation [B, A, 3]."""


class Rig:
    """Point maps, ego-motion and lookahead for the camera rig of one :class:`circumspect.SceneConfig`
    (with ``view_table``, ``BatchEnv.view_table()``, also for its action set)."""

    def __init__(
        self, config: cs.SceneConfig, device: torch.device | str = "cpu", view_table: np.ndarray | None = None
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

    def point_map(self, depth_m: torch.Tensor, views: torch.Tensor) -> torch.Tensor:
        """Depth [B, H, W] (0 = no hit) seen from ``views`` [B] → [B, 3, H, W] surface points
        in each view's camera-base frame, metres; 0 where nothing was hit."""
        in_camera = self.rays[None] * depth_m[:, None]
        transform = self.base_from_camera[views]  # [B, 4, 4]
        points = torch.einsum("bij,bjhw->bihw", transform[:, :3, :3], in_camera)
        points = points + transform[:, :3, 3, None, None]
        return points * (depth_m[:, None] > 0)

    def motion(self, previous_views: torch.Tensor, views: torch.Tensor) -> Motion:
        """The camera-base transform of each env's move from ``previous_views`` to ``views``."""
        transform = self.new_from_old[views, previous_views]
        return Motion(transform[:, :3, :3], transform[:, :3, 3])

    def lookahead(self, visited: torch.Tensor, views: torch.Tensor) -> Lookahead:
        """From absolute visit counts [B, V] (this frame included) and the current ``views``
        [B]: the relative counts, those seen from each action's view, and each action's motion."""
        if self.view_table is None:
            raise ValueError("lookahead needs the env's view table: Rig(config, view_table=env.view_table())")
        visits = visited.gather(1, self.relative[views])
        next_views = self.view_table[views]  # [B, A]
        batch, actions = next_views.shape
        next_visits = visited[:, None, :].expand(-1, actions, -1).gather(2, self.relative[next_views])
        transform = self.new_from_old[next_views, views[:, None].expand(-1, actions)]
        return Lookahead(visits, next_visits, Motion(transform[..., :3, :3], transform[..., :3, 3]))
