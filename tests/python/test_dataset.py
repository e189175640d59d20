"""`circumspect dump` files read by independent MCAP readers, compared with live rendering;
resumable and deterministic dumps; `Dataset` and `BatchEnv(source=DIR)`."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import circumspect as cs

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"
FLAGS = ["--setup", "occluder", "--n-views", "8", "--resolution", "32", "--seed", "4"]
CONFIG = cs.SceneConfig(setup="occluder", n_views=8, resolution=32)

pytestmark = pytest.mark.skipif(not BINARY.exists(), reason=f"{BINARY} not built (make builds it)")


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes the `json` message encoding (our ground-truth channel)."""

    def decoder_for(self, message_encoding: str, schema: object):  # type: ignore[no-untyped-def]
        return json.loads if message_encoding == "json" else None


def dump(out: Path, scenes: int, shard_size: int, *extra: str) -> subprocess.CompletedProcess[str]:
    args = [str(BINARY), "dump", *FLAGS, "--scenes", str(scenes), "--shard-size", str(shard_size), "--out", str(out)]
    return subprocess.run([*args, *extra], capture_output=True, text=True, timeout=300)


def checksums(out: Path) -> dict[str, str]:
    manifest = json.loads((out / "manifest.json").read_text())
    return {s["file"]: s["sha256"] for s in manifest["shards"]}


@pytest.fixture(scope="module")
def dumped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dump")
    result = dump(out, 3, 2)
    assert result.returncode == 0, result.stderr
    return out


def test_an_independent_reader_decodes_every_channel_and_frames_equal_the_renderer(dumped: Path) -> None:
    renderer = cs.Renderer()
    topics: dict[str, int] = {}
    checked = 0
    for shard in sorted(dumped.glob("shard-*.mcap")):
        with shard.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            assert "circumspect" in metadata
            assert json.loads(metadata["circumspect"]["seed"]) == 4
            for _schema, channel, message, decoded in reader.iter_decoded_messages():
                topics[channel.topic] = topics.get(channel.topic, 0) + 1
                if channel.topic in ("/camera/color", "/camera/depth"):
                    scene_index, view = divmod(message.log_time // 1000, 1000)
                    scene = cs.generate_scene(CONFIG, seed=4, index=scene_index)
                    frames = renderer.render(scene, views=[view])
                    if channel.topic == "/camera/color":
                        assert decoded.encoding == "rgb8"
                        image = np.frombuffer(decoded.data, np.uint8).reshape(decoded.height, decoded.width, 3)
                        assert np.array_equal(image, frames["rgb"][0])
                    else:
                        assert decoded.encoding == "32FC1"
                        image = np.frombuffer(decoded.data, np.float32).reshape(decoded.height, decoded.width)
                        assert np.array_equal(image, frames["depth"][0])
                    checked += 1
                elif channel.topic == "/ground_truth":
                    assert len(decoded["objects"]) == cs.generate_scene(CONFIG, 4, decoded["index"]).count
    for topic in ("/camera/color", "/camera/depth", "/camera/mask", "/camera/calibration", "/tf"):
        assert topics.get(topic) == 3 * 8, (topic, topics)
    assert topics.get("/scene") == 3
    assert checked == 2 * 3 * 8


def test_ground_truth_channel_is_json_that_matches_the_generator(dumped: Path) -> None:
    with (dumped / "shard-00000.mcap").open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=["/ground_truth"]):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            doc = json.loads(message.data)
            scene = cs.generate_scene(CONFIG, seed=4, index=doc["index"])
            assert len(doc["objects"]) == scene.count
            assert len(doc["views"]) == 8


def test_dataset_class_lists_scenes_and_loads_views(dumped: Path) -> None:
    ds = cs.Dataset(dumped)
    assert ds.scene_indices == [0, 1, 2] and len(ds) == 3 and ds.seed == 4
    assert ds.config == CONFIG
    scene = ds.scene(1)
    assert scene.to_json() == cs.generate_scene(CONFIG, seed=4, index=1).to_json()
    views = ds.views(1, views=[2, 5])
    live = cs.Renderer().render(scene, views=[2, 5])
    for key in ("rgb", "depth", "mask"):
        assert np.array_equal(views[key], live[key])
    with pytest.raises(cs.DatasetError, match="7"):
        ds.scene(7)
    with pytest.raises(cs.InvalidInputError, match="view 8"):
        ds.views(0, views=[8])


def test_batch_env_over_the_dump_equals_the_live_env(dumped: Path) -> None:
    live = cs.BatchEnv(3, config=CONFIG, steps=4, seed=4)
    stored = cs.BatchEnv(3, config=CONFIG, steps=4, seed=4, source=dumped)
    pairs = [(live.reset(seed=4), stored.reset(seed=4))]
    for a in ([1, 2, 3], [6, 0, 5], [3, 3, 3]):
        pairs.append((live.step(np.array(a)), stored.step(np.array(a))))
    for (obs_a, lab_a), (obs_b, lab_b) in pairs:
        for key in ("rgb", "depth", "mask"):
            assert np.array_equal(obs_a[key], obs_b[key])
        for key in cs.LABEL_KEYS:
            assert np.array_equal(lab_a[key], lab_b[key], equal_nan=lab_a[key].dtype.kind == "f"), key


def test_same_command_twice_gives_identical_checksums(tmp_path: Path, dumped: Path) -> None:
    again = tmp_path / "again"
    assert dump(again, 3, 2).returncode == 0
    assert checksums(again) == checksums(dumped)


def test_sigkill_mid_dump_then_rerun_equals_an_uninterrupted_dump(tmp_path: Path) -> None:
    reference = tmp_path / "reference"
    start = time.perf_counter()
    assert dump(reference, 60, 4, "--workers", "1").returncode == 0
    duration = time.perf_counter() - start
    out = tmp_path / "killed"
    rng = random.Random(0)
    args = [str(BINARY), "dump", *FLAGS, "--scenes", "60", "--shard-size", "4", "--workers", "1", "--out", str(out)]
    interrupted = 0
    for _ in range(4):
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.1, 0.5) * duration)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            interrupted += 1
        proc.wait()
        # Never a half-written shard under its final name: every final-named shard is whole.
        for shard in out.glob("shard-*.mcap"):
            with shard.open("rb") as f:
                make_reader(f).get_summary()
    assert interrupted >= 2, "the dump finished before it could be killed"
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert checksums(out) == checksums(reference)
    assert not list(out.glob("*.partial"))


def test_a_directory_of_another_config_or_seed_is_refused(tmp_path: Path, dumped: Path) -> None:
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in dumped.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    result = subprocess.run(
        [str(BINARY), "dump", *FLAGS[:-1], "5", "--scenes", "3", "--shard-size", "2", "--out", str(copy)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0 and "seed" in result.stderr
    with pytest.raises(cs.DatasetError, match="seed|config"):
        cs.BatchEnv(2, config=CONFIG, seed=5, source=copy).reset(seed=5)


def test_missing_truncated_and_foreign_files_raise_dataset_error(tmp_path: Path, dumped: Path) -> None:
    with pytest.raises(cs.DatasetError, match="manifest"):
        cs.Dataset(tmp_path / "nowhere")
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in dumped.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    shard = broken / "shard-00000.mcap"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    with pytest.raises(cs.DatasetError, match="shard-00000"):
        cs.Dataset(broken).views(0)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    for f in dumped.iterdir():
        (foreign / f.name).write_bytes(f.read_bytes())
    (foreign / "shard-00001.mcap").write_bytes(b"not an mcap file at all" * 100)
    with pytest.raises(cs.DatasetError, match="shard-00001"):
        cs.Dataset(foreign).scene(2)
    with pytest.raises(cs.InvalidInputError, match=r"`index`.*got -1"):
        cs.Dataset(dumped).scene(-1)
    with pytest.raises(cs.InvalidInputError, match=r"`views\[1\]`.*got -2"):
        cs.Dataset(dumped).views(0, views=[0, -2])
    (foreign / "manifest.json").write_text("{ nope")
    with pytest.raises(cs.DatasetError, match="manifest"):
        cs.Dataset(foreign)
