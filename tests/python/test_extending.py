"""The camera-policy example of docs/extending.md, done exactly as the doc shows: wrap
``evaluate.choose_actions`` with a new policy name, then evaluate it on a tiny untrained model,
through ``evaluate_policy`` and through ``evaluate`` (the code behind ``circumspect-eval``)."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

import torch  # noqa: E402

import circumspect as cs  # noqa: E402
from circumspect_train import checkpoint, evaluate  # noqa: E402
from circumspect_train.envs import make_env  # noqa: E402
from circumspect_train.model import SceneModel, model_config  # noqa: E402

CPU = torch.device("cpu")
STEPS = 4


# --- the example of docs/extending.md, "A camera policy" ---------------------------------

base_choose_actions = evaluate.choose_actions


def choose_actions(policy, out, env, model, state, views, visited, rig, rng, device):  # type: ignore[no-untyped-def]
    if policy == "pingpong":  # one view to the left and back again, forever
        move = 1 if env.frame() % 2 == 0 else -1
        return np.full(env.num_envs, env.actions.index(move), dtype=np.int64)
    return base_choose_actions(policy, out, env, model, state, views, visited, rig, rng, device)


# ------------------------------------------------------------------------------------------


@pytest.fixture
def pingpong(monkeypatch: pytest.MonkeyPatch) -> None:
    """The doc's ``evaluate.choose_actions = choose_actions``, undone after the test."""
    monkeypatch.setattr(evaluate, "choose_actions", choose_actions)


def tiny_env(num_envs: int = 2) -> cs.BatchEnv:
    return make_env(setup="plain", num_envs=num_envs, steps=STEPS, resolution=32, min_objects=1, max_objects=3,
                    seed=0, split="test")  # fmt: skip


def tiny_model(env: cs.BatchEnv) -> SceneModel:
    torch.manual_seed(0)
    config = model_config(
        "small", resolution=env.config.resolution, n_actions=env.n_actions, max_objects=env.config.max_objects,
        cnn_channels=(4, 4, 8, 8, 8), lstm_hidden=16, fc_width=16, embedding=16, head_hidden=16,
        dense_channels=8, dense_hidden=8,
    )  # fmt: skip
    return SceneModel(config)


def expected_actions(env: cs.BatchEnv, episodes: int) -> np.ndarray:
    plus, minus = env.actions.index(1), env.actions.index(-1)
    return np.tile([plus if i % 2 == 0 else minus for i in range(STEPS - 1)], (episodes, 1))


@pytest.mark.usefixtures("pingpong")
def test_a_wrapped_policy_is_evaluated_and_moves_as_written() -> None:
    env = tiny_env()
    model = tiny_model(env)
    run = evaluate.evaluate_policy(model, env, "pingpong", 2, 0, math.inf, CPU, False, keep_trajectories=4)
    assert run["success"].shape == run["delta"].shape == (4, STEPS)
    assert np.isfinite(run["delta"]).all()
    np.testing.assert_array_equal(run["actions"], expected_actions(env, 4))
    n_views = env.config.total_views
    for traj in run["trajectories"]:
        start = traj["views"][0]
        assert traj["views"] == [(start + (i % 2)) % n_views for i in range(STEPS)]
    # The wrapper hands every other name on: the built-in policies still work.
    static = evaluate.evaluate_policy(model, env, "static+5", 1, 0, math.inf, CPU, False)
    assert (static["actions"] == env.actions.index(5)).all()


@pytest.mark.usefixtures("pingpong")
def test_a_wrapped_policy_goes_through_evaluate_into_every_output(tmp_path: Path) -> None:
    env = tiny_env()
    model = tiny_model(env)
    ckpt = tmp_path / "checkpoint.pt"
    state = {"update": 0, "args": {"setup": "plain", "steps": STEPS, "min_objects": 1}}
    checkpoint.save(ckpt, model, model.config, None, state)
    out = tmp_path / "eval"
    results = evaluate.evaluate(
        evaluate.EvalArgs(checkpoint=str(ckpt), out=str(out), policies=("pingpong", "static+5", "greedy"),
                          episodes=4, num_envs=2, trajectories=0, threads=1, progress=False, replicates=50)
    )  # fmt: skip
    assert list(results["policies"]) == ["pingpong", "static+5", "greedy"]
    hist = results["policies"]["pingpong"]["action_histogram_per_frame"]
    plus, minus = env.actions.index(1), env.actions.index(-1)
    assert [h.index(4) for h in hist] == [plus, minus, plus]  # all 4 episodes, each frame
    assert "pingpong" in results["comparisons"]  # greedy is compared with it
    with (out / "episodes.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["policy"] == "pingpong"]
    assert len(rows) == 4 * STEPS
