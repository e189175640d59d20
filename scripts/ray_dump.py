#!/usr/bin/env python3
"""Dump one scene range with Ray: split it into parts on shard boundaries, run
``circumspect dump`` for each part as a Ray task, then ``circumspect merge`` the parts into one
data set, byte for byte what one ``circumspect dump`` of the whole range writes.

    python scripts/ray_dump.py --scenes 20000 --shard-size 100 --parts 16 \\
        --out /shared/data/occluder -- --setup occluder --seed 0

Everything after ``--`` goes to every ``circumspect dump`` unchanged (config flags, ``--seed``,
``--depth``, ``--backend``, ``--workers``). The parts go to ``OUT.parts/part-NNN`` (or
``--parts-dir``), which, like OUT and the binary, must be at the same path on every node of the
cluster; they are merged into OUT with hard links and removed after a successful merge
(``--keep-parts`` keeps them). A failed part fails the run, naming it; running the same command
again resumes, since each part's dump skips the shards it finished. Without ``--address`` (or
``RAY_ADDRESS``) Ray starts a local instance (``--num-cpus`` sets its size). Ray is an optional
dependency: ``pip install ray``, or the training package's ``ray`` extra. See docs/datasets.md.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: Flags the launcher sets for each part itself.
OWN_FLAGS = ("--out", "--scenes", "--first-index", "--shard-size")


def split(first_index: int, scenes: int, shard_size: int, parts: int) -> list[tuple[int, int]]:
    """(first index, scene count) of each part: whole shards of ``shard_size`` scenes, as even
    as can be, in order; at most one part per shard. Only the last part may end in a short shard,
    so every part starts on a shard boundary of the whole range, as ``circumspect merge`` needs."""
    if scenes < 1 or shard_size < 1 or parts < 1:
        raise ValueError(f"scenes, shard size and parts must be at least 1, got {scenes}, {shard_size}, {parts}")
    n_shards = -(-scenes // shard_size)
    parts = min(parts, n_shards)
    bounds = [first_index + min(scenes, n_shards * i // parts * shard_size) for i in range(parts + 1)]
    return [(a, b - a) for a, b in zip(bounds, bounds[1:], strict=False)]


def run_part(command: list[str]) -> tuple[int, str, float]:
    """Run one part's dump: (exit status, the end of its stderr, seconds)."""
    t0 = time.monotonic()
    result = subprocess.run(command, capture_output=True, text=True)
    return result.returncode, result.stderr[-4000:], time.monotonic() - t0


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    own, dump_args = (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="Arguments after -- go to every circumspect dump."
    )
    parser.add_argument("--scenes", type=int, required=True, help="scenes in the whole range")
    parser.add_argument("--first-index", type=int, default=0, help="first scene index of the range (default 0)")
    parser.add_argument("--shard-size", type=int, default=100, help="scenes per shard (default 100, as dump)")
    parser.add_argument("--parts", type=int, help="parts to dump (default: one per --cpus-per-part cluster CPUs)")
    parser.add_argument("--out", type=Path, required=True, help="the merged data set's directory")
    parser.add_argument("--parts-dir", type=Path, help="where the parts go (default OUT.parts)")
    parser.add_argument("--keep-parts", action="store_true", help="keep the part directories after the merge")
    parser.add_argument("--binary", type=Path, help="the circumspect CLI (default target/release/circumspect)")
    parser.add_argument("--address", help="Ray cluster to join (default RAY_ADDRESS, else a local instance)")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance (default: all)")
    parser.add_argument("--cpus-per-part", type=float, default=1, help="CPUs Ray reserves per part (default 1)")
    args = parser.parse_args(own)
    for flag, value in (("--scenes", args.scenes), ("--shard-size", args.shard_size), ("--parts", args.parts or 1)):
        if value < 1:
            parser.error(f"{flag} must be at least 1, got {value}")
    for flag in OWN_FLAGS:
        if any(a == flag or a.startswith(flag + "=") for a in dump_args):
            parser.error(f"{flag} is set by the launcher; give it before --, not after")
    return args, dump_args


def default_binary() -> Path:
    built = REPO / "target" / "release" / "circumspect"
    found = shutil.which("circumspect")
    return built if built.exists() or found is None else Path(found)


def main(argv: list[str] | None = None) -> int:
    args, dump_args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        import ray
    except ImportError:
        print(
            "error: scripts/ray_dump.py needs Ray, which is not installed: pip install ray "
            "(or pip install 'circumspect-train[ray]')",
            file=sys.stderr,
        )
        return 2
    binary = (args.binary or default_binary()).resolve()
    if not binary.exists():
        print(f"error: {binary} does not exist: build it with cargo build --release --bin circumspect", file=sys.stderr)
        return 2
    out = args.out.resolve()
    parts_dir = (args.parts_dir or out.with_name(out.name + ".parts")).resolve()

    init: dict[str, object] = {"address": args.address, "include_dashboard": False, "logging_level": logging.WARNING}
    if args.num_cpus is not None:
        init["num_cpus"] = args.num_cpus
    ray.init(**init)
    try:
        n_parts = args.parts or max(1, int(ray.cluster_resources().get("CPU", 1) // args.cpus_per_part))
        ranges = split(args.first_index, args.scenes, args.shard_size, n_parts)
        part_dirs = [parts_dir / f"part-{i:03d}" for i in range(len(ranges))]
        commands = [
            [str(binary), "dump", *dump_args, "--first-index", str(first), "--scenes", str(count)]
            + ["--shard-size", str(args.shard_size), "--out", str(d)]
            for (first, count), d in zip(ranges, part_dirs, strict=True)
        ]
        t0 = time.monotonic()
        task = ray.remote(num_cpus=args.cpus_per_part)(run_part)
        results = ray.get([task.remote(c) for c in commands])
        dump_s = time.monotonic() - t0
    finally:
        ray.shutdown()

    failed = 0
    for d, (first, count), (status, stderr, _) in zip(part_dirs, ranges, results, strict=True):
        if status != 0:
            failed += 1
            print(f"error: part {d} (scenes {first}..{first + count}) failed, exit {status}:", file=sys.stderr)
            print(stderr, file=sys.stderr)
    if failed:
        print(f"{failed} of {len(ranges)} parts failed; run the same command again to resume them", file=sys.stderr)
        return 1
    slowest = max(seconds for _, _, seconds in results)
    print(
        f"dumped {args.scenes} scenes in {len(ranges)} parts: {dump_s:.1f} s (slowest part {slowest:.1f} s)", flush=True
    )

    t0 = time.monotonic()
    merge = subprocess.run([str(binary), "merge", *map(str, part_dirs), "--out", str(out)], text=True)
    if merge.returncode != 0:
        print(
            f"error: circumspect merge failed (exit {merge.returncode}); the parts are kept in {parts_dir}",
            file=sys.stderr,
        )
        return 1
    print(f"merged in {time.monotonic() - t0:.1f} s")
    if not args.keep_parts:
        for d in part_dirs:
            shutil.rmtree(d)
        if not any(parts_dir.iterdir()):
            parts_dir.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
