"""The Q head's inputs, and the Q probe (``circumspect-q-probe``): fitting, scoring, and a run on a tiny checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

torch = pytest.importorskip("torch")

from circumspect_train import directions, probe, streams, turning  # noqa: E402
from circumspect_train.model import (  # noqa: E402
    MEMORY_FEATURES,
    NUM_PAIRS,
    DirectionHead,
    DirectionInputs,
    QHead,
    QInputs,
    StepOutput,
    _axis_distance,
    mirrored,
    model_config,
)

ACTIONS, VIEWS = 7, 36


def synthetic_inputs(n: int, seed: int) -> QInputs:
    g = torch.Generator().manual_seed(seed)
    rotation = torch.eye(3).expand(n, ACTIONS, 3, 3).clone()
    return QInputs(
        s=torch.randn(n, 16, generator=g),
        features=torch.randn(n, NUM_PAIRS, MEMORY_FEATURES, generator=g),
        position=torch.randn(n, NUM_PAIRS, 3, generator=g),
        visits=torch.randint(0, 3, (n, VIEWS), generator=g).float(),
        next_visits=torch.randint(0, 3, (n, ACTIONS, VIEWS), generator=g).float(),
        rotation=rotation,
        translation=torch.randn(n, ACTIONS, 3, generator=g),
        unseen=torch.rand(n, generator=g),
        next_unseen=torch.rand(n, ACTIONS, generator=g),
    )


def tiny_head(**overrides: bool) -> QHead:
    config = model_config(
        "small", resolution=(32, 32), n_actions=ACTIONS, cnn_channels=(4, 4, 8, 8, 8), lstm_hidden=16, fc_width=16,
        embedding=16, head_hidden=16, dense_channels=8, dense_hidden=8, **overrides,
    )  # fmt: skip
    torch.manual_seed(0)
    return QHead(config, total_views=VIEWS)


def mirror_image(x: QInputs) -> QInputs:
    """The same states in the scene's mirror image (x → −x in every camera-base frame), with
    the actions of the default set (−5, −2, −1, 0, +1, +2, +5) in mirrored order: move k there
    is −k here."""
    flip = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))
    action = torch.arange(ACTIONS - 1, -1, -1)
    offset = (-torch.arange(VIEWS)) % VIEWS
    return x._replace(
        position=x.position @ flip,
        visits=x.visits[:, offset],
        next_visits=x.next_visits[:, action][:, :, offset],
        rotation=flip @ x.rotation[:, action] @ flip,
        translation=x.translation[:, action] @ flip,
        next_unseen=x.next_unseen[:, action],
    )


@pytest.mark.parametrize("signed", [False, True])
def test_the_mirror_symmetric_q_head_ranks_a_move_as_the_opposite_move_in_the_mirror_image(signed: bool) -> None:
    """With ``q_mirror`` (either form) the head's preferences (Q less its mean over actions)
    for a state are those for its mirror image with every move reversed, whatever the weights;
    without it they are not, so it can learn to prefer one direction for itself."""
    x = synthetic_inputs(64, 3)
    lateral = torch.linspace(-1.0, 1.0, ACTIONS)  # move k shifts the camera base sideways by lateral[k]: stay by 0
    x = x._replace(translation=torch.cat([lateral.expand(64, -1)[..., None], x.translation[..., 1:]], dim=2))
    angle = torch.linspace(-1.0, 1.0, ACTIONS)  # move k turns the camera base by angle[k], −k by −angle[k]
    c, s = torch.cos(angle), torch.sin(angle)
    z, one = torch.zeros_like(angle), torch.ones_like(angle)
    turn = torch.stack([c, -s, z, s, c, z, z, z, one], dim=1).view(ACTIONS, 3, 3)
    x = x._replace(rotation=turn.expand(64, -1, -1, -1).clone())
    mirrored = mirror_image(x)

    def preference(head: QHead, inputs: QInputs) -> torch.Tensor:
        with torch.no_grad():
            q = head.score(inputs)
        return q - q.mean(dim=1, keepdim=True)

    symmetric = tiny_head(q_mirror=True, q_mirror_signed=signed)
    torch.testing.assert_close(preference(symmetric, mirrored), preference(symmetric, x).flip(1), atol=1e-5, rtol=0)
    plain = tiny_head(q_mirror=False, q_mirror_signed=signed)
    assert (preference(plain, mirrored) - preference(plain, x).flip(1)).abs().max() > 1e-3


def test_the_signed_mirror_head_reads_each_move_along_its_direction() -> None:
    """``q_mirror_signed``: after a move to one side (positive lateral translation) the pairs'
    lateral positions and the visit counts enter as they are, after a move to the other side
    mirrored, and after a stay as |x| and the mean of both sides; the |x| form
    (``q_mirror`` alone) cannot tell a pair left of the view after a move from one right of it."""
    head = tiny_head(q_mirror=True, q_mirror_signed=True)
    moved = torch.tensor([[[[0.3, 1.0, 0.1]], [[0.3, 1.0, 0.1]], [[-0.3, 1.0, 0.1]]]])  # [B=1, A=3, P=1, 3]
    visits = torch.zeros(1, 3, VIEWS)
    visits[:, :, 1] = 2.0  # the view one step along the ring from each move's view was seen twice
    translation = torch.tensor([[[0.5, 0.1, 0.0], [-0.5, 0.1, 0.0], [0.0, 0.0, 0.0]]])
    along, counts = head._along_move(moved, visits, translation)
    assert along[0, :, 0, 0].tolist() == pytest.approx([0.3, -0.3, 0.3])
    assert torch.equal(along[..., 1:], moved[..., 1:])
    assert counts[0, 0, 1] == 2.0 and counts[0, 0, VIEWS - 1] == 0.0  # ahead, as it is
    assert counts[0, 1, 1] == 0.0 and counts[0, 1, VIEWS - 1] == 2.0  # the other way: mirrored
    assert counts[0, 2, 1] == 1.0 and counts[0, 2, VIEWS - 1] == 1.0  # a stay: both sides' mean
    assert torch.equal(_axis_distance(moved[:, 0]), _axis_distance(moved[:, 2]))  # |x| forgets the side


def states_with(inputs: QInputs, target: torch.Tensor) -> probe.ProbeStates:
    return probe.ProbeStates(inputs, {name: target for name in probe.TARGETS}, torch.ones(len(target)))


def test_a_fitted_head_learns_a_target_that_its_inputs_determine() -> None:
    """Fitted on advantages that are a function of what it reads (how often each action's
    own view was seen), a fresh head ranks unseen states' actions by them; unfitted, it does not."""

    def target(x: QInputs) -> torch.Tensor:
        return probe.centred(-x.next_visits[:, :, 0])

    train, held_out = synthetic_inputs(2048, 1), synthetic_inputs(512, 2)
    held = states_with(held_out, target(held_out))
    head = probe.fresh_copy(tiny_head())
    with torch.no_grad():
        before = probe.score(probe.centred(head.score(held_out)), held)["correlation"]["delta"]
    probe.fit_head(head, states_with(train, target(train)), "delta", steps=600, batch=256, lr=3e-3, seed=0)
    with torch.no_grad():
        after = probe.score(probe.centred(head.score(held_out)), held)
    assert abs(before) < 0.3
    assert after["correlation"]["delta"] > 0.9
    # its first choice is an action whose view was seen least: the best advantage of the state
    best = held.targets["delta"].max(dim=1).values.mean()
    assert after["first_choice_advantage"]["delta"] == pytest.approx(float(best), abs=0.05)


def test_fresh_copy_reinitialises_every_layer_and_leaves_the_original() -> None:
    head = tiny_head()
    original = {k: v.clone() for k, v in head.state_dict().items()}
    new = probe.fresh_copy(head)
    assert all(torch.equal(v, original[k]) for k, v in head.state_dict().items())
    weights = [k for k in original if k.endswith("weight")]
    assert weights and all(not torch.equal(new.state_dict()[k], original[k]) for k in weights)


def test_score_is_a_hand_computation() -> None:
    """Two states, three actions: correlation and the target advantage of the first choice."""
    target = probe.centred(torch.tensor([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]]))  # rows: [0,-1,1], [-1,2,-1]
    states = probe.ProbeStates(
        synthetic_inputs(2, 0), {"delta": target, "enumerate": -target, "success": target}, torch.tensor([1, 2])
    )
    ranking = torch.tensor([[0.0, 1.0, 0.0], [0.0, 5.0, 1.0]])  # first choices: action 1, action 1
    got = probe.score(ranking, states)
    assert got["first_choice_advantage"]["delta"] == pytest.approx((-1.0 + 2.0) / 2)
    assert got["first_choice_advantage"]["enumerate"] == pytest.approx((1.0 - 2.0) / 2)
    a, t = ranking.flatten() - ranking.mean(), target.flatten() - target.mean()
    assert got["correlation"]["delta"] == pytest.approx(float(a @ t / (a.norm() * t.norm())), abs=1e-6)
    assert got["correlation"]["enumerate"] == pytest.approx(-got["correlation"]["delta"], abs=1e-6)
    # frame 1: [0, 1, 0] against [0, -1, 1]; frame 2: [0, 5, 1] against [-1, 2, -1]
    assert got["correlation_per_frame"]["delta"] == [
        pytest.approx(-(3**0.5) / 2, abs=1e-6),
        pytest.approx(float(np.corrcoef([0.0, 5.0, 1.0], [-1.0, 2.0, -1.0])[0, 1]), abs=1e-6),
    ]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    tiny = ["--cnn-channels", "4", "4", "8", "8", "8", "--lstm-hidden", "16", "--fc-width", "16",
            "--embedding", "16", "--head-hidden", "16"]  # fmt: skip
    common = ["--resolution", "32", "--num-envs", "2", "--steps", "4", "--threads", "1", "--no-progress"]
    env = os.environ | {"PYTHONPATH": str(TRAIN_SRC), "OMP_NUM_THREADS": "1"}
    subprocess.run(
        [sys.executable, "-m", "circumspect_train.train", "--runs-dir", str(runs), "--run-name", "t", "--updates", "2",
         *common, *tiny], env=env, check=True, capture_output=True, cwd=ROOT,
    )  # fmt: skip
    return runs / "t" / "checkpoint.pt"


def test_probe_run_writes_its_scores_of_peeked_states(tiny_checkpoint: Path, tmp_path: Path) -> None:
    """On a tiny checkpoint: the states of both splits, every action's advantages centred per
    state, each oracle ranking its own target perfectly and the S-oracle's first choice the
    best S of every ranking's."""
    out = tmp_path / "probe"
    result = probe.probe(
        probe.ProbeArgs(checkpoint=str(tiny_checkpoint), out=str(out), num_envs=2, threads=1, train_episodes=4,
                        val_episodes=2, frames=2, fit_steps=3, progress=False)
    )  # fmt: skip
    assert json.loads((out / "probe.json").read_text()) == result
    assert result["states"] == {"train": 4 * 2, "val": 2 * 2}
    assert set(result["heads"]) == {"checkpoint", "fit_delta", "fit_enumerate", "fit_success"}
    assert list(result["static"]) == [f"static{m:+d}" for m in (-5, -2, -1, 0, 1, 2, 5)]
    rankings = [*result["heads"].values(), *result["oracles"].values(), *result["static"].values()]
    for ranking in rankings:
        assert all(-1.0 - 1e-9 <= c <= 1.0 + 1e-9 for c in ranking["correlation"].values())
        assert len(ranking["correlation_per_frame"]["delta"]) == 2
    assert result["oracles"]["delta"]["correlation"]["delta"] == pytest.approx(1.0)
    best_s = result["oracles"]["success"]["first_choice_advantage"]["success"]
    assert all(r["first_choice_advantage"]["success"] <= best_s + 1e-9 for r in rankings)


def test_collected_advantages_are_centred_and_s_is_a_success_rate_difference(tiny_checkpoint: Path) -> None:
    from circumspect_train.evaluate import load_trained, trained_env

    model, payload = load_trained(tiny_checkpoint, torch.device("cpu"))
    env = trained_env(model, payload, "plain", 2, 0, "val")
    states = probe.collect(model, env, rounds=2, frames=3, explore=1.0, seed=0)
    assert states.frame.tolist() == [1, 1, 2, 2, 3, 3] * 2
    for name, t in states.targets.items():
        assert t.shape == (12, env.n_actions), name
        torch.testing.assert_close(t.sum(dim=1), torch.zeros(12), atol=1e-4, rtol=0)
    s = states.targets["success"]
    assert float(s.max() - s.min()) <= 1.0  # S is a share in [0, 1]
    with pytest.raises(ValueError, match="frames"):
        probe.collect(model, env, rounds=1, frames=env.steps, explore=0.0, seed=0)


# --- the direction probe (directions.py) ------------------------------------------------


def synthetic_sweeps(n: int, seed: int) -> directions.Sweeps:
    g = torch.Generator().manual_seed(seed)
    pairs = torch.cat([torch.rand(n, NUM_PAIRS, 1, generator=g), torch.randn(n, NUM_PAIRS, 3, generator=g)], dim=2)
    zeros = np.zeros((n, 2))
    return directions.Sweeps(pairs, torch.randn(n, 2, generator=g), np.zeros(n), zeros, zeros, np.arange(n) // 4)


def test_the_direction_head_predicts_the_opposite_in_the_mirror_image() -> None:
    torch.manual_seed(0)
    net = DirectionHead(hidden=8)
    data = synthetic_sweeps(6, 1)
    inputs = DirectionInputs(data.pairs, data.cues)
    with torch.no_grad():
        here = net(inputs)
        there = net(mirrored(inputs))
    torch.testing.assert_close(there, -here)
    assert here.abs().min() > 0  # not antisymmetric by being zero
    flipped, cues = mirrored(inputs)
    torch.testing.assert_close(flipped[..., 1], -data.pairs[..., 1])
    torch.testing.assert_close(flipped[..., [0, 2, 3]], data.pairs[..., [0, 2, 3]])
    torch.testing.assert_close(cues, -data.cues)


def test_the_direction_fit_learns_a_sweep_preference_that_its_inputs_determine() -> None:
    """+m is better by the presence-weighted x of the pairs (a sweep-toward world): a fit on 512
    episodes picks the better sweep of 256 others far more often than chance."""

    def truth(d: directions.Sweeps) -> np.ndarray:
        return (d.pairs[..., 0] * d.pairs[..., 1]).sum(dim=1).numpy()

    train, val = synthetic_sweeps(512, 2), synthetic_sweeps(256, 3)
    net = directions.fit(train, truth(train), steps=300, lr=3e-3, weight_decay=0.0, hidden=16, use_pairs=True, seed=0)
    with torch.no_grad():
        predicted = net(DirectionInputs(val.pairs, val.cues)).numpy()
    assert np.mean((predicted >= 0) == (truth(val) >= 0)) > 0.85
    cues_only = directions.fit(train, truth(train), steps=300, lr=3e-3, weight_decay=0.0, hidden=16, use_pairs=False,
                               seed=0)  # fmt: skip
    with torch.no_grad():
        blind = cues_only(DirectionInputs(val.pairs, val.cues)).numpy()
    assert np.mean((blind >= 0) == (truth(val) >= 0)) < 0.65  # the cues here say nothing about it


def test_direction_scores_are_a_hand_computation() -> None:
    success = np.array([[0.5, 0.4], [0.2, 0.3], [0.6, 0.6], [0.1, 0.4]])
    delta = np.array([[1.0, 2.0], [3.0, 1.0], [1.0, 1.0], [2.0, 2.5]])
    sweeps_ = directions.Sweeps(torch.zeros(4, NUM_PAIRS, 4), torch.zeros(4, 2), np.zeros(4), success, delta,
                                np.array([0, 0, 1, 1]))  # fmt: skip
    np.testing.assert_allclose(directions.better_plus(sweeps_, "success"), [0.1, -0.1, 0.0, -0.3])
    np.testing.assert_allclose(directions.better_plus(sweeps_, "delta"), [1.0, -2.0, 0.0, 0.5])
    s = directions.score(np.array([True, False, True, True]), sweeps_, replicates=200)
    # chosen S [.5, .3, .6, .1] against static +m's [.5, .2, .6, .1]
    assert s["gain"][0] == pytest.approx(0.025)
    assert s["gain"][1] <= 0.025 <= s["gain"][2]
    assert s["agrees"] == pytest.approx(2 / 3)  # episodes 0, 1 right, 3 wrong; 2 ties and does not count
    assert s["plus_share"] == pytest.approx(0.75)


def test_direction_probe_on_a_tiny_checkpoint(tiny_checkpoint: Path, tmp_path: Path) -> None:
    """Both sweeps of every episode are static ±5's own evaluation, the state after frame 1 is
    the one sweep-toward acts on, and hindsight on S is the best that any rule scores."""
    from circumspect_train.evaluate import early_mean, evaluate_policy, load_trained, trained_env

    model, payload = load_trained(tiny_checkpoint, torch.device("cpu"))
    env = trained_env(model, payload, "plain", 2, 0, "val")
    got = directions.collect(model, env, rounds=2, seed=0, progress=False)
    assert got.pairs.shape == (4, NUM_PAIRS, 4) and got.cues.shape == (4, 2)
    assert ((got.pairs[..., 0] >= 0) & (got.pairs[..., 0] <= 1)).all()
    for k, policy in enumerate(("static+5", "static-5")):
        run = evaluate_policy(model, env, policy, 2, 0, 0.1, torch.device("cpu"), False)
        np.testing.assert_allclose(got.success[:, k], early_mean(run["success"]))
        np.testing.assert_allclose(got.delta[:, k], early_mean(run["delta"]))
    toward = evaluate_policy(model, env, "sweep-toward", 2, 0, 0.1, torch.device("cpu"), False)["actions"][:, 0]
    np.testing.assert_array_equal(toward == env.actions.index(5), got.enumerated_x >= 0)
    out = tmp_path / "directions"
    result = directions.probe(
        directions.DirectionArgs(checkpoint=str(tiny_checkpoint), out=str(out), num_envs=2, threads=1,
                                 train_episodes=4, val_episodes=4, fit_steps=3, progress=False)
    )  # fmt: skip
    assert json.loads((out / "directions.json").read_text()) == result
    assert result["episodes"] == {"train": 4, "val": 4}
    best = result["rules"]["hindsight on S"]["gain"][0]
    assert all(r["gain"][0] <= best + 1e-12 for r in result["rules"].values())
    assert result["rules"]["always −m"]["plus_share"] == 0.0


# --- the turning-back probe (turning.py) ------------------------------------------------


def test_turning_probe_groups_greedys_own_decisions_after_a_largest_move(
    tiny_checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The decisions it looks at are those of greedy's own evaluation that follow a ±5 move,
    grouped by what greedy did next; δ is the sum of the streams, and S a difference of shares."""
    from circumspect_train.evaluate import evaluate_policy, load_trained, trained_env

    model, payload = load_trained(tiny_checkpoint, torch.device("cpu"))
    env = trained_env(model, payload, "plain", 2, 0, "val")
    plus, minus = env.actions.index(5), env.actions.index(-5)

    def sweeping(out: StepOutput) -> torch.Tensor:
        # The tiny model's own Q never picks ±5: a policy of its state that always does, in
        # either direction (so that it both continues and reverses), the same for both probes.
        q = torch.zeros_like(out.q)
        q[torch.arange(q.shape[0]), torch.where(out.embedding[:, 0] >= 0, plus, minus)] = 1.0
        return q

    monkeypatch.setattr(model, "policy_q", sweeping)
    rounds, frames = 6, 3
    found = turning.collect(model, env, rounds, frames, seed=0, progress=False)
    taken = evaluate_policy(model, env, "greedy", rounds, 0, 0.1, torch.device("cpu"), False)["actions"]
    want = {g: 0 for g in turning.GROUPS}
    for row in taken:
        for i in range(1, frames):
            if row[i - 1] in (plus, minus):
                reverse = minus if row[i - 1] == plus else plus
                want["reverses" if row[i] == reverse else "continues" if row[i] == row[i - 1] else "other"] += 1
    assert {g: len(found[g]["delta"]) for g in turning.GROUPS} == want
    assert want["reverses"] > 0 and want["continues"] > 0
    for group in found.values():
        summed = np.sum([group[s] for s in streams.STREAMS], axis=0)
        np.testing.assert_allclose(group["delta"], summed, rtol=1e-5, atol=1e-5)
        assert all(-1.0 <= s <= 1.0 for s in group["success"])
    monkeypatch.undo()  # the probe's own run loads the checkpoint afresh
    out = tmp_path / "turning"
    result = turning.probe(
        turning.TurningArgs(checkpoint=str(tiny_checkpoint), out=str(out), num_envs=2, threads=1,
                            episodes=rounds * 2, frames=frames, progress=False)
    )  # fmt: skip
    assert json.loads((out / "turning.json").read_text()) == result
    assert set(result["groups"]) == {*turning.GROUPS, "all"}
    with pytest.raises(ValueError, match="frames"):
        turning.collect(model, env, 1, env.steps, seed=0, progress=False)
