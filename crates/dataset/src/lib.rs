//! The circumspect dump format: scene datasets as MCAP shards, written (`ShardWriter`,
//! `Manifest`) and read back (`DatasetReader`).
//!
//! A dump directory holds `shard-XXXXX.mcap` files of a fixed number of scenes and a
//! `manifest.json`. Each shard carries Foxglove protobuf messages (`/camera/color`,
//! `/camera/depth`, `/camera/mask` `RawImage`s, `/camera/calibration`, the camera poses on
//! `/tf`, `/scene`), the ground truth as JSON on `/ground_truth`, and a `circumspect`
//! metadata record. Log times encode (scene, view) as `(scene_index * 1000 + view) * 1000`
//! ns. `format` holds what the writer and the reader share, `schemas` and `foxglove` the
//! message schemas and structs, and errors are [`DatasetError`]s that name the file at fault.
//!
//! This crate does not generate, render or add depth noise (the `circumspect dump` command
//! feeds it frames), and it knows nothing of episodes: `circumspect-episode` replays a dump
//! through `DatasetReader` as its `DatasetSource`.

pub use dataset_reader::DatasetReader;
pub use error::DatasetError;
pub use format::{
    log_time_ns, DepthEncoding, CHUNK_SIZE_BYTES, COLOR_ENCODING, COORDINATE_FRAME_CAMERA,
    COORDINATE_FRAME_WORLD, FORMAT_VERSION, LOG_TIME_ENCODING, MASK_ENCODING, MAX_SCENE_INDEX,
    MAX_VIEWS_PER_SCENE, METADATA_NAME, TOPIC_CALIBRATION, TOPIC_COLOR, TOPIC_DEPTH,
    TOPIC_GROUND_TRUTH, TOPIC_MASK, TOPIC_SCENE, TOPIC_TF,
};
pub use manifest::{sha256_file, shard_file_name, sync_dir, Manifest, ShardEntry, MANIFEST_FILE};
pub use shard_writer::ShardWriter;

pub mod foxglove;
pub mod schemas;

mod convert;
mod dataset_reader;
mod error;
mod format;
mod manifest;
mod shard_writer;
