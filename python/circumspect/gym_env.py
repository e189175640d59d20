"""Gymnasium front end: ``circumspect/ActiveVision-v0`` as a vector env and a single env.

The observation is the current view, ``{"rgb": uint8 [H, W, 3], "depth": float32 [H, W]}``
(batched over envs in the vector env); the action is an index into the action set. Every
episode lasts exactly ``steps`` frames and then *truncates*. The labels of the seven
question streams for the current view come in ``info`` (see ``circumspect.LABEL_KEYS``).

The paper's reward is the drop of the *learner's* total loss, which the env cannot know;
the env's reward is a model-free stand-in: the number of objects seen for the first time
in this episode (at least ``MIN_VISIBLE_PIXELS`` pixels visible). Learners that follow the
paper compute their own rewards from their losses with ``circumspect.mc_returns``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._core import BatchEnv, SceneConfig
from .errors import InvalidInputError

ENV_ID = "circumspect/ActiveVision-v0"
#: Pixels an object needs in view to count as seen for the stand-in reward.
MIN_VISIBLE_PIXELS = 20
#: Upper bound of the depth observation, metres (the renderer's far plane is closer).
MAX_DEPTH_M = 100.0


def _single_spaces(config: SceneConfig, n_actions: int) -> tuple[spaces.Dict, spaces.Discrete]:
    width, height = config.resolution
    observation = spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, shape=(height, width, 3), dtype=np.uint8),
            "depth": spaces.Box(0.0, MAX_DEPTH_M, shape=(height, width), dtype=np.float32),
        }
    )
    return observation, spaces.Discrete(n_actions)


def _check_render_mode(render_mode: str | None, supported: list[str]) -> None:
    if render_mode is not None and render_mode not in supported:
        raise InvalidInputError(f"invalid argument `render_mode`: {render_mode!r} is not one of {supported} (or None)")


def _make_batch_env(num_envs: int, config: SceneConfig | None, kwargs: dict[str, Any]) -> BatchEnv:
    return BatchEnv(num_envs, config=config if config is not None else SceneConfig(), **kwargs)


class ActiveVisionVectorEnv(VectorEnv):
    """``num_envs`` synchronous episodes over one :class:`BatchEnv` (one batched render per step).

    Autoreset mode ``NEXT_STEP``: the step after an episode's last frame starts new episodes
    (its actions are ignored, rewards are 0).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        num_envs: int = 1,
        config: SceneConfig | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        _check_render_mode(render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self._last_rgb: np.ndarray | None = None
        self._env = _make_batch_env(num_envs, config, kwargs)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _single_spaces(self._env.config, self._env.n_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = True
        self._seen = np.zeros((num_envs, self._env.max_objects), dtype=bool)

    @property
    def batch_env(self) -> BatchEnv:
        """The underlying :class:`BatchEnv`."""
        return self._env

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self._last_rgb = obs["rgb"]
        return {"rgb": obs["rgb"], "depth": obs["depth"]}

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each env's current view (``uint8 [H, W, 3]``) with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None or self._last_rgb is None:
            return None
        return tuple(self._last_rgb)

    def _newly_seen(self, labels: dict[str, Any]) -> np.ndarray:
        visible = labels["object_visible_pixels"] >= MIN_VISIBLE_PIXELS
        new = visible & ~self._seen
        self._seen |= visible
        return new.sum(axis=1).astype(np.float64)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if isinstance(seed, list):
            seed = seed[0] if seed else None
        super().reset(seed=seed)
        obs, labels = self._env.reset(seed=seed)
        self._seen[:] = False
        self._newly_seen(labels)
        self._needs_reset = False
        return self._obs(obs), labels

    def step(self, actions: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if self._needs_reset:
            obs, labels = self._env.reset()
            self._seen[:] = False
            self._newly_seen(labels)
            self._needs_reset = False
            zeros = np.zeros(n, dtype=bool)
            return self._obs(obs), np.zeros(n), zeros, zeros.copy(), labels
        obs, labels = self._env.step(np.asarray(actions))
        reward = self._newly_seen(labels)
        truncated = np.full(n, bool(labels["done"]))
        self._needs_reset = bool(labels["done"])
        return self._obs(obs), reward, np.zeros(n, dtype=bool), truncated, labels

    def close_extras(self, **kwargs: Any) -> None:
        self._needs_reset = True


class ActiveVisionEnv(gymnasium.Env):
    """One episode at a time (a :class:`BatchEnv` of one); truncates after ``steps`` frames."""

    # One frame per camera move; the rate is only read by video recorders.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, config: SceneConfig | None = None, render_mode: str | None = None, **kwargs: Any) -> None:
        _check_render_mode(render_mode, self.metadata["render_modes"])
        self._env = _make_batch_env(1, config, kwargs)
        self.observation_space, self.action_space = _single_spaces(self._env.config, self._env.n_actions)
        self.render_mode = render_mode
        self._seen = np.zeros(self._env.max_objects, dtype=bool)
        self._last_rgb: np.ndarray | None = None

    @property
    def batch_env(self) -> BatchEnv:
        """The underlying :class:`BatchEnv`."""
        return self._env

    def _unbatch(self, obs: dict[str, np.ndarray], labels: dict[str, Any]) -> tuple[dict, dict]:
        self._last_rgb = obs["rgb"][0]
        info = {k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in labels.items()}
        return {"rgb": obs["rgb"][0], "depth": obs["depth"][0]}, info

    def _newly_seen(self, info: dict[str, Any]) -> float:
        visible = info["object_visible_pixels"] >= MIN_VISIBLE_PIXELS
        new = visible & ~self._seen
        self._seen |= visible
        return float(new.sum())

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self._unbatch(*self._env.reset(seed=seed))
        self._seen[:] = False
        self._newly_seen(info)
        return obs, info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, info = self._unbatch(*self._env.step(np.asarray([action], dtype=np.int64).reshape(1)))
        reward = self._newly_seen(info)
        return obs, reward, False, bool(info["done"]), info

    def render(self) -> np.ndarray | None:
        """The current view's RGB (``uint8 [H, W, 3]``) with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() without a render mode returns None: make the env with render_mode='rgb_array'"
            )
            return None
        return self._last_rgb


def register_envs() -> None:
    """Register ``circumspect/ActiveVision-v0`` (single and vector entry points) once."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="circumspect.gym_env:ActiveVisionEnv",
        vector_entry_point="circumspect.gym_env:ActiveVisionVectorEnv",
        disable_env_checker=False,
    )
