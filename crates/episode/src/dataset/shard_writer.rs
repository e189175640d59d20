//! `ShardWriter`: one MCAP shard of a dump, scene by scene.
//!
//! Log times encode (scene, view): `log_time = (scene_index * 1000 + view) * 1_000_000` ns
//! (see [`log_time_ns`]); the per-scene messages (`/scene`, `/ground_truth`) sit at view 0's
//! time. No wall-clock time enters the file, chunks have a fixed size and compression is
//! single-threaded, so the same input always gives the same bytes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use circumspect_render::Frames;
use circumspect_scene::{CameraRig, Colour, Quat, Scene, SceneConfig, ShapeDims, Vec3};
use mcap::records::MessageHeader;

use super::foxglove::{
    self, CameraCalibration, Color, CubePrimitive, CylinderPrimitive, FrameTransform,
    FrameTransforms, Pose, Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive,
    Timestamp, Vector3,
};
use super::manifest::{dataset_error, error_chain};
use crate::error::EpisodeError;

/// Uncompressed chunk size of every shard, bytes.
pub const CHUNK_SIZE_BYTES: u64 = 1 << 20;
/// Most views per scene that log times can tell apart.
pub const MAX_VIEWS_PER_SCENE: usize = 1000;

/// Topic of the colour images (`rgb8`).
pub const TOPIC_COLOR: &str = "/camera/color";
/// Topic of the depth images (`32FC1` metres or `16UC1` millimetres).
pub const TOPIC_DEPTH: &str = "/camera/depth";
/// Topic of the instance masks (`mono8`).
pub const TOPIC_MASK: &str = "/camera/mask";
/// Topic of the camera calibration.
pub const TOPIC_CALIBRATION: &str = "/camera/calibration";
/// Topic of the world → camera transforms.
pub const TOPIC_TF: &str = "/tf";
/// Topic of the scene primitives.
pub const TOPIC_SCENE: &str = "/scene";
/// Topic of the ground-truth JSON.
pub const TOPIC_GROUND_TRUTH: &str = "/ground_truth";
/// Name of the MCAP metadata record every shard carries.
pub const METADATA_NAME: &str = "circumspect";
/// Frame id of the world.
pub const FRAME_WORLD: &str = "world";
/// Frame id of the camera (OpenCV axes).
pub const FRAME_CAMERA: &str = "camera";

/// Log time per view step, nanoseconds: one microsecond, so that every scene index up to
/// [`MAX_SCENE_INDEX`] (the test split starts at 2^40) fits in u64 nanoseconds.
const VIEW_TICK_NS: u64 = 1_000;
/// The largest scene index a dump can hold.
pub const MAX_SCENE_INDEX: u64 = u64::MAX / (MAX_VIEWS_PER_SCENE as u64 * VIEW_TICK_NS) - 1;

/// The log time of `(scene index, view)`, nanoseconds: `(scene_index * 1000 + view) * 1000`.
/// Callers keep `scene_index <= MAX_SCENE_INDEX` and `view < MAX_VIEWS_PER_SCENE`.
#[must_use]
pub fn log_time_ns(scene_index: u64, view: usize) -> u64 {
    (scene_index.min(MAX_SCENE_INDEX) * MAX_VIEWS_PER_SCENE as u64
        + (view as u64).min(MAX_VIEWS_PER_SCENE as u64 - 1))
        * VIEW_TICK_NS
}

/// How depth is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DepthEncoding {
    /// `32FC1`: f32 metres, exact.
    F32,
    /// `16UC1`: u16 millimetres, rounded (0 = no hit).
    U16Mm,
}

impl DepthEncoding {
    /// Parse `f32` / `u16mm`.
    ///
    /// # Errors
    /// `InvalidArgument` naming `depth`.
    pub fn from_name(name: &str) -> Result<Self, EpisodeError> {
        match name {
            "f32" => Ok(Self::F32),
            "u16mm" => Ok(Self::U16Mm),
            other => Err(EpisodeError::InvalidArgument {
                name: "depth",
                reason: format!("expected `f32` or `u16mm`, got `{other}`"),
            }),
        }
    }

    /// `f32` or `u16mm`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::U16Mm => "u16mm",
        }
    }

    /// The `RawImage` encoding string.
    #[must_use]
    pub fn image_encoding(self) -> &'static str {
        match self {
            Self::F32 => "32FC1",
            Self::U16Mm => "16UC1",
        }
    }
}

const GROUND_TRUTH_SCHEMA: &str = r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"circumspect.GroundTruth","description":"One scene's ground truth, as printed by `circumspect scene`: config, objects, rests_on pairs, occluder, and per view the camera pose, K and per-object labels.","type":"object","required":["config","seed","index","setup","objects","rests_on","views"],"properties":{"config":{"type":"object"},"seed":{"type":"integer"},"index":{"type":"integer"},"setup":{"type":"string"},"objects":{"type":"array","items":{"type":"object"}},"rests_on":{"type":"array"},"occluder":{"type":["object","null"]},"attempts":{"type":"integer"},"views":{"type":"array","items":{"type":"object"}}}}"#;

struct Channels {
    color: u16,
    depth: u16,
    mask: u16,
    calibration: u16,
    tf: u16,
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
    /// `Dataset` naming the file on I/O failure.
    pub fn create(
        path: &Path,
        config: &SceneConfig,
        seed: u64,
        depth: DepthEncoding,
    ) -> Result<Self, EpisodeError> {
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
                "foxglove.RawImage",
                "protobuf",
                foxglove::RAW_IMAGE_DESCRIPTOR,
            )
            .map_err(err)?;
        let calib = writer
            .add_schema(
                "foxglove.CameraCalibration",
                "protobuf",
                foxglove::CAMERA_CALIBRATION_DESCRIPTOR,
            )
            .map_err(err)?;
        let tf = writer
            .add_schema(
                "foxglove.FrameTransforms",
                "protobuf",
                foxglove::FRAME_TRANSFORMS_DESCRIPTOR,
            )
            .map_err(err)?;
        let scene = writer
            .add_schema(
                "foxglove.SceneUpdate",
                "protobuf",
                foxglove::SCENE_UPDATE_DESCRIPTOR,
            )
            .map_err(err)?;
        let gt = writer
            .add_schema(
                "circumspect.GroundTruth",
                "jsonschema",
                GROUND_TRUTH_SCHEMA.as_bytes(),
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
            tf: writer
                .add_channel(tf, TOPIC_TF, "protobuf", &none)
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
            (
                "format_version".to_string(),
                super::FORMAT_VERSION.to_string(),
            ),
            ("depth".to_string(), depth.name().to_string()),
            (
                "log_time".to_string(),
                "(scene_index * 1000 + view) * 1000 ns".to_string(),
            ),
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
    ) -> Result<(), EpisodeError> {
        self.scratch.clear();
        message
            .encode(&mut self.scratch)
            .map_err(|e| dataset_error(&self.path, error_chain(&e)))?;
        let data = std::mem::take(&mut self.scratch);
        let result = self.put_bytes(channel, log_time, &data);
        self.scratch = data;
        result
    }

    fn put_bytes(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<(), EpisodeError> {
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
    /// `/tf`, `/camera/calibration`, `/camera/color`, `/camera/depth`, `/camera/mask`.
    /// `frames` holds every rig view of the scene in view order.
    ///
    /// # Errors
    /// `Shape` when `frames` does not match the rig; `Dataset` on I/O failure.
    #[allow(clippy::too_many_lines)] // one block per message kind, in the order a reader sees them
    pub fn write_scene(
        &mut self,
        rig: &CameraRig,
        scene: &Scene,
        frames: &Frames,
        ground_truth_json: &str,
    ) -> Result<(), EpisodeError> {
        let k = &rig.intrinsics;
        if frames.count != rig.views.len() || frames.width != k.width || frames.height != k.height {
            return Err(EpisodeError::Shape {
                what: "frames",
                expected: format!("{} views of {}x{}", rig.views.len(), k.width, k.height),
                got: format!(
                    "{} views of {}x{}",
                    frames.count, frames.width, frames.height
                ),
            });
        }
        if rig.views.len() > MAX_VIEWS_PER_SCENE {
            return Err(EpisodeError::InvalidArgument {
                name: "n_views",
                reason: format!("a dump holds at most {MAX_VIEWS_PER_SCENE} views per scene"),
            });
        }
        let t0 = log_time_ns(scene.index, 0);
        self.put_bytes(self.channels.ground_truth, t0, ground_truth_json.as_bytes())?;
        self.put(self.channels.scene, t0, &scene_update(scene, t0))?;
        let (w, h) = (k.width, k.height);
        let calibration = CameraCalibration {
            timestamp: None,
            frame_id: FRAME_CAMERA.into(),
            width: w,
            height: h,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: vec![
                f64::from(k.fx),
                0.0,
                f64::from(k.cx),
                0.0,
                f64::from(k.fy),
                f64::from(k.cy),
                0.0,
                0.0,
                1.0,
            ],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![
                f64::from(k.fx),
                0.0,
                f64::from(k.cx),
                0.0,
                0.0,
                f64::from(k.fy),
                f64::from(k.cy),
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
            ],
        };
        for (v, pose) in rig.views.iter().enumerate() {
            let t = log_time_ns(scene.index, v);
            let stamp = Some(Timestamp::from_nanos(t));
            let (_, rotation, translation) = pose.world_from_camera.to_scale_rotation_translation();
            let tf = FrameTransforms {
                transforms: vec![FrameTransform {
                    timestamp: stamp,
                    parent_frame_id: FRAME_WORLD.into(),
                    child_frame_id: FRAME_CAMERA.into(),
                    translation: Some(vector(translation)),
                    rotation: Some(quaternion(rotation)),
                }],
            };
            self.put(self.channels.tf, t, &tf)?;
            self.put(
                self.channels.calibration,
                t,
                &CameraCalibration {
                    timestamp: stamp,
                    ..calibration.clone()
                },
            )?;
            let Some(view) = frames.view(v) else {
                return Err(EpisodeError::Shape {
                    what: "frames",
                    expected: format!("view {v}"),
                    got: format!("{} views", frames.count),
                });
            };
            let image = |encoding: &str, step: u32, data: Vec<u8>| RawImage {
                timestamp: stamp,
                frame_id: FRAME_CAMERA.into(),
                width: w,
                height: h,
                encoding: encoding.into(),
                step,
                data,
            };
            self.put(
                self.channels.color,
                t,
                &image("rgb8", 3 * w, view.rgb.to_vec()),
            )?;
            let depth = match self.depth {
                DepthEncoding::F32 => image(
                    "32FC1",
                    4 * w,
                    view.depth_m.iter().flat_map(|z| z.to_le_bytes()).collect(),
                ),
                DepthEncoding::U16Mm => image(
                    "16UC1",
                    2 * w,
                    view.depth_m
                        .iter()
                        .flat_map(|z| {
                            ((z * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes()
                        })
                        .collect(),
                ),
            };
            self.put(self.channels.depth, t, &depth)?;
            self.put(
                self.channels.mask,
                t,
                &image("mono8", w, view.mask.to_vec()),
            )?;
        }
        Ok(())
    }

    /// Write the summary, flush and fsync the file.
    ///
    /// # Errors
    /// `Dataset` naming the file on I/O failure.
    pub fn finish(mut self) -> Result<(), EpisodeError> {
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

fn vector(v: Vec3) -> Vector3 {
    Vector3 {
        x: f64::from(v.x),
        y: f64::from(v.y),
        z: f64::from(v.z),
    }
}

fn quaternion(q: Quat) -> Quaternion {
    Quaternion {
        x: f64::from(q.x),
        y: f64::from(q.y),
        z: f64::from(q.z),
        w: f64::from(q.w),
    }
}

fn color(colour: Colour) -> Color {
    let [r, g, b] = colour.rgb();
    Color {
        r: f64::from(r) / 255.0,
        g: f64::from(g) / 255.0,
        b: f64::from(b) / 255.0,
        a: 1.0,
    }
}

/// The scene as Foxglove primitives: cubes, spheres and cylinders as themselves, cones as
/// cylinders with `top_scale` 0, capsules as their bounding cylinder (axis along x), pyramids
/// as cones of the base's inscribed radius; the occluder as a grey cube.
fn scene_update(scene: &Scene, t: u64) -> SceneUpdate {
    let mut entity = SceneEntity {
        timestamp: Some(Timestamp::from_nanos(t)),
        frame_id: FRAME_WORLD.into(),
        id: format!("scene-{}", scene.index),
        frame_locked: false,
        ..SceneEntity::default()
    };
    for object in &scene.objects {
        let position = Vec3::from_array(object.position_world);
        let rotation = Quat::from_array(object.rotation);
        let pose = |extra: Quat| Pose {
            position: Some(vector(position)),
            orientation: Some(quaternion(rotation * extra)),
        };
        let c = Some(color(object.colour));
        let cylinder = |pose: Pose, d: f64, h: f64, top: f64| CylinderPrimitive {
            pose: Some(pose),
            size: Some(Vector3 { x: d, y: d, z: h }),
            bottom_scale: 1.0,
            top_scale: top,
            color: c,
        };
        match object.dims() {
            ShapeDims::Cube { half_side_m } => {
                let s = 2.0 * f64::from(half_side_m);
                entity.cubes.push(CubePrimitive {
                    pose: Some(pose(Quat::IDENTITY)),
                    size: Some(Vector3 { x: s, y: s, z: s }),
                    color: c,
                });
            }
            ShapeDims::Sphere { radius_m } => {
                let s = 2.0 * f64::from(radius_m);
                entity.spheres.push(SpherePrimitive {
                    pose: Some(pose(Quat::IDENTITY)),
                    size: Some(Vector3 { x: s, y: s, z: s }),
                    color: c,
                });
            }
            ShapeDims::Cylinder {
                radius_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_height_m),
                1.0,
            )),
            ShapeDims::Cone {
                radius_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_height_m),
                0.0,
            )),
            ShapeDims::Capsule {
                radius_m,
                half_segment_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2)),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_segment_m + radius_m),
                1.0,
            )),
            ShapeDims::Pyramid {
                half_base_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(half_base_m),
                2.0 * f64::from(half_height_m),
                0.0,
            )),
        }
    }
    if let Some(occluder) = &scene.occluder {
        let [hx, hy, hz] = occluder.half_extents_m.map(|h| 2.0 * f64::from(h));
        entity.cubes.push(CubePrimitive {
            pose: Some(Pose {
                position: Some(vector(Vec3::from_array(occluder.position_world))),
                orientation: Some(quaternion(Quat::IDENTITY)),
            }),
            size: Some(Vector3 {
                x: hx,
                y: hy,
                z: hz,
            }),
            color: Some(Color {
                r: 0.6,
                g: 0.6,
                b: 0.6,
                a: 1.0,
            }),
        });
    }
    SceneUpdate {
        entities: vec![entity],
    }
}
