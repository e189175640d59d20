"""Property tests (hypothesis) of assignment, returns and BatchEnv action handling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.optimize
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import circumspect as cs

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
cost_matrices = st.tuples(st.integers(1, 6), st.integers(1, 6)).flatmap(
    lambda s: hnp.arrays(np.float64, s, elements=st.one_of(finite, st.just(np.inf)))
)


def _brute_force(m: np.ndarray) -> float | None:
    r, c = m.shape
    best = None
    if r <= c:
        for cols in itertools.permutations(range(c), r):
            total = sum(m[i, j] for i, j in enumerate(cols))
            if np.isfinite(total) and (best is None or total < best):
                best = total
    else:
        for rows in itertools.permutations(range(r), c):
            total = sum(m[i, j] for j, i in enumerate(rows))
            if np.isfinite(total) and (best is None or total < best):
                best = total
    return best


@settings(max_examples=300, deadline=None)
@given(cost_matrices)
def test_assignment_is_optimal_or_infeasible(m: np.ndarray) -> None:
    best = _brute_force(m)
    if best is None:
        with pytest.raises(cs.InfeasibleError):
            cs.linear_sum_assignment(m)
        return
    rows, cols = cs.linear_sum_assignment(m)
    assert len(rows) == min(m.shape)
    assert len(set(cols.tolist())) == len(cols) and np.all(np.diff(rows) > 0)
    total = m[rows, cols].sum()
    assert total == pytest.approx(best, rel=1e-9, abs=1e-6)
    sr, sc = scipy.optimize.linear_sum_assignment(m)
    assert total == pytest.approx(m[sr, sc].sum(), rel=1e-9, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(
    hnp.arrays(
        np.float32,
        st.tuples(st.integers(1, 5), st.integers(2, 16)),
        elements=st.floats(-100, 100, width=32),
    ),
    st.floats(0.0, 1.0),
)
def test_returns_satisfy_their_recursion(deltas: np.ndarray, gamma: float) -> None:
    r = cs.rewards(deltas)
    g = cs.mc_returns(deltas, gamma)
    np.testing.assert_allclose(r, deltas[:, :-1] - deltas[:, 1:], rtol=1e-5, atol=1e-4)
    # G_{T-2} = r_{T-2};  G_i = r_i + gamma * G_{i+1}
    np.testing.assert_allclose(g[:, -1], r[:, -1], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(g[:, :-1], r[:, :-1] + gamma * g[:, 1:], rtol=1e-4, atol=1e-2)


@pytest.fixture(scope="module")
def env() -> cs.BatchEnv:
    return cs.BatchEnv(4, config=cs.SceneConfig(resolution=16, n_views=12), steps=50, seed=0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.integers(-3, 10), min_size=0, max_size=6))
def test_batch_env_accepts_exactly_valid_actions(env: cs.BatchEnv, actions: list[int]) -> None:
    env.reset(seed=1)
    before = env.views()
    valid = len(actions) == 4 and all(0 <= a < env.n_actions for a in actions)
    if not valid:
        with pytest.raises(cs.ActionError):
            env.step(np.array(actions, dtype=np.int64))
        assert env.views() == before and env.frame() == 0
        return
    _, labels = env.step(np.array(actions, dtype=np.int64))
    moves = env.actions
    expected = [(v + moves[a]) % 12 for v, a in zip(before, actions, strict=True)]
    assert env.views() == expected
    assert labels["view"].tolist() == expected and labels["frame"] == 1
