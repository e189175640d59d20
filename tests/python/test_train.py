"""Tests of the training package (python/train): losses, RL targets, CLI runs, resume, DDP."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

from needs import need_module  # noqa: E402

cs = need_module("circumspect")
torch = need_module("torch")

from circumspect_train import checkpoint, rl, streams  # noqa: E402
from circumspect_train.cli import parse  # noqa: E402
from circumspect_train.model import (  # noqa: E402
    NUM_COLOURS,
    NUM_PAIRS,
    NUM_SHAPES,
    PRESETS,
    FrameInput,
    HeadOutputs,
    ModelConfig,
    QInputs,
    Queries,
    SceneModel,
    model_config,
)
from circumspect_train.train import (  # noqa: E402
    DEFAULT_SWEEP_FRAMES,
    PRESET_DIRECTION_HEAD,
    PRESET_REWARD_STREAMS,
    TIMING_METRICS,
    Args,
    design_flags,
    model_config_from_args,
    peeked_frames,
    train,
    with_preset_defaults,
)

TINY_MODEL = [
    "--cnn-channels", "4", "4", "8", "8", "8",
    "--lstm-hidden", "16", "--fc-width", "16", "--embedding", "16",
    "--head-hidden", "16", "--decoder-hidden", "16",
]  # fmt: skip
TINY_RUN = [
    "--resolution", "32", "--num-envs", "2", "--steps", "3",
    "--threads", "1", "--no-progress", *TINY_MODEL,
]  # fmt: skip
STEPS = 3


def tiny_args(tmp_path: Path, **overrides: object) -> Args:
    base = {
        "runs_dir": str(tmp_path / "runs"),
        "run_name": "tiny",
        "resolution": 32,
        "num_envs": 2,
        "steps": STEPS,
        "updates": 2,
        "threads": 1,
        "progress": False,
        "cnn_channels": (4, 4, 8, 8, 8),
        "lstm_hidden": 16,
        "fc_width": 16,
        "embedding": 16,
        "head_hidden": 16,
        "decoder_hidden": 16,
    }
    base.update(overrides)
    return Args(**base)  # type: ignore[arg-type]


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TRAIN_SRC), env.get("PYTHONPATH", "")) if p)
    env["OMP_NUM_THREADS"] = "1"
    return env


def run_module(args: list[str], timeout: float = 240) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, *args],
        env=subprocess_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


# --- the command lines -------------------------------------------------------------


def test_every_command_takes_the_shared_env_flags_with_one_meaning() -> None:
    from circumspect_train.benchmark import BenchArgs
    from circumspect_train.cli import build_parser
    from circumspect_train.demo import DemoArgs
    from circumspect_train.envs import BatchArgs, EnvArgs
    from circumspect_train.evaluate import EvalArgs
    from circumspect_train.experiment import ExperimentArgs

    def flags(cls: type) -> dict[str, tuple[object, str]]:
        return {a.dest: (a.default, a.help) for a in build_parser(cls, "")._actions if a.dest != "help"}

    shared, batch = flags(EnvArgs), flags(BatchArgs)
    assert set(batch) == {"num_envs", "threads"} and set(shared) == set(batch) | {"steps", "resolution", "max_objects"}
    for cls in (Args, BenchArgs, DemoArgs, ExperimentArgs):
        own = flags(cls)
        assert {k: own[k][1] for k in shared} == {k: v[1] for k, v in shared.items()}, cls.__name__  # same help
        drivers = cls in (DemoArgs, ExperimentArgs)  # their jobs run side by side, one torch thread each
        defaults = {k: v[0] for k, v in shared.items()} | ({"threads": 1} if drivers else {})
        assert {k: own[k][0] for k in shared} == defaults, cls.__name__
    own = flags(EvalArgs)
    assert {k: own[k] for k in batch} == batch
    assert not {"steps", "resolution", "max_objects"} & set(own)  # evaluation reads them from the checkpoint
    assert all(help_text for _, help_text in shared.values())  # inherited fields keep their docs
    # A field a command declares itself keeps its own doc and default.
    assert flags(Args)["setup"][1].startswith("Scene setup")


# --- ε schedule and Q targets -------------------------------------------------------


def test_design_flags_give_the_paper_preset_our_heads_and_keep_its_sizes() -> None:
    """What scripts/gpu_experiment.sh trains by default: the paper's sizes with every head and
    on/off choice of the `small` preset, however the presets change."""
    small, paper = PRESETS["small"], PRESETS["paper"]
    argv = ["--preset", "paper", "--resolution", "128", *design_flags("small")]
    args = with_preset_defaults(parse(Args, "test", argv))
    got = model_config_from_args(args, n_actions=small.n_actions)
    assert got.enumerate_head == "pairs" and got.q_mirror and got.q_memory and not paper.q_memory
    assert (got.lstm_hidden, got.embedding, got.cnn_channels) == (2048, 2048, paper.cnn_channels)
    for field in dataclasses.fields(ModelConfig):
        value = getattr(got, field.name)
        if field.name == "direction_head":  # the small preset's training turns it on
            assert value is PRESET_DIRECTION_HEAD["small"] is True
        elif isinstance(value, (bool, str)):
            assert value == getattr(small, field.name), field.name
        else:
            assert value == getattr(paper, field.name), field.name
    assert args.reward_streams == PRESET_REWARD_STREAMS["small"] and "screen" not in args.reward_streams
    assert args.sweep_frames == DEFAULT_SWEEP_FRAMES
    back = with_preset_defaults(parse(Args, "test", ["--preset", "small", *design_flags("paper")]))
    again = model_config_from_args(back, n_actions=7)
    assert again.enumerate_head == "decoder" and not again.q_mirror and not again.dueling
    assert not again.direction_head and back.sweep_frames == 0 and set(back.reward_streams) == set(streams.STREAMS)
    assert "design_flags('$preset_design')" in (ROOT / "scripts" / "gpu_experiment.sh").read_text()


@pytest.mark.parametrize(
    ("given", "head", "sweep", "rewarded"),
    [
        ({}, True, DEFAULT_SWEEP_FRAMES, "no screen"),
        ({"preset": "paper"}, False, 0, "all"),
        ({"preset": "small-paper"}, False, 0, "all"),
        ({"q_target": "mc"}, False, 0, "no screen"),  # the head learns from peeks: off where there are none
        ({"q_target": "advantage"}, False, 0, "no screen"),
        ({"source": "some/dataset"}, False, 0, "no screen"),  # and from live twins
        ({"enumerate_head": "decoder"}, False, 0, "no screen"),  # it reads the per-pair readout
        ({"steps": 4}, True, 3, "no screen"),  # a sweep fits in the episode
        ({"direction_head": False}, False, 0, "no screen"),
        ({"sweep_frames": 2}, True, 2, "no screen"),
        ({"preset": "paper", "direction_head": True}, True, DEFAULT_SWEEP_FRAMES, "all"),
        ({"reward_streams": ("count",)}, True, DEFAULT_SWEEP_FRAMES, ("count",)),
    ],
)
def test_the_preset_fills_in_the_training_settings_that_a_run_leaves_to_it(
    given: dict[str, object], head: bool, sweep: int, rewarded: str | tuple[str, ...]
) -> None:
    """``with_preset_defaults``: the small preset trains the direction head with 5-frame sweeps and
    leaves the screen stream out of the rewards where nothing else is given; the paper's presets
    keep the paper's δ and no head; given values stay; applying it twice changes nothing."""
    args = with_preset_defaults(Args(**given))  # type: ignore[arg-type]
    want = {"all": streams.STREAMS, "no screen": tuple(s for s in streams.STREAMS if s != "screen")}
    assert (args.direction_head, args.sweep_frames) == (head, sweep)
    assert args.reward_streams == (want[rewarded] if isinstance(rewarded, str) else rewarded)
    assert with_preset_defaults(args) == args
    # The rewards sum the plain δ (the paper's) where every stream is named.
    losses = {name: torch.tensor([0.1 * k, 1e7 + k]) for k, name in enumerate(streams.STREAMS, start=1)}
    assert torch.equal(streams.delta(losses, args.reward_streams), streams.delta(losses)) == (rewarded == "all")
    with pytest.raises(ValueError, match="unknown model preset"):
        with_preset_defaults(Args(preset="huge"))


def test_reward_streams_sum_the_named_streams_and_bad_lists_are_refused() -> None:
    losses = {name: torch.tensor([float(k), 10.0 * k]) for k, name in enumerate(streams.STREAMS, start=1)}
    torch.testing.assert_close(streams.delta(losses), torch.tensor([28.0, 280.0]))
    torch.testing.assert_close(streams.delta(losses, ("enumerate", "screen")), torch.tensor([8.0, 80.0]))
    streams.check_reward_streams(None)
    streams.check_reward_streams(("count",))
    for bad in [(), ("enumerate", "enumerate"), ("enumerate", "screne")]:
        with pytest.raises(ValueError, match="reward_streams"):
            streams.check_reward_streams(bad)


def test_epsilon_schedule_decays_geometrically_from_one() -> None:
    assert rl.epsilon(0) == 1.0
    previous = 1.0
    for j in range(1, 200):
        current = rl.epsilon(j)
        assert current == pytest.approx(0.9999 * previous, rel=1e-12)
        previous = current
    assert rl.epsilon(10_000) == pytest.approx(0.9999**10_000)
    assert rl.epsilon(10**6, floor=0.05) == 0.05
    with pytest.raises(ValueError, match="episode"):
        rl.epsilon(-1)


def test_epsilon_greedy_extremes() -> None:
    q = torch.tensor([[0.0, 3.0, 1.0], [5.0, 0.0, 1.0]]).repeat(500, 1)
    gen = torch.Generator().manual_seed(0)
    greedy = rl.epsilon_greedy(q, 0.0, gen)
    assert greedy.tolist() == [1, 0] * 500
    random = rl.epsilon_greedy(q, 1.0, gen)
    counts = np.bincount(random.numpy(), minlength=3)
    assert counts.min() > 250  # about 333 each; argmax alone would give none to action 2


@pytest.mark.parametrize("peek_first", [False, True])
def test_peeked_frames_are_drawn_from_the_window_and_peek_first_adds_the_first_decision(peek_first: bool) -> None:
    args = Args(steps=14, peek_frames=2, peek_window=5, peek_first=peek_first)
    generator = torch.Generator().manual_seed(0)
    draws = [peeked_frames(args, generator) for _ in range(200)]
    assert all(len(d) == 2 + peek_first and max(d) < 5 for d in draws)
    firsts = sum(0 in d for d in draws)
    if peek_first:
        assert firsts == 200 and set().union(*draws) == set(range(5))
    else:
        assert 40 < firsts < 120  # 2 of 5 decisions: 0 in 40 % of the draws
    assert peeked_frames(Args(steps=14, peek_frames=0, peek_first=True), generator) == {0}
    assert peeked_frames(Args(steps=14, peek_first=True, q_target="mc"), generator) == frozenset()


def test_q_targets_equal_mc_returns() -> None:
    rng = np.random.default_rng(3)
    deltas = rng.uniform(0, 10, size=(5, 14)).astype(np.float32)
    for gamma in (0.0, 0.5, 0.9, 1.0):
        got = rl.q_targets(deltas, gamma)
        assert got.shape == (5, 13)
        np.testing.assert_array_equal(got, np.asarray(cs.mc_returns(deltas, gamma)))
        r = deltas[:, :-1].astype(np.float64) - deltas[:, 1:]
        expected = np.stack(
            [sum(gamma**t * r[:, i + t] for t in range(13 - i)) for i in range(13)],
            axis=1,
        )
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


# --- exists over every pair ---------------------------------------------------------


def test_present_pairs_marks_exactly_the_listed_pairs() -> None:
    # Env 0 holds pair (0, 0) and a duplicate (2, 5); its padding also maps to index 0 and
    # must not clear it. Env 1 holds nothing.
    shape = torch.tensor([[0, 2, 2, -1], [-1, -1, -1, -1]])
    colour = torch.tensor([[0, 5, 5, -1], [-1, -1, -1, -1]])
    pairs = streams.present_pairs(shape, colour)
    assert pairs.shape == (2, NUM_PAIRS)
    assert pairs[0].nonzero().flatten().tolist() == [0, 2 * NUM_COLOURS + 5]
    assert pairs[1].sum() == 0
    rng = np.random.default_rng(7)
    _, labels = random_frame(rng, 64, 6)
    pairs = streams.present_pairs(torch.as_tensor(labels["object_shape"]), torch.as_tensor(labels["object_colour"]))
    for b in range(64):
        n = int(labels["count"][b])
        listed = zip(labels["object_shape"][b, :n], labels["object_colour"][b, :n], strict=True)
        expected = {int(sh) * NUM_COLOURS + int(co) for sh, co in listed}
        assert set(pairs[b].nonzero().flatten().tolist()) == expected


def test_exists_loss_is_own_question_and_balanced_pairs_half_each() -> None:
    rng = np.random.default_rng(8)
    out, labels = random_frame(rng, 5, 4)
    lab = frame_labels_from(labels)._replace(exists_answer=torch.ones(5))
    got = streams.exists_loss(out, lab)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    for b in range(5):
        own = bce(out.exists[b], torch.tensor(1.0))
        present = lab.present_pairs[b] > 0.5
        on_present = bce(out.exists_pairs[b, present], torch.ones(int(present.sum())))
        on_absent = bce(out.exists_pairs[b, ~present], torch.zeros(int((~present).sum())))
        assert torch.allclose(got[b], 0.5 * own + 0.25 * (on_present + on_absent))
    # A scene without objects: absent pairs only.
    empty = lab._replace(present_pairs=torch.zeros(5, NUM_PAIRS))
    got = streams.exists_loss(out, empty)
    absent = bce(out.exists_pairs[0], torch.zeros(NUM_PAIRS))
    assert torch.allclose(got[0], 0.5 * bce(out.exists[0], torch.tensor(1.0)) + 0.5 * absent)


def test_exists_head_answers_the_query_from_its_pair_score() -> None:
    torch.manual_seed(0)
    model = SceneModel(model_config("small-paper", embedding=16, head_hidden=8))
    s = torch.randn(10, 16)
    query = torch.stack([torch.arange(10) % NUM_SHAPES, (3 * torch.arange(10)) % NUM_COLOURS], dim=1)
    zeros2 = torch.zeros(10, 2, dtype=torch.int64)
    out = model.heads(s, Queries(query, zeros2, zeros2, zeros2, zeros2))
    assert out.exists_pairs.shape == (10, NUM_PAIRS)
    index = query[:, 0] * NUM_COLOURS + query[:, 1]
    assert torch.equal(out.exists, out.exists_pairs[torch.arange(10), index])
    assert torch.allclose(model.exists_head(s, query), out.exists)
    # The answer is the queried pair's score and no other pair's: every pair of a row has a
    # score of its own, so the equality above names the one pair it was read from.
    for b in range(10):
        assert (out.exists_pairs[b] == out.exists[b]).sum() == 1
        assert out.exists_pairs[b].unique().numel() == NUM_PAIRS
    # Another colour, or another shape, of the same scene: another answer, that pair's score.
    sizes = torch.tensor([NUM_SHAPES, NUM_COLOURS])
    for other in ((query + torch.tensor([0, 1])) % sizes, (query + torch.tensor([1, 0])) % sizes):
        answer = model.exists_head(s, other)
        torch.testing.assert_close(answer, out.exists_pairs[torch.arange(10), other[:, 0] * NUM_COLOURS + other[:, 1]])
        assert (answer != out.exists).all()


# --- enumerate stream ----------------------------------------------------------------


def random_frame(rng: np.random.Generator, batch: int, m: int) -> tuple[HeadOutputs, dict]:
    def t(*shape: int) -> torch.Tensor:
        return torch.as_tensor(rng.normal(size=shape), dtype=torch.float32)

    out = HeadOutputs(
        embedding=t(batch, 8),
        count_logits=t(batch, m + 1),
        exists=t(batch),
        exists_pairs=t(batch, NUM_PAIRS),
        locate=t(batch, 3),
        on_top=t(batch, 1 + NUM_SHAPES * NUM_COLOURS),
        below_shape=t(batch, 1 + NUM_SHAPES),
        screen_uv=t(batch, 2),
        screen_visible=t(batch),
        enum_shape=t(batch, m, NUM_SHAPES),
        enum_colour=t(batch, m, NUM_COLOURS),
        enum_position=t(batch, m, 3),
        enum_continue=t(batch, m),
    )
    counts = rng.integers(1, m + 1, size=batch)
    shape = -np.ones((batch, m), np.int64)
    colour = -np.ones((batch, m), np.int64)
    position = np.zeros((batch, m, 3), np.float32)
    for b, n in enumerate(counts):
        pairs = rng.choice(NUM_SHAPES * NUM_COLOURS, n, replace=False)
        shape[b, :n], colour[b, :n] = pairs // NUM_COLOURS, pairs % NUM_COLOURS
        position[b, :n] = rng.normal(size=(n, 3))
    labels = {
        "object_shape": shape,
        "object_colour": colour,
        "object_position": position,
        "count": counts.astype(np.int64),
    }
    return out, labels


def frame_labels_from(labels: dict) -> streams.FrameLabels:
    batch = labels["count"].shape[0]
    zeros2 = torch.zeros(batch, 2, dtype=torch.int64)
    return streams.FrameLabels(
        n_objects=torch.as_tensor(labels["count"]),
        object_shape=torch.as_tensor(labels["object_shape"]),
        object_colour=torch.as_tensor(labels["object_colour"]),
        object_position=torch.as_tensor(labels["object_position"]),
        queries=Queries(zeros2, zeros2, zeros2, zeros2, zeros2),
        exists_answer=torch.zeros(batch),
        locate_answer=torch.zeros(batch, 3),
        on_top_class=torch.zeros(batch, dtype=torch.int64),
        below_shape_class=torch.zeros(batch, dtype=torch.int64),
        screen_uv=torch.zeros(batch, 2),
        screen_visible=torch.zeros(batch),
        present_pairs=streams.present_pairs(
            torch.as_tensor(labels["object_shape"]), torch.as_tensor(labels["object_colour"])
        ),
        pair_position=streams.pair_positions(
            torch.as_tensor(labels["object_shape"]),
            torch.as_tensor(labels["object_colour"]),
            torch.as_tensor(labels["object_position"]),
        ),
    )


def test_enumerate_loss_is_invariant_to_ground_truth_order() -> None:
    rng = np.random.default_rng(7)
    out, labels = random_frame(rng, batch=6, m=6)
    base = streams.enumerate_loss(out, frame_labels_from(labels))
    assert torch.isfinite(base).all()
    for _ in range(5):
        permuted = {k: v.copy() for k, v in labels.items()}
        for b in range(6):
            perm = rng.permutation(6)  # moves padding slots around too
            for key in ("object_shape", "object_colour", "object_position"):
                permuted[key][b] = labels[key][b][perm]
        got = streams.enumerate_loss(out, frame_labels_from(permuted))
        torch.testing.assert_close(got, base)


def test_enumerate_matching_minimises_total_distance() -> None:
    scipy_optimize = need_module("scipy.optimize")
    rng = np.random.default_rng(11)
    out, labels = random_frame(rng, batch=8, m=6)
    lab = frame_labels_from(labels)
    env, slot, obj = streams.match_objects(out.enum_position, lab.object_position, lab.object_shape >= 0)
    for b in range(8):
        g = int(labels["count"][b])
        pred = out.enum_position[b, :g].numpy()
        true = labels["object_position"][b, :g]
        cost = np.linalg.norm(pred[:, None] - true[None], axis=2)
        rows, cols = scipy_optimize.linear_sum_assignment(cost)
        mine = env == b
        assert sorted(slot[mine]) == list(range(g))
        assert cost[slot[mine], obj[mine]].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-6)


def test_enumerate_loss_is_low_for_a_perfect_answer_in_any_slot_order() -> None:
    rng = np.random.default_rng(5)
    out, labels = random_frame(rng, batch=3, m=6)
    big = 30.0
    shape_logits = torch.full_like(out.enum_shape, -big)
    colour_logits = torch.full_like(out.enum_colour, -big)
    position = torch.zeros_like(out.enum_position)
    cont = torch.full_like(out.enum_continue, -big)
    for b in range(3):
        g = int(labels["count"][b])
        perm = rng.permutation(g)
        for k, j in enumerate(perm):
            shape_logits[b, k, labels["object_shape"][b, j]] = big
            colour_logits[b, k, labels["object_colour"][b, j]] = big
            position[b, k] = torch.as_tensor(labels["object_position"][b, j])
            cont[b, k] = big
    perfect = out._replace(
        enum_shape=shape_logits,
        enum_colour=colour_logits,
        enum_position=position,
        enum_continue=cont,
    )
    loss = streams.enumerate_loss(perfect, frame_labels_from(labels))
    assert loss.max().item() < 1e-6
    # The random answer's loss, by hand: its first G slots paired with the G objects at least
    # total distance, the mean over pairs of CE(shape) + CE(colour) + L1(xyz), plus the mean
    # BCE of the continue flags against "slot k < G".
    scipy_optimize = need_module("scipy.optimize")
    ce = torch.nn.functional.cross_entropy
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    got = streams.enumerate_loss(out, frame_labels_from(labels))
    for b in range(3):
        g = int(labels["count"][b])
        true = torch.as_tensor(labels["object_position"][b, :g])
        cost = torch.cdist(out.enum_position[b, :g], true).numpy()
        slots, objects = scipy_optimize.linear_sum_assignment(cost)
        pairs = 0.0
        for k, j in zip(slots, objects, strict=True):
            pairs += ce(out.enum_shape[b, k], torch.tensor(int(labels["object_shape"][b, j]))).item()
            pairs += ce(out.enum_colour[b, k], torch.tensor(int(labels["object_colour"][b, j]))).item()
            pairs += (out.enum_position[b, k] - true[j]).abs().sum().item()
        flags = bce(out.enum_continue[b], (torch.arange(6) < g).float()).item()
        assert got[b].item() == pytest.approx(pairs / g + flags, rel=1e-5), b


def test_evaluation_batchnorm_uses_batch_statistics_and_keeps_running_ones() -> None:
    torch.manual_seed(0)
    model = SceneModel(model_config("small-paper", resolution=(32, 32), cnn_channels=(4, 4, 8, 8, 8)))
    model.eval()
    model.use_batch_statistics()
    before = {k: v.clone() for k, v in model.state_dict().items() if "running" in k}
    frame = FrameInput(torch.rand(4, 4, 32, 32) * 5.0)
    last_bn = model.embed[-1]
    assert isinstance(last_bn, torch.nn.BatchNorm1d)
    seen: dict[str, torch.Tensor] = {}
    hook = last_bn.register_forward_hook(lambda module, args, out: seen.update(x=args[0]))
    with torch.no_grad():
        s = model.step(frame, None)[0].embedding
    hook.remove()
    # The last batchnorm normalises over the batch: per feature, zero mean and unit variance up
    # to its ε. (x − mean) / √(v + ε), v the biased batch variance of its input x, has variance
    # v / (v + ε) (weight 1, bias 0 as initialised); the untrained layers before it leave some
    # features with v near ε. With the running statistics instead (mean 0, variance 1) s would
    # be about x, of variance v.
    v = seen["x"].var(dim=0, unbiased=False)
    torch.testing.assert_close(s.mean(dim=0), torch.zeros(s.shape[1]), atol=1e-4, rtol=0)
    torch.testing.assert_close(s.var(dim=0, unbiased=False), v / (v + last_bn.eps), atol=1e-4, rtol=1e-3)
    assert (v / (v + last_bn.eps) > 0.9).sum() >= s.shape[1] // 4  # not all near ε: unit variance is tested
    for key, value in model.state_dict().items():
        if "running" in key:
            torch.testing.assert_close(value, before[key], rtol=0, atol=0)


# --- training runs -------------------------------------------------------------------


def read_success_csv(path: Path) -> list[list[str]]:
    with path.open() as fh:
        return list(csv.reader(fh))


def test_train_then_eval_smoke(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    run_module(
        ["-m", "circumspect_train.train", "--runs-dir", str(runs), "--run-name", "smoke",
         "--updates", "2", "--checkpoint-every", "1", *TINY_RUN]
    )  # fmt: skip
    run_dir = runs / "smoke"
    assert (run_dir / "checkpoint.pt").is_file()
    assert list(run_dir.glob("events.out.tfevents.*")), "no TensorBoard log"
    summary = json.loads((run_dir / "train_summary.json").read_text())
    assert summary["updates"] == 2
    assert 0.0 < summary["env_time_share"] < 1.0

    out = tmp_path / "eval"
    proc = run_module(
        ["-m", "circumspect_train.evaluate", "--checkpoint", str(run_dir / "checkpoint.pt"),
         "--out", str(out), "--episodes", "2", "--num-envs", "2", "--threads", "1",
         "--no-progress"]
    )  # fmt: skip
    rows = read_success_csv(out / "success.csv")
    assert rows[0] == ["policy", "tau_m", *[f"frame_{i + 1}" for i in range(STEPS)]]
    policies = [row[0] for row in rows[1::4]]
    assert policies == [
        "random",
        "static+1",
        "static+2",
        "static+5",
        "greedy",
        "oracle",
    ]
    assert [row[1] for row in rows[1:5]] == ["0.1", "0.2", "0.3", "inf"]
    values = np.array([[float(v) for v in row[2:]] for row in rows[1:]])
    assert values.shape == (6 * 4, STEPS)
    # A looser tolerance can only accept more: S grows with τ.
    assert (np.diff(values.reshape(6, 4, STEPS), axis=1) >= -1e-9).all()
    results = json.loads((out / "eval.json").read_text())
    assert results["episodes"] == 2
    # The default training keeps a running average of the weights, and evaluation uses it.
    assert results["weights"] == "average" and "weights: their running average, after 2 updates" in proc.stdout
    for k, (policy, res) in enumerate(results["policies"].items()):
        assert policy == policies[k]
        # success.csv is eval.json's S per τ (4 decimals); at τ = 0.1 (--tau) it is the S reported
        expected = np.array([res["success_at"][tau] for tau in ("0.1", "0.2", "0.3", "inf")])
        np.testing.assert_allclose(values[4 * k : 4 * k + 4], expected, rtol=0, atol=5e-5)
        np.testing.assert_allclose(res["success_rate"], expected[0], rtol=0, atol=1e-12)
        # right or wrong in each of 2 episodes (the random policy: of 2 episodes × 3 seeds)
        runs = 2 * (3 if policy == "random" else 1)
        for name in ("count_acc", "exists_acc", "on_top_acc", "below_shape_acc"):
            acc = np.array(res["streams"][name])
            assert acc.shape == (STEPS,)
            np.testing.assert_allclose(acc * runs, np.round(acc * runs), rtol=0, atol=1e-9, err_msg=name)
        # Frame 1 is the same scenes from the same start views under every policy.
        first = results["policies"]["greedy"]
        for tau, values_at in res["success_at"].items():
            assert values_at[0] == pytest.approx(first["success_at"][tau][0], rel=1e-9)
        assert res["delta"][0] == pytest.approx(first["delta"][0], rel=1e-6)
        for name, values_of in res["streams"].items():
            assert values_of[0] == pytest.approx(first["streams"][name][0], rel=1e-6, nan_ok=True), name
        assert np.all(np.array(res["delta"]) > 0)
    hist = np.array(results["policies"]["static+2"]["action_histogram_per_frame"])
    assert hist.shape == (STEPS - 1, 7) and (hist[:, 5] == 2).all() and hist.sum() == 2 * (STEPS - 1)
    assert (out / "success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "delta.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "oracle" in proc.stdout


def test_resume_continues_a_run_with_the_training_settings_it_had(tmp_path: Path) -> None:
    """``--resume`` without the preset-dependent flags continues the run as it trained (here the
    training of earlier defaults: no direction head, all seven streams rewarded), where the
    preset would now choose otherwise; flags given on resume still count."""
    torch.set_num_threads(1)
    former = {"direction_head": False, "reward_streams": streams.STREAMS}
    train(tiny_args(tmp_path, run_name="former", updates=1, checkpoint_every=1, **former))
    run = train(tiny_args(tmp_path, run_name="former", updates=2, checkpoint_every=1, resume=True))
    payload = checkpoint.load(run / "checkpoint.pt")
    assert payload["state"]["update"] == 2 and not checkpoint.model_config_of(payload).direction_head
    saved = json.loads((run / "args.json").read_text())
    kept = (saved["direction_head"], saved["sweep_frames"], saved["reward_streams"])
    assert kept == (False, 0, list(streams.STREAMS))
    # Flags given on resume count: asked for the head (and so its sweeps), the model no longer
    # fits the checkpoint, and the error says so.
    with pytest.raises(checkpoint.CheckpointError, match="does not fit"):
        train(tiny_args(tmp_path, run_name="former", updates=3, resume=True, direction_head=True))


def test_torchrun_two_processes_gloo(tmp_path: Path) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    runs = tmp_path / "runs"
    run_module(
        ["-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
         "--master-port", str(port), "-m", "circumspect_train.train", "--runs-dir", str(runs),
         "--run-name", "ddp", "--updates", "2", "--device", "cpu", *TINY_RUN]
    )  # fmt: skip
    summary = json.loads((runs / "ddp" / "train_summary.json").read_text())
    assert summary["world_size"] == 2
    assert summary["ranks_in_sync"] is True
    payload = checkpoint.load(runs / "ddp" / "checkpoint.pt")
    assert payload["state"]["episodes"] == 2 * 2 * 2
    assert len(payload["state"]["rng"]) == 2
    # The small preset's training: the direction head and its sweep twins, in sync on both ranks.
    assert payload["state"]["args"]["direction_head"] and payload["state"]["args"]["sweep_frames"] == STEPS - 1


def test_resume_continues_the_same_run(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    straight = train(tiny_args(tmp_path, run_name="straight", updates=4, checkpoint_every=2))
    train(tiny_args(tmp_path, run_name="resumed", updates=2, checkpoint_every=2))
    resumed = train(tiny_args(tmp_path, run_name="resumed", updates=4, checkpoint_every=2, resume=True))
    a = checkpoint.load(straight / "checkpoint.pt")
    b = checkpoint.load(resumed / "checkpoint.pt")
    assert a["state"]["update"] == b["state"]["update"] == 4
    assert b["state"]["epsilon"] == pytest.approx(0.9999**4)
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=0, atol=1e-6, msg=key)
    opt_a, opt_b = a["optimizer"]["state"], b["optimizer"]["state"]
    assert opt_a.keys() == opt_b.keys()
    # The small preset trains the direction head, whose own group (the last) takes its replay's steps too.
    direction = set(a["optimizer"]["param_groups"][-1]["params"])
    assert a["state"]["args"]["direction_head"] and direction
    for index, state in opt_a.items():
        want = 4.0 * (1 + Args().direction_replay_steps) if index in direction else 4.0
        assert float(state["step"]) == float(opt_b[index]["step"]) == want
        torch.testing.assert_close(opt_b[index]["exp_avg"], state["exp_avg"], rtol=0, atol=1e-6)
        torch.testing.assert_close(opt_b[index]["exp_avg_sq"], state["exp_avg_sq"], rtol=0, atol=1e-8)
    # The resumed run appended its TensorBoard log; a fresh run under the same name replaces
    # the run: one log, its own metrics only.
    assert len(list(resumed.glob("events.out.tfevents.*"))) == 2
    again = train(tiny_args(tmp_path, run_name="resumed", updates=1))
    assert len(list(again.glob("events.out.tfevents.*"))) == 1
    assert [json.loads(line)["update"] for line in (again / "metrics.jsonl").read_text().splitlines()] == [1]


def test_the_drivers_keep_what_is_done_continue_what_was_killed_and_retrain_other_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """circumspect-demo and circumspect-experiment train through train_or_continue, and the
    experiment evaluates through evaluate_once: run again after a kill, they keep what is done
    and continue what was cut short, bit for bit, and train again what other settings or code
    left."""
    import circumspect_train.train as train_module
    from circumspect_train.evaluate import EvalArgs
    from circumspect_train.experiment import EVALUATED, evaluate_once

    torch.set_num_threads(1)
    straight_dir = train(tiny_args(tmp_path, run_name="straight", updates=4, checkpoint_every=2))
    straight = checkpoint.load(straight_dir / "checkpoint.pt")
    args = tiny_args(tmp_path, run_name="driven", updates=4, checkpoint_every=2)
    save = train_module._save_checkpoint

    def save_then_die(*a: object, **kw: object) -> None:  # killed right after the checkpoint at update 2
        save(*a, **kw)  # type: ignore[arg-type]
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train_module.train_or_continue(args)
    monkeypatch.setattr(train_module, "_save_checkpoint", save)
    path = Path(args.runs_dir) / "driven" / "checkpoint.pt"
    assert checkpoint.load(path)["state"]["update"] == 2
    capfd.readouterr()

    run_dir, how = train_module.train_or_continue(dataclasses.replace(args, progress=True))  # progress: not a setting
    assert how == "continued" and "at update 2 of 4" in capfd.readouterr().err
    resumed = checkpoint.load(path)
    assert resumed["state"]["update"] == 4 and resumed["state"]["code"] == checkpoint.code_fingerprint()
    for key, value in straight["model"].items():
        torch.testing.assert_close(resumed["model"][key], value, rtol=0, atol=1e-6, msg=key)

    before = path.read_bytes()
    assert train_module.train_or_continue(args) == (run_dir, "kept")
    assert path.read_bytes() == before
    capfd.readouterr()

    # The experiment's evaluations: kept while checkpoint and arguments are the same.
    out = tmp_path / "eval"
    eval_args = EvalArgs(checkpoint=str(path), out=str(out), policies=("static+1",), episodes=2, num_envs=2,
                         replicates=10, threads=1, progress=False)  # fmt: skip
    assert evaluate_once(eval_args)
    episodes = (out / "episodes.csv").read_bytes()
    assert json.loads((out / EVALUATED).read_text())["checkpoint_sha256"]
    assert not evaluate_once(dataclasses.replace(eval_args, progress=True))
    assert (out / "episodes.csv").read_bytes() == episodes
    assert evaluate_once(dataclasses.replace(eval_args, episodes=4))  # other arguments: evaluated again
    assert len((out / "episodes.csv").read_text().splitlines()) == 1 + 4 * STEPS
    assert evaluate_once(dataclasses.replace(eval_args, episodes=4), fresh=True)

    # A run of other settings or other code is trained again, not continued or kept.
    assert train_module.train_or_continue(dataclasses.replace(args, lr=0.5)) == (run_dir, "trained")
    assert re.search(r"other settings \(lr: 0\.\d+ there, 0\.5 now\): training again", capfd.readouterr().err)
    assert checkpoint.load(path)["state"]["args"]["lr"] == 0.5
    assert evaluate_once(dataclasses.replace(eval_args, episodes=4))  # a new checkpoint: evaluated again
    monkeypatch.setattr(checkpoint, "code_fingerprint", lambda: "edited")
    assert train_module.train_or_continue(dataclasses.replace(args, lr=0.5)) == (run_dir, "trained")
    assert "the code (circumspect or circumspect_train changed since)" in capfd.readouterr().err
    monkeypatch.undo()
    assert train_module.train_or_continue(args, fresh=True) == (run_dir, "trained")
    assert checkpoint.load(path)["state"]["args"]["lr"] == args.lr


def test_the_weight_average_follows_the_trained_weights_and_changes_nothing_else(tmp_path: Path) -> None:
    from circumspect_train.evaluate import load_trained

    torch.set_num_threads(1)
    plain = checkpoint.load(train(tiny_args(tmp_path, run_name="plain", updates=3, ema_decay=0.0)) / "checkpoint.pt")
    two_dir = train(tiny_args(tmp_path, run_name="two", updates=2, ema_decay=0.9))
    two = checkpoint.load(two_dir / "checkpoint.pt")
    three_path = train(tiny_args(tmp_path, run_name="three", updates=3, ema_decay=0.9)) / "checkpoint.pt"
    three = checkpoint.load(three_path)
    assert not checkpoint.has_average(plain) and three["average"]["steps"] == 3
    # Training acts and learns with its own weights: the run is the same with or without the average.
    for key, value in plain["model"].items():
        assert torch.equal(three["model"][key], value), key
    # Third update: w̄3 = d·w̄2 + (1 − d)·w3 with d = min(0.9, (1 + 2) / (10 + 2)) = 0.25.
    moved = 0
    for key, live in three["model"].items():
        averaged = three["average"]["model"][key]
        if live.is_floating_point():
            expected = 0.25 * two["average"]["model"][key] + 0.75 * live
            torch.testing.assert_close(averaged, expected, rtol=0, atol=1e-6, msg=key)
            moved += int(not torch.equal(averaged, live))
        else:
            assert torch.equal(averaged, live), key
    assert moved > 10
    # A resumed run continues the average bit for bit; one without an average cannot start one.
    resumed_dir = train(tiny_args(tmp_path, run_name="two", updates=3, ema_decay=0.9, resume=True))
    resumed = checkpoint.load(resumed_dir / "checkpoint.pt")
    for key, value in three["average"]["model"].items():
        assert torch.equal(resumed["average"]["model"][key], value), key
    with pytest.raises(checkpoint.CheckpointError, match="no weight average"):
        train(tiny_args(tmp_path, run_name="plain", updates=4, ema_decay=0.9, resume=True))
    # Evaluation loads the average, or with last_weights the last update's weights.
    for last, wanted in ((False, three["average"]["model"]), (True, three["model"])):
        model, _ = load_trained(three_path, torch.device("cpu"), last_weights=last)
        for key, value in model.state_dict().items():
            assert torch.equal(value, wanted[key]), key
    with pytest.raises(ValueError, match="ema_decay"):
        train(tiny_args(tmp_path, run_name="bad", updates=1, ema_decay=1.0))


def straight_and_resumed_replays(tmp_path: Path, flags: dict[str, object], key: str) -> tuple[dict, list]:
    """Train 4 updates straight and 2 + 2 resumed with ``flags``; assert the two end bit for bit
    alike, weights and the replay buffer ``key``; return the straight checkpoint and its buffer."""
    straight = train(tiny_args(tmp_path, run_name="straight", updates=4, **flags))
    train(tiny_args(tmp_path, run_name="resumed", updates=2, **flags))
    resumed = train(tiny_args(tmp_path, run_name="resumed", updates=4, resume=True, **flags))
    a, b = checkpoint.load(straight / "checkpoint.pt"), checkpoint.load(resumed / "checkpoint.pt")
    for name, value in a["model"].items():
        assert torch.equal(b["model"][name], value), name
    kept = a["state"][key][0]
    for (inputs_a, targets_a), (inputs_b, targets_b) in zip(kept, b["state"][key][0], strict=True):
        assert torch.equal(targets_a, targets_b)
        assert all(torch.equal(x, y) for x, y in zip(inputs_a, inputs_b, strict=True))
    return a, kept


def test_the_q_replay_steps_the_q_head_alone_and_resumes_bit_for_bit(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    replay = {"q_replay_updates": 2, "q_replay_steps": 3, "q_replay_batch": 2, "checkpoint_every": 2,
              "direction_head": False}  # fmt: skip
    a, kept = straight_and_resumed_replays(tmp_path, replay, "q_replay")
    # The buffer holds the last 2 updates' peeked states: 2 frames x 2 envs each.
    assert len(kept) == 2 and [len(targets) for _, targets in kept] == [4, 4]
    # Only the Q head took the extra steps: 1 + 3 per update for it, 1 for the rest.
    optimizer = a["optimizer"]
    q_group = optimizer["param_groups"][1]  # parameter_groups: the rest, the Q head, the readout
    steps = {i: float(state["step"]) for i, state in optimizer["state"].items()}
    assert len(q_group["params"]) == len(list(SceneModel(checkpoint.model_config_of(a)).q_head.parameters()))
    assert {steps[i] for i in q_group["params"]} == {16.0}
    assert {steps[i] for i in steps if i not in q_group["params"]} == {4.0}
    # Without the replay the same run is a different one.
    plain = checkpoint.load(
        train(tiny_args(tmp_path, run_name="plain", updates=4, checkpoint_every=2)) / "checkpoint.pt"
    )
    assert not torch.equal(plain["model"]["q_head.value.0.weight"], a["model"]["q_head.value.0.weight"])


def test_the_direction_head_replays_its_sweep_targets_alone_and_resumes_bit_for_bit(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    head = {
        "direction_head": True, "sweep_frames": 2, "direction_replay_updates": 2, "direction_replay_steps": 3,
        "direction_replay_batch": 2, "checkpoint_every": 2,
    }  # fmt: skip
    a, kept = straight_and_resumed_replays(tmp_path, head, "direction_replay")
    config = checkpoint.model_config_of(a)
    assert config.direction_head and config.direction_moves == (6, 0)  # +5 and -5 of the default moves
    # The buffer holds the last 2 updates' first frames: 2 envs each, targets the sweeps' δ difference.
    assert [len(targets) for _, targets in kept] == [2, 2]
    # Its own Adam group (the last), 1 + 3 steps per update; the rest took 1 per update.
    optimizer = a["optimizer"]
    group = optimizer["param_groups"][-1]
    assert group["lr"] == Args().direction_lr
    assert len(group["params"]) == len(list(SceneModel(config).direction.parameters()))  # type: ignore[union-attr]
    steps = {i: float(state["step"]) for i, state in optimizer["state"].items()}
    assert {steps[i] for i in group["params"]} == {16.0}
    assert {steps[i] for i in steps if i not in group["params"]} == {4.0}
    # Evaluation loads the head with the checkpoint.
    from circumspect_train.evaluate import load_trained

    model, _ = load_trained(tmp_path / "runs" / "straight" / "checkpoint.pt", torch.device("cpu"))
    assert model.direction is not None
    with pytest.raises(ValueError, match="sweep_frames"):
        train(tiny_args(tmp_path, run_name="bad", direction_head=True, sweep_frames=0))
    # With sweeps on every other update only, the head learns from updates 0 and 2 alone.
    sparse = train(tiny_args(tmp_path, run_name="sparse", updates=4, sweep_every=2, **head))
    sparse_state = checkpoint.load(sparse / "checkpoint.pt")
    kept = sparse_state["state"]["direction_replay"][0]
    assert [len(targets) for _, targets in kept] == [2, 2]
    first_update = checkpoint.load(train(tiny_args(tmp_path, run_name="one", updates=1, **head)) / "checkpoint.pt")
    assert torch.equal(kept[0][1], first_update["state"]["direction_replay"][0][0][1])  # update 0's targets
    group = sparse_state["optimizer"]["param_groups"][-1]["params"]
    assert {float(sparse_state["optimizer"]["state"][i]["step"]) for i in group} == {2.0 * (1 + 3)}
    with pytest.raises(ValueError, match="sweep_every"):
        train(tiny_args(tmp_path, run_name="bad", sweep_every=0))


def test_the_q_replay_keeps_the_last_updates_and_samples_their_rows() -> None:
    config = model_config("small", embedding=4, head_hidden=4)
    head = SceneModel(config).q_head
    n_actions, views = config.n_actions, config.n_views * max(1, config.n_rings)

    def states(rows: int, first: float) -> tuple[QInputs, torch.Tensor]:
        s = torch.arange(first, first + rows)[:, None].repeat(1, 4)
        inputs = QInputs(
            s, torch.zeros(rows, NUM_PAIRS, 6), torch.zeros(rows, NUM_PAIRS, 3), torch.zeros(rows, views),
            torch.zeros(rows, n_actions, views), torch.eye(3).repeat(rows, n_actions, 1, 1),
            torch.zeros(rows, n_actions, 3), torch.zeros(rows), torch.zeros(rows, n_actions),
        )  # fmt: skip
        return inputs, s[:, :1].repeat(1, n_actions)

    replay = rl.QReplay(2)
    for first in (0.0, 10.0, 20.0):
        replay.add(*states(3, first))
    assert len(replay) == 6  # the update of rows 0..2 is gone
    inputs, targets = replay.sample(4, torch.Generator().manual_seed(0), torch.device("cpu"))
    rows = inputs.s[:, 0]
    assert len(set(rows.tolist())) == 4 and set(rows.tolist()) <= {10.0, 11.0, 12.0, 20.0, 21.0, 22.0}
    assert torch.equal(targets[:, 0], rows)  # each state keeps its own targets
    assert head.score(inputs).shape == (4, n_actions)
    everything, _ = replay.sample(100, torch.Generator().manual_seed(0), torch.device("cpu"))
    assert sorted(everything.s[:, 0].tolist()) == [10.0, 11.0, 12.0, 20.0, 21.0, 22.0]
    with pytest.raises(ValueError, match="2 states but 3 target rows"):
        replay.add(states(2, 0.0)[0], torch.zeros(3, n_actions))


def test_env_groups_overlap_gives_the_same_run_every_time(tmp_path: Path) -> None:
    # Two groups of two envs take turns, the idle group's env stepping in a thread: what
    # the run learns must not depend on how the threads interleave.
    torch.set_num_threads(1)
    runs = [train(tiny_args(tmp_path, run_name=f"g{i}", num_envs=4, env_groups=2, updates=3)) for i in range(2)]
    summary = json.loads((runs[0] / "train_summary.json").read_text())
    assert summary["env_groups"] == 2
    assert 0.0 <= summary["env_time_share"] <= summary["env_busy_share"] + 0.01 < 1.01
    a, b = (checkpoint.load(r / "checkpoint.pt")["model"] for r in runs)
    for key, value in a.items():
        torch.testing.assert_close(b[key], value, rtol=0, atol=0, msg=key)
    # Every logged metric but the declared timing ones is the same in both runs: the kill
    # test (scripts/kill_resume.py) relies on that list to compare runs bit for bit.
    rows = [[json.loads(line) for line in (r / "metrics.jsonl").read_text().splitlines()] for r in runs]
    assert len(rows[0]) == len(rows[1]) == 3
    for row_a, row_b in zip(*rows, strict=True):
        assert TIMING_METRICS <= row_a.keys()
        assert {k: v for k, v in row_a.items() if k not in TIMING_METRICS} == {
            k: v for k, v in row_b.items() if k not in TIMING_METRICS
        }
    one = checkpoint.load(train(tiny_args(tmp_path, run_name="one", num_envs=4, updates=3)) / "checkpoint.pt")
    assert any(not torch.equal(one["model"][k], v) for k, v in a.items())  # other scenes, other BN batches
    for groups, envs in ((3, 4), (2, 2), (0, 4)):
        with pytest.raises(ValueError, match="env_groups"):
            train(tiny_args(tmp_path, run_name="bad", num_envs=envs, env_groups=groups))


def test_a_failed_checkpoint_write_says_so_and_keeps_the_previous_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # On a full disk torch.save raises RuntimeError ("unexpected pos ...", seen on a tmpfs);
    # the run must end with an OSError that says what happened, not leave a partial file.
    torch.set_num_threads(1)
    run_dir = train(tiny_args(tmp_path, run_name="full", updates=1, checkpoint_every=1))
    path = run_dir / "checkpoint.pt"
    before = path.read_bytes()

    def short_write(payload: object, f: Path) -> None:
        Path(f).write_bytes(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:671] . unexpected pos 216448 vs 216340")

    monkeypatch.setattr(checkpoint.torch, "save", short_write)
    with pytest.raises(OSError, match=r"cannot write the checkpoint .*previous checkpoint .* is kept.*--resume"):
        train(tiny_args(tmp_path, run_name="full", updates=2, checkpoint_every=1, resume=True))
    assert path.read_bytes() == before
    assert not path.with_name("checkpoint.pt.tmp").exists()


def test_mismatched_checkpoint_raises_checkpoint_error(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    run_dir = train(tiny_args(tmp_path, run_name="mismatch", updates=1, checkpoint_every=1))
    path = run_dir / "checkpoint.pt"
    payload = checkpoint.load(path)
    wider = SceneModel(
        model_config(
            "small", resolution=(32, 32), cnn_channels=(4, 4, 8, 8, 8), lstm_hidden=32,
            fc_width=16, embedding=16, head_hidden=16, decoder_hidden=16,
        )
    )  # fmt: skip
    with pytest.raises(checkpoint.CheckpointError, match=r"lstm\.weight_ih"):
        checkpoint.load_model_state(wider, payload, path)
    with pytest.raises(checkpoint.CheckpointError, match="does not fit"):
        train(tiny_args(tmp_path, run_name="mismatch", updates=2, lstm_hidden=32, resume=True))
    bogus = tmp_path / "bogus.pt"
    bogus.write_bytes(b"not a checkpoint")
    with pytest.raises(checkpoint.CheckpointError, match="cannot read"):
        checkpoint.load(bogus)
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint"):
        checkpoint.load(tmp_path / "missing.pt")


def test_demo_quick(tmp_path: Path) -> None:
    out = tmp_path / "results"
    argv = ["-m", "circumspect_train.demo", "--quick", "--out", str(out), "--runs-dir",
            str(tmp_path / "runs"), "--no-progress", "--threads", "1", "--resolution", "32"]  # fmt: skip
    proc = run_module(argv)
    for setup in ("plain", "occluder"):
        rows = read_success_csv(out / setup / "success.csv")
        assert len(rows) == 1 + 6 * 4
        assert (out / setup / "success.png").is_file()
        assert (out / setup / "delta.png").is_file()
        episodes = read_success_csv(out / setup / "episodes.csv")
        assert len(episodes) == 1 + 6 * 4 * 4  # policies × episodes × frames
    summary = read_success_csv(out / "summary.csv")
    assert len(summary) == 1 + 2 * 6 * 2
    assert "demo finished" in proc.stdout and proc.stdout.count("trained 3 updates in") == 2
    # Run again, one setup after the other in this process (the first run had a process per
    # setup): it keeps both finished training runs and evaluates them again, to the same numbers.
    again = run_module([*argv, "--jobs", "1"])
    assert again.stdout.count("kept the finished run of 3 updates of the same settings and code") == 2
    assert {s["train_run"] for s in json.loads((out / "summary.json").read_text())["setups"].values()} == {"kept"}
    assert read_success_csv(out / "summary.csv") == summary


def test_experiment_runs_its_seeds_side_by_side_to_the_numbers_of_one_after_the_other(tmp_path: Path) -> None:
    out = tmp_path / "experiment"
    argv = ["-m", "circumspect_train.experiment", "--setups", "plain", "--seeds", "1", "2", "--updates", "2",
            "--episodes", "8", "--num-envs", "2", "--steps", "3", "--resolution", "32", "--replicates", "50",
            "--out", str(out), "--runs-dir", str(tmp_path / "runs"), "--no-progress"]  # fmt: skip
    run_module(argv)  # --jobs 2, the default: both seeds at once
    result = json.loads((out / "experiment.json").read_text())
    assert result["episodes_per_seed"] == 4
    plain = result["setups"]["plain"]
    assert plain["seeds"] == 2 and len(plain["train_episodes_per_s"]) == 2
    assert set(plain["policies"]) == {"random", "static+1", "static+2", "static+5", "greedy", "oracle"}
    first = {k: (out / "plain" / f"seed{k}" / "episodes.csv").read_bytes() for k in (1, 2)}
    assert first[1] != first[2]  # each seed its own model and test episodes
    # The same seeds one after the other in this process, from scratch: the same numbers.
    again = tmp_path / "again"
    argv_again = [*argv, "--jobs", "1", "--out", str(again), "--runs-dir", str(tmp_path / "runs-again")]
    run_module(argv_again)
    for k in (1, 2):
        assert (again / "plain" / f"seed{k}" / "episodes.csv").read_bytes() == first[k]
    redone = json.loads((again / "experiment.json").read_text())["setups"]["plain"]
    assert {k: v for k, v in redone.items() if k != "train_episodes_per_s"} == {
        k: v for k, v in plain.items() if k != "train_episodes_per_s"
    }


def test_envs_render_in_the_submitting_thread_unless_the_user_says_otherwise() -> None:
    code = "import os, circumspect_train.envs; print(os.environ['LP_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    env["PYTHONPATH"] = str(TRAIN_SRC)
    unset = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert unset.stdout.strip() == "0"
    kept = subprocess.run(
        [sys.executable, "-c", code], env=env | {"LP_NUM_THREADS": "2"}, capture_output=True, text=True, check=True
    )
    assert kept.stdout.strip() == "2"


def test_envs_render_on_one_lane_unless_the_user_says_otherwise() -> None:
    code = "import os, circumspect_train.envs; print(os.environ['CIRCUMSPECT_RENDER_LANES'])"
    env = {k: v for k, v in os.environ.items() if k != "CIRCUMSPECT_RENDER_LANES"}
    env["PYTHONPATH"] = str(TRAIN_SRC)
    unset = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert unset.stdout.strip() == "1"
    env["CIRCUMSPECT_RENDER_LANES"] = "2"
    kept = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert kept.stdout.strip() == "2"


def test_software_rendering_on_a_cpu_without_avx_differs_only_in_the_last_bits_of_depth(tmp_path: Path) -> None:
    # llvmpipe compiles its shaders for the CPU it runs on. GALLIUM_OVERRIDE_CPU_CAPS=sse4.1
    # hides AVX, AVX2 and FMA, as on an x86-64 CPU from before 2011: the instance masks must be
    # the same, colour within one level and depth within 0.05 mm (float rounding). Frames are
    # bit-identical only among CPUs with the same vector extensions (docs/learning.md,
    # "Same seed, same numbers?").
    code = (
        "import sys, numpy as np, circumspect as cs\n"
        "cfg = cs.SceneConfig(setup='occluder', resolution=(64, 64))\n"
        "r = cs.Renderer(); out = {}\n"
        "for i in range(3):\n"
        "    o = r.render(cs.generate_scene(cfg, seed=7, index=i))\n"
        "    for k in ('rgb', 'depth', 'mask'): out[f'{k}{i}'] = np.asarray(o[k])\n"
        "np.savez(sys.argv[1], **out)\n"
    )
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if " avx " not in flags:
        pytest.skip("this CPU has no AVX to hide")
    if cs.Renderer().adapter_info["driver"] != "llvmpipe":
        pytest.skip("the renderer is not on llvmpipe here")
    env = {k: v for k, v in os.environ.items() if k != "GALLIUM_OVERRIDE_CPU_CAPS"}
    native, older = tmp_path / "native.npz", tmp_path / "sse41.npz"
    subprocess.run([sys.executable, "-c", code, str(native)], env=env, capture_output=True, check=True)
    subprocess.run(
        [sys.executable, "-c", code, str(older)],
        env=env | {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1"},
        capture_output=True,
        check=True,
    )
    with np.load(native) as a, np.load(older) as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            x, y = a[key], b[key]
            assert x.shape == y.shape, key
            if key.startswith("mask"):
                np.testing.assert_array_equal(x, y, err_msg=key)
            elif key.startswith("rgb"):
                assert np.abs(x.astype(np.int16) - y.astype(np.int16)).max() <= 1, key
            else:
                np.testing.assert_allclose(x, y, rtol=0, atol=5e-5, err_msg=key)
        assert any(not np.array_equal(a[k], b[k]) for k in a.files if k.startswith("depth")), (
            "the override changed nothing: GALLIUM_OVERRIDE_CPU_CAPS is not honoured, so this test checks nothing"
        )


def test_software_rendering_is_the_same_bytes_for_any_rasteriser_thread_count() -> None:
    # The training package renders with LP_NUM_THREADS=0; datasets dumped by the CLI use
    # Mesa's default. Both must give the same frames.
    code = (
        "import hashlib, numpy as np, circumspect as cs\n"
        "cfg = cs.SceneConfig(setup='occluder', resolution=(64, 64))\n"
        "r = cs.Renderer(); h = hashlib.sha256()\n"
        "for i in range(3):\n"
        "    out = r.render(cs.generate_scene(cfg, seed=7, index=i))\n"
        "    for k in ('rgb', 'depth', 'mask'): h.update(np.ascontiguousarray(out[k]).tobytes())\n"
        "print(h.hexdigest())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    digests = {
        threads: subprocess.run(
            [sys.executable, "-c", code],
            env=env if threads is None else env | {"LP_NUM_THREADS": threads},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for threads in (None, "0", "1")
    }
    assert len(set(digests.values())) == 1, digests
