//! `ShardWriter`: one MCAP shard of a dump, scene by scene.
//!
//! It registers the schemas and channels, writes the `circumspect` metadata record, then per
//! scene the ground truth and the scene's primitives at view 0's log time and, per view, the
//! camera pose, the calibration and the three images (colour, depth, mask); here a "frame" is
//! always one view's images, and coordinate frames are named as such. Log times encode
//! (scene, view) (see [`log_time_ns`]). No wall-clock time enters the file, chunks have a
//! fixed size and compression is single-threaded, so the same input always gives the same
//! bytes. It does not render, add depth noise, name shards or write the manifest: the
//! `circumspect dump` command does, and feeds it frames.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use circumspect_render::Frames;
use circumspect_scene::{CameraRig, Scene, SceneConfig};
use mcap::records::MessageHeader;

use crate::convert::{calibration, camera_pose, raw_image, scene_update};
use crate::error::{dataset_error, error_chain, DatasetError};
use crate::format::{
    log_time_ns, DepthEncoding, CHUNK_SIZE_BYTES, COLOR_ENCODING, FORMAT_VERSION,
    LOG_TIME_ENCODING, MASK_ENCODING, MAX_VIEWS_PER_SCENE, METADATA_NAME, TOPIC_CALIBRATION,
    TOPIC_COLOR, TOPIC_DEPTH, TOPIC_GROUND_TRUTH, TOPIC_MASK, TOPIC_SCENE, TOPIC_TF,
};
use crate::foxglove::{CameraCalibration, Timestamp};
use crate::schemas;

/// The channel id of each topic.
struct Channels {
    color: u16,
    depth: u16,
    mask: u16,
    calibration: u16,
    camera_pose: u16,
    scene: u16,
    ground_truth: u16,
}

/// Writes one shard file. Call [`ShardWriter::finish`] to complete it; a writer dropped
/// before that leaves an incomplete file (which a dump names `.partial`).
pub struct ShardWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    depth: DepthEncoding,
    sequence: u32,
    scratch: Vec<u8>,
}

impl ShardWriter {
    /// Create `path` and write the header, schemas, channels and the `circumspect`
    /// metadata record (config JSON, seed, version, depth encoding).
    ///
    /// # Errors
    /// `File` naming the file on I/O failure.
    pub fn create(
        path: &Path,
        config: &SceneConfig,
        seed: u64,
        depth: DepthEncoding,
    ) -> Result<Self, DatasetError> {
        let err = |e: mcap::McapError| dataset_error(path, error_chain(&e));
        let file = File::create(path).map_err(|e| dataset_error(path, error_chain(&e)))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .profile("")
            .library(format!("circumspect {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(err)?;
        let none = BTreeMap::new();
        let raw = writer
            .add_schema(
                schemas::RAW_IMAGE,
                "protobuf",
                schemas::RAW_IMAGE_DESCRIPTOR,
            )
            .map_err(err)?;
        let calib = writer
            .add_schema(
                schemas::CAMERA_CALIBRATION,
                "protobuf",
                schemas::CAMERA_CALIBRATION_DESCRIPTOR,
            )
            .map_err(err)?;
        let transforms = writer
            .add_schema(
                schemas::FRAME_TRANSFORMS,
                "protobuf",
                schemas::FRAME_TRANSFORMS_DESCRIPTOR,
            )
            .map_err(err)?;
        let scene = writer
            .add_schema(
                schemas::SCENE_UPDATE,
                "protobuf",
                schemas::SCENE_UPDATE_DESCRIPTOR,
            )
            .map_err(err)?;
        let gt = writer
            .add_schema(
                schemas::GROUND_TRUTH,
                "jsonschema",
                schemas::GROUND_TRUTH_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let channels = Channels {
            color: writer
                .add_channel(raw, TOPIC_COLOR, "protobuf", &none)
                .map_err(err)?,
            depth: writer
                .add_channel(raw, TOPIC_DEPTH, "protobuf", &none)
                .map_err(err)?,
            mask: writer
                .add_channel(raw, TOPIC_MASK, "protobuf", &none)
                .map_err(err)?,
            calibration: writer
                .add_channel(calib, TOPIC_CALIBRATION, "protobuf", &none)
                .map_err(err)?,
            camera_pose: writer
                .add_channel(transforms, TOPIC_TF, "protobuf", &none)
                .map_err(err)?,
            scene: writer
                .add_channel(scene, TOPIC_SCENE, "protobuf", &none)
                .map_err(err)?,
            ground_truth: writer
                .add_channel(gt, TOPIC_GROUND_TRUTH, "json", &none)
                .map_err(err)?,
        };
        let config_json =
            serde_json::to_string(config).map_err(|e| dataset_error(path, error_chain(&e)))?;
        let metadata = BTreeMap::from([
            ("config".to_string(), config_json),
            ("seed".to_string(), seed.to_string()),
            ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ("format_version".to_string(), FORMAT_VERSION.to_string()),
            ("depth".to_string(), depth.name().to_string()),
            ("log_time".to_string(), LOG_TIME_ENCODING.to_string()),
        ]);
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata,
            })
            .map_err(err)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels,
            depth,
            sequence: 0,
            scratch: Vec::new(),
        })
    }

    fn put(
        &mut self,
        channel: u16,
        log_time: u64,
        message: &impl prost::Message,
    ) -> Result<(), DatasetError> {
        self.scratch.clear();
        message
            .encode(&mut self.scratch)
            .map_err(|e| dataset_error(&self.path, error_chain(&e)))?;
        let data = std::mem::take(&mut self.scratch);
        let result = self.put_bytes(channel, log_time, &data);
        self.scratch = data;
        result
    }

    fn put_bytes(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<(), DatasetError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence: self.sequence,
                    log_time,
                    publish_time: log_time,
                },
                data,
            )
            .map_err(|e| dataset_error(&self.path, error_chain(&e)))
    }

    /// Write one scene: `/ground_truth` and `/scene` at view 0's time, then for every view
    /// `/tf` (its camera pose), `/camera/calibration`, `/camera/color`, `/camera/depth`,
    /// `/camera/mask`. `frames` holds the images of every rig view of the scene in view order.
    ///
    /// # Errors
    /// `Shape` when `frames` does not match the rig; `InvalidArgument` when the rig has more
    /// views than log times tell apart; `File` on I/O failure.
    pub fn write_scene(
        &mut self,
        rig: &CameraRig,
        scene: &Scene,
        frames: &Frames,
        ground_truth_json: &str,
    ) -> Result<(), DatasetError> {
        let k = &rig.intrinsics;
        if frames.count != rig.views.len() || frames.width != k.width || frames.height != k.height {
            return Err(DatasetError::Shape {
                what: "frames",
                expected: format!("{} views of {}x{}", rig.views.len(), k.width, k.height),
                got: format!(
                    "{} views of {}x{}",
                    frames.count, frames.width, frames.height
                ),
            });
        }
        if rig.views.len() > MAX_VIEWS_PER_SCENE {
            return Err(DatasetError::InvalidArgument {
                name: "n_views",
                reason: format!("a dump holds at most {MAX_VIEWS_PER_SCENE} views per scene"),
            });
        }
        let t0 = log_time_ns(scene.index, 0);
        self.put_bytes(self.channels.ground_truth, t0, ground_truth_json.as_bytes())?;
        self.put(self.channels.scene, t0, &scene_update(scene, t0))?;
        let size = (k.width, k.height);
        let calibration = calibration(k);
        for (v, pose) in rig.views.iter().enumerate() {
            let t = log_time_ns(scene.index, v);
            let stamp = Some(Timestamp::from_nanos(t));
            self.put(
                self.channels.camera_pose,
                t,
                &camera_pose(&pose.world_from_camera, stamp),
            )?;
            self.put(
                self.channels.calibration,
                t,
                &CameraCalibration {
                    timestamp: stamp,
                    ..calibration.clone()
                },
            )?;
            let Some(view) = frames.view(v) else {
                return Err(DatasetError::Shape {
                    what: "frames",
                    expected: format!("view {v}"),
                    got: format!("{} views", frames.count),
                });
            };
            let color = raw_image(stamp, size, COLOR_ENCODING, 3, view.rgb.to_vec());
            self.put(self.channels.color, t, &color)?;
            let depth = raw_image(
                stamp,
                size,
                self.depth.image_encoding(),
                self.depth.bytes_per_pixel(),
                self.depth.encode(view.depth_m),
            );
            self.put(self.channels.depth, t, &depth)?;
            let mask = raw_image(stamp, size, MASK_ENCODING, 1, view.mask.to_vec());
            self.put(self.channels.mask, t, &mask)?;
        }
        Ok(())
    }

    /// Write the summary, flush and fsync the file.
    ///
    /// # Errors
    /// `File` naming the file on I/O failure.
    pub fn finish(mut self) -> Result<(), DatasetError> {
        let path = self.path.clone();
        self.writer
            .finish()
            .map_err(|e| dataset_error(&path, error_chain(&e)))?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| dataset_error(&path, error_chain(&e)))?;
        file.sync_all()
            .map_err(|e| dataset_error(&path, error_chain(&e)))
    }
}
