"""`circumspect_train.data.SceneViews` under a torch DataLoader: two workers, and two DDP ranks
of two workers each, yield every frame of a dump exactly once, with the dump's bytes, in the
documented order; live generation equals the dump; the labels equal the scene's ground truth
and `BatchEnv`'s; the shuffle is a function of (seed, epoch) alone."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

from needs import need, need_module  # noqa: E402

cs = need_module("circumspect")
torch = need_module("torch")

from torch.utils.data import DataLoader  # noqa: E402

from circumspect_train.data import SceneViews, layout  # noqa: E402

SEED, SCENES, VIEWS = 4, 12, 8
FLAGS = ["--setup", "occluder", "--n-views", str(VIEWS), "--resolution", "32", "--seed", str(SEED)]
CONFIG = cs.SceneConfig(setup="occluder", n_views=VIEWS, resolution=32)
EVERY_FRAME = [(s, v) for s in range(SCENES) for v in range(VIEWS)]
IMAGES = ("rgb", "depth", "mask")


@pytest.fixture(scope="module")
def dumped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dump of 12 scenes of 8 views at 32×32, in shards of 5 scenes."""
    need(BINARY.exists(), f"{BINARY} not built (make builds it)")
    out = tmp_path_factory.mktemp("torch-dump")
    args = [str(BINARY), "dump", *FLAGS, "--scenes", str(SCENES), "--shard-size", "5", "--out", str(out)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return out


def key(frame: dict[str, Any]) -> tuple[int, int]:
    return int(frame["scene"]), int(frame["view"])


def keys(frames: Iterable[dict[str, Any]]) -> list[tuple[int, int]]:
    return [key(f) for f in frames]


def digest(frame: dict[str, Any]) -> str:
    return hashlib.sha256(b"".join(np.asarray(frame[k]).tobytes() for k in IMAGES)).hexdigest()


def round_robin(sequences: Sequence[Sequence[Any]]) -> list[Any]:
    """One item from each sequence in turn, skipping the exhausted ones: the order in which a
    DataLoader hands out its workers' items."""
    merged: list[Any] = []
    for depth in range(max(map(len, sequences), default=0)):
        merged += [s[depth] for s in sequences if depth < len(s)]
    return merged


def planned(data: SceneViews, num_workers: int, batch_size: int = 1) -> list[tuple[int, int]]:
    """The documented loader order: worker w yields its shard's scenes, each in view order, in
    batches of `batch_size`; the loader takes one batch from each worker in turn."""
    per_worker = [[(s, v) for s in data.shard(w, num_workers) for v in data.view_order(s)] for w in range(num_workers)]
    batches = [[frames[i : i + batch_size] for i in range(0, len(frames), batch_size)] for frames in per_worker]
    return [frame for batch in round_robin(batches) for frame in batch]


def loaded(data: SceneViews, num_workers: int = 2, batch_size: int | None = None) -> list[dict[str, Any]]:
    """The loader's frames, one dict per frame (batches split up again)."""
    frames = []
    for item in DataLoader(data, batch_size=batch_size, num_workers=num_workers):
        if batch_size is None:
            frames.append(item)
        else:
            frames += [{k: v[i] for k, v in item.items()} for i in range(len(item["scene"]))]
    return frames


def test_two_workers_yield_every_frame_of_the_dump_with_its_bytes_in_the_documented_order(dumped: Path) -> None:
    dataset = cs.Dataset(dumped)
    stored = {s: dataset.views(s) for s in range(SCENES)}
    poses, k = CONFIG.camera_poses(), CONFIG.intrinsics()
    # Every scene (two workers of 6), and 5 scenes from index 2 (workers of 3 and 2 scenes:
    # the loader goes on with the longer one after the shorter ends), in batches of 3.
    for first, count, batch_size in ((0, None, None), (2, 5, 3)):
        data = SceneViews(dumped, first=first, count=count)
        frames = loaded(data, batch_size=batch_size)
        wanted = [(s, v) for s, v in EVERY_FRAME if first <= s < first + (count or SCENES)]
        assert keys(frames) == planned(data, 2, batch_size or 1)
        assert sorted(keys(frames)) == wanted
        for frame in frames:
            s, v = key(frame)
            for name in IMAGES:
                assert frame[name].numpy().tobytes() == stored[s][name][v].tobytes(), (s, v, name)
            assert np.array_equal(frame["world_from_camera"].numpy(), poses[v])
            assert np.array_equal(frame["K"].numpy(), k)
    # A subset of the views, in the order given (no loader: the dataset iterated directly).
    some = list(SceneViews(dumped, count=2, views=[5, 2]))
    assert keys(some) == [(0, 5), (0, 2), (1, 5), (1, 2)]
    assert all(f["rgb"].tobytes() == stored[s]["rgb"][v].tobytes() for f, (s, v) in zip(some, keys(some), strict=True))


def test_frames_have_the_layout_and_batches_collate_to_it(dumped: Path) -> None:
    fields = layout(CONFIG)
    frame = next(iter(SceneViews(dumped)))
    assert frame.keys() == fields.keys()
    for name, (dtype, shape) in fields.items():
        value = np.asarray(frame[name])
        assert (value.dtype, value.shape) == (dtype, shape), name
    batches = list(DataLoader(SceneViews(dumped), batch_size=8, num_workers=2))
    assert len(batches) == SCENES * VIEWS // 8
    for batch in batches:
        assert batch.keys() == fields.keys()
        for name, (dtype, shape) in fields.items():
            assert batch[name].dtype == torch.from_numpy(np.zeros(0, dtype)).dtype, name
            assert tuple(batch[name].shape) == (8, *shape), name
    assert (
        sorted(zip(*(torch.cat([b[n] for b in batches]).tolist() for n in ("scene", "view")), strict=True))
        == EVERY_FRAME
    )


def test_labels_equal_the_scene_ground_truth_and_the_batch_env_labels(dumped: Path) -> None:
    frames = {key(f): f for f in SceneViews(dumped)}
    assert sorted(frames) == EVERY_FRAME
    m = CONFIG.max_objects
    for (s, v), frame in frames.items():
        scene = cs.generate_scene(CONFIG, seed=SEED, index=s)
        n = scene.count
        assert frame["count"] == n and 1 <= n <= m
        objects = scene.objects
        assert frame["object_shape"].tolist() == [cs.SHAPES.index(o["shape"]) for o in objects] + [-1] * (m - n)
        assert frame["object_colour"].tolist() == [cs.COLOURS.index(o["colour"]) for o in objects] + [-1] * (m - n)
        for name, field in (
            ("object_size", "size"),
            ("object_position_world", "position_world"),
            ("object_rotation", "rotation"),
        ):
            np.testing.assert_array_equal(frame[name][:n], np.array([o[field] for o in objects], np.float32), name)
        bases = dict(scene.rests_on)
        assert frame["object_rests_on"].tolist() == [bases.get(i, -1) for i in range(n)] + [-1] * (m - n)
        for name in ("object_size", "object_position_world", "object_rotation", "object_position", "object_uv"):
            assert not frame[name][n:].any(), name
        occluder = scene.occluder
        assert occluder is not None  # the occluder setup
        np.testing.assert_array_equal(frame["occluder_position"], np.float32(occluder["position_world"]))
        np.testing.assert_array_equal(frame["occluder_half_extents"], np.float32(occluder["half_extents_m"]))
        np.testing.assert_array_equal(frame["world_from_camera_base"], CONFIG.camera_base_poses()[v])
    # The per-view labels against BatchEnv's (computed by the episode crate from the same
    # scenes and stored masks), over the views its episodes visit.
    env = cs.BatchEnv(4, config=CONFIG, steps=4, seed=SEED, source=dumped)
    compared = 0
    for actions in (None, [1, 2, 3, 4], [6, 0, 5, 2]):
        obs, labels = env.reset(seed=SEED) if actions is None else env.step(np.array(actions))
        for i, (scene, view) in enumerate(zip(env.scenes(), env.views(), strict=True)):
            frame = frames[scene.index, view]
            assert np.array_equal(frame["rgb"], obs["rgb"][i]) and np.array_equal(frame["mask"], obs["mask"][i])
            for name in ("count", "object_shape", "object_colour", "object_position", "object_uv", "object_in_frame"):
                assert np.array_equal(frame[name], labels[name][i], equal_nan=frame[name].dtype.kind == "f"), name
            assert frame["object_visible_pixels"].tolist() == labels["object_visible_pixels"][i].tolist()
            compared += 1
    assert compared == 12
    assert any(f["object_visible_pixels"].sum() > 0 for f in frames.values())


def test_live_generation_equals_the_dump(dumped: Path) -> None:
    live = SceneViews("live", config=CONFIG, seed=SEED, first=3, count=6)
    stored = SceneViews(dumped, first=3, count=6)
    a, b = loaded(live), loaded(stored)
    assert keys(a) == keys(b) == planned(live, 2)
    assert sorted(keys(a)) == [(s, v) for s, v in EVERY_FRAME if 3 <= s < 9]
    for frame_a, frame_b in zip(a, b, strict=True):
        assert frame_a.keys() == frame_b.keys()
        for name, value in frame_a.items():
            assert value.numpy().tobytes() == frame_b[name].numpy().tobytes(), (key(frame_a), name)


def test_live_generation_equals_a_dump_with_depth_noise(tmp_path: Path) -> None:
    # The sensor noise too: live frames carry the same noisy depth as the dump's.
    need(BINARY.exists(), f"{BINARY} not built (make builds it)")
    out = tmp_path / "noisy"
    args = [str(BINARY), "dump", *FLAGS, "--depth-noise", "on", "--scenes", "3", "--out", str(out)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    config = cs.SceneConfig(setup="occluder", n_views=VIEWS, resolution=32, depth_noise=True)
    live, stored = loaded(SceneViews("live", config=config, seed=SEED, count=3)), loaded(SceneViews(out))
    exact = loaded(SceneViews("live", config=CONFIG, seed=SEED, count=3))
    assert keys(live) == keys(stored) == keys(exact)
    for noisy, dumped_frame, clean in zip(live, stored, exact, strict=True):
        assert noisy["depth"].numpy().tobytes() == dumped_frame["depth"].numpy().tobytes(), key(noisy)
        assert noisy["rgb"].numpy().tobytes() == clean["rgb"].numpy().tobytes()
    assert any(not torch.equal(n["depth"], c["depth"]) for n, c in zip(live, exact, strict=True))


def test_the_sharding_rule_is_the_documented_one() -> None:
    # Rank r of 3 takes positions r, r + 3, ...; worker w of 2 every other scene of that from w.
    ranks = [SceneViews("live", config=CONFIG, first=20, count=10, rank=r, world_size=3) for r in range(3)]
    assert [r.shard() for r in ranks] == [[20, 23, 26, 29], [21, 24, 27], [22, 25, 28]]
    assert [ranks[0].shard(w, 2) for w in range(2)] == [[20, 26], [23, 29]]
    assert [ranks[1].shard(w, 2) for w in range(2)] == [[21, 27], [24]]
    assert ranks[1].frames_of_rank() == 3 * VIEWS
    dropped = SceneViews("live", config=CONFIG, first=20, count=10, rank=2, world_size=3, drop_last=True)
    assert dropped.epoch_scenes() == list(range(20, 29)) and dropped.shard() == [22, 25, 28]
    assert SceneViews("live", config=CONFIG, count=5).shard() == list(range(5))  # no process group: one rank


@pytest.mark.parametrize("drop_last", [False, True])
def test_every_scene_goes_to_exactly_one_rank_and_worker(drop_last: bool) -> None:
    # The plan alone (no frames: a live SceneViews renders nothing until iterated).
    for scenes in (1, 5, 12, 13):
        for world_size in (1, 2, 3, 4):
            for shuffle in (False, True):
                ranks = [
                    SceneViews("live", config=CONFIG, count=scenes, rank=r, world_size=world_size,
                               shuffle=shuffle, shuffle_seed=3, drop_last=drop_last)
                    for r in range(world_size)
                ]  # fmt: skip
                order = ranks[0].epoch_scenes()
                assert all(r.epoch_scenes() == order for r in ranks)
                if drop_last:
                    assert len(order) == scenes - scenes % world_size
                    assert len({len(r.shard()) for r in ranks}) == 1
                else:
                    assert sorted(order) == list(range(scenes))
                for num_workers in (1, 2, 3):
                    shards = [r.shard(w, num_workers) for r in ranks for w in range(num_workers)]
                    assert sorted(s for shard in shards for s in shard) == sorted(order)
                    for r in ranks:  # a rank's share does not depend on its worker count
                        assert sorted(s for w in range(num_workers) for s in r.shard(w, num_workers)) == sorted(
                            r.shard()
                        )


DDP_RANK = """
import hashlib, json, sys
import torch.distributed as dist
from torch.utils.data import DataLoader
from circumspect_train.data import SceneViews


def main(rank, world_size, rendezvous, dump, out):
    dist.init_process_group("gloo", init_method="file://" + rendezvous, rank=rank, world_size=world_size)
    data = SceneViews(dump, shuffle=True, shuffle_seed=7)
    data.set_epoch(3)
    # Rank 1's workers are spawned: they start without the process group and take the rank
    # from the pickled dataset; rank 0's are forked.
    context = "spawn" if rank == 1 else None
    frames = []
    for b in DataLoader(data, batch_size=8, num_workers=2, multiprocessing_context=context):
        for i in range(len(b["scene"])):
            image = b"".join(b[k][i].numpy().tobytes() for k in ("rgb", "depth", "mask"))
            frames.append([int(b["scene"][i]), int(b["view"][i]), hashlib.sha256(image).hexdigest()])
    with open(out, "w") as file:
        json.dump({"rank": data.rank_and_world_size(), "frames": frames}, file)
    dist.barrier()
    dist.destroy_process_group()


if __name__ == "__main__":  # spawned workers import this file too
    main(int(sys.argv[1]), int(sys.argv[2]), *sys.argv[3:])
"""


def test_two_ddp_ranks_of_two_workers_each_cover_every_frame_once(tmp_path: Path, dumped: Path) -> None:
    script = tmp_path / "rank.py"
    script.write_text(DDP_RANK)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TRAIN_SRC), env.get("PYTHONPATH", "")) if p)
    rendezvous = tmp_path / "rendezvous"
    outs = [tmp_path / f"rank{r}.json" for r in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(r), "2", str(rendezvous), str(dumped), str(outs[r])],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for r in range(2)
    ]
    try:
        logs = [p.communicate(timeout=180)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [p.returncode for p in procs] == [0, 0], logs
    results = [json.loads(out.read_text()) for out in outs]
    dataset = cs.Dataset(dumped)
    stored = {s: dataset.views(s) for s in range(SCENES)}
    seen: list[tuple[int, int]] = []
    scenes_of_rank = []
    for r, result in enumerate(results):
        assert result["rank"] == [r, 2]  # taken from torch.distributed
        frames = [(s, v) for s, v, _ in result["frames"]]
        # The rank's order is the documented one, computed here with explicit rank arguments.
        expected = SceneViews(dumped, shuffle=True, shuffle_seed=7, rank=r, world_size=2)
        expected.set_epoch(3)
        assert frames == planned(expected, 2, 8)
        for s, v, sha in result["frames"]:
            assert sha == digest({k: stored[s][k][v] for k in IMAGES}), (r, s, v)
        seen += frames
        scenes_of_rank.append({s for s, _ in frames})
    assert sorted(seen) == EVERY_FRAME  # every frame, exactly once
    assert not scenes_of_rank[0] & scenes_of_rank[1] and len(scenes_of_rank[0]) == len(scenes_of_rank[1]) == 6


def test_the_shuffle_is_a_function_of_seed_and_epoch(dumped: Path) -> None:
    def shuffled(seed: int, epoch: int) -> SceneViews:
        data = SceneViews(dumped, shuffle=True, shuffle_seed=seed)
        data.set_epoch(epoch)
        return data

    runs = [loaded(shuffled(7, 2)) for _ in range(2)]
    assert keys(runs[0]) == keys(runs[1]) == planned(shuffled(7, 2), 2)
    assert [digest(f) for f in runs[0]] == [digest(f) for f in runs[1]]
    dataset = cs.Dataset(dumped)
    stored = {s: dataset.views(s) for s in range(SCENES)}
    assert [digest(f) for f in runs[0]] == [digest({k: stored[s][k][v] for k in IMAGES}) for s, v in keys(runs[0])]
    assert sorted(keys(runs[0])) == EVERY_FRAME
    orders = {(seed, epoch): shuffled(seed, epoch).epoch_scenes() for seed in (7, 8) for epoch in (2, 3)}
    assert all(sorted(order) == list(range(SCENES)) for order in orders.values())
    assert len({tuple(order) for order in orders.values()}) == 4  # each (seed, epoch) its own order
    assert orders[7, 2] != list(range(SCENES))
    views = [shuffled(7, 2).view_order(s) for s in range(SCENES)]
    assert all(sorted(v) == list(range(VIEWS)) for v in views) and len({tuple(v) for v in views}) > 1
    assert shuffled(7, 2).view_order(5) != shuffled(7, 3).view_order(5)
    # Off (the default): ascending scenes and views, whatever the epoch.
    plain = SceneViews(dumped)
    plain.set_epoch(5)
    assert plain.epoch_scenes() == list(range(SCENES)) and plain.view_order(5) == list(range(VIEWS))


def test_bad_arguments_are_refused_naming_them(dumped: Path) -> None:
    with pytest.raises(ValueError, match="count"):
        SceneViews("live", config=CONFIG)
    with pytest.raises(ValueError, match="rank"):
        SceneViews("live", config=CONFIG, count=4, rank=1)
    with pytest.raises(ValueError, match="rank"):
        SceneViews("live", config=CONFIG, count=4, rank=2, world_size=2)
    with pytest.raises(ValueError, match="views"):
        SceneViews("live", config=CONFIG, count=4, views=[0, VIEWS])
    with pytest.raises(cs.DatasetError, match="seed 4"):
        SceneViews(dumped, seed=5)
    with pytest.raises(cs.DatasetError, match="config"):
        SceneViews(dumped, config=CONFIG.replace(area_radius_m=CONFIG.area_radius_m + 0.1))
    with pytest.raises(cs.DatasetError, match="lacks 3 .*: 12, 13, 14"):
        SceneViews(dumped, first=10, count=5)
