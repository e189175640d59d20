"""circumspect: simulation and inference engine for active scene understanding.

Scenes of primitive objects are placed and settled with rapier, rendered headless as
RGB-D + instance mask with wgpu, and stepped in batched episodes whose labels answer the
seven question streams of the paper. Everything heavy runs in Rust (``circumspect._core``)
with the GIL released.
"""

from __future__ import annotations

from . import errors
from ._core import (
    COLOURS,
    DEFAULT_VIEW_CACHE,
    NUM_COLOURS,
    NUM_SHAPES,
    SHAPES,
    BatchEnv,
    Dataset,
    Renderer,
    Scene,
    SceneConfig,
    __version__,
    generate_scene,
    generate_scenes_batch,
    linear_sum_assignment,
    mc_returns,
    rewards,
    success_rate,
    success_rate_batch,
)
from .errors import (
    ActionError,
    AdapterError,
    CircumspectError,
    ConfigError,
    DatasetError,
    EpisodeStateError,
    InfeasibleError,
    InvalidInputError,
    LoadOrderError,
    RenderError,
    SceneGenerationError,
)
from .gym_env import ENV_ID, ActiveVisionEnv, ActiveVisionVectorEnv, register_envs

#: Keys of the ``labels`` dict of ``BatchEnv.reset/step/peek`` that hold arrays.
LABEL_KEYS: tuple[str, ...] = (
    "view",
    "count",
    "object_shape",
    "object_colour",
    "object_position",
    "object_uv",
    "object_in_frame",
    "object_visible_pixels",
    "exists_query",
    "exists_answer",
    "locate_query",
    "locate_answer",
    "on_top_query",
    "on_top_answer",
    "below_shape_query",
    "below_shape_answer",
    "screen_query",
    "screen_uv",
    "screen_visible",
)

register_envs()

__all__ = [
    "COLOURS",
    "DEFAULT_VIEW_CACHE",
    "Dataset",
    "ENV_ID",
    "LABEL_KEYS",
    "NUM_COLOURS",
    "NUM_SHAPES",
    "SHAPES",
    "ActionError",
    "ActiveVisionEnv",
    "ActiveVisionVectorEnv",
    "AdapterError",
    "BatchEnv",
    "CircumspectError",
    "ConfigError",
    "DatasetError",
    "EpisodeStateError",
    "InfeasibleError",
    "InvalidInputError",
    "LoadOrderError",
    "RenderError",
    "Renderer",
    "Scene",
    "SceneConfig",
    "SceneGenerationError",
    "__version__",
    "errors",
    "generate_scene",
    "generate_scenes_batch",
    "linear_sum_assignment",
    "mc_returns",
    "rewards",
    "success_rate",
    "success_rate_batch",
]
