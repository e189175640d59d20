"""`circumspect dump` files read by independent MCAP readers, compared with live rendering;
resumable and deterministic dumps; `Dataset` and `BatchEnv(source=DIR)`."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from needs import need

import circumspect as cs

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "circumspect"
FLAGS = ["--setup", "occluder", "--n-views", "8", "--resolution", "32", "--seed", "4"]
CONFIG = cs.SceneConfig(setup="occluder", n_views=8, resolution=32)

#: A rig unlike the defaults in every quantity the calibration and transforms carry: a wide
#: image (width and height, cx and cy differ), another field of view, two rings by elevation.
WIDTH, HEIGHT, FOV_Y_DEG = 40, 24, 60.0
N_VIEWS, RING_RADIUS_M, RING_HEIGHT_M, ELEVATIONS_DEG = 5, 1.2, 0.9, (15.0, 50.0)
RIG_FLAGS = [
    "--setup", "occluder", "--seed", "4", "--resolution", f"{WIDTH}x{HEIGHT}", "--fov-y-deg", str(FOV_Y_DEG),
    "--n-views", str(N_VIEWS), "--ring-radius-m", str(RING_RADIUS_M), "--ring-height-m", str(RING_HEIGHT_M),
    "--elevations-deg", ",".join(str(e) for e in ELEVATIONS_DEG),
]  # fmt: skip
#: Log time of (scene, view), nanoseconds: scene * SCENE_TICK_NS + view * VIEW_TICK_NS.
SCENE_TICK_NS, VIEW_TICK_NS = 1_000_000, 1_000


@pytest.fixture(scope="module", autouse=True)
def binary() -> Path:
    """The CLI under test: every test here needs it (a missing one fails in CI)."""
    need(BINARY.exists(), f"{BINARY} not built (make builds it)")
    return BINARY


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes the `json` message encoding (our ground-truth channel)."""

    def decoder_for(self, message_encoding: str, schema: object):  # type: ignore[no-untyped-def]
        return json.loads if message_encoding == "json" else None


def dump(
    out: Path, scenes: int, shard_size: int, *extra: str, flags: list[str] = FLAGS
) -> subprocess.CompletedProcess[str]:
    args = [str(BINARY), "dump", *flags, "--scenes", str(scenes), "--shard-size", str(shard_size), "--out", str(out)]
    return subprocess.run([*args, *extra], capture_output=True, text=True, timeout=300)


def checksums(out: Path) -> dict[str, str]:
    manifest = json.loads((out / "manifest.json").read_text())
    return {s["file"]: s["sha256"] for s in manifest["shards"]}


@pytest.fixture(scope="module")
def dumped(binary: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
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


def expected_pose(view: int) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, eye) of `view` of the RIG_FLAGS rig, from the ring geometry alone: ring
    `view // N_VIEWS` at its elevation, azimuth `2π (view % N_VIEWS) / N_VIEWS` counter-clockwise
    from +x, looking at the origin; OpenCV camera axes (x right, y down, z forward), so the
    rotation's columns are the camera's right, down and forward in the world."""
    ring, k = divmod(view, N_VIEWS)
    distance = math.hypot(RING_RADIUS_M, RING_HEIGHT_M)
    elevation = math.radians(ELEVATIONS_DEG[ring])
    azimuth = 2 * math.pi * k / N_VIEWS
    horizontal = distance * math.cos(elevation)
    eye = np.array([horizontal * math.cos(azimuth), horizontal * math.sin(azimuth), distance * math.sin(elevation)])
    forward = -eye / distance
    right = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])  # horizontal, counter-clockwise
    down = np.cross(forward, right)
    assert down[2] < 0  # the image's down points down in the world
    return np.column_stack([right, down, forward]), eye


def rotation_of(q: Any) -> np.ndarray:
    """The rotation matrix of a unit quaternion with fields x, y, z, w."""
    x, y, z, w = q.x, q.y, q.z, q.w
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0, abs_tol=1e-6)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def stamp_ns(stamp: Any) -> int:
    return stamp.seconds * 1_000_000_000 + stamp.nanos


def test_calibration_and_tf_messages_equal_the_rig_computed_from_its_config(tmp_path: Path) -> None:
    out = tmp_path / "rig"
    result = dump(out, 2, 2, flags=RIG_FLAGS)
    assert result.returncode == 0, result.stderr
    views = len(ELEVATIONS_DEG) * N_VIEWS
    fy = 0.5 * HEIGHT / math.tan(math.radians(FOV_Y_DEG) / 2)  # square pixels: fx = fy
    cx, cy = WIDTH / 2, HEIGHT / 2  # the image centre (pixel i covers [i, i + 1))
    k = [fy, 0, cx, 0, fy, cy, 0, 0, 1]
    p = [fy, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]
    # The Python API's rig of the same config agrees with the geometry computed here.
    config = cs.SceneConfig(
        setup="occluder",
        n_views=N_VIEWS,
        resolution=(WIDTH, HEIGHT),
        fov_y_deg=FOV_Y_DEG,
        ring_radius_m=RING_RADIUS_M,
        ring_height_m=RING_HEIGHT_M,
        elevations_deg=list(ELEVATIONS_DEG),
    )
    assert cs.Dataset(out).config == config
    np.testing.assert_allclose(config.intrinsics().ravel(), k, rtol=1e-6)
    for v, pose in enumerate(config.camera_poses()):
        rotation, eye = expected_pose(v)
        np.testing.assert_allclose(pose[:3, :3], rotation, atol=1e-6)
        np.testing.assert_allclose(pose[:3, 3], eye, atol=1e-6)

    calibrations: dict[tuple[int, int], Any] = {}
    transforms: dict[tuple[int, int], Any] = {}
    image_frames: set[str] = set()
    ground_truth: dict[int, dict] = {}
    with (out / "shard-00000.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            scene, view = divmod(message.log_time // VIEW_TICK_NS, SCENE_TICK_NS // VIEW_TICK_NS)
            if channel.topic == "/camera/calibration":
                assert (scene, view) not in calibrations
                calibrations[scene, view] = decoded
            elif channel.topic == "/tf":
                assert (scene, view) not in transforms
                transforms[scene, view] = decoded
            elif channel.topic.startswith("/camera/"):
                assert (decoded.width, decoded.height) == (WIDTH, HEIGHT)
                image_frames.add(decoded.frame_id)
            elif channel.topic == "/scene":
                assert {e.frame_id for e in decoded.entities} == {"world"}
            elif channel.topic == "/ground_truth":
                ground_truth[decoded["index"]] = decoded
    every_view = {(scene, view) for scene in range(2) for view in range(views)}
    assert set(calibrations) == every_view and set(transforms) == every_view
    assert image_frames == {"camera"}
    for (scene, view), calibration in calibrations.items():
        t = scene * SCENE_TICK_NS + view * VIEW_TICK_NS
        assert stamp_ns(calibration.timestamp) == t
        assert calibration.frame_id == "camera"
        assert (calibration.width, calibration.height) == (WIDTH, HEIGHT)
        assert calibration.distortion_model == "plumb_bob" and list(calibration.D) == [0.0] * 5
        np.testing.assert_allclose(calibration.K, k, rtol=1e-6)
        np.testing.assert_allclose(calibration.R, np.eye(3).ravel())
        np.testing.assert_allclose(calibration.P, p, rtol=1e-6)
        gt_view = ground_truth[scene]["views"][view]
        np.testing.assert_allclose(np.reshape(calibration.K, (3, 3)), gt_view["K"], rtol=1e-6)

        (tf,) = transforms[scene, view].transforms
        assert stamp_ns(tf.timestamp) == t
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", calibration.frame_id)
        rotation, eye = expected_pose(view)
        translation = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
        np.testing.assert_allclose(translation, eye, atol=1e-6)
        np.testing.assert_allclose(rotation_of(tf.rotation), rotation, atol=1e-6)
        # The camera frame's z axis points at the origin: the world origin lies straight ahead.
        np.testing.assert_allclose(
            rotation_of(tf.rotation).T @ -translation, [0, 0, math.hypot(RING_RADIUS_M, RING_HEIGHT_M)], atol=1e-5
        )
        world_from_camera = np.array(gt_view["world_from_camera"])
        np.testing.assert_allclose(world_from_camera[:3, :3], rotation_of(tf.rotation), atol=1e-6)
        np.testing.assert_allclose(world_from_camera[:3, 3], translation, atol=1e-6)


def scene_payloads(out: Path) -> dict[int, list[tuple[str, int, bytes]]]:
    """Per scene index, every message of that scene in file order: (topic, log time, data)."""
    scenes: dict[int, list[tuple[str, int, bytes]]] = {}
    for shard in sorted(out.glob("shard-*.mcap")):
        with shard.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                scene = message.log_time // SCENE_TICK_NS
                scenes.setdefault(scene, []).append((channel.topic, message.log_time, bytes(message.data)))
    return scenes


def shard_metadata(out: Path) -> list[dict[str, str]]:
    found = []
    for shard in sorted(out.glob("shard-*.mcap")):
        with shard.open("rb") as f:
            found += [dict(m.metadata) for m in make_reader(f).iter_metadata()]
    return found


def test_every_scene_has_the_same_bytes_whatever_the_workers_and_shard_size(tmp_path: Path) -> None:
    runs: dict[tuple[int, int], Path] = {}
    for workers in (1, 3):
        for shard_size in (4, 5):
            out = tmp_path / f"w{workers}-s{shard_size}"
            result = dump(out, 12, shard_size, "--workers", str(workers))
            assert result.returncode == 0, result.stderr
            runs[workers, shard_size] = out
    assert len(list(runs[1, 4].glob("shard-*.mcap"))) == 3 and len(list(runs[1, 5].glob("shard-*.mcap"))) == 3
    reference = scene_payloads(runs[1, 4])
    assert sorted(reference) == list(range(12))
    for messages in reference.values():
        # /ground_truth and /scene, then five channels per view.
        assert len(messages) == 2 + 5 * 8
        assert {topic for topic, _, _ in messages} == {
            "/ground_truth", "/scene", "/tf", "/camera/calibration", "/camera/color", "/camera/depth", "/camera/mask"
        }  # fmt: skip
    metadata = shard_metadata(runs[1, 4])[0]
    for (workers, shard_size), out in runs.items():
        payloads = scene_payloads(out)
        assert sorted(payloads) == sorted(reference), (workers, shard_size)
        for scene, messages in reference.items():
            assert len(payloads[scene]) == len(messages), (workers, shard_size, scene)
            differ = [(a[:2], b[:2]) for a, b in zip(payloads[scene], messages, strict=True) if a != b]
            assert not differ, (workers, shard_size, scene, differ[:3])
        assert all(m == metadata for m in shard_metadata(out)), (workers, shard_size)
    # With the same shard size the files themselves are equal, byte for byte.
    for shard_size in (4, 5):
        assert checksums(runs[1, shard_size]) == checksums(runs[3, shard_size])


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


#: A depth sensor unlike the default one in every parameter (the CLI gets it as NAME=VALUE pairs).
NOISE = {
    "sigma_a_m": 0.002, "sigma_b_per_m": 0.003, "edge_jump_m": 0.04, "edge_dropout_prob": 0.3, "quantisation_m": 0.0005
}  # fmt: skip


def test_batch_env_and_the_dump_give_identical_noisy_depth(tmp_path: Path, dumped: Path) -> None:
    out = tmp_path / "noisy"
    result = dump(out, 3, 2, "--depth-noise", ",".join(f"{k}={v}" for k, v in NOISE.items()))
    assert result.returncode == 0, result.stderr
    config = CONFIG.replace(depth_noise=NOISE)
    ds = cs.Dataset(out)
    # The flag and the Python field describe the same config, recorded in the manifest; a
    # dump without noise has no such field (its manifest reads as before the field existed).
    assert ds.config == config and ds.config.depth_noise == NOISE
    recorded = json.loads((out / "manifest.json").read_text())["config"]["depth_noise"]
    # (The manifest writes the f32 fields widened to f64, as it does every config float.)
    assert {k: np.float32(v) for k, v in recorded.items()} == {k: np.float32(v) for k, v in NOISE.items()}
    assert "depth_noise" not in json.loads((dumped / "manifest.json").read_text())["config"]
    assert CONFIG.depth_noise is None and cs.SceneConfig(depth_noise=True).depth_noise is not None
    live = cs.BatchEnv(3, config=config, steps=4, seed=4)
    stored = cs.BatchEnv(3, config=config, steps=4, seed=4, source=out)
    pairs = [(live.reset(seed=4), stored.reset(seed=4))]
    for a in ([1, 2, 3], [6, 0, 5], [3, 3, 3]):
        pairs.append((live.step(np.array(a)), stored.step(np.array(a))))
    renderer = cs.Renderer()
    noisy = total = 0
    for (obs, labels), (obs_stored, _) in pairs:
        for key in ("rgb", "depth", "mask"):
            assert obs[key].tobytes() == obs_stored[key].tobytes(), key
        # Env e plays scene e (round 0); its view's depth as the dump stored it, bit for bit.
        for env, view in enumerate(labels["view"].tolist()):
            from_dump = ds.views(env, views=[view])["depth"][0]
            assert obs["depth"][env].tobytes() == from_dump.tobytes(), (env, view)
            exact = renderer.render(ds.scene(env), views=[view])["depth"][0]
            noisy += int(np.count_nonzero(obs["depth"][env] != exact))
            total += exact.size
    assert noisy > total // 4, f"only {noisy} of {total} pixels differ from the exact depth"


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
