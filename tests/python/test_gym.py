"""The Gymnasium front end, checked by Gymnasium's own tools."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import circumspect as cs
from circumspect.gym_env import MIN_VISIBLE_PIXELS, ActiveVisionEnv


def objects_in_view(batch_env: cs.BatchEnv, renderer: cs.Renderer) -> list[set[int]]:
    """Per env, the objects with at least MIN_VISIBLE_PIXELS pixels in its current view, counted
    in a fresh render of that view's instance mask (object `o` has mask value `o + 1`)."""
    seen = []
    for scene, view in zip(batch_env.scenes(), batch_env.views(), strict=True):
        mask = renderer.render(scene, views=[view])["mask"][0]
        pixels = np.bincount(mask.ravel(), minlength=256)[1 : scene.count + 1]
        seen.append({o for o in range(scene.count) if pixels[o] >= MIN_VISIBLE_PIXELS})
    return seen


def test_single_env_passes_gymnasium_check_env() -> None:
    env = gymnasium.make(cs.ENV_ID, config=cs.SceneConfig(resolution=32), steps=6, disable_env_checker=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here
        check_env(env.unwrapped, skip_render_check=True)
    renderer = cs.Renderer()
    obs, info = env.reset(seed=3)
    env.action_space.seed(3)
    assert env.observation_space.contains(obs)
    assert "count" in info and "exists_answer" in info
    (seen,) = objects_in_view(env.unwrapped.batch_env, renderer)
    truncated = False
    frames = 1
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        (visible,) = objects_in_view(env.unwrapped.batch_env, renderer)
        assert not terminated and reward == len(visible - seen)
        seen |= visible
        frames += 1
    assert frames == 6


def test_reward_is_the_number_of_objects_seen_for_the_first_time_in_the_episode() -> None:
    renderer = cs.Renderer()
    config = cs.SceneConfig(resolution=48)
    env = ActiveVisionEnv(config=config, steps=6)
    actions = [1, 0, 6, 4, 5]  # a ring walk on which seed 6 sees new objects, once two at a time
    episodes = []
    for _ in range(2):  # the second episode, of the same seed, starts from nothing seen again
        env.reset(seed=6)
        (seen,) = objects_in_view(env.batch_env, renderer)
        rewards, expected, revisits = [], [], 0
        for action in actions:
            _, reward, _, _, _ = env.step(action)
            (visible,) = objects_in_view(env.batch_env, renderer)
            rewards.append(reward)
            expected.append(float(len(visible - seen)))
            revisits += len(visible & seen)
            seen |= visible
        assert rewards == expected
        episodes.append(rewards)
    # Not vacuous: new objects came into view twice, two at once, and seen ones were seen again.
    assert sum(r > 0 for r in episodes[0]) >= 2 and max(episodes[0]) == 2 and revisits > 0
    assert episodes[0] == episodes[1]

    envs = gymnasium.make_vec(cs.ENV_ID, num_envs=3, config=config, steps=6)
    batch_env = envs.unwrapped.batch_env
    envs.reset(seed=6)
    seen_per_env = objects_in_view(batch_env, renderer)
    total = np.zeros(3)
    for step in range(5):
        _, rewards, _, _, _ = envs.step(np.array([actions[step], 1, 5]))
        visible_per_env = objects_in_view(batch_env, renderer)
        expected = [len(v - s) for v, s in zip(visible_per_env, seen_per_env, strict=True)]
        assert rewards.tolist() == expected, step
        seen_per_env = [s | v for s, v in zip(seen_per_env, visible_per_env, strict=True)]
        total += rewards
    assert total.sum() > 0
    envs.close()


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
