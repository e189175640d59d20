//! Scene datasets as MCAP shards: writing them (`ShardWriter`, `Manifest`), reading them
//! back (`DatasetReader`) and replaying them as an episode source (`DatasetSource`).
//!
//! A dump directory holds `shard-XXXXX.mcap` files of a fixed number of scenes and a
//! `manifest.json`. Each shard carries Foxglove protobuf messages (`/camera/color`,
//! `/camera/depth`, `/camera/mask` `RawImage`s, `/camera/calibration`, `/tf`, `/scene`), the
//! ground truth as JSON on `/ground_truth`, and a `circumspect` metadata record. Log times
//! encode (scene, view) as `(scene_index * 1000 + view) * 1_000_000` ns. This module does not
//! generate or render; the `circumspect dump` command feeds it.

pub use dataset_reader::DatasetReader;
pub use dataset_source::DatasetSource;
pub use manifest::{
    sha256_file, shard_file_name, sync_dir, Manifest, ShardEntry, FORMAT_VERSION, MANIFEST_FILE,
};
pub use shard_writer::{
    log_time_ns, DepthEncoding, ShardWriter, CHUNK_SIZE_BYTES, FRAME_CAMERA, FRAME_WORLD,
    MAX_SCENE_INDEX, MAX_VIEWS_PER_SCENE, METADATA_NAME, TOPIC_CALIBRATION, TOPIC_COLOR,
    TOPIC_DEPTH, TOPIC_GROUND_TRUTH, TOPIC_MASK, TOPIC_SCENE, TOPIC_TF,
};

pub mod foxglove;

mod dataset_reader;
mod dataset_source;
mod manifest;
mod shard_writer;
