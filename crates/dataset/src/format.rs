//! The facts of the dump format that the writer and the reader must agree on: topics,
//! coordinate frame ids, the metadata record's name, the chunk size, the log-time encoding
//! of (scene, view), the pixel encodings, and the format version.
//!
//! Nothing here touches a file: `ShardWriter` writes what this module describes and
//! `DatasetReader` checks what it reads against it. A change here is a change of the format,
//! which [`FORMAT_VERSION`] must follow.

use crate::error::DatasetError;

/// Version of the dump layout (manifest fields, topics, log-time encoding).
pub const FORMAT_VERSION: u32 = 1;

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
/// Topic of each view's camera pose, the `world_from_camera` transform (parent coordinate
/// frame [`COORDINATE_FRAME_WORLD`], child [`COORDINATE_FRAME_CAMERA`]).
pub const TOPIC_TF: &str = "/tf";
/// Topic of the scene primitives.
pub const TOPIC_SCENE: &str = "/scene";
/// Topic of the ground-truth JSON.
pub const TOPIC_GROUND_TRUTH: &str = "/ground_truth";
/// Name of the MCAP metadata record every shard carries.
pub const METADATA_NAME: &str = "circumspect";
/// Id of the world coordinate frame (the scene's primitives and the camera poses live in it).
pub const COORDINATE_FRAME_WORLD: &str = "world";
/// Id of the camera coordinate frame (OpenCV axes; the images and calibration refer to it).
pub const COORDINATE_FRAME_CAMERA: &str = "camera";

/// Pixel encoding of the colour images.
pub const COLOR_ENCODING: &str = "rgb8";
/// Pixel encoding of the instance masks.
pub const MASK_ENCODING: &str = "mono8";

/// Log time per view step, nanoseconds: one microsecond, so that every scene index up to
/// [`MAX_SCENE_INDEX`] (the test split starts at 2^40) fits in u64 nanoseconds.
const VIEW_TICK_NS: u64 = 1_000;
/// The largest scene index a dump can hold.
pub const MAX_SCENE_INDEX: u64 = u64::MAX / (MAX_VIEWS_PER_SCENE as u64 * VIEW_TICK_NS) - 1;
/// The log-time encoding in words, as the metadata record states it.
pub const LOG_TIME_ENCODING: &str = "(scene_index * 1000 + view) * 1000 ns";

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
    pub fn from_name(name: &str) -> Result<Self, DatasetError> {
        match name {
            "f32" => Ok(Self::F32),
            "u16mm" => Ok(Self::U16Mm),
            other => Err(DatasetError::InvalidArgument {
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

    /// Bytes per stored depth pixel.
    #[must_use]
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::U16Mm => 2,
        }
    }

    /// Depth in metres as stored bytes, little endian: f32 as is, or millimetres rounded and
    /// clamped to `0..=65535`.
    #[must_use]
    pub fn encode(self, depth_m: &[f32]) -> Vec<u8> {
        match self {
            Self::F32 => depth_m.iter().flat_map(|z| z.to_le_bytes()).collect(),
            Self::U16Mm => depth_m
                .iter()
                .flat_map(|z| ((z * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes())
                .collect(),
        }
    }

    /// Append the depth in metres that stored `data` holds to `depth_m` (the inverse of
    /// [`DepthEncoding::encode`], exact for `F32`; a trailing partial pixel is ignored).
    pub fn decode_into(self, data: &[u8], depth_m: &mut Vec<f32>) {
        match self {
            Self::F32 => depth_m.extend(
                data.chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ),
            Self::U16Mm => depth_m.extend(
                data.chunks_exact(2)
                    .map(|b| f32::from(u16::from_le_bytes([b[0], b[1]])) / 1000.0),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_times_order_scenes_then_views_and_saturate() {
        assert_eq!(log_time_ns(0, 0), 0);
        assert_eq!(log_time_ns(2, 5), (2 * 1000 + 5) * 1000);
        assert!(log_time_ns(1, 0) > log_time_ns(0, MAX_VIEWS_PER_SCENE - 1));
        assert_eq!(
            log_time_ns(u64::MAX, usize::MAX),
            log_time_ns(MAX_SCENE_INDEX, MAX_VIEWS_PER_SCENE - 1)
        );
    }

    #[test]
    fn depth_round_trips_through_its_encoding() {
        let depth = [0.0, 0.5, 1.234_567, 70.0];
        for encoding in [DepthEncoding::F32, DepthEncoding::U16Mm] {
            assert_eq!(
                DepthEncoding::from_name(encoding.name()).ok(),
                Some(encoding)
            );
            let bytes = encoding.encode(&depth);
            assert_eq!(bytes.len(), depth.len() * encoding.bytes_per_pixel());
            let mut back = Vec::new();
            encoding.decode_into(&bytes, &mut back);
            assert_eq!(back.len(), depth.len());
            if encoding == DepthEncoding::F32 {
                assert_eq!(back, depth);
            } else {
                assert_eq!(back, [0.0, 0.5, 1.235, 65.535]);
            }
        }
        assert!(DepthEncoding::from_name("f16").is_err());
    }
}
