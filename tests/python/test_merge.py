"""`circumspect merge` and the Ray launcher: dumps of consecutive ranges, made apart, merged
into one data set equal byte for byte to one dump of the whole range; every kind of part that
would not give that is refused, naming the part."""

from __future__ import annotations

import fcntl
import importlib.util
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from needs import need

import circumspect as cs

ROOT = Path(__file__).resolve().parents[2]
#: The CLI under test; CIRCUMSPECT_BIN points the tests at another build (a debug one, say).
BINARY = Path(os.environ.get("CIRCUMSPECT_BIN", ROOT / "target" / "release" / "circumspect"))
LAUNCHER = ROOT / "scripts" / "ray_dump.py"
FLAGS = ["--setup", "occluder", "--n-views", "8", "--resolution", "32"]
SEED = 5
#: The whole range: scenes 3..14 in shards of 2 (the last one short), so that the merged
#: numbering starts at 3, not 0, and a part's own shard 0 is shard 1 or 4 of the merged set.
FIRST, SCENES, SHARD = 3, 11, 2
#: Parts of one, three and two shards (the last one short).
PARTS = [(3, 2), (5, 6), (11, 3)]


@pytest.fixture(scope="module")
def binary() -> Path:
    """The CLI, which every test here but the split's needs (a missing one fails in CI)."""
    need(BINARY.exists(), f"{BINARY} not built (make builds it)")
    return BINARY


def dump(out: Path, first: int, scenes: int, *extra: str, shard_size: int = SHARD, seed: int = SEED) -> Path:
    args = [str(BINARY), "dump", *FLAGS, "--seed", str(seed), "--first-index", str(first), "--scenes", str(scenes)]
    args += ["--shard-size", str(shard_size), "--out", str(out), *extra]
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return out


def merge(out: Path, *parts: Path, extra: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    args = [str(BINARY), "merge", *map(str, parts), "--out", str(out), *extra]
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def contents(d: Path) -> dict[str, bytes]:
    """Every data file's bytes (shards and manifest; not the empty lock file)."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.name != ".dump.lock"}


def refused(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    for needle in needles:
        assert needle in result.stderr, (needle, result.stderr)


@pytest.fixture(scope="module")
def reference(binary: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One process's dump of the whole range."""
    return dump(tmp_path_factory.mktemp("reference"), FIRST, SCENES)


@pytest.fixture(scope="module")
def parts(binary: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("parts")
    return [dump(root / f"part-{first}", first, count) for first, count in PARTS]


def copy_parts(parts: list[Path], into: Path) -> list[Path]:
    """Copies of the parts, to alter or move from."""
    return [Path(shutil.copytree(p, into / p.name)) for p in parts]


def test_a_merge_of_three_range_dumps_equals_one_dump_byte_for_byte(
    reference: Path, parts: list[Path], tmp_path: Path
) -> None:
    out = tmp_path / "merged"
    result = merge(out, *reversed(parts))  # in any order
    assert result.returncode == 0, result.stderr
    assert "merged 3 parts (11 scenes, 6 shards: 6 hard-linked)" in result.stdout
    expected, got = contents(reference), contents(out)
    assert sorted(got) == sorted(expected) == ["manifest.json"] + [f"shard-{k:05d}.mcap" for k in range(6)]
    for name in expected:
        assert got[name] == expected[name], name
    # Hard links, not copies: the merged shard 4 is the third part's shard 0.
    assert (out / "shard-00004.mcap").stat().st_ino == (parts[2] / "shard-00000.mcap").stat().st_ino
    # The parts are untouched, and a reader opens the merged set.
    assert json.loads((parts[1] / "manifest.json").read_text())["first_index"] == 5
    assert cs.Dataset(out).scene_indices == list(range(FIRST, FIRST + SCENES))


def test_a_merge_with_move_gives_the_same_bytes_and_empties_the_parts(
    reference: Path, parts: list[Path], tmp_path: Path
) -> None:
    copies = copy_parts(parts, tmp_path)
    out = tmp_path / "merged"
    result = merge(out, *copies, extra=("--move",))
    assert result.returncode == 0, result.stderr
    assert "6 moved" in result.stdout
    assert contents(out) == contents(reference)
    assert not list(tmp_path.glob("part-*/shard-*.mcap"))


def test_a_merge_across_filesystems_copies_says_so_and_gives_the_same_bytes(
    reference: Path, parts: list[Path], tmp_path: Path
) -> None:
    shm = Path("/dev/shm")
    need(shm.is_dir() and shm.stat().st_dev != tmp_path.stat().st_dev, "/dev/shm on another filesystem than /tmp")
    with tempfile.TemporaryDirectory(dir=shm) as other:
        copies = copy_parts(parts, Path(other))
        out = tmp_path / "merged"
        result = merge(out, *copies)
        assert result.returncode == 0, result.stderr
        assert result.stderr.count("are on different filesystems: copying its shards instead of hard-linking") == 3
        assert "6 copied" in result.stdout
        assert contents(out) == contents(reference)


@pytest.mark.parametrize(
    ("what", "extra", "shard_size", "seed"),
    [
        ("config", ("--max-objects", "4"), SHARD, SEED),
        ("seed", (), SHARD, SEED + 1),
        ("depth encoding", ("--depth", "u16mm"), SHARD, SEED),
        ("shard size", (), 1, SEED),
    ],
)
def test_a_part_of_another_dump_is_refused_naming_it_and_what_differs(
    parts: list[Path], tmp_path: Path, what: str, extra: tuple[str, ...], shard_size: int, seed: int
) -> None:
    other = dump(tmp_path / "other", 5, 2, *extra, shard_size=shard_size, seed=seed)
    result = merge(tmp_path / "merged", parts[0], other)
    refused(result, f"part {other} was dumped with another {what} than part {parts[0]}")
    if what == "config":
        assert "max_objects: 4 against 6" in result.stderr
    assert not (tmp_path / "merged").exists(), "a refused merge created its output"


def test_overlapping_parts_are_refused_naming_both(parts: list[Path], tmp_path: Path) -> None:
    overlapping = dump(tmp_path / "overlapping", 9, 2)
    result = merge(tmp_path / "merged", *parts, overlapping)
    refused(result, f"part {parts[1]} (scenes 5..11) and part {overlapping} (scenes 9..11) overlap in scenes 9..11")


def test_a_gap_between_parts_is_refused_naming_the_scenes_and_both_parts(parts: list[Path], tmp_path: Path) -> None:
    result = merge(tmp_path / "merged", parts[0], parts[2])
    refused(result, "scenes 5..11 are in no part", f"part {parts[0]} (scenes 3..5)", f"part {parts[2]} (scenes 11..14)")


def test_a_part_off_the_shard_boundaries_is_refused_saying_why(binary: Path, tmp_path: Path) -> None:
    odd = dump(tmp_path / "odd", 3, 3)  # shards 3..5 and 5..6: one dump of 3..8 has 5..7
    after = dump(tmp_path / "after", 6, 2)
    result = merge(tmp_path / "merged", odd, after)
    refused(
        result,
        f"part {after} (scenes 6..8) does not start on a shard boundary",
        "would not line up with those of one dump of the whole range",
        f"part {odd} (scenes 3..6) holds 3 scenes, not a multiple of 2",
    )


def test_a_tampered_shard_fails_naming_the_part_and_the_file_and_nothing_is_placed(
    parts: list[Path], tmp_path: Path
) -> None:
    copies = copy_parts(parts, tmp_path)
    shard = copies[1] / "shard-00001.mcap"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01  # same size, one bit
    shard.write_bytes(bytes(data))
    out = tmp_path / "merged"
    result = merge(out, *copies)
    refused(result, f"part {copies[1]}: shard-00001.mcap: does not match the sha256 in its manifest")
    assert [p.name for p in out.iterdir()] == [".dump.lock"], "a refused merge placed files"


def test_an_incomplete_part_is_refused_naming_the_missing_shard(parts: list[Path], tmp_path: Path) -> None:
    copies = copy_parts(parts, tmp_path)
    manifest = json.loads((copies[1] / "manifest.json").read_text())
    manifest["shards"] = manifest["shards"][:2]  # as a dump killed in its last shard leaves it
    (copies[1] / "manifest.json").write_text(json.dumps(manifest))
    result = merge(tmp_path / "merged", *copies)
    refused(result, f"part {copies[1]} (scenes 5..11) is incomplete", "2 of its 3 shards (shard-00002.mcap")


def test_merge_refuses_an_output_that_holds_a_data_set_or_is_locked(
    reference: Path, parts: list[Path], tmp_path: Path
) -> None:
    refused(merge(reference, *parts), f"--out {reference} already holds a data set")
    out = tmp_path / "merged"
    out.mkdir()
    with (out / ".dump.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        refused(merge(out, *parts), f"--out {out}: another", f"(process {os.getpid()}) is writing to this directory")
    assert merge(out, *parts).returncode == 0


def load_launcher():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("ray_dump", LAUNCHER)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_launcher_splits_a_range_into_whole_shards_that_tile_it() -> None:
    split = load_launcher().split
    rng = random.Random(0)
    for _ in range(500):
        first, scenes, shard, n = rng.randrange(100), rng.randrange(1, 200), rng.randrange(1, 30), rng.randrange(1, 20)
        ranges = split(first, scenes, shard, n)
        assert len(ranges) == min(n, -(-scenes // shard))
        assert ranges[0][0] == first and ranges[-1][0] + ranges[-1][1] == first + scenes
        for (a, count), (b, _) in zip(ranges, ranges[1:], strict=False):
            assert a + count == b and count > 0 and count % shard == 0, (first, scenes, shard, n, ranges)
        sizes = [c // shard for _, c in ranges[:-1]] + [-(-ranges[-1][1] // shard)]
        assert max(sizes) - min(sizes) <= 1, ranges  # as even as whole shards allow


@pytest.fixture
def ray_env() -> Iterator[dict[str, str]]:
    need(importlib.util.find_spec("ray") is not None, "ray is not installed (pip install ray)")
    yield {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}


def test_the_ray_launcher_on_a_local_instance_gives_the_same_bytes(
    reference: Path, tmp_path: Path, ray_env: dict[str, str]
) -> None:
    out = tmp_path / "merged"
    args = [sys.executable, str(LAUNCHER), "--scenes", str(SCENES), "--first-index", str(FIRST)]
    args += ["--shard-size", str(SHARD), "--parts", "3", "--out", str(out), "--binary", str(BINARY)]
    args += ["--num-cpus", "2", "--", *FLAGS, "--seed", str(SEED)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=400, env=ray_env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "dumped 11 scenes in 3 parts" in result.stdout
    assert "merged 3 parts (11 scenes, 6 shards: 6 hard-linked)" in result.stdout
    assert contents(out) == contents(reference)
    assert not (tmp_path / "merged.parts").exists(), "the parts were not removed after the merge"
