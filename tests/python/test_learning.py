"""Tests of the per-pair readout, its geometry, the Q targets, the Q loss and ε-greedy acting,
the evaluation statistics (python/train), each against a hand computation or the simulator's
own labels; and that every stream's loss falls when the model trains on a fixed batch."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

import torch  # noqa: E402

import circumspect as cs  # noqa: E402
from circumspect_train import evaluate, geometry, rl, stats, streams, sweeps  # noqa: E402
from circumspect_train.envs import (  # noqa: E402
    DEFAULT_ACTIONS,
    frame_input,
    largest_moves,
    make_env,
    peek_next_delta,
    peek_sweeps,
    rig_for,
    sweep_actions,
    visit,
)
from circumspect_train.geometry import Motion, Rig  # noqa: E402
from circumspect_train.model import (  # noqa: E402
    NUM_COLOURS,
    NUM_PAIRS,
    FrameInput,
    HeadOutputs,
    ModelConfig,
    ModelState,
    SceneModel,
    StepOutput,
    model_config,
)
from circumspect_train.perception import FramePairs, PairMemory, PairState  # noqa: E402
from circumspect_train.rollout import peek_advantages, run_episode  # noqa: E402
from circumspect_train.train import Args, _check_args, _losses, exists_weight, make_optimizer  # noqa: E402

CPU = torch.device("cpu")


def small_env(setup: str = "occluder", num_envs: int = 4, **config: object) -> cs.BatchEnv:
    scene_config = cs.SceneConfig(setup=setup, resolution=(48, 48), **config)  # type: ignore[arg-type]
    actions = (-5, -2, -1, 0, 1, 2, 5) if not config.get("elevations_deg") else ((1, 0), (0, 1), (-3, -1), (5, 1))
    return cs.BatchEnv(num_envs, config=scene_config, steps=8, actions=actions, seed=3)


def tiny_small_config(env: cs.BatchEnv) -> ModelConfig:
    """The ``small`` preset (per-pair readout, pair memory, dueling Q head) at a tiny width."""
    return model_config(
        "small", resolution=env.config.resolution, n_actions=env.n_actions, cnn_channels=(4, 4, 8, 8, 8),
        lstm_hidden=16, fc_width=16, embedding=16, head_hidden=16, dense_channels=8, dense_hidden=8,
    )  # fmt: skip


# --- geometry ------------------------------------------------------------------------


@pytest.mark.parametrize("rings", [(), (10.0, 35.0)])
def test_motion_moves_every_object_label_into_the_next_frame(rings: tuple[float, ...]) -> None:
    env = small_env(elevations_deg=list(rings))
    rig = Rig(env.config, CPU, env.view_table())
    rng = np.random.default_rng(0)
    obs, labels = env.reset(seed=5)
    for _ in range(env.steps - 1):
        nxt = env.step(rng.integers(env.n_actions, size=env.num_envs))
        motion = rig.motion(torch.as_tensor(labels["view"]), torch.as_tensor(nxt[1]["view"]))
        moved = motion.apply(torch.as_tensor(labels["object_position"]))
        valid = torch.as_tensor(labels["object_shape"]) >= 0
        torch.testing.assert_close(moved[valid], torch.as_tensor(nxt[1]["object_position"])[valid], atol=1e-4, rtol=0)
        obs, labels = nxt


def test_config_poses_are_the_scene_s_and_carry_the_labels_into_the_world() -> None:
    config = cs.SceneConfig(setup="occluder", elevations_deg=[15.0, 40.0])
    scene = cs.generate_scene(config, seed=2, index=1)
    assert np.array_equal(config.camera_poses(), scene.camera_poses())
    assert np.array_equal(config.intrinsics(), scene.intrinsics())
    world_from_base = np.asarray(config.camera_base_poses(), dtype=np.float64)
    assert world_from_base.shape == (config.total_views, 4, 4)
    for view in (0, 7, config.n_views + 3):
        eye = np.asarray(config.camera_poses()[view])[:3, 3]
        np.testing.assert_allclose(world_from_base[view][:3, 3], [eye[0], eye[1], 0.0], atol=1e-5)  # ground projection
        for obj, label in zip(scene.objects, scene.view_labels(view), strict=True):
            world = world_from_base[view] @ np.array([*label["position_camera_base"], 1.0])
            np.testing.assert_allclose(world[:3], obj["position_world"], atol=1e-4)


def test_point_map_puts_each_object_s_pixels_around_its_centre() -> None:
    env = small_env(num_envs=8)
    rig = Rig(env.config, CPU)
    obs, labels = env.reset(seed=1)
    points = rig.point_map(torch.as_tensor(obs["depth"]), torch.as_tensor(labels["view"]))
    mask = np.asarray(obs["mask"])
    checked = 0
    for b in range(env.num_envs):
        for j in range(int(labels["count"][b])):
            pixels = mask[b] == j + 1
            if pixels.sum() < 5:
                continue
            surface = points[b][:, torch.as_tensor(pixels)].T.numpy()
            centre = np.asarray(labels["object_position"][b, j])
            # Surface points of a 0.16 m object lie within its bounding sphere around the centre.
            assert np.linalg.norm(surface - centre, axis=1).max() < 0.16, (b, j)
            checked += 1
    assert checked >= 8
    assert (points[torch.as_tensor(mask == 0)[:, None].expand(-1, 3, -1, -1)] == 0).all()  # no hit, no point


def _segment_hits_box(start: np.ndarray, end: np.ndarray, centre: np.ndarray, half: np.ndarray) -> bool:
    """Slab test: does the segment start→end pass through the axis-aligned box?"""
    d = end - start
    low, high = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if abs(start[k] - centre[k]) > half[k]:
                return False
            continue
        t0, t1 = sorted(((centre[k] - half[k] - start[k]) / d[k], (centre[k] + half[k] - start[k]) / d[k]))
        low, high = max(low, t0), min(high, t1)
    return low <= high


def test_coverage_marks_what_a_view_shows_and_counts_what_another_would_reveal() -> None:
    config = cs.SceneConfig(setup="occluder", resolution=(64, 64))
    scene = cs.generate_scene(config, seed=0, index=0)
    rig = Rig(config, CPU)
    depth = torch.as_tensor(cs.Renderer().render(scene, views=[0])["depth"]).float()
    seen, height = rig.seen_cells(depth, torch.tensor([0]))
    visited = geometry.Visits(torch.zeros(1, rig.n_views), seen, height)
    grid, reach = geometry.COVERAGE_GRID, rig.coverage_reach_m
    size = 2 * reach / grid
    box = scene.occluder
    centre, half = np.array(box["position_world"]), np.array(box["half_extents_m"])
    eye = np.asarray(config.camera_poses())[0, :3, 3]
    hidden, open_cells = [], []
    for i in range(grid):
        for j in range(grid):
            x, y = (i + 0.5) * size - reach, (j + 0.5) * size - reach
            if x * x + y * y > reach * reach or (abs(x - centre[0]) <= half[0] and abs(y - centre[1]) <= half[1]):
                continue
            # The whole cell lies in the box's shadow when the sight line to its centre passes
            # through the box shrunk by a cell on every side.
            if _segment_hits_box(eye, np.array([x, y, 0.0]), centre, half - size):
                hidden.append(i * grid + j)
            elif not any(
                _segment_hits_box(eye, np.array([x, y, 0.0]), np.array(o["position_world"]), np.full(3, 0.2))
                for o in scene.objects
            ) and not _segment_hits_box(eye, np.array([x, y, 0.0]), centre, half + size):
                open_cells.append(i * grid + j)
    assert len(hidden) >= 10 and len(open_cells) >= 100
    assert seen[0, hidden].sum() == 0  # nothing behind the occluder was seen
    assert seen[0, open_cells].mean() > 0.97  # the open ground was
    top = rig.area_cells.view(grid, grid)
    i0 = int((centre[0] + reach) / size)
    assert top[i0, i0] == 1 and 0.45 <= height[0].view(grid, grid)[i0, i0] <= 0.5 + 1e-3  # the box's top
    # The view across the ring sees behind the box; the next one along barely more than view 0.
    opposite, beside = rig.revealed(visited, torch.tensor([[config.n_views // 2, 1]]))[0]
    assert opposite > 3 * beside and opposite * rig.area_cells.sum() >= 0.5 * len(hidden)
    assert torch.equal(rig.revealed(visited, torch.tensor([[0]])), rig.revealed(visited, torch.tensor([[0]])))


def test_view_table_and_lookahead_agree_with_the_env() -> None:
    env = small_env()
    table = env.view_table()
    assert table.shape == (env.config.total_views, env.n_actions)
    rig = Rig(env.config, CPU, table)
    obs, labels = env.reset(seed=2)
    views = torch.as_tensor(labels["view"])
    visited = visit(None, labels, rig)
    for a in range(env.n_actions):
        _, peeked = env.peek(np.full(env.num_envs, a))
        assert np.array_equal(table[np.asarray(labels["view"]), a], peeked["view"])
    obs, labels = env.step(np.full(env.num_envs, env.actions.index(5)))
    visited = visit(visited, labels, rig)
    now = torch.as_tensor(labels["view"])
    ahead = rig.lookahead(visited, now)
    n = env.config.n_views
    for b in range(env.num_envs):
        # relative counts: the current view and the one 5 back were seen once each
        assert ahead.visits[b, 0] == 1 and ahead.visits[b, n - 5] == 1 and ahead.visits[b].sum() == 2
        for a, move in enumerate(env.actions):
            # from the view `move` ahead, the current view sits at offset -move
            assert ahead.next_visits[b, a, (-move) % n] >= 1
        assert views[b] != now[b]
    expected = rig.motion(now[:, None].expand(-1, env.n_actions).flatten(), torch.as_tensor(table)[now].flatten())
    torch.testing.assert_close(ahead.motion.rotation.flatten(0, 1), expected.rotation)
    torch.testing.assert_close(ahead.motion.translation.flatten(0, 1), expected.translation)


# --- per-pair readout ----------------------------------------------------------------


def test_dense_targets_read_the_mask_cell_by_cell() -> None:
    mask = torch.full((1, 8, 8), 255, dtype=torch.uint8)  # ground everywhere
    mask[0, 2, 2] = 1  # cell (0, 0) shows object 0
    mask[0, 6, 2] = 2  # cell (1, 0) shows object 1
    mask[0, 6, 6] = 254  # the occluder: background
    shape = torch.tensor([[3, 1, -1]])
    colour = torch.tensor([[5, 0, -1]])
    position = torch.tensor([[[0.1, 1.5, 0.08], [-0.2, 1.9, 0.3], [0.0, 0.0, 0.0]]])
    t = streams.dense_targets(mask, shape, colour, position)
    assert t["cell_colour"].tolist() == [[[6, 0], [1, 0]]]
    assert t["cell_shape"].tolist() == [[[3, -100], [1, -100]]]
    assert t["cell_object"].tolist() == [[[1.0, 0.0], [1.0, 0.0]]]
    torch.testing.assert_close(t["cell_centre"][0, :, 1, 0], position[0, 1])
    assert (t["cell_centre"][0, :, 0, 1] == 0).all()


def test_pair_memory_moves_and_averages_by_evidence() -> None:
    pairs = NUM_PAIRS
    first = FramePairs(torch.full((1, pairs), 0.5), torch.ones(1, pairs), torch.zeros(1, pairs, 3))
    state = PairMemory.update(None, first, None)
    assert state.frames.tolist() == [1.0]
    # The camera moves: every point shifts by +1 m in x in the new frame.
    motion = Motion(torch.eye(3)[None], torch.tensor([[1.0, 0.0, 0.0]]))
    second = FramePairs(torch.full((1, pairs), 0.25), torch.full((1, pairs), 2.0), torch.full((1, pairs, 3), 3.0))
    state = PairMemory.update(state, second, motion)
    # (0.5 · (1, 0, 0) + 0.25 · (3, 3, 3)) / 0.75
    torch.testing.assert_close(state.position[0, 0], torch.tensor([5 / 3, 1.0, 1.0]))
    assert state.weight[0, 0].item() == pytest.approx(0.75)
    assert state.best[0, 0].item() == pytest.approx(0.5)
    assert state.cells[0, 0].item() == pytest.approx(3.0)
    assert state.frames.tolist() == [2.0]
    with pytest.raises(ValueError, match="motion"):
        PairMemory.update(state, second, None)


Objects = list[list[tuple[int, int, tuple[float, float, float]]]]


def pair_outputs(objects: Objects, extra_logit: float = -8.0) -> HeadOutputs:
    """Head outputs whose per-pair answer is exactly ``objects`` (per env: shape, colour, xyz)."""
    batch = len(objects)
    presence = torch.full((batch, NUM_PAIRS), extra_logit)
    position = torch.zeros(batch, NUM_PAIRS, 3)
    for b, objs in enumerate(objects):
        for shape, colour, xyz in objs:
            presence[b, shape * NUM_COLOURS + colour] = 8.0
            position[b, shape * NUM_COLOURS + colour] = torch.tensor(xyz)
    zeros = torch.zeros(batch)
    return HeadOutputs(
        embedding=torch.zeros(batch, 4), count_logits=torch.zeros(batch, 7), exists=zeros,
        exists_pairs=presence, locate=torch.zeros(batch, 3), on_top=torch.zeros(batch, 49),
        below_shape=torch.zeros(batch, 7), screen_uv=torch.zeros(batch, 2), screen_visible=zeros,
        pair_presence=presence, pair_position=position,
    )  # fmt: skip


def test_both_enumerate_heads_decode_to_what_success_rate_takes() -> None:
    objects = [[(0, 1, (0.1, 1.4, 0.08)), (4, 6, (-0.3, 1.9, 0.08))], [(2, 2, (0.0, 1.6, 0.24))], []]
    truth = [np.array([[s, c, *xyz] for s, c, xyz in objs], dtype=np.float64).reshape(-1, 5) for objs in objects]
    decoded = streams.enumerated_objects(pair_outputs(objects))
    for got, want in zip(decoded, truth, strict=True):
        assert got.shape == want.shape and got.dtype == np.float64
        np.testing.assert_allclose(got[np.lexsort(got.T[::-1])], want[np.lexsort(want.T[::-1])], atol=1e-6)
    assert cs.success_rate_batch(decoded, truth, 0.1).tolist() == [1.0, 1.0, 1.0]
    # The paper's decoder: slots emit while the continue flag is up.
    big, m = 20.0, 3
    shape = torch.full((3, m, 6), -big)
    colour = torch.full((3, m, 8), -big)
    pos = torch.zeros(3, m, 3)
    cont = torch.full((3, m), -big)
    for b, objs in enumerate(objects):
        for k, (sh, co, xyz) in enumerate(objs):
            shape[b, k, sh], colour[b, k, co], cont[b, k] = big, big, big
            pos[b, k] = torch.tensor(xyz)
    decoder = pair_outputs(objects)._replace(
        pair_presence=None, pair_position=None, enum_shape=shape, enum_colour=colour, enum_position=pos,
        enum_continue=cont,
    )  # fmt: skip
    decoded = streams.enumerated_objects(decoder)
    assert [d.shape for d in decoded] == [(2, 5), (1, 5), (0, 5)]
    assert cs.success_rate_batch(decoded, truth, 0.1).tolist() == [1.0, 1.0, 1.0]


def test_pair_decoding_keeps_one_shape_per_object_of_a_colour() -> None:
    out = pair_outputs([[(0, 3, (0.0, 1.5, 0.1)), (2, 3, (0.05, 1.5, 0.1)), (4, 3, (0.5, 1.5, 0.1))]])
    out.pair_presence[0, 0 * NUM_COLOURS + 3] = 9.0  # the more probable shape of the object at x = 0
    decoded = streams.enumerated_objects(out)[0]
    assert sorted(decoded[:, 0].tolist()) == [0.0, 4.0]  # (2, 3) is within NMS_RADIUS_M of (0, 3): dropped


def test_pairs_enumerate_loss_is_summed_bce_plus_summed_l1() -> None:
    out = pair_outputs([[(1, 2, (0.0, 1.0, 0.0))]], extra_logit=0.0)
    shape = torch.tensor([[1, 5, -1]])
    colour = torch.tensor([[2, 0, -1]])
    position = torch.tensor([[[0.1, 1.0, 0.0], [0.0, 2.0, 0.2], [0.0, 0.0, 0.0]]])
    lab = streams.FrameLabels(
        n_objects=torch.tensor([2]), object_shape=shape, object_colour=colour, object_position=position,
        queries=None, exists_answer=torch.zeros(1), locate_answer=torch.zeros(1, 3),  # type: ignore[arg-type]
        on_top_class=torch.zeros(1, dtype=torch.int64), below_shape_class=torch.zeros(1, dtype=torch.int64),
        screen_uv=torch.zeros(1, 2), screen_visible=torch.zeros(1),
        present_pairs=streams.present_pairs(shape, colour),
        pair_position=streams.pair_positions(shape, colour, position),
    )  # fmt: skip
    got = streams.pairs_enumerate_loss(out, lab).item()
    sp = torch.nn.functional.softplus
    # pair (1, 2): logit 8, present; pair (5, 0): logit 0, present (answered at the origin);
    # 46 pairs at logit 0, absent.
    presence = sp(torch.tensor(-8.0)) + sp(torch.tensor(0.0)) + 46 * sp(torch.tensor(0.0))
    position_l1 = 0.1 + (0.0 + 2.0 + 0.2)
    assert got == pytest.approx(presence.item() + position_l1, rel=1e-5)


# --- Q targets -------------------------------------------------------------------------


def test_advantage_targets_equal_a_hand_computation() -> None:
    deltas = np.array([[10.0, 7.0, 6.0, 6.0], [8.0, 7.5, 5.0, 4.0]], dtype=np.float32)
    gamma = 0.5
    returns = torch.as_tensor(rl.q_targets(deltas, gamma))
    # env 0: r = (3, 1, 0): G = (3 + 0.5 + 0, 1 + 0, 0) = (3.5, 1, 0)
    # env 1: r = (0.5, 2.5, 1): G = (0.5 + 1.25 + 0.25, 2.5 + 0.5, 1) = (2, 3, 1)
    torch.testing.assert_close(returns, torch.tensor([[3.5, 1.0, 0.0], [2.0, 3.0, 1.0]]))
    advantage = rl.advantage_targets(returns)
    torch.testing.assert_close(advantage, torch.tensor([[0.75, -1.0, -0.5], [-0.75, 1.0, 0.5]]))
    assert rl.q_loss(torch.zeros(2, 3), advantage).item() == pytest.approx((2 * 0.75**2 + 2 + 2 * 0.25) / 6)


@pytest.mark.parametrize(("bootstrap", "reward_streams"), [(0.0, None), (0.5, None), (0.0, ("enumerate", "exists"))])
def test_peek_targets_are_each_action_s_next_delta_below_the_mean(
    bootstrap: float, reward_streams: tuple[str, ...] | None
) -> None:
    """Each action's target: the mean over actions of the next δ minus its own; with a
    bootstrap γ, the next δ less γ times the best Q of the state the action leads to; with
    reward streams, δ sums those streams' losses alone."""
    torch.manual_seed(0)
    env = small_env(num_envs=3)
    config = tiny_small_config(env)
    model = SceneModel(config).eval()  # running batchnorm statistics: rows do not interact
    rig = rig_for(config, env, CPU)
    obs, labels = env.reset(seed=4)
    visited = visit(None, labels, rig, obs)
    with torch.no_grad():
        _, state = model.step(frame_input(obs, labels, None, rig, config.depth_scale_m, CPU, visited), None)
    views = torch.as_tensor(labels["view"])
    got = peek_advantages(model, env, state, views, visited, rig, CPU, False, bootstrap, reward_streams)
    assert got.shape == (3, env.n_actions)
    manual = []
    with torch.no_grad():
        for a in range(env.n_actions):
            o, lab = env.peek(np.full(3, a))
            frame = frame_input(o, lab, views, rig, config.depth_scale_m, CPU, visit(visited, lab, rig, o))
            out, _ = model.step(frame, state)
            fl = streams.frame_labels(lab, config.resolution, CPU)
            losses = streams.stream_losses(model.heads(out.embedding, fl.queries, out.pairs), fl)
            next_delta = sum(losses[name] for name in (reward_streams or losses))
            manual.append(next_delta - bootstrap * out.q.max(dim=1).values)
    manual_t = torch.stack(manual, dim=1)
    torch.testing.assert_close(got, manual_t.mean(dim=1, keepdim=True) - manual_t, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got.sum(dim=1), torch.zeros(3), atol=1e-4, rtol=0)
    assert isinstance(state, ModelState) and isinstance(state.pairs, PairState)


def test_sweep_peeks_are_each_sweep_s_mean_delta_as_an_env_that_moves_would_give_it() -> None:
    """peek_sweeps: the mean δ over the next K frames of a +5 sweep and of a -5 one, from the
    model's state after frame 1, equal to stepping a real env K times each way."""
    assert sweep_actions(5, 3) == (5, 10, 15, -5, -10, -15)
    with pytest.raises(ValueError, match="at least 1"):
        sweep_actions(5, 0)
    assert largest_moves(DEFAULT_ACTIONS, "test") == (6, 0)
    for lacking in ((-5, -2, 0, 2, 3), ((1, 0), (0, 1), (-3, -1))):
        with pytest.raises(ValueError, match="test: the action set .* lacks"):
            largest_moves(lacking, "test")  # type: ignore[arg-type]
    torch.manual_seed(0)
    env = small_env(num_envs=3)
    config = tiny_small_config(env)
    model = SceneModel(config).eval()  # running batchnorm statistics: rows do not interact
    rig = rig_for(config, env, CPU)
    twin = cs.BatchEnv(3, config=env.config, steps=env.steps, actions=sweep_actions(5, 3), seed=3)
    obs, labels = twin.reset(seed=4)
    visited = visit(None, labels, rig, obs)
    with torch.no_grad():
        _, state = model.step(frame_input(obs, labels, None, rig, config.depth_scale_m, CPU, visited), None)
    views = torch.as_tensor(labels["view"])
    got = peek_sweeps(model, twin, state, views, visited, rig, CPU)
    assert got.shape == (2, 3)
    for row, move in enumerate((5, -5)):
        walker = cs.BatchEnv(3, config=env.config, steps=env.steps, actions=env.actions, seed=3)
        o, lab = walker.reset(seed=4)
        seen, previous, st, total = visit(None, lab, rig, o), views, state, torch.zeros(3)
        with torch.no_grad():
            for _ in range(3):
                o, lab = walker.step(np.full(3, env.actions.index(move)))
                seen = visit(seen, lab, rig, o)
                out, st = model.step(frame_input(o, lab, previous, rig, config.depth_scale_m, CPU, seen), st)
                fl = streams.frame_labels(lab, config.resolution, CPU)
                total += streams.delta(streams.stream_losses(model.heads(out.embedding, fl.queries, out.pairs), fl))
                previous = torch.as_tensor(lab["view"])
        torch.testing.assert_close(got[row], total / 3, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(got[0], got[1])


def test_sweep_targets_at_the_first_frame_enter_the_q_loss() -> None:
    """With sweep twins, run_episode keeps Q of +5 and -5 at the first frame and targets that
    are each sweep's mean δ below the two sweeps' mean; the Q loss adds their squared error."""
    torch.manual_seed(0)
    env = small_env(num_envs=3)
    config = tiny_small_config(env)
    model = SceneModel(config).train()
    net = RecordingNet(model)
    twin = cs.BatchEnv(3, config=env.config, steps=env.steps, actions=sweep_actions(5, 2), seed=3)
    twin.reset(seed=8)
    timer = {"env": 0.0, "env_busy": 0.0, "peek": 0.0}
    rig = rig_for(config, env, CPU)
    episode = run_episode(
        net, model, [env], [env.reset(seed=8)], 0.5, torch.Generator().manual_seed(4), CPU, timer, rig=rig,
        peek_at=frozenset([1]), twins=[twin],
    )  # fmt: skip
    assert episode.sweep_q is not None and episode.sweep_targets is not None
    right, left = env.actions.index(5), env.actions.index(-5)
    assert episode.sweep_q.tolist() == net.q[0][:, [right, left]].tolist()
    assert episode.sweep_targets.shape == (3, 2)
    torch.testing.assert_close(episode.sweep_targets.sum(dim=1), torch.zeros(3), atol=1e-5, rtol=0)
    assert (episode.sweep_targets.abs() > 0).all()
    args = Args(sweep_frames=2)
    with_sweeps = _losses(args, episode, 1.0, CPU).q
    without = _losses(args, episode._replace(sweep_q=None, sweep_targets=None), 1.0, CPU).q
    want = ((episode.sweep_q - episode.sweep_targets) ** 2).mean()
    assert (with_sweeps - without).item() == pytest.approx(want.item(), rel=1e-5)
    for bad, match in (
        ({"sweep_frames": 14}, "sweep_frames must be in"),
        ({"sweep_frames": 2, "q_target": "mc"}, "q_target=peek"),
    ):
        with pytest.raises(ValueError, match=match):
            _check_args(Args(**bad))  # type: ignore[arg-type]


def test_policy_q_sets_the_first_moves_plus_minus_difference_to_the_direction_heads_prediction() -> None:
    env = small_env(num_envs=2)
    right, left = env.actions.index(5), env.actions.index(-5)
    model = SceneModel(replace(tiny_small_config(env), direction_head=True, direction_moves=(right, left)))
    q = torch.arange(14, dtype=torch.float32).view(2, 7)  # row 0: Q(-5) = 0, Q(+5) = 6; row 1: 7 and 13
    out = StepOutput(torch.zeros(2, 16), q, direction=torch.tensor([-10.0, 8.0]))
    acted = model.policy_q(out)
    # The ±5 pair keeps its mean (3 and 10) and takes the prediction as its difference.
    assert acted[:, right].tolist() == [3.0 - 5.0, 10.0 + 4.0]
    assert acted[:, left].tolist() == [3.0 + 5.0, 10.0 - 4.0]
    others = [a for a in range(7) if a not in (right, left)]
    assert torch.equal(acted[:, others], q[:, others])
    assert acted.argmax(dim=1).tolist() == [left, right]  # the Q head alone: +5 and +2
    # Without a prediction (any later frame, or no head) the policies act on the Q head's values.
    assert torch.equal(model.policy_q(out._replace(direction=None)), q)
    with pytest.raises(ValueError, match="direction_moves"):
        SceneModel(replace(tiny_small_config(env), direction_head=True))


def test_the_direction_heads_first_prediction_sets_the_first_direction_hold_decisions() -> None:
    torch.manual_seed(0)
    env = small_env(num_envs=2)
    moves = (env.actions.index(5), env.actions.index(-5))
    config = replace(tiny_small_config(env), direction_head=True, direction_moves=moves, direction_hold=3)
    model = SceneModel(config).eval()
    rig = rig_for(config, env, CPU)
    obs, labels = env.reset(seed=5)
    visited, previous, state, seen = visit(None, labels, rig, obs), None, None, []
    with torch.no_grad():
        for _ in range(5):
            out, state = model.step(frame_input(obs, labels, previous, rig, config.depth_scale_m, CPU, visited), state)
            seen.append(out.direction)
            previous = torch.as_tensor(np.asarray(labels["view"]))
            obs, labels = env.step(model.policy_q(out).argmax(dim=1).numpy())
            visited = visit(visited, labels, rig, obs)
    first = seen[0]
    assert first is not None
    assert all(d is not None and torch.equal(d, first) for d in seen[1:3])
    assert seen[3] is None and seen[4] is None
    # A state repeated for peeking carries the prediction with it, row for row.
    held = ModelState(state.lstm, state.pairs, first, 1).repeat(3)
    assert held.direction is not None and torch.equal(held.direction, first.repeat(3)) and held.held == 1


def test_the_direction_head_acts_at_the_first_frame_and_learns_the_sweep_twins_difference() -> None:
    """With the direction head and sweep twins, run_episode acts on policy_q (the head's ±5
    difference at the first frame only), keeps the head's predictions with the −5 sweep's δ
    minus the +5 sweep's as their targets, and the Q loss adds their squared error."""
    torch.manual_seed(0)
    env = small_env(num_envs=3)
    right, left = env.actions.index(5), env.actions.index(-5)
    model = SceneModel(replace(tiny_small_config(env), direction_head=True, direction_moves=(right, left))).train()
    assert model.direction is not None
    with torch.no_grad():  # a strong preference for whatever the pairs say, so that it decides the first move
        model.direction.per_pair[4].weight.mul_(50.0)
    outputs: list[StepOutput] = []

    class Keep(torch.nn.Module):
        def forward(self, frame: FrameInput, state: ModelState | None) -> tuple[StepOutput, ModelState]:
            out, state = model(frame, state)
            outputs.append(out)
            return out, state

    twin = cs.BatchEnv(3, config=env.config, steps=env.steps, actions=sweep_actions(5, 2), seed=3)
    twin.reset(seed=8)
    recorded = RecordingEnv(env)
    timer = {"env": 0.0, "env_busy": 0.0, "peek": 0.0}
    episode = run_episode(
        Keep(), model, [recorded], [env.reset(seed=8)], 0.0, torch.Generator().manual_seed(4), CPU, timer,
        rig=rig_for(model.config, env, CPU), twins=[twin],
    )  # fmt: skip
    first = outputs[0]
    assert first.direction is not None and all(out.direction is None for out in outputs[1:])
    # The first moves are greedy on the head's difference, later ones on the Q head's values.
    assert recorded.taken[0].tolist() == model.policy_q(first).argmax(dim=1).tolist()
    assert recorded.taken[1].tolist() == outputs[1].q.argmax(dim=1).tolist()
    assert episode.direction is not None and episode.direction_targets is not None
    assert episode.sweep_targets is not None and episode.direction_inputs is not None
    assert torch.equal(episode.direction, first.direction)
    torch.testing.assert_close(
        episode.direction_targets, episode.sweep_targets[:, 0] - episode.sweep_targets[:, 1], atol=1e-5, rtol=0
    )
    assert (
        episode.direction_inputs.pairs.shape == (3, NUM_PAIRS, 4) and not episode.direction_inputs.pairs.requires_grad
    )
    args = Args(sweep_frames=2, direction_head=True)
    with_head = _losses(args, episode, 1.0, CPU).q
    without = _losses(args, episode._replace(direction=None, direction_targets=None), 1.0, CPU).q
    want = ((episode.direction - episode.direction_targets) ** 2).mean()
    assert (with_head - without).item() == pytest.approx(want.item(), rel=1e-5)
    # Its gradient reaches the direction head alone (its inputs are detached).
    with_head.backward()
    assert model.direction.per_pair[0].weight.grad is not None
    assert model.readout.parameters().__next__().grad is None


class RecordingNet(torch.nn.Module):
    """The model as ``run_episode`` calls it to act, keeping every frame's Q [B, A] (with its graph)."""

    def __init__(self, model: SceneModel) -> None:
        super().__init__()
        self.model = model
        self.q: list[torch.Tensor] = []

    def forward(self, frame: FrameInput, state: ModelState | None) -> tuple[StepOutput, ModelState]:
        out, state = self.model(frame, state)
        out.q.retain_grad()
        self.q.append(out.q)
        return out, state


class RecordingEnv:
    """A ``BatchEnv`` that keeps the actions it is stepped with."""

    def __init__(self, env: cs.BatchEnv) -> None:
        self.env = env
        self.taken: list[np.ndarray] = []

    def __getattr__(self, name: str) -> object:
        return getattr(self.env, name)

    def step(self, actions: np.ndarray) -> object:
        self.taken.append(np.array(actions, copy=True))
        return self.env.step(actions)


@pytest.mark.parametrize("target", ["mc", "advantage"])
def test_q_loss_at_the_taken_actions_equals_a_hand_computation(target: str) -> None:
    torch.manual_seed(0)
    steps, batch, gamma = 4, 3, 0.9
    env = cs.BatchEnv(batch, config=cs.SceneConfig(setup="plain", resolution=(32, 32)), steps=steps, seed=3)
    config = tiny_small_config(env)
    model = SceneModel(config).train()
    net, recorded = RecordingNet(model), RecordingEnv(env)
    timer = {"env": 0.0, "env_busy": 0.0, "peek": 0.0}
    episode = run_episode(
        net, model, [recorded], [env.reset(seed=8)], 0.5, torch.Generator().manual_seed(4), CPU, timer,
        rig=rig_for(config, env, CPU),
    )  # fmt: skip
    assert len(net.q) == steps and len(recorded.taken) == steps - 1
    n_actions = env.n_actions
    # What the env was stepped with is what Q is read at: Q_i[b, u_i[b]], one by one.
    taken = [[net.q[i][b, int(recorded.taken[i][b])].item() for i in range(steps - 1)] for b in range(batch)]
    assert episode.q_taken.tolist() == taken
    # ε = 0.5 over 9 draws: some actions are not the argmax, so reading Q there is checked too.
    greedy = [net.q[i].argmax(dim=1).tolist() for i in range(steps - 1)]
    assert any(int(recorded.taken[i][b]) != greedy[i][b] for i in range(steps - 1) for b in range(batch))
    # The targets by hand: r_i = δ_i − δ_{i+1}, G_i = Σ_t γ^t r_{i+t}; less the batch mean.
    deltas = episode.deltas.detach().T.double().tolist()  # [B][T]
    rewards = [[d[i] - d[i + 1] for i in range(steps - 1)] for d in deltas]
    returns = [[sum(gamma**t * r[i + t] for t in range(steps - 1 - i)) for i in range(steps - 1)] for r in rewards]
    if target == "advantage":
        means = [sum(returns[b][i] for b in range(batch)) / batch for i in range(steps - 1)]
        returns = [[returns[b][i] - means[i] for i in range(steps - 1)] for b in range(batch)]
    count = batch * (steps - 1)
    hand = sum((taken[b][i] - returns[b][i]) ** 2 for b in range(batch) for i in range(steps - 1)) / count
    # The training loop's own expression (train.train) for this target.
    g = torch.as_tensor(rl.q_targets(episode.deltas.detach().T.numpy(), gamma))
    loss = rl.q_loss(episode.q_taken, rl.advantage_targets(g) if target == "advantage" else g)
    assert loss.item() == pytest.approx(hand, rel=1e-5)
    # Its gradient reaches Q only at the taken actions: 2 (Q − G) / (B·(T−1)) there, 0 elsewhere.
    loss.backward()
    for i in range(steps - 1):
        want = torch.zeros(batch, n_actions)
        for b in range(batch):
            want[b, int(recorded.taken[i][b])] = 2 * (taken[b][i] - returns[b][i]) / count
        torch.testing.assert_close(net.q[i].grad, want, atol=1e-6, rtol=1e-4)
    assert net.q[steps - 1].grad is None  # no action follows the last frame


@pytest.mark.parametrize("eps", [0.0, 0.25, 1.0])
def test_epsilon_greedy_picks_the_argmax_with_one_minus_eps_plus_eps_over_the_actions(eps: float) -> None:
    draws, n_actions = 20_000, len(DEFAULT_ACTIONS)
    q = torch.randn(draws, n_actions, generator=torch.Generator().manual_seed(1))  # a new argmax per row
    greedy = q.argmax(dim=1)
    picked = rl.epsilon_greedy(q, eps, torch.Generator().manual_seed(2))
    assert picked.shape == (draws,) and picked.dtype == torch.int64

    def within_binomial(hits: int, n: int, p: float) -> None:
        # 5 standard deviations of Binomial(n, p); where p is 0 or 1 the count must be exact.
        sd = math.sqrt(n * p * (1 - p))
        assert abs(hits - n * p) <= 5 * sd, (hits, n, p, sd)

    within_binomial(int((picked == greedy).sum()), draws, 1 - eps + eps / n_actions)
    for a in range(n_actions):  # every other action: ε/|U| of the rows where it is not the argmax
        others = greedy != a
        within_binomial(int((picked[others] == a).sum()), int(others.sum()), eps / n_actions)


# --- learning on a fixed batch -------------------------------------------------------------

FIXED_BATCH_STEPS = 80
"""Adam steps of :func:`fixed_batch_losses`: about 2 s on one CPU thread."""

LOSS_FALLS_BELOW = {
    "enumerate": 0.5,
    "count": 0.4,
    "exists": 0.85,
    "locate": 0.5,
    "on_top": 0.35,
    "below_shape": 0.3,
    "screen": 0.6,
    "dense": 0.8,
}
"""After FIXED_BATCH_STEPS steps each loss is below this fraction of its first value. Measured
fractions, at the test's torch seed 0 and (worst of) seeds 1 to 4: enumerate 0.24 (0.36),
count 0.14 (0.22), exists 0.63 (0.72), locate 0.33 (0.33), on_top 0.17 (0.19), below_shape
0.06 (0.19), screen 0.37 (0.37), dense 0.58 (0.58). exists falls least: half of it is one
question per env, and its pair logits are the pair memory's, which enumerate trains too."""


@pytest.fixture(scope="module")
def fixed_batch_losses() -> dict[str, list[float]]:
    """Each stream's batch-mean loss (and the dense loss) at every step of training the tiny
    ``small`` model, with the training's own optimizer groups and supervised loss, on one fixed
    frame of four occluder scenes."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = cs.BatchEnv(4, config=cs.SceneConfig(setup="occluder", resolution=(32, 32)), steps=2, seed=3)
        obs, labels = env.reset(seed=5)
        torch.manual_seed(0)
        config = tiny_small_config(env)
        model = SceneModel(config).train()
        rig = rig_for(config, env, CPU)
        frame = frame_input(obs, labels, None, rig, config.depth_scale_m, CPU, visit(None, labels, rig))
        lab = streams.frame_labels(labels, config.resolution, CPU, obs["mask"])
        args = Args()
        optimizer = make_optimizer(model, args)
        w_exists = exists_weight(args, config)
        history: dict[str, list[float]] = {}
        for step in range(FIXED_BATCH_STEPS + 1):
            out, _ = model.step(frame, None)
            losses = streams.stream_losses(model.heads(out.embedding, lab.queries, out.pairs), lab)
            losses["dense"] = streams.dense_loss(out.dense, lab)
            for name, value in losses.items():
                history.setdefault(name, []).append(value.mean().item())
            if step == FIXED_BATCH_STEPS:
                break
            dense = losses.pop("dense")
            # train.train's supervised loss: mean δ, exists weighted, plus the dense loss
            supervised = streams.delta(losses).mean() + (w_exists - 1.0) * losses["exists"].mean()
            supervised = supervised + args.dense_weight * dense.mean()
            optimizer.zero_grad(set_to_none=True)
            supervised.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), args.max_grad_norm)
            optimizer.step()
        return history
    finally:
        torch.set_num_threads(threads)


def test_fixed_batch_trains_every_stream_and_the_dense_loss(fixed_batch_losses: dict[str, list[float]]) -> None:
    assert set(fixed_batch_losses) == {*streams.STREAMS, "dense"} == set(LOSS_FALLS_BELOW)


@pytest.mark.parametrize("stream", list(LOSS_FALLS_BELOW))
def test_each_stream_s_loss_falls_on_a_fixed_batch(stream: str, fixed_batch_losses: dict[str, list[float]]) -> None:
    first, last = fixed_batch_losses[stream][0], fixed_batch_losses[stream][-1]
    assert math.isfinite(first) and first > 0
    assert last < LOSS_FALLS_BELOW[stream] * first, (stream, first, last, last / first)


# --- statistics ------------------------------------------------------------------------


def test_cluster_bootstrap_gives_the_known_answer() -> None:
    clusters = np.repeat(np.arange(40), 16)
    a = np.full(640, 0.7)
    got = stats.cluster_bootstrap(a, a - 0.1, clusters)
    assert (got.mean, got.low, got.high) == pytest.approx((0.1, 0.1, 0.1))
    assert got.p_value == 0.0 and got.excludes_zero()
    # Independent normal differences, one per cluster: the interval is mean ± 1.96 SE.
    rng = np.random.default_rng(1)
    diff = rng.normal(0.05, 1.0, size=4000)
    got = stats.cluster_bootstrap(diff, np.zeros(4000), np.arange(4000), replicates=4000)
    se = diff.std(ddof=1) / np.sqrt(4000)
    assert got.mean == pytest.approx(diff.mean())
    assert got.low == pytest.approx(diff.mean() - 1.96 * se, abs=0.3 * se)
    assert got.high == pytest.approx(diff.mean() + 1.96 * se, abs=0.3 * se)
    # Sixteen identical copies per cluster carry one cluster's information, not sixteen.
    copies = stats.cluster_bootstrap(np.repeat(diff[:250], 16), np.zeros(4000), np.repeat(np.arange(250), 16))
    alone = stats.cluster_bootstrap(diff[:250], np.zeros(250), np.arange(250))
    assert copies.high - copies.low == pytest.approx(alone.high - alone.low, rel=0.15)


def test_hierarchical_bootstrap_widens_with_disagreeing_seeds() -> None:
    rng = np.random.default_rng(2)
    clusters = [np.repeat(np.arange(20), 16)] * 3
    same = [rng.normal(0.1, 0.2, size=320) for _ in range(3)]
    shifted = [same[0] - 0.3, same[1], same[2] + 0.3]
    zeros = [np.zeros(320)] * 3
    narrow = stats.hierarchical_bootstrap(same, zeros, clusters, replicates=1000)
    wide = stats.hierarchical_bootstrap(shifted, zeros, clusters, replicates=1000)
    assert narrow.mean == pytest.approx(np.mean([s.mean() for s in same]))
    assert wide.high - wide.low > 2 * (narrow.high - narrow.low)


def test_holm_steps_down() -> None:
    got = stats.holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.2})
    assert got["a"]["p_adjusted"] == pytest.approx(0.04) and got["a"]["rejected"]
    assert got["c"]["p_adjusted"] == pytest.approx(0.09) and not got["c"]["rejected"]
    assert got["b"]["p_adjusted"] == pytest.approx(0.09) and not got["b"]["rejected"]  # monotone
    assert got["d"]["p_adjusted"] == pytest.approx(0.2) and not got["d"]["rejected"]
    assert got["a"]["level"] == pytest.approx(1 - 0.05 / 4)


# --- evaluation outputs ------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The runs directory of a two-update ``circumspect-train`` run ``t`` (plain setup, 32², 3
    frames, a tiny network)."""
    runs = tmp_path_factory.mktemp("tiny") / "runs"
    tiny = ["--cnn-channels", "4", "4", "8", "8", "8", "--lstm-hidden", "16", "--fc-width", "16",
            "--embedding", "16", "--head-hidden", "16", "--decoder-hidden", "16"]  # fmt: skip
    common = ["--resolution", "32", "--num-envs", "2", "--steps", "3", "--threads", "1", "--no-progress"]
    env = {"PYTHONPATH": str(TRAIN_SRC), "OMP_NUM_THREADS": "1"}
    import os

    env = os.environ | env
    subprocess.run(
        [sys.executable, "-m", "circumspect_train.train", "--runs-dir", str(runs), "--run-name", "t", "--updates", "2",
         *common, *tiny], env=env, check=True, capture_output=True, cwd=ROOT,
    )  # fmt: skip
    return runs


def test_a_stream_metric_that_no_episode_defines_at_a_frame_is_nan_there_without_a_warning() -> None:
    """A model that enumerates nothing at some frame leaves the matched metrics undefined
    there for every episode: that frame's mean is NaN, the others the mean of the defined."""
    values = np.array([[0.2, np.nan, np.nan], [0.4, np.nan, 1.0], [np.nan, np.nan, 3.0]])
    means = evaluate._nanmean(values)  # pyproject turns warnings into errors
    assert means[0] == pytest.approx(0.3) and np.isnan(means[1]) and means[2] == pytest.approx(2.0)
    assert all(np.isnan(evaluate._nanmean(np.full((2, 3), np.nan))))


def test_evaluation_writes_paired_raw_results(tmp_path: Path, tiny_run: Path) -> None:
    """episodes.csv holds T rows per policy and episode, each policy's S and δ of its own run on
    the same episodes (the random policy's: the mean of its seeds' runs), which eval.json sums up."""
    runs = tiny_run
    out = tmp_path / "eval"
    evaluate.evaluate(
        evaluate.EvalArgs(checkpoint=str(runs / "t" / "checkpoint.pt"), out=str(out), episodes=4, num_envs=2,
                          random_seeds=3, trajectories=2, threads=1, progress=False, replicates=200,
                          tau=math.inf)
    )  # fmt: skip
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["policy", "episode", "frame", "success", "delta"]
    by_policy: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        by_policy.setdefault(row["policy"], []).append(row)
    assert list(by_policy) == list(evaluate.POLICIES)
    for policy_rows in by_policy.values():
        assert sorted((int(r["episode"]), int(r["frame"])) for r in policy_rows) == [
            (e, f) for e in range(4) for f in (1, 2, 3)
        ]
    # S at τ = ∞ (shape and colour only): after two updates some episodes find an object
    assert any(float(r["success"]) > 0 for r in rows)
    results = json.loads((out / "eval.json").read_text())
    assert set(results["comparisons"]) == set(evaluate.POLICIES) - {"greedy"}
    assert "holm" in results["comparisons"]["static+5"]["success_early"]
    hist = results["policies"]["static+2"]["action_histogram_per_frame"]
    assert hist == [[0, 0, 0, 0, 0, 4, 0]] * 2  # action index 5 is +2, every episode, both moves
    # actions.csv: the move after each frame 1..T-1 of every policy's episodes, which the
    # per-frame histograms count
    with (out / "actions.csv").open() as fh:
        moves = list(csv.DictReader(fh))
    assert list(moves[0]) == ["policy", "episode", "frame", "action", "move"]
    for policy in evaluate.POLICIES:
        mine = [m for m in moves if m["policy"] == policy]
        assert sorted((int(m["episode"]), int(m["frame"])) for m in mine) == [(e, f) for e in range(4) for f in (1, 2)]
        assert all(int(m["move"]) == results["actions"][int(m["action"])] for m in mine)
        if policy != "random":  # its histogram counts all three seeds' moves, its rows the first seed's
            counts = [
                [sum(int(m["frame"]) == f and int(m["action"]) == a for m in mine) for a in range(7)] for f in (1, 2)
            ]
            assert counts == results["policies"][policy]["action_histogram_per_frame"]
    assert {int(m["move"]) for m in moves if m["policy"] == "static+5"} == {5}
    for name in ("success.png", "delta.png", "trajectories.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Every policy's rows are what it scores when run again on the same episodes (the random
    # policy's: the mean of its three seeds), and eval.json's per-frame means are their means.
    model, _ = evaluate.load_trained(runs / "t" / "checkpoint.pt", CPU)  # the weights the eval used
    eval_env = make_env(setup="plain", num_envs=2, steps=3, resolution=32, min_objects=3, max_objects=6, seed=0,
                        split="test")  # fmt: skip
    deltas = []
    for policy in evaluate.POLICIES:
        runs_again = [
            evaluate.evaluate_policy(model, eval_env, policy, 2, 0, math.inf, CPU, False, policy_seed=k)
            for k in range(3 if policy == "random" else 1)
        ]
        for key, summary in (("success", "success_rate"), ("delta", "delta")):
            got = np.array([[float(r[key]) for r in by_policy[policy] if int(r["episode"]) == e] for e in range(4)])
            np.testing.assert_allclose(got, np.mean([r[key] for r in runs_again], axis=0), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(results["policies"][policy][summary], got.mean(axis=0), rtol=1e-5, atol=1e-6)
        if policy == "random":
            deltas = [r["delta"] for r in runs_again]
    assert not np.allclose(deltas[0], deltas[1])  # the seeds did act differently


def test_sweeps_choose_each_episode_s_sweep_by_what_the_other_checkpoints_found_better() -> None:
    """The sweep-direction analysis (sweeps.py) against hand computations."""
    plus = np.array([[0.5, 0.2, 0.4], [0.1, 0.3, 0.4], [0.6, 0.1, 0.2]])
    minus = np.array([[0.4, 0.3, 0.4], [0.2, 0.1, 0.4], [0.6, 0.4, 0.1]])
    diff = plus - minus  # [[.1, -.1, 0], [-.1, .2, 0], [0, -.3, .1]]
    shared = sweeps.shared_preference(plus, minus)
    np.testing.assert_allclose(shared, [diff[1] + diff[2], diff[0] + diff[2], diff[0] + diff[1]])
    np.testing.assert_allclose(shared[0], [-0.1, -0.1, 0.1], atol=1e-12)
    # -5 where the preference is below 0; +5 where it is above or ties
    np.testing.assert_allclose(sweeps.sweep_by(shared[0], plus[0], minus[0]), [0.4, 0.3, 0.4])
    np.testing.assert_allclose(sweeps.sweep_by(np.zeros(3), plus[0], minus[0]), plus[0])
    with pytest.raises(ValueError, match="two checkpoints"):
        sweeps.shared_preference(plus[:1], minus[:1])
    # greedy's first move against a preference: episodes without one (0) do not count
    assert sweeps.agreement(np.array([5, -5, 5, -5]), np.array([1.0, 1.0, 0.0, -2.0])) == pytest.approx(2 / 3)


def test_plus_five_moves_the_camera_toward_the_camera_base_frame_s_positive_x() -> None:
    """What sweep-toward rests on: the +5 move takes the camera to the side of the view where
    the labels' camera-base x is positive (from every view of the ring), so objects with x > 0
    lie on the side that +5 moves towards."""
    env = small_env(setup="plain", num_envs=2)
    _, labels = env.reset(seed=1)
    for b, scene in enumerate(env.scenes()):
        poses = scene.camera_poses()
        view = int(labels["view"][b])
        for obj in range(int(labels["count"][b])):
            world = np.asarray(scene.objects[obj]["position_world"])
            x = float(np.dot(world - poses[view, :3, 3], poses[view, :3, 0]))
            assert x == pytest.approx(float(labels["object_position"][b][obj][0]), abs=1e-4)
        for v in range(len(poses)):
            step = poses[(v + 5) % len(poses), :3, 3] - poses[v, :3, 3]
            assert float(np.dot(step, poses[v, :3, 0])) > 0.5


def test_sweep_analysis_of_two_evaluations_of_one_checkpoint(tmp_path: Path, tiny_run: Path) -> None:
    """With the same checkpoint evaluated twice, the other evaluation's hindsight is this one's,
    so the shared sweep scores exactly the hindsight one; each policy's column is its own run."""
    policies = ("static+5", "static-5", "sweep-toward", "greedy")
    dirs = []
    for name in ("a", "b"):
        evaluate.evaluate(
            evaluate.EvalArgs(checkpoint=str(tiny_run / "t" / "checkpoint.pt"), out=str(tmp_path / name), episodes=4,
                              num_envs=2, policies=policies, trajectories=0, threads=1, progress=False,
                              replicates=100, tau=math.inf)
        )  # fmt: skip
        dirs.append(tmp_path / name)
    rows = sweeps.analyse(dirs)
    success = sweeps.read_success(dirs[0] / "episodes.csv")
    early = {p: evaluate.early_mean(success[p]) for p in policies}
    plus, minus = early["static+5"], early["static-5"]
    for row in rows:
        assert row["static+5"] == pytest.approx(plus.mean())
        assert row["static-5"] == pytest.approx(minus.mean() - plus.mean())
        assert row["shared"] == pytest.approx(row["hindsight"])
        assert row["hindsight"] == pytest.approx(np.maximum(plus, minus).mean() - plus.mean())
        hand = stats.cluster_bootstrap(early["sweep-toward"], plus, np.array([0, 0, 1, 1]))
        assert row["sweep-toward"] == pytest.approx((hand.mean, hand.low, hand.high))
        assert row["sweep-toward"][0] == pytest.approx(early["sweep-toward"].mean() - plus.mean())
        assert "sweep-oracle" not in row
    greedy = sweeps.read_first_moves(dirs[0] / "actions.csv", "greedy")
    toward = sweeps.read_first_moves(dirs[0] / "actions.csv", "sweep-toward")
    assert set(toward.tolist()) <= {5, -5} and len(toward) == 4
    assert rows[0]["agrees sweep-toward"] == pytest.approx(np.mean(np.sign(greedy) == np.sign(toward)))
    table = sweeps.format_rows(rows)
    assert table.splitlines()[0].startswith("| eval | static+5 | static-5 | hindsight | shared | sweep-toward |")
    # --seeds: the evaluations as training seeds; each policy's mean over them against static +5
    by_policy = {r["dir"]: r for r in sweeps.pooled(dirs)}
    assert list(by_policy) == list(policies)
    assert by_policy["static+5"]["S"] == pytest.approx(plus.mean())
    mean, low, high = by_policy["greedy"]["− static+5"]
    assert mean == pytest.approx(early["greedy"].mean() - plus.mean()) and low <= mean <= high
    evaluate.evaluate(
        evaluate.EvalArgs(checkpoint=str(tiny_run / "t" / "checkpoint.pt"), out=str(tmp_path / "c"), episodes=4,
                          num_envs=2, policies=("static+5", "greedy"), trajectories=0, threads=1, progress=False,
                          replicates=100)
    )  # fmt: skip
    with pytest.raises(ValueError, match="lacks the policies static-5"):
        sweeps.analyse([dirs[0], tmp_path / "c"])
    with pytest.raises(ValueError, match="at least two"):
        sweeps.analyse(dirs[:1])


def test_sweep_oracle_keeps_the_first_move_that_the_peeked_delta_prefers_of_plus_and_minus_five() -> None:
    """sweep-oracle: at the first frame, +5 or -5, whichever next frame gives the lower true δ
    (peeked by hand here), then the same move on every frame of the episode."""
    torch.manual_seed(0)
    env = small_env(num_envs=4)
    config = tiny_small_config(env)
    model = SceneModel(config)
    run = evaluate.evaluate_policy(model, env, "sweep-oracle", 1, 7, 0.1, CPU, False)
    taken = run["actions"]
    right, left = env.actions.index(5), env.actions.index(-5)
    assert taken.shape == (4, env.steps - 1)
    assert (taken == taken[:, :1]).all() and set(taken[:, 0].tolist()) <= {right, left}
    # the first move again: the peeked next δ (envs.peek_next_delta, whose targets the peek
    # test checks by hand), from the model as evaluate_policy left it (batch statistics)
    rig = rig_for(config, env, CPU)
    obs, labels = env.reset(seed=7)
    visited = visit(None, labels, rig, obs)
    views = torch.as_tensor(labels["view"])
    with torch.no_grad():
        _, state = model.step(frame_input(obs, labels, None, rig, config.depth_scale_m, CPU, visited), None)
        peeked = peek_next_delta(model, env, state, views, visited, rig, CPU)
    next_delta = [peeked[right], peeked[left]]
    assert not torch.allclose(next_delta[0], next_delta[1])
    np.testing.assert_array_equal(taken[:, 0], np.where((next_delta[0] <= next_delta[1]).numpy(), right, left))
    with pytest.raises(ValueError, match="lacks"):
        lopsided = cs.BatchEnv(2, config=env.config, steps=3, actions=(-5, -2, -1, 0, 1, 2, 3), seed=3)
        evaluate.evaluate_policy(model, lopsided, "sweep-oracle", 1, 0, 0.1, CPU, False)


def test_greedy_unvisited_takes_the_best_q_among_the_moves_to_views_not_seen_yet() -> None:
    """greedy-unvisited: argmax Q over the moves whose view the episode has not seen, and plain
    argmax Q where every move leads to a seen view."""
    env = small_env(num_envs=3)
    table = env.view_table()
    moves = env.actions  # (-5, -2, -1, 0, 1, 2, 5)
    views = torch.tensor([0, 10, 20])
    counts = torch.zeros(3, 36)
    counts[0, 0] = 1  # env 0 has seen its own view only: staying is the one seen move
    counts[1, [10, 15, 8]] = 1  # env 1 has seen its view, +5's and -2's
    counts[2, table[20]] = 1  # env 2 has seen every view its moves lead to
    visited = geometry.Visits(counts, torch.zeros(3, 1), torch.zeros(3, 1))
    q = torch.zeros(3, len(moves))
    q[0, moves.index(0)], q[0, moves.index(2)] = 3.0, 2.0
    q[1, moves.index(5)], q[1, moves.index(-2)], q[1, moves.index(-5)] = 3.0, 2.5, 1.0
    q[2, moves.index(0)] = 1.0
    out = StepOutput(torch.zeros(3, 16), q)
    model = SceneModel(tiny_small_config(env))  # no direction head: the policies act on q itself
    rig = Rig(env.config, CPU, table)

    def pick(policy: str, seen: geometry.Visits | None) -> list[int]:
        chosen = evaluate.choose_actions(policy, out, env, model, None, views, seen, rig, None, CPU)  # type: ignore[arg-type]
        return [int(moves[a]) for a in chosen]  # type: ignore[call-overload]

    assert pick("greedy-unvisited", visited) == [2, -5, 0]
    assert pick("greedy", visited) == [0, 5, 0]
    with pytest.raises(ValueError, match="odometry"):
        pick("greedy-unvisited", None)
    # a whole episode: no view is seen twice while a move to an unseen one exists
    torch.manual_seed(0)
    model = SceneModel(tiny_small_config(env))
    run = evaluate.evaluate_policy(model, env, "greedy-unvisited", 1, 7, 0.1, CPU, False, keep_trajectories=3)
    for traj in run["trajectories"]:
        seen = traj["views"][:1]
        for view in traj["views"][1:]:
            fresh = [int(table[seen[-1], a]) not in seen for a in range(len(moves))]
            assert view not in seen or not any(fresh)
            seen.append(view)


def test_sweep_greedy_keeps_the_learned_first_move() -> None:
    """sweep-greedy: the Q head's first move (greedy's), then that move on every frame."""
    torch.manual_seed(0)
    env = small_env(num_envs=4)
    model = SceneModel(tiny_small_config(env))
    swept = evaluate.evaluate_policy(model, env, "sweep-greedy", 1, 7, 0.1, CPU, False)["actions"]
    greedy = evaluate.evaluate_policy(model, env, "greedy", 1, 7, 0.1, CPU, False)["actions"]
    assert (swept == swept[:, :1]).all()
    assert not (greedy == greedy[:, :1]).all()  # greedy itself would have changed its move
    np.testing.assert_array_equal(swept[:, 0], greedy[:, 0])


def test_sweep_toward_keeps_the_first_move_toward_the_side_of_the_objects_enumerated_after_frame_one() -> None:
    """sweep-toward: +5 where the objects the model enumerates after frame 1 lie right of the
    view axis on balance (their summed camera-base x ≥ 0, or none), else -5; then that move on
    every frame."""
    preds = [np.array([[0, 1, 0.3, 1.5, 0.1], [2, 3, -0.1, 1.6, 0.1]]), np.array([[0, 1, -0.4, 1.5, 0.1]]),
             np.zeros((0, 5)), np.array([[1, 1, 0.2, 1.5, 0.1], [2, 2, -0.2, 1.7, 0.1]])]  # fmt: skip
    np.testing.assert_array_equal(evaluate.sweep_toward(preds, 6, 0), [6, 0, 6, 6])
    torch.manual_seed(0)
    env = small_env(num_envs=4)
    config = tiny_small_config(env)
    model = SceneModel(config)
    run = evaluate.evaluate_policy(model, env, "sweep-toward", 1, 7, 0.1, CPU, False, keep_trajectories=4)
    taken = run["actions"]
    right, left = env.actions.index(5), env.actions.index(-5)
    assert (taken == taken[:, :1]).all() and set(taken[:, 0].tolist()) <= {right, left}
    first = [np.array(t["predicted"][0]).reshape(-1, 5) for t in run["trajectories"]]
    assert any(len(p) for p in first)  # the untrained model enumerates something to lean on
    np.testing.assert_array_equal(taken[:, 0], [left if p[:, 2].sum() < 0 else right for p in first])
    with pytest.raises(ValueError, match="lacks"):
        lopsided = cs.BatchEnv(2, config=env.config, steps=3, actions=(-5, -2, -1, 0, 1, 2, 3), seed=3)
        evaluate.evaluate_policy(model, lopsided, "sweep-toward", 1, 0, 0.1, CPU, False)


def test_pair_decoding_reports_pairs_above_the_presence_threshold() -> None:
    out = pair_outputs([[(1, 2, (0.0, 1.5, 0.1)), (3, 5, (0.6, 1.5, 0.1))]])
    out.pair_presence[0, 3 * NUM_COLOURS + 5] = math.log(0.3 / 0.7)  # probability 0.3
    assert streams.PRESENCE_THRESHOLD < 0.3
    assert sorted(streams.enumerated_objects(out)[0][:, 0].tolist()) == [1.0, 3.0]
    assert streams.enumerated_objects(out, presence_threshold=0.5)[0][:, 0].tolist() == [1.0]
    assert streams.enumerated_objects(out, presence_threshold=0.29)[0].shape == (2, 5)
    with pytest.raises(ValueError, match="presence_threshold"):
        streams.enumerated_objects(out, presence_threshold=1.0)
