"""The Gymnasium front end, checked by Gymnasium's own tools."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import circumspect as cs
from circumspect.gym_env import ActiveVisionEnv


def test_single_env_passes_gymnasium_check_env() -> None:
    env = gymnasium.make(cs.ENV_ID, config=cs.SceneConfig(resolution=32), steps=6, disable_env_checker=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert "count" in info and "exists_answer" in info
    truncated = False
    frames = 1
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert not terminated and reward >= 0
        frames += 1
    assert frames == 6


def test_rgb_array_rendering_passes_the_render_check_and_shows_the_current_view() -> None:
    env = gymnasium.make(
        cs.ENV_ID, config=cs.SceneConfig(resolution=32), steps=4, render_mode="rgb_array", disable_env_checker=True
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)  # render check included
    obs, _ = env.reset(seed=5)
    frame = env.render()
    assert frame is not None and frame.dtype == np.uint8 and frame.shape == (32, 32, 3)
    assert np.array_equal(frame, obs["rgb"])
    obs, *_ = env.step(1)
    assert np.array_equal(env.render(), obs["rgb"])
    # Without a render mode, Gymnasium's convention: None (and a warning).
    plain = gymnasium.make(cs.ENV_ID, config=cs.SceneConfig(resolution=32), steps=4, disable_env_checker=True)
    plain.reset(seed=5)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None
    # ("human" is Gymnasium's to handle: make() wraps an rgb_array env in HumanRendering.)
    with pytest.raises(cs.InvalidInputError, match="render_mode"):
        ActiveVisionEnv(config=cs.SceneConfig(resolution=32), render_mode="ansi")


def test_make_vec_gives_a_vector_env_over_batch_env() -> None:
    envs = gymnasium.make_vec(cs.ENV_ID, num_envs=3, config=cs.SceneConfig(resolution=32), steps=4)
    assert isinstance(envs.unwrapped, gymnasium.vector.VectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, infos = envs.reset(seed=7)
    assert envs.observation_space.contains(obs)
    assert obs["rgb"].shape == (3, 32, 32, 3)
    for _ in range(3):
        obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
        assert envs.observation_space.contains(obs)
    assert truncated.all() and not terminated.any()
    # NEXT_STEP autoreset: the next step starts new episodes with zero reward.
    obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
    assert infos["frame"] == 0 and not truncated.any() and (rewards == 0).all()
    envs.close()


def test_vector_env_renders_each_envs_current_view() -> None:
    envs = gymnasium.make_vec(
        cs.ENV_ID, num_envs=3, config=cs.SceneConfig(resolution=32), steps=4, render_mode="rgb_array"
    )
    assert envs.render_mode == "rgb_array"
    obs, _ = envs.reset(seed=2)
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for k, frame in enumerate(frames):
        assert frame.dtype == np.uint8 and frame.shape == (32, 32, 3)
        assert np.array_equal(frame, obs["rgb"][k])
    obs, *_ = envs.step(np.array([1, 2, 5]))
    assert all(np.array_equal(f, obs["rgb"][k]) for k, f in enumerate(envs.render()))
    envs.close()
    plain = gymnasium.make_vec(cs.ENV_ID, num_envs=2, config=cs.SceneConfig(resolution=32), steps=4)
    plain.reset(seed=2)
    assert plain.render() is None


def test_same_seed_same_observations() -> None:
    def first_frames(seed: int) -> bytes:
        envs = gymnasium.make_vec(cs.ENV_ID, num_envs=2, config=cs.SceneConfig(resolution=32), steps=3)
        obs, _ = envs.reset(seed=seed)
        obs2, *_ = envs.step(np.array([1, 2]))
        return obs["rgb"].tobytes() + obs2["depth"].tobytes()

    assert first_frames(11) == first_frames(11)
    assert first_frames(11) != first_frames(12)


def test_bad_actions_raise_circumspect_errors() -> None:
    envs = gymnasium.make_vec(cs.ENV_ID, num_envs=2, config=cs.SceneConfig(resolution=32), steps=3)
    envs.reset(seed=0)
    with pytest.raises(cs.ActionError):
        envs.step(np.array([0, 9]))
