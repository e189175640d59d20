"""`circumspect-eval --record K`: the episode recordings read back with the `mcap` package and
its protobuf decoder, every message checked against an independent source: the images against
a fresh render of the recorded view, the pose and calibration against the config's rig, the
true objects against the scene, the predictions against a rerun of the policy, δ and S
against episodes.csv, and the views against the env's own start views and view table."""

from __future__ import annotations

import csv
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SRC = ROOT / "python" / "train"
if str(TRAIN_SRC) not in sys.path:
    sys.path.insert(0, str(TRAIN_SRC))

from needs import need_module  # noqa: E402

cs = need_module("circumspect")
torch = need_module("torch")
need_module("mcap")
need_module("mcap_protobuf")
need_module("foxglove_schemas_protobuf")

from mcap.decoder import DecoderFactory as McapDecoderFactory  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from circumspect_train import cli, evaluate  # noqa: E402
from circumspect_train.envs import make_env  # noqa: E402
from circumspect_train.model import SceneModel  # noqa: E402
from circumspect_train.train import Args, train  # noqa: E402

SETUP, RESOLUTION, STEPS = "occluder", 32, 3
EPISODES, NUM_ENVS, RECORD = 4, 2, 3
"""Three recordings from batches of two: the third episode comes from the second batch."""
FRAME_NS = 1_000_000_000

#: The renderer's colours (`Colour::rgb`, crates/scene/src/catalog.rs), written out again here.
RGB = {
    "red": (220, 40, 40), "green": (40, 190, 60), "blue": (40, 80, 230), "yellow": (235, 215, 40),
    "cyan": (40, 210, 220), "magenta": (210, 50, 210), "orange": (245, 140, 30), "white": (240, 240, 240),
}  # fmt: skip
#: topic → (schema name, schema encoding, message encoding); the first seven as in a dump.
CHANNELS = {
    "/ground_truth": ("circumspect.GroundTruth", "jsonschema", "json"),
    "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    "/camera/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf"),
    "/camera/color": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/camera/depth": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/camera/mask": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/predicted": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/metrics": ("circumspect.EpisodeFrame", "jsonschema", "json"),
}


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes the `json` message encoding."""

    def decoder_for(self, message_encoding: str, schema: object):  # type: ignore[no-untyped-def]
        return json.loads if message_encoding == "json" else None


def read_recording(path: Path) -> tuple[dict[str, str], dict[str, tuple[str, str, str]], list[dict[str, Any]]]:
    """(metadata, channels, [{topic: (log_time, decoded)} per whole second of log time, in order])
    of one recording."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}["circumspect"]
        channels: dict[str, tuple[str, str, str]] = {}
        frames: dict[int, dict[str, Any]] = defaultdict(dict)
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            channels[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            frame = message.log_time // FRAME_NS
            assert channel.topic not in frames[frame], f"two {channel.topic} messages at frame {frame}"
            assert message.publish_time == message.log_time
            frames[frame][channel.topic] = (message.log_time, decoded)
    return metadata, channels, [frames[k] for k in sorted(frames)]


def stamp_ns(stamp: Any) -> int:
    return stamp.seconds * 1_000_000_000 + stamp.nanos


def rotation_of(q: Any) -> np.ndarray:
    """The rotation matrix of a unit quaternion (fields or a sequence x, y, z, w)."""
    x, y, z, w = (q.x, q.y, q.z, q.w) if hasattr(q, "w") else q
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0, abs_tol=1e-6)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


QUARTER_TURN_Y = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def primitive(
    shape: str, size: float, position: Any, rotation: np.ndarray, rgba: tuple[float, ...]
) -> tuple[str, np.ndarray]:
    """The dump's primitive of one object (`scene_update` in convert.rs, `Shape::dims` in
    catalog.rs) as (kind, [position 3, rotation 9, size 3, bottom, top, rgba 4])."""
    kind, top, extent = {
        "cube": ("cube", 1.0, (size, size, size)),
        "sphere": ("sphere", 1.0, (size, size, size)),
        "cylinder": ("cylinder", 1.0, (size, size, size)),
        "cone": ("cylinder", 0.0, (size, size, size)),
        "pyramid": ("cylinder", 0.0, (size, size, size)),
        "capsule": ("cylinder", 1.0, (0.6 * size, 0.6 * size, 1.25 * size)),
    }[shape]
    if shape == "capsule":
        rotation = rotation @ QUARTER_TURN_Y
    bottom = 1.0 if kind == "cylinder" else 0.0
    top = top if kind == "cylinder" else 0.0
    return kind, np.array([*position, *rotation.ravel(), *extent, bottom, top, *rgba], dtype=np.float64)


def primitives_of(entity: Any) -> list[tuple[str, np.ndarray]]:
    out = []
    for kind in ("cubes", "spheres", "cylinders"):
        for p in getattr(entity, kind):
            bottom, top = (p.bottom_scale, p.top_scale) if kind == "cylinders" else (0.0, 0.0)
            pos, s, c = p.pose.position, p.size, p.color
            values = [pos.x, pos.y, pos.z, *rotation_of(p.pose.orientation).ravel(), s.x, s.y, s.z, bottom, top]
            out.append((kind[:-1], np.array([*values, c.r, c.g, c.b, c.a])))
    return out


def assert_same_primitives(got: list[tuple[str, np.ndarray]], expected: list[tuple[str, np.ndarray]]) -> None:
    """Equal as multisets, up to float rounding (sorted by kind and position)."""

    def key(p: tuple[str, np.ndarray]) -> tuple[Any, ...]:
        return (p[0], *np.round(p[1][:3], 4))

    got, expected = sorted(got, key=key), sorted(expected, key=key)
    assert [k for k, _ in got] == [k for k, _ in expected]
    for (_, a), (_, b) in zip(got, expected, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def rgba(colour: str, alpha: float) -> tuple[float, ...]:
    return (*(c / 255.0 for c in RGB[colour]), alpha)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A two-update tiny model, evaluated by `circumspect-eval --record 3` on 4 test episodes
    of every policy; τ = ∞ so that S is not 0 everywhere, one random seed so that the random
    policy's rows in episodes.csv are the run it recorded."""
    tmp = tmp_path_factory.mktemp("record")
    run_dir = train(
        Args(
            runs_dir=str(tmp / "runs"),
            run_name="tiny",
            setup=SETUP,
            resolution=RESOLUTION,
            num_envs=2,
            steps=STEPS,
            updates=2,
            ema_decay=0.0,  # the last weights: after 2 updates they score S > 0 in some frame, their average in none
            threads=1,
            progress=False,
            cnn_channels=(4, 4, 8, 8, 8),
            lstm_hidden=16,
            fc_width=16,
            embedding=16,
            head_hidden=16,
            decoder_hidden=16,
        )
    )
    out = tmp / "eval"
    evaluate.main(
        ["--checkpoint", str(run_dir / "checkpoint.pt"), "--out", str(out), "--episodes", str(EPISODES),
         "--num-envs", str(NUM_ENVS), "--record", str(RECORD), "--random-seeds", "1", "--tau", "inf",
         "--trajectories", "1", "--replicates", "20", "--threads", "1", "--no-progress"]
    )  # fmt: skip
    with (out / "episodes.csv").open() as fh:
        rows = {(r["policy"], int(r["episode"]), int(r["frame"])): r for r in csv.DictReader(fh)}
    return {"out": out, "checkpoint": run_dir / "checkpoint.pt", "rows": rows}


@pytest.fixture(scope="module")
def recordings(recorded: dict[str, Any]) -> dict[str, list[tuple[dict[str, str], dict, list[dict[str, Any]]]]]:
    """policy → its recordings, read back, in episode order."""
    out = recorded["out"] / "recordings"
    return {
        policy: [read_recording(path) for path in sorted((out / policy).glob("episode-*.mcap"))]
        for policy in evaluate.POLICIES
    }


@pytest.fixture(scope="module")
def config(recordings: dict[str, list]) -> Any:
    metadata = recordings["greedy"][0][0]
    config = cs.SceneConfig.from_json(metadata["config"])
    assert (config.setup, config.resolution) == (SETUP, (RESOLUTION, RESOLUTION))
    return config


def test_every_policy_has_k_recordings_with_the_dump_layout(recorded: dict[str, Any], recordings: dict) -> None:
    out = recorded["out"] / "recordings"
    assert sorted(p.name for p in out.iterdir()) == sorted(evaluate.POLICIES)
    for policy in evaluate.POLICIES:
        assert sorted(p.name for p in (out / policy).iterdir()) == [f"episode-{e:04d}.mcap" for e in range(RECORD)]
        for episode, (metadata, channels, frames) in enumerate(recordings[policy]):
            assert (metadata["policy"], int(metadata["episode"]), metadata["split"]) == (policy, episode, "test")
            assert channels == CHANNELS
            assert len(frames) == STEPS
            for i, frame in enumerate(frames):
                assert set(frame) == set(CHANNELS) - ({"/ground_truth"} if i else set())
                for topic, (log_time, decoded) in frame.items():
                    assert log_time == (i + 1) * FRAME_NS, topic
                    if topic == "/tf":
                        assert stamp_ns(decoded.transforms[0].timestamp) == log_time
                    elif topic in ("/scene", "/predicted"):
                        assert stamp_ns(decoded.entities[0].timestamp) == log_time
                    elif not topic.startswith("/camera"):
                        continue
                    else:
                        assert stamp_ns(decoded.timestamp) == log_time, topic


def test_views_scenes_and_actions_are_the_episodes_of_episodes_csv(recordings: dict, config: Any) -> None:
    """Episode e is scene e of the env's test sequence from seed 0, from its start view, and
    each recorded action leads to the next recorded view."""
    env = cs.BatchEnv(NUM_ENVS, config=config, steps=STEPS, seed=0, split="test")
    scenes, starts = [], []
    for r in range(-(-RECORD // NUM_ENVS)):
        _, labels = env.reset(seed=0) if r == 0 else env.reset()
        scenes += env.scenes()
        starts += [int(v) for v in labels["view"]]
    table = env.view_table()
    for policy, recs in recordings.items():
        for episode, (metadata, _, frames) in enumerate(recs):
            scene = scenes[episode]
            assert (int(metadata["scene_index"]), int(metadata["scene_seed"])) == (scene.index, scene.seed)
            truth = frames[0]["/ground_truth"][1]
            assert (truth["index"], truth["seed"], truth["setup"]) == (scene.index, scene.seed, SETUP)
            assert truth["objects"] == json.loads(scene.to_json())["scene"]["objects"]
            assert [v["view"] for v in truth["views"]] == list(range(config.total_views))
            assert (
                truth["views"][3]["objects"][0]["position_camera_base"]
                == scene.view_labels(3)[0]["position_camera_base"]
            )
            metrics = [f["/metrics"][1] for f in frames]
            assert [m["frame"] for m in metrics] == [1, 2, 3]
            assert all((m["policy"], m["episode"], m["scene_index"]) == (policy, episode, scene.index) for m in metrics)
            views = [m["view"] for m in metrics]
            assert views[0] == starts[episode]
            assert metrics[-1]["action"] is None and metrics[-1]["move"] is None
            for m, following in zip(metrics, views[1:], strict=False):
                assert table[m["view"], m["action"]] == following
                assert m["move"] == env.actions[m["action"]]
            if policy.startswith("static"):
                assert {m["move"] for m in metrics[:-1]} == {int(policy.removeprefix("static"))}


def test_images_equal_a_fresh_render_of_the_recorded_view(recordings: dict, config: Any) -> None:
    renderer = cs.Renderer()
    checked = 0
    for recs in recordings.values():
        for metadata, _, frames in recs:
            scene = cs.generate_scene(config, seed=int(metadata["scene_seed"]), index=int(metadata["scene_index"]))
            views = [f["/metrics"][1]["view"] for f in frames]
            rendered = renderer.render(scene, views=views)
            for i, frame in enumerate(frames):
                for topic, key, encoding, dtype, channels in (
                    ("/camera/color", "rgb", "rgb8", np.uint8, 3),
                    ("/camera/depth", "depth", "32FC1", np.dtype("<f4"), 1),
                    ("/camera/mask", "mask", "mono8", np.uint8, 1),
                ):
                    image = frame[topic][1]
                    assert (image.encoding, image.width, image.height) == (encoding, RESOLUTION, RESOLUTION)
                    assert image.frame_id == "camera" and image.step == RESOLUTION * channels * np.dtype(dtype).itemsize
                    pixels = np.frombuffer(image.data, dtype).reshape(rendered[key][i].shape)
                    assert np.array_equal(pixels, rendered[key][i]), (topic, metadata["policy"], i)
                    checked += 1
    assert checked == len(evaluate.POLICIES) * RECORD * STEPS * 3


def test_transform_and_calibration_are_the_rig_of_the_recorded_view(recordings: dict, config: Any) -> None:
    poses = np.asarray(config.camera_poses(), dtype=np.float64)
    k = np.asarray(config.intrinsics(), dtype=np.float64)
    for recs in recordings.values():
        for _, _, frames in recs:
            for frame in frames:
                view = frame["/metrics"][1]["view"]
                (tf,) = frame["/tf"][1].transforms
                assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "camera")
                t = tf.translation
                np.testing.assert_allclose(rotation_of(tf.rotation), poses[view][:3, :3], rtol=0, atol=1e-6)
                np.testing.assert_allclose([t.x, t.y, t.z], poses[view][:3, 3], rtol=0, atol=1e-6)
                calib = frame["/camera/calibration"][1]
                assert (calib.frame_id, calib.width, calib.height) == ("camera", RESOLUTION, RESOLUTION)
                np.testing.assert_allclose(np.reshape(calib.K, (3, 3)), k, rtol=1e-7)
                np.testing.assert_allclose(np.reshape(calib.P, (3, 4))[:, :3], k, rtol=1e-7)


def test_true_objects_are_the_scene_in_the_world_frame(recordings: dict, config: Any) -> None:
    for recs in recordings.values():
        for metadata, _, frames in recs:
            scene = cs.generate_scene(config, seed=int(metadata["scene_seed"]), index=int(metadata["scene_index"]))
            expected = [
                primitive(o["shape"], o["size"], o["position_world"], rotation_of(o["rotation"]), rgba(o["colour"], 1))
                for o in scene.objects
            ]
            assert scene.occluder is not None  # the occluder setup
            centre, half = scene.occluder["position_world"], scene.occluder["half_extents_m"]
            expected.append(
                ("cube", np.array([*centre, *np.eye(3).ravel(), *(2 * np.asarray(half)), 0, 0, 0.6, 0.6, 0.6, 1]))
            )
            for frame in frames:
                (entity,) = frame["/scene"][1].entities
                assert (entity.id, entity.frame_id) == (f"scene-{scene.index}", "world")
                assert_same_primitives(primitives_of(entity), expected)


def test_predictions_are_the_policys_answers_moved_into_the_world(
    recorded: dict[str, Any], recordings: dict, config: Any
) -> None:
    """The same policies run again here on the same episodes give the same camera-base answers;
    the recording holds them moved by each view's camera-base pose."""
    model, payload = evaluate.load_trained(Path(recorded["checkpoint"]), torch.device("cpu"))  # as the eval did
    train_args = payload["state"]["args"]
    env = make_env(
        setup=SETUP, num_envs=NUM_ENVS, steps=STEPS, resolution=RESOLUTION, min_objects=train_args["min_objects"],
        max_objects=train_args["max_objects"], seed=0, split="test",
    )  # fmt: skip
    base_poses = np.asarray(config.camera_base_poses(), dtype=np.float64)
    size = config.object_size_m
    seen = 0
    for policy, recs in recordings.items():
        run = evaluate.evaluate_policy(
            model, env, policy, 2, 0, math.inf, torch.device("cpu"), False, keep_trajectories=RECORD, policy_seed=0
        )
        for (_, _, frames), again in zip(recs, run["trajectories"], strict=True):
            for i, frame in enumerate(frames):
                view = again["views"][i]
                assert frame["/metrics"][1]["view"] == view
                pose = base_poses[view]
                answer = np.asarray(again["predicted"][i], dtype=np.float64).reshape(-1, 5)
                world = answer[:, 2:5] @ pose[:3, :3].T + pose[:3, 3]
                named = [(cs.SHAPES[int(a[0])], cs.COLOURS[int(a[1])]) for a in answer]
                metrics = frame["/metrics"][1]["predicted"]
                assert [(m["shape"], m["colour"]) for m in metrics] == named
                np.testing.assert_allclose(
                    [m["position_camera_base"] for m in metrics], answer[:, 2:5].reshape(-1, 3), atol=1e-6
                )
                np.testing.assert_allclose([m["position_world"] for m in metrics], world.reshape(-1, 3), atol=1e-6)
                (entity,) = frame["/predicted"][1].entities
                assert entity.frame_id == "world"
                expected = [
                    primitive(shape, size, w, np.eye(3), rgba(colour, 0.5))
                    for (shape, colour), w in zip(named, world, strict=True)
                ]
                assert_same_primitives(primitives_of(entity), expected)
                seen += len(named)
    assert seen > 0, "no prediction at all: nothing was checked"


def test_delta_and_success_are_the_rows_of_episodes_csv(recorded: dict[str, Any], recordings: dict) -> None:
    rows = recorded["rows"]
    nonzero = 0
    for policy, recs in recordings.items():
        for episode, (_, _, frames) in enumerate(recs):
            for i, frame in enumerate(frames):
                metrics = frame["/metrics"][1]
                row = rows[(policy, episode, i + 1)]
                assert metrics["tau_m"] is None  # --tau inf
                assert f"{metrics['success']:.6g}" == row["success"], (policy, episode, i)
                assert f"{metrics['delta']:.6g}" == row["delta"], (policy, episode, i)
                nonzero += metrics["success"] > 0
    assert nonzero > 0, "S is 0 in every frame: the success check would not see a wrong frame"


def test_no_frames_are_kept_without_record_and_the_flag_is_documented() -> None:
    help_text = "".join(cli.build_parser(evaluate.EvalArgs, "").format_help().split())  # argparse wraps at "-"
    assert "--recordRECORD" in help_text and "OUT/recordings/<policy>/episode-XXXX.mcap" in help_text
    config = cs.SceneConfig(setup=SETUP, resolution=(RESOLUTION, RESOLUTION))
    env = cs.BatchEnv(2, config=config, steps=2, seed=0, split="test")
    from circumspect_train.model import model_config

    model = SceneModel(
        model_config(
            "small",
            resolution=config.resolution,
            n_actions=env.n_actions,
            cnn_channels=(4, 4, 8, 8, 8),
            lstm_hidden=16,
            fc_width=16,
            embedding=16,
            head_hidden=16,
            dense_channels=8,
            dense_hidden=8,
        )  # fmt: skip
    )
    run = evaluate.evaluate_policy(model, env, "static+1", 1, 0, 0.1, torch.device("cpu"), False, keep_trajectories=2)
    assert [set(t) for t in run["trajectories"]] == [{"scene_index", "views", "predicted", "truth"}] * 2
