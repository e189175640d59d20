"""The Python API against independent oracles: SciPy for assignment, hand-computed returns
and success rates, the scene crate's ground truth for labels."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import scipy.optimize

import circumspect as cs


def _random_costs(rng: np.random.Generator, r: int, c: int, kind: str) -> np.ndarray:
    if kind == "ties":
        m = rng.integers(0, 4, size=(r, c)).astype(np.float64)
    else:
        m = rng.normal(size=(r, c))
    if kind == "inf":
        mask = rng.random((r, c)) < 0.25
        m[mask] = np.inf
    return m


def test_assignment_matches_scipy_total_cost_on_thousands_of_matrices() -> None:
    rng = np.random.default_rng(0)
    checked = 0
    for trial in range(3000):
        r, c = int(rng.integers(1, 9)), int(rng.integers(1, 9))
        kind = ("plain", "ties", "inf")[trial % 3]
        m = _random_costs(rng, r, c, kind)
        try:
            sr, sc = scipy.optimize.linear_sum_assignment(m)
        except ValueError:
            with pytest.raises(cs.InfeasibleError):
                cs.linear_sum_assignment(m)
            continue
        rows, cols = cs.linear_sum_assignment(m)
        assert rows.dtype == np.int64 and cols.dtype == np.int64
        assert len(rows) == min(r, c)
        assert np.all(np.diff(rows) > 0)
        assert len(set(cols.tolist())) == len(cols)
        assert m[rows, cols].sum() == pytest.approx(m[sr, sc].sum(), abs=1e-9)
        checked += 1
    assert checked > 2500


def test_batched_assignment_equals_one_by_one_and_accepts_float32() -> None:
    rng = np.random.default_rng(1)
    costs = rng.random((300, 6, 9)).astype(np.float32)
    rows, cols = cs.linear_sum_assignment(costs)
    assert rows.shape == (300, 6) and cols.shape == (300, 6)
    for b in range(300):
        sr, sc = scipy.optimize.linear_sum_assignment(costs[b])
        assert costs[b][rows[b], cols[b]].sum() == pytest.approx(costs[b][sr, sc].sum(), rel=1e-6)


def test_assignment_rejects_nan_and_bad_shapes() -> None:
    m = np.ones((3, 3))
    m[1, 2] = np.nan
    with pytest.raises(cs.InvalidInputError, match="NaN|nan"):
        cs.linear_sum_assignment(m)
    with pytest.raises(cs.InvalidInputError, match="costs"):
        cs.linear_sum_assignment(np.ones(4))
    with pytest.raises(cs.InvalidInputError, match="costs"):
        cs.linear_sum_assignment(np.array([["a", "b"]]))
    assert isinstance(cs.InvalidInputError("x"), ValueError)


def test_mc_returns_hand_computed() -> None:
    deltas = np.array([[4.0, 3.0, 1.0, 1.0], [1.0, 2.0, 0.0, 0.5]], dtype=np.float32)
    np.testing.assert_allclose(cs.rewards(deltas), [[1, 2, 0], [-1, 2, -0.5]])
    # gamma = 0.5: G_2 = r_2, G_1 = r_1 + 0.5 r_2, G_0 = r_0 + 0.5 r_1 + 0.25 r_2
    np.testing.assert_allclose(cs.mc_returns(deltas, 0.5), [[2.0, 2.0, 0.0], [-0.125, 1.75, -0.5]])
    # gamma = 1 telescopes: G_i = delta_i - delta_{T-1}
    np.testing.assert_allclose(cs.mc_returns(deltas, 1.0), deltas[:, :-1] - deltas[:, -1:], rtol=1e-6)
    with pytest.raises(cs.InvalidInputError, match="gamma"):
        cs.mc_returns(deltas, 1.5)
    bad = deltas.copy()
    bad[1, 2] = np.nan
    with pytest.raises(cs.InvalidInputError, match="env 1"):
        cs.mc_returns(bad, 0.9)


def test_success_rate_hand_computed() -> None:
    truth = np.array([[0, 0, 0.0, 0.0, 0.0], [1, 2, 1.0, 0.0, 0.0]])
    # One correct, one wrong colour at the second object, one spurious: C=1, P=3, G=2 -> 1/4.
    pred = np.array([[0, 0, 0.02, 0.0, 0.0], [1, 3, 1.0, 0.0, 0.0], [4, 4, 5.0, 5.0, 0.0]])
    assert cs.success_rate(pred, truth) == pytest.approx(0.25)
    # Right class but 0.2 m away: not correct with tau 0.1, correct with tau 0.3.
    far = np.array([[0, 0, 0.2, 0.0, 0.0]])
    assert cs.success_rate(far, truth[:1]) == pytest.approx(0.0)
    assert cs.success_rate(far, truth[:1], tau=0.3) == pytest.approx(1.0)
    assert cs.success_rate(np.zeros((0, 5)), np.zeros((0, 5))) == pytest.approx(1.0)
    rates = cs.success_rate_batch([pred, far], [truth, truth[:1]])
    np.testing.assert_allclose(rates, [0.25, 0.0])


def test_scene_config_fields_and_errors_name_the_field() -> None:
    config = cs.SceneConfig(setup="occluder", max_objects=4, resolution=64, elevations_deg=[10, 30])
    assert config.setup == "occluder" and config.max_objects == 4
    assert config.resolution == (64, 64) and config.total_views == 72
    assert cs.SceneConfig.from_json(config.to_json()) == config
    assert config.replace(max_objects=5).max_objects == 5
    for fields, name in [
        ({"min_objects": 5, "max_objects": 4}, "min_objects"),
        ({"n_views": 0}, "n_views"),
        ({"area_radius_m": float("nan")}, "area_radius_m"),
        ({"setup": "spiral"}, "setup"),
        ({"n_views": "many"}, "n_views"),
        ({"shapes": []}, "shapes"),
        ({"colour": ["red"]}, "colour"),
    ]:
        with pytest.raises(cs.ConfigError, match=name):
            cs.SceneConfig(**fields)
    with pytest.raises(ValueError):
        cs.SceneConfig(object_size_m=-1)


def test_generate_scene_is_deterministic_and_matches_ground_truth_json() -> None:
    config = cs.SceneConfig(setup="occluder")
    a = cs.generate_scene(config, seed=3, index=7)
    b = cs.generate_scene(config, seed=3, index=7)
    assert a.to_json() == b.to_json()
    doc = json.loads(a.to_json())
    assert len(doc["scene"]["objects"]) == a.count == len(a.objects)
    assert a.occluder is not None
    batch = cs.generate_scenes_batch(config, 3, [7, 8])
    assert batch[0].to_json() == a.to_json()
    assert cs.generate_scene(config, seed=3, index=8).to_json() == batch[1].to_json()
    poses = a.camera_poses()
    assert poses.shape == (36, 4, 4) and poses.dtype == np.float32
    labels = a.view_labels(0)
    assert [o["id"] for o in labels] == list(range(a.count))


@pytest.fixture(scope="module")
def renderer() -> cs.Renderer:
    return cs.Renderer()


def test_renderer_outputs_and_pose_equivalence(renderer: cs.Renderer) -> None:
    config = cs.SceneConfig(resolution=64)
    scene = cs.generate_scene(config, seed=0, index=1)
    out = renderer.render(scene, views=[0, 5])
    assert out["rgb"].shape == (2, 64, 64, 3) and out["rgb"].dtype == np.uint8
    assert out["depth"].shape == (2, 64, 64) and out["depth"].dtype == np.float32
    assert out["mask"].shape == (2, 64, 64) and out["mask"].dtype == np.uint8
    # The same poses given explicitly give the same bytes.
    poses = scene.camera_poses()[[0, 5]]
    again = renderer.render(scene, poses=poses)
    for key in ("rgb", "depth", "mask"):
        assert np.array_equal(out[key], again[key])
    # Objects are visible from somewhere; ground is below, sky above.
    assert set(np.unique(out["mask"])) & set(range(1, scene.count + 1))
    assert out["mask"][:, -1, :].min() == 255
    info = renderer.adapter_info
    assert info["name"] and info["backend"]
    with pytest.raises(cs.InvalidInputError, match="view 99"):
        renderer.render(scene, views=[99])
    with pytest.raises(cs.InvalidInputError, match="poses"):
        renderer.render(scene, poses=np.eye(3))
    with pytest.raises(cs.InvalidInputError):
        renderer.render(scene, views=[0], poses=poses)


def test_batch_env_labels_equal_scene_ground_truth() -> None:
    config = cs.SceneConfig(resolution=32)
    env = cs.BatchEnv(4, config=config, steps=5, seed=1)
    obs, labels = env.reset(seed=1)
    assert obs["rgb"].shape == (4, 32, 32, 3)
    assert labels["frame"] == 0 and not labels["done"]
    for step in range(1, 5):
        obs, labels = env.step(np.array([step % 7, 4, 6, 0]))
        scenes = env.scenes()
        views = env.views()
        for e, scene in enumerate(scenes):
            gt = scene.view_labels(views[e])
            n = scene.count
            assert labels["count"][e] == n
            assert labels["view"][e] == views[e]
            np.testing.assert_allclose(
                labels["object_position"][e, :n], [o["position_camera_base"] for o in gt], atol=1e-6
            )
            assert labels["object_shape"][e, n:].tolist() == [-1] * (config.max_objects - n)
            visible = np.bincount(obs["mask"][e].ravel(), minlength=256)[1 : n + 1]
            assert labels["object_visible_pixels"][e, :n].tolist() == visible.tolist()
    assert labels["done"]
    with pytest.raises(cs.EpisodeStateError, match="over"):
        env.step(np.zeros(4, dtype=np.int64))


def test_batch_env_same_seed_same_bytes_and_actions_checked() -> None:
    config = cs.SceneConfig(resolution=32)

    def run() -> list[bytes]:
        env = cs.BatchEnv(3, config=config, steps=4, seed=5)
        out = [env.reset(seed=5)[0]["rgb"].tobytes()]
        for a in ([0, 1, 2], [6, 5, 4], [3, 3, 3]):
            out.append(env.step(np.array(a))[0]["rgb"].tobytes())
        return out

    assert run() == run()
    env = cs.BatchEnv(3, config=config, steps=4, seed=5)
    with pytest.raises(cs.EpisodeStateError, match="reset"):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset()
    with pytest.raises(cs.ActionError, match="out of range"):
        env.step(np.array([0, 7, 1]))
    with pytest.raises(cs.ActionError, match="shape"):
        env.step(np.array([0, 1]))
    with pytest.raises(cs.ActionError, match="dtype"):
        env.step(np.array([0.0, 1.0, 2.0]))
    with pytest.raises(cs.ActionError, match="out of range"):
        env.step(np.array([-1, 0, 0]))
    # The failed calls changed nothing: the next valid step is frame 1.
    assert env.step(np.array([3, 3, 3]))[1]["frame"] == 1
    test_env = cs.BatchEnv(3, config=config, steps=4, seed=5, split="test")
    train_idx = {s.index for s in env.scenes()}
    test_idx = {s.index for s in (test_env.reset()[1] and test_env.scenes())}
    assert not train_idx & test_idx
    with pytest.raises(cs.InvalidInputError, match="split"):
        cs.BatchEnv(2, split="validation")


def test_view_cache_copies_revisited_views_with_the_same_bytes_and_labels() -> None:
    config = cs.SceneConfig(setup="occluder", resolution=32)
    rng = np.random.default_rng(0)
    plan = [rng.integers(0, 7, 4) for _ in range(9)]

    def run(view_cache: int) -> tuple[list[bytes], cs.BatchEnv]:
        env = cs.BatchEnv(4, config=config, steps=10, seed=2, view_cache=view_cache)
        obs, labels = env.reset(seed=2)
        out = [obs[k].tobytes() for k in ("rgb", "depth", "mask")] + [labels["object_visible_pixels"].tobytes()]
        for actions in plan:
            obs, labels = env.step(actions)
            out += [obs[k].tobytes() for k in ("rgb", "depth", "mask")] + [labels["object_visible_pixels"].tobytes()]
        return out, env

    cached, env = run(8)
    uncached, plain = run(0)
    assert cached == uncached
    assert env.view_cache == 8 and plain.view_cache == 0
    # Random moves over 7 actions revisit views: some frames came from the cache.
    stats = env.view_cache_stats()
    assert stats["hits"] + stats["misses"] == 4 * 10
    assert stats["hits"] > 0
    assert plain.view_cache_stats() == {"hits": 0, "misses": 40}
    with pytest.raises(cs.InvalidInputError, match="view_cache"):
        cs.BatchEnv(2, view_cache=-1)


def test_heavy_calls_release_the_gil() -> None:
    config = cs.SceneConfig()
    window: dict[str, float] = {}

    def heavy() -> None:
        window["start"] = time.perf_counter()
        cs.generate_scenes_batch(config, 0, list(range(3000)))
        window["end"] = time.perf_counter()

    thread = threading.Thread(target=heavy)
    ticks: list[float] = []
    thread.start()
    while thread.is_alive():
        ticks.append(time.perf_counter())
    thread.join()
    inside = [t for t in ticks if window["start"] < t < window["end"]]
    # With the GIL held for the whole call, this loop could not run inside the window.
    assert window["end"] - window["start"] > 0.05
    assert len(inside) > 1000, f"only {len(inside)} iterations ran during the call"
