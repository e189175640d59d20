#!/usr/bin/env python3
"""Rewrite the `mcap_reader` fuzz fixture and its seeds with the current `circumspect dump`.

Run after any change to what a dump holds (log times, topics, encodings): the fuzz target's
oracle requires the intact fixture to read back completely, so a stale fixture makes every
fuzz run fail on its first input.

    cargo build --release --bin circumspect && python3 scripts/fuzz_mcap_fixture.py

Writes `fuzz/fixtures/mcap_reader/{shard-00000.mcap,manifest.json}` and the derived
`fuzz/seeds/mcap_reader/{shard_*,manifest_*}` (byte 0 of a seed picks the fuzzed file: 0 the
shard, 1 the manifest; see `fuzz/fuzz_targets/mcap_reader.rs`). The `regression_*` seeds
are inputs that once crashed the reader and are kept as they are.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FIXTURE = REPO / "fuzz" / "fixtures" / "mcap_reader"
SEEDS = REPO / "fuzz" / "seeds" / "mcap_reader"
DUMP_FLAGS = [
    "--setup", "plain", "--scenes", "2", "--shard-size", "2", "--seed", "3",
    "--n-views", "2", "--resolution", "8", "--max-objects", "3",
]  # fmt: skip


def main() -> int:
    binary = REPO / "target" / "release" / "circumspect"
    if not binary.exists():
        print(f"{binary} is missing: run `cargo build --release --bin circumspect` first", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "dump"
        subprocess.run([str(binary), "dump", *DUMP_FLAGS, "--out", str(out)], check=True, capture_output=True)
        shard = (out / "shard-00000.mcap").read_bytes()
        manifest_text = (out / "manifest.json").read_text()
    FIXTURE.mkdir(parents=True, exist_ok=True)
    (FIXTURE / "shard-00000.mcap").write_bytes(shard)
    (FIXTURE / "manifest.json").write_text(manifest_text)

    manifest = json.loads(manifest_text)

    def edited(edit: dict[str, object]) -> bytes:
        m = json.loads(manifest_text)
        for path, value in edit.items():
            *parents, leaf = path.split(".")
            node = m
            for key in parents:
                node = node[int(key)] if isinstance(node, list) else node[key]
            if isinstance(node, list):
                node[int(leaf)] = value
            else:
                node[leaf] = value
        return json.dumps(m).encode()

    missing = dict(manifest["shards"][0], file="shard-00001.mcap", first_index=2, end_index=4)
    seeds = {
        "shard_valid": b"\0" + shard,
        "shard_truncated_half": b"\0" + shard[: len(shard) // 2],
        "shard_truncated_tail": b"\0" + shard[:-64],
        "shard_magic_only": b"\0" + shard[:8],
        "shard_empty": b"\0",
        "manifest_valid": b"\1" + manifest_text.encode(),
        "manifest_truncated": b"\1" + manifest_text.encode()[: len(manifest_text) // 2],
        "manifest_wrong_size": b"\1" + edited({"shards.0.size_bytes": 100}),
        "manifest_future_version": b"\1" + edited({"format_version": manifest["format_version"] + 1}),
        "manifest_bad_config": b"\1" + edited({"config.n_views": 0}),
        "manifest_missing_shard": b"\1" + edited({"shards": [manifest["shards"][0], missing]}),
    }
    SEEDS.mkdir(parents=True, exist_ok=True)
    for name, data in seeds.items():
        (SEEDS / name).write_bytes(data)
    print(f"fixture: {len(shard)} B shard, {len(manifest_text)} B manifest; {len(seeds)} seeds in {SEEDS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
