"""Episode recordings: one evaluated episode of one camera policy as an MCAP file that Foxglove opens.

``circumspect-eval --record K`` writes the first K test episodes of every policy to
``OUT/recordings/<policy>/episode-XXXX.mcap`` (XXXX: the episode index of ``episodes.csv``).
Each file holds, for every frame i = 1..T of the episode, at log time
``i * 1_000_000_000`` ns (frame i at i seconds on Foxglove's timeline; every header stamp is
the same time), in this order:

- ``/ground_truth`` (frame 1 only): the scene's ground truth as ``circumspect scene`` prints
  it (:func:`ground_truth_json`); JSON, schema ``circumspect.GroundTruth`` (jsonschema);
- ``/tf``: ``foxglove.FrameTransforms``, world → camera, the pose of the view the policy is at
  (its ``SceneConfig.camera_poses()`` entry);
- ``/camera/calibration``: ``foxglove.CameraCalibration`` of the rig (``plumb_bob``, no
  distortion), frame ``camera``;
- ``/camera/color``, ``/camera/depth``, ``/camera/mask``: ``foxglove.RawImage`` ``rgb8``,
  ``32FC1`` (metres, 0: no hit) and ``mono8`` (object id + 1), frame ``camera``: what the
  policy saw at that frame;
- ``/scene``: ``foxglove.SceneUpdate``, entity ``scene-N`` (N: the scene index) in frame
  ``world``: the true objects and the occluder;
- ``/predicted``: ``foxglove.SceneUpdate``, entity ``predicted-N`` in frame ``world``: what
  the enumerate stream answered after this frame;
- ``/metrics``: JSON, schema ``circumspect.EpisodeFrame`` (jsonschema): policy, episode,
  scene, frame, view, the action taken after the frame and its move, S at ``--tau``, δ, and
  the predictions as numbers (camera-base and world positions).

The topics, frame ids, encodings, schemas and primitives are those of ``circumspect dump``
(``format.rs``, ``schemas/`` and ``convert.rs`` in ``crates/dataset/src/``), so a recording
and a dump shard look the same in Foxglove; ``/predicted`` and ``/metrics`` are new, and ``/scene`` is repeated at every
frame (a dump writes it once per scene) so that any frame shows the objects. The true objects are drawn as the
dump draws them (cones as cylinders with ``top_scale`` 0, capsules as their bounding
cylinder along the object's x, pyramids as cones, the occluder as a grey cube) in the
renderer's colours. The model predicts shape, colour and centre in the camera-base frame of
the current view; here each prediction is moved into the world with that view's
``SceneConfig.camera_base_poses()`` and drawn as its shape at the config's nominal
``object_size_m``, unrotated, half transparent. A SceneUpdate replaces the entity of the same
id, so each frame shows that frame's answer only. The ``circumspect`` metadata record holds
the config JSON, the policy, episode, scene, split, checkpoint, τ and the log-time rule.

What it does not do: it records, it does not evaluate. Every number in it (δ, S at
``--tau``, the predictions) is the one :func:`circumspect_train.evaluate.evaluate_policy`
computed for the episode; the random policy's recording is its first seed's run, whereas its
rows in ``episodes.csv`` are the mean over ``--random-seeds`` (equal with one seed). It does
not record the queries and answers of the other six streams, the Q values, or the oracle's
lookahead frames; depth is always ``32FC1`` (a dump can also store ``16UC1``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import circumspect as cs

try:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap.writer import CompressionType, Writer
    from mcap_protobuf.schema import build_file_descriptor_set
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "--record needs the mcap, mcap-protobuf-support and foxglove-schemas-protobuf packages "
        "(pip install 'circumspect-train[record]')"
    ) from exc

TOPIC_GROUND_TRUTH = "/ground_truth"
TOPIC_TF = "/tf"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_COLOR = "/camera/color"
TOPIC_DEPTH = "/camera/depth"
TOPIC_MASK = "/camera/mask"
TOPIC_SCENE = "/scene"
"""The true objects (the dump's topic)."""
TOPIC_PREDICTED = "/predicted"
"""The enumerate stream's answer."""
TOPIC_METRICS = "/metrics"
FRAME_WORLD = "world"
FRAME_CAMERA = "camera"
"""The camera frame, OpenCV axes (x right, y down, z forward), as in a dump."""
METADATA_NAME = "circumspect"
FRAME_TICK_NS = 1_000_000_000
"""Log time of frame i (1-based) is ``i * FRAME_TICK_NS``."""
CHUNK_SIZE_BYTES = 1 << 20
PREDICTED_ALPHA = 0.5

COLOURS_RGB = {
    "red": (220, 40, 40),
    "green": (40, 190, 60),
    "blue": (40, 80, 230),
    "yellow": (235, 215, 40),
    "cyan": (40, 210, 220),
    "magenta": (210, 50, 210),
    "orange": (245, 140, 30),
    "white": (240, 240, 240),
}
"""The renderer's colours (``Colour::rgb`` in ``crates/scene/src/catalog.rs``), 0–255."""
OCCLUDER_GREY = 0.6

GROUND_TRUTH_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "circumspect.GroundTruth",
    "description": "One scene's ground truth, as printed by `circumspect scene`: config, objects, rests_on pairs, "
    "occluder, and per view the camera pose, K and per-object labels.",
    "type": "object",
    "required": ["config", "seed", "index", "setup", "objects", "rests_on", "views"],
    "properties": {
        "config": {"type": "object"},
        "seed": {"type": "integer"},
        "index": {"type": "integer"},
        "setup": {"type": "string"},
        "objects": {"type": "array", "items": {"type": "object"}},
        "rests_on": {"type": "array"},
        "occluder": {"type": ["object", "null"]},
        "attempts": {"type": "integer"},
        "views": {"type": "array", "items": {"type": "object"}},
    },
}
"""The dump's ``/ground_truth`` schema (``GROUND_TRUTH_SCHEMA`` in ``crates/dataset/src/schemas/mod.rs``)."""

_PREDICTED_OBJECT = {
    "type": "object",
    "properties": {
        "shape": {"type": "string"},
        "colour": {"type": "string"},
        "position_world": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "position_camera_base": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
    },
}
EPISODE_FRAME_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "circumspect.EpisodeFrame",
    "description": "One frame of an evaluated episode: the policy's view, the action it took after the frame, and "
    "the model's delta and enumerate success rate S after the frame (the row of episodes.csv).",
    "type": "object",
    "required": ["policy", "episode", "scene_index", "frame", "view", "success", "delta"],
    "properties": {
        "policy": {"type": "string"},
        "episode": {"type": "integer", "description": "episode index of episodes.csv"},
        "scene_index": {"type": "integer"},
        "frame": {"type": "integer", "description": "1-based frame of the episode"},
        "view": {"type": "integer", "description": "rig view index"},
        "action": {"type": ["integer", "null"], "description": "action index taken after this frame"},
        "move": {"description": "that action's view move (an env action), null after the last frame"},
        "success": {"type": ["number", "null"], "description": "S at tau_m after this frame"},
        "tau_m": {"type": ["number", "null"], "description": "position tolerance of S, metres; null: infinite"},
        "delta": {"type": ["number", "null"], "description": "sum of the seven stream losses after this frame"},
        "predicted": {"type": "array", "items": _PREDICTED_OBJECT},
    },
}


def log_time_ns(frame: int) -> int:
    """The log time of 1-based ``frame``, nanoseconds."""
    return frame * FRAME_TICK_NS


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def quaternion_of(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """A 3×3 rotation matrix → its unit quaternion (x, y, z, w), w ≥ 0 where that is unambiguous."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    norm = math.sqrt(sum(c * c for c in q))
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def _multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """The quaternion product a·b, both (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


_IDENTITY = (0.0, 0.0, 0.0, 1.0)
_QUARTER_TURN_Y = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))


def _pose(position: Sequence[float], rotation: Sequence[float]) -> Pose:
    x, y, z = (float(c) for c in position)
    qx, qy, qz, qw = (float(c) for c in rotation)
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _color(colour: str, alpha: float = 1.0) -> Color:
    r, g, b = COLOURS_RGB[colour]
    return Color(r=r / 255.0, g=g / 255.0, b=b / 255.0, a=alpha)


def _add_shape(
    entity: SceneEntity,
    shape: str,
    size_m: float,
    position: Sequence[float],
    rotation: Sequence[float],
    color: Color,
) -> None:
    """Append the primitive of one object to ``entity``, as the dump draws it (``scene_update``
    in ``convert.rs``, dimensions of ``Shape::dims`` in ``catalog.rs``)."""
    size = float(size_m)
    half = 0.5 * size

    def cylinder(extra: Sequence[float], diameter: float, height: float, top: float) -> None:
        entity.cylinders.append(
            CylinderPrimitive(
                pose=_pose(position, _multiply(rotation, extra)),
                size=Vector3(x=diameter, y=diameter, z=height),
                bottom_scale=1.0,
                top_scale=top,
                color=color,
            )
        )

    if shape == "cube":
        s = 2.0 * half
        entity.cubes.append(CubePrimitive(pose=_pose(position, rotation), size=Vector3(x=s, y=s, z=s), color=color))
    elif shape == "sphere":
        s = 2.0 * half
        entity.spheres.append(SpherePrimitive(pose=_pose(position, rotation), size=Vector3(x=s, y=s, z=s), color=color))
    elif shape == "cylinder":
        cylinder(_IDENTITY, 2.0 * half, 2.0 * half, 1.0)
    elif shape in ("cone", "pyramid"):  # a pyramid: the cone of its base's inscribed radius
        cylinder(_IDENTITY, 2.0 * half, 2.0 * half, 0.0)
    elif shape == "capsule":  # its bounding cylinder, segment along the object's x
        radius = 0.3 * size
        half_segment = 0.625 * size - radius
        cylinder(_QUARTER_TURN_Y, 2.0 * radius, 2.0 * (half_segment + radius), 1.0)
    else:
        raise ValueError(f"unknown shape {shape!r}")


def scene_entity(scene: cs.Scene, t_ns: int) -> SceneEntity:
    """The true objects and the occluder of ``scene`` in the world frame (entity ``scene-N``)."""
    entity = SceneEntity(timestamp=_stamp(t_ns), frame_id=FRAME_WORLD, id=f"scene-{scene.index}")
    for obj in scene.objects:
        _add_shape(entity, obj["shape"], obj["size"], obj["position_world"], obj["rotation"], _color(obj["colour"]))
    if scene.occluder is not None:
        hx, hy, hz = (2.0 * float(h) for h in scene.occluder["half_extents_m"])
        entity.cubes.append(
            CubePrimitive(
                pose=_pose(scene.occluder["position_world"], _IDENTITY),
                size=Vector3(x=hx, y=hy, z=hz),
                color=Color(r=OCCLUDER_GREY, g=OCCLUDER_GREY, b=OCCLUDER_GREY, a=1.0),
            )
        )
    return entity


def to_world(points_base: np.ndarray, world_from_base: np.ndarray) -> np.ndarray:
    """[N, 3] points in a camera-base frame → [N, 3] world points, with that frame's 4×4 pose."""
    pose = np.asarray(world_from_base, dtype=np.float64)
    return np.asarray(points_base, dtype=np.float64).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]


def predicted_objects(predicted: Sequence[Sequence[float]], world_from_base: np.ndarray) -> list[dict[str, Any]]:
    """One frame's decoded enumerate answer ([P, 5] rows of shape, colour, x, y, z in the
    camera-base frame, :func:`circumspect_train.streams.enumerated_objects`) as named objects
    with their position in the camera-base frame and in the world."""
    rows = np.asarray(predicted, dtype=np.float64).reshape(-1, 5)
    world = to_world(rows[:, 2:5], world_from_base)
    return [
        {
            "shape": cs.SHAPES[int(row[0])],
            "colour": cs.COLOURS[int(row[1])],
            "position_world": [float(c) for c in w],
            "position_camera_base": [float(c) for c in row[2:5]],
        }
        for row, w in zip(rows, world, strict=True)
    ]


def predicted_entity(objects: list[dict[str, Any]], scene_index: int, size_m: float, t_ns: int) -> SceneEntity:
    """The predicted objects (:func:`predicted_objects`) in the world frame (entity ``predicted-N``)."""
    entity = SceneEntity(timestamp=_stamp(t_ns), frame_id=FRAME_WORLD, id=f"predicted-{scene_index}")
    for obj in objects:
        color = _color(obj["colour"], PREDICTED_ALPHA)
        _add_shape(entity, obj["shape"], size_m, obj["position_world"], _IDENTITY, color)
    return entity


def camera_transform(world_from_camera: np.ndarray, t_ns: int) -> FrameTransforms:
    """The world → camera transform of one view (its ``camera_poses()`` entry)."""
    pose = np.asarray(world_from_camera, dtype=np.float64)
    x, y, z = (float(c) for c in pose[:3, 3])
    qx, qy, qz, qw = quaternion_of(pose[:3, :3])
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=_stamp(t_ns),
                parent_frame_id=FRAME_WORLD,
                child_frame_id=FRAME_CAMERA,
                translation=Vector3(x=x, y=y, z=z),
                rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
            )
        ]
    )


def calibration(k: np.ndarray, width: int, height: int, t_ns: int) -> CameraCalibration:
    """The rig's pinhole calibration, as a dump writes it (``plumb_bob``, zero distortion)."""
    fx, cx, fy, cy = (float(v) for v in (k[0, 0], k[0, 2], k[1, 1], k[1, 2]))
    return CameraCalibration(
        timestamp=_stamp(t_ns),
        frame_id=FRAME_CAMERA,
        width=width,
        height=height,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def raw_image(pixels: np.ndarray, encoding: str, t_ns: int) -> RawImage:
    """A row-major image [H, W] or [H, W, C] as a ``RawImage`` of ``encoding`` in the camera frame."""
    data = np.ascontiguousarray(pixels)
    height, width = data.shape[:2]
    return RawImage(
        timestamp=_stamp(t_ns),
        frame_id=FRAME_CAMERA,
        width=width,
        height=height,
        encoding=encoding,
        step=data.strides[0],
        data=data.tobytes(),
    )


def ground_truth_json(scene: cs.Scene) -> bytes:
    """The document ``circumspect scene`` prints (and a dump's ``/ground_truth`` holds): the
    config, the scene, and per rig view its pose, K and each object's camera-base position,
    projected centre and whether it is in frame; without the visible-pixel counts, which need
    every view rendered. Non-finite numbers become null, as serde_json writes them."""
    doc = json.loads(scene.to_json())
    poses = np.asarray(scene.camera_poses(), dtype=np.float64)
    k = np.asarray(scene.intrinsics(), dtype=np.float64).tolist()
    keys = ("id", "position_camera_base", "uv", "in_frame")
    views = [
        {
            "view": v,
            "world_from_camera": pose.tolist(),
            "K": k,
            "objects": [{key: o[key] for key in keys} for o in scene.view_labels(v)],
        }
        for v, pose in enumerate(poses)
    ]
    return _json({"config": doc["config"], **doc["scene"], "views": views})


def _null_non_finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _null_non_finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_null_non_finite(v) for v in value]
    return value


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _json(value: Any) -> bytes:
    return json.dumps(_null_non_finite(value), allow_nan=False, separators=(",", ":")).encode()


class _Channels:
    """The channels of one recording, registered up front in the order of the module table."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.sequence = 0
        protobuf_schemas: dict[str, int] = {}

        def protobuf(topic: str, message_class: Any) -> int:
            name = message_class.DESCRIPTOR.full_name
            if name not in protobuf_schemas:
                data = build_file_descriptor_set(message_class).SerializeToString()
                protobuf_schemas[name] = writer.register_schema(name=name, encoding="protobuf", data=data)
            return writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=protobuf_schemas[name])

        def jsonschema(topic: str, schema: dict[str, Any]) -> int:
            schema_id = writer.register_schema(name=schema["title"], encoding="jsonschema", data=_json(schema))
            return writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

        self.ids = {
            TOPIC_GROUND_TRUTH: jsonschema(TOPIC_GROUND_TRUTH, GROUND_TRUTH_SCHEMA),
            TOPIC_TF: protobuf(TOPIC_TF, FrameTransforms),
            TOPIC_CALIBRATION: protobuf(TOPIC_CALIBRATION, CameraCalibration),
            TOPIC_COLOR: protobuf(TOPIC_COLOR, RawImage),
            TOPIC_DEPTH: protobuf(TOPIC_DEPTH, RawImage),
            TOPIC_MASK: protobuf(TOPIC_MASK, RawImage),
            TOPIC_SCENE: protobuf(TOPIC_SCENE, SceneUpdate),
            TOPIC_PREDICTED: protobuf(TOPIC_PREDICTED, SceneUpdate),
            TOPIC_METRICS: jsonschema(TOPIC_METRICS, EPISODE_FRAME_SCHEMA),
        }

    def put(self, topic: str, t_ns: int, data: bytes | Any) -> None:
        """Write one message: ``bytes`` as they are, a protobuf message serialised."""
        self.sequence += 1
        payload = data if isinstance(data, bytes) else data.SerializeToString()
        self.writer.add_message(
            channel_id=self.ids[topic], log_time=t_ns, data=payload, publish_time=t_ns, sequence=self.sequence
        )


def write_episode(
    path: Path,
    trajectory: dict[str, Any],
    config: cs.SceneConfig,
    actions: Sequence[Any],
    policy: str,
    episode: int,
    tau: float,
    metadata: dict[str, str] | None = None,
) -> None:
    """Write one episode's recording to ``path`` (through ``path.partial``, renamed when complete).

    ``trajectory`` is one entry of ``evaluate_policy(..., keep_frames=True)["trajectories"]``:
    ``scene``, and per frame ``views``, ``rgb``, ``depth``, ``mask``, ``predicted``,
    ``success``, ``delta``, and per move ``actions``; ``actions`` is the env's action set."""
    scene: cs.Scene = trajectory["scene"]
    views = [int(v) for v in trajectory["views"]]
    camera_poses = np.asarray(config.camera_poses(), dtype=np.float64)
    base_poses = np.asarray(config.camera_base_poses(), dtype=np.float64)
    k = np.asarray(config.intrinsics(), dtype=np.float64)
    width, height = config.resolution
    taken = [int(a) for a in trajectory["actions"]]
    info = {
        "config": config.to_json(),
        "policy": policy,
        "episode": str(episode),
        "scene_index": str(scene.index),
        "scene_seed": str(scene.seed),
        "frames": str(len(views)),
        "tau_m": str(tau),
        "version": cs.__version__,
        "log_time": f"frame * {FRAME_TICK_NS} ns (frame 1..T)",
        **(metadata or {}),
    }
    partial = path.with_name(path.name + ".partial")
    path.parent.mkdir(parents=True, exist_ok=True)
    with partial.open("wb") as fh:
        writer = Writer(fh, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"circumspect-train (circumspect {cs.__version__})")
        channels = _Channels(writer)
        writer.add_metadata(METADATA_NAME, info)
        for i, view in enumerate(views):
            t = log_time_ns(i + 1)
            if i == 0:
                channels.put(TOPIC_GROUND_TRUTH, t, ground_truth_json(scene))
            channels.put(TOPIC_TF, t, camera_transform(camera_poses[view], t))
            channels.put(TOPIC_CALIBRATION, t, calibration(k, width, height, t))
            channels.put(TOPIC_COLOR, t, raw_image(np.asarray(trajectory["rgb"][i], dtype=np.uint8), "rgb8", t))
            depth = np.asarray(trajectory["depth"][i], dtype="<f4")
            channels.put(TOPIC_DEPTH, t, raw_image(depth, "32FC1", t))
            channels.put(TOPIC_MASK, t, raw_image(np.asarray(trajectory["mask"][i], dtype=np.uint8), "mono8", t))
            channels.put(TOPIC_SCENE, t, SceneUpdate(entities=[scene_entity(scene, t)]))
            predicted = predicted_objects(trajectory["predicted"][i], base_poses[view])
            entity = predicted_entity(predicted, scene.index, config.object_size_m, t)
            channels.put(TOPIC_PREDICTED, t, SceneUpdate(entities=[entity]))
            action = taken[i] if i < len(taken) else None
            frame = {
                "policy": policy,
                "episode": episode,
                "scene_index": scene.index,
                "frame": i + 1,
                "view": view,
                "action": action,
                "move": None if action is None else actions[action],
                "success": _finite(trajectory["success"][i]),
                "tau_m": _finite(tau),
                "delta": _finite(trajectory["delta"][i]),
                "predicted": predicted,
            }
            channels.put(TOPIC_METRICS, t, _json(frame))
        writer.finish()
    partial.replace(path)


def episode_path(out_dir: Path, policy: str, episode: int) -> Path:
    """``out_dir/<policy>/episode-XXXX.mcap``."""
    return out_dir / policy / f"episode-{episode:04d}.mcap"


def write_recordings(
    out_dir: Path,
    trajectories: dict[str, list[dict[str, Any]]],
    count: int,
    config: cs.SceneConfig,
    actions: Sequence[Any],
    tau: float,
    metadata: dict[str, str] | None = None,
) -> list[Path]:
    """The first ``count`` trajectories of every policy as :func:`write_episode` files under
    ``out_dir/<policy>/``; earlier ``episode-*.mcap`` files there are removed first, so that
    the directory holds this evaluation's recordings only. Returns the paths written."""
    written = []
    for policy, kept in trajectories.items():
        for stale in sorted((out_dir / policy).glob("episode-*.mcap")):
            stale.unlink()
        for episode, trajectory in enumerate(kept[:count]):
            path = episode_path(out_dir, policy, episode)
            write_episode(path, trajectory, config, actions, policy, episode, tau, metadata)
            written.append(path)
    return written
