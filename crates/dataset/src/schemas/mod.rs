//! Every schema a shard registers: the `FileDescriptorSet`s of the four Foxglove protobuf
//! messages and the JSON schema of the ground truth, each under the name it is registered by.
//!
//! The descriptor sets (`*.bin` beside this file) were serialised once from the
//! `foxglove-schemas-protobuf` Python package (each holds the message's file and every file
//! it imports); MCAP readers use them to decode the messages without the `.proto` sources.
//! This module only holds bytes: the message structs are in `foxglove`, and the writer
//! registers these schemas. A schema's bytes are part of every shard, so changing one
//! changes every dump.

/// Schema name of the images.
pub const RAW_IMAGE: &str = "foxglove.RawImage";
/// Schema name of the camera calibration.
pub const CAMERA_CALIBRATION: &str = "foxglove.CameraCalibration";
/// Schema name of the camera poses.
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of the scene primitives.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of the ground truth.
pub const GROUND_TRUTH: &str = "circumspect.GroundTruth";

/// `FileDescriptorSet` of `foxglove.RawImage`.
pub const RAW_IMAGE_DESCRIPTOR: &[u8] = include_bytes!("RawImage.bin");
/// `FileDescriptorSet` of `foxglove.CameraCalibration`.
pub const CAMERA_CALIBRATION_DESCRIPTOR: &[u8] = include_bytes!("CameraCalibration.bin");
/// `FileDescriptorSet` of `foxglove.FrameTransforms`.
pub const FRAME_TRANSFORMS_DESCRIPTOR: &[u8] = include_bytes!("FrameTransforms.bin");
/// `FileDescriptorSet` of `foxglove.SceneUpdate`.
pub const SCENE_UPDATE_DESCRIPTOR: &[u8] = include_bytes!("SceneUpdate.bin");

/// JSON schema (draft 2020-12) of the `/ground_truth` documents: the document that
/// `circumspect scene` prints.
pub const GROUND_TRUTH_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"circumspect.GroundTruth","description":"One scene's ground truth, as printed by `circumspect scene`: config, objects, rests_on pairs, occluder, and per view the camera pose, K and per-object labels.","type":"object","required":["config","seed","index","setup","objects","rests_on","views"],"properties":{"config":{"type":"object"},"seed":{"type":"integer"},"index":{"type":"integer"},"setup":{"type":"string"},"objects":{"type":"array","items":{"type":"object"}},"rests_on":{"type":"array"},"occluder":{"type":["object","null"]},"attempts":{"type":"integer"},"views":{"type":"array","items":{"type":"object"}}}}"#;
