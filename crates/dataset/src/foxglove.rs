//! The Foxglove protobuf messages a dump writes, as `prost` structs that mirror Foxglove's
//! `.proto` files field for field (the field tags are Foxglove's).
//!
//! Only the messages and fields a dump uses are here. Their schemas (descriptor sets) are in
//! `schemas`; building them from scenes, cameras and images is `convert`'s job. In
//! Foxglove's names a "frame" (`frame_id`, `FrameTransform`) is a coordinate frame, never an
//! image.

/// `google.protobuf.Timestamp`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Timestamp {
    /// Seconds since the epoch.
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    /// Nanoseconds within the second.
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

impl Timestamp {
    /// The timestamp of `nanoseconds` since the epoch.
    #[must_use]
    pub fn from_nanos(nanoseconds: u64) -> Self {
        Self {
            seconds: (nanoseconds / 1_000_000_000) as i64,
            nanos: (nanoseconds % 1_000_000_000) as i32,
        }
    }
}

/// `foxglove.RawImage`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RawImage {
    /// Timestamp of the image.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// Coordinate frame of the image.
    #[prost(string, tag = "7")]
    pub frame_id: String,
    /// Width, pixels.
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    /// Height, pixels.
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    /// Pixel encoding (`rgb8`, `32FC1`, `16UC1`, `mono8`).
    #[prost(string, tag = "4")]
    pub encoding: String,
    /// Bytes per row.
    #[prost(fixed32, tag = "5")]
    pub step: u32,
    /// Pixels, row-major.
    #[prost(bytes = "vec", tag = "6")]
    pub data: Vec<u8>,
}

/// `foxglove.CameraCalibration`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CameraCalibration {
    /// Timestamp of the calibration.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// Coordinate frame of the camera.
    #[prost(string, tag = "9")]
    pub frame_id: String,
    /// Image width, pixels.
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    /// Image height, pixels.
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    /// Distortion model name.
    #[prost(string, tag = "4")]
    pub distortion_model: String,
    /// Distortion parameters.
    #[prost(double, repeated, tag = "5")]
    pub d: Vec<f64>,
    /// Intrinsic matrix K, 3×3 row-major.
    #[prost(double, repeated, tag = "6")]
    pub k: Vec<f64>,
    /// Rectification matrix R, 3×3 row-major.
    #[prost(double, repeated, tag = "7")]
    pub r: Vec<f64>,
    /// Projection matrix P, 3×4 row-major.
    #[prost(double, repeated, tag = "8")]
    pub p: Vec<f64>,
}

/// `foxglove.Vector3`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Vector3 {
    /// x.
    #[prost(double, tag = "1")]
    pub x: f64,
    /// y.
    #[prost(double, tag = "2")]
    pub y: f64,
    /// z.
    #[prost(double, tag = "3")]
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Quaternion {
    /// x.
    #[prost(double, tag = "1")]
    pub x: f64,
    /// y.
    #[prost(double, tag = "2")]
    pub y: f64,
    /// z.
    #[prost(double, tag = "3")]
    pub z: f64,
    /// w.
    #[prost(double, tag = "4")]
    pub w: f64,
}

/// `foxglove.Color`, components in `[0, 1]`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Color {
    /// Red.
    #[prost(double, tag = "1")]
    pub r: f64,
    /// Green.
    #[prost(double, tag = "2")]
    pub g: f64,
    /// Blue.
    #[prost(double, tag = "3")]
    pub b: f64,
    /// Alpha.
    #[prost(double, tag = "4")]
    pub a: f64,
}

/// `foxglove.Pose`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Pose {
    /// Position.
    #[prost(message, optional, tag = "1")]
    pub position: Option<Vector3>,
    /// Orientation.
    #[prost(message, optional, tag = "2")]
    pub orientation: Option<Quaternion>,
}

/// `foxglove.FrameTransform`: the pose of a child coordinate frame in its parent.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransform {
    /// Timestamp of the transform.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// Parent coordinate frame.
    #[prost(string, tag = "2")]
    pub parent_frame_id: String,
    /// Child coordinate frame.
    #[prost(string, tag = "3")]
    pub child_frame_id: String,
    /// Translation of the child coordinate frame's origin in the parent one.
    #[prost(message, optional, tag = "4")]
    pub translation: Option<Vector3>,
    /// Rotation of the child coordinate frame in the parent one.
    #[prost(message, optional, tag = "5")]
    pub rotation: Option<Quaternion>,
}

/// `foxglove.FrameTransforms`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransforms {
    /// The transforms.
    #[prost(message, repeated, tag = "1")]
    pub transforms: Vec<FrameTransform>,
}

/// `foxglove.CubePrimitive`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct CubePrimitive {
    /// Centre and orientation.
    #[prost(message, optional, tag = "1")]
    pub pose: Option<Pose>,
    /// Size along each axis.
    #[prost(message, optional, tag = "2")]
    pub size: Option<Vector3>,
    /// Colour.
    #[prost(message, optional, tag = "3")]
    pub color: Option<Color>,
}

/// `foxglove.SpherePrimitive`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct SpherePrimitive {
    /// Centre and orientation.
    #[prost(message, optional, tag = "1")]
    pub pose: Option<Pose>,
    /// Size (diameter) along each axis.
    #[prost(message, optional, tag = "2")]
    pub size: Option<Vector3>,
    /// Colour.
    #[prost(message, optional, tag = "3")]
    pub color: Option<Color>,
}

/// `foxglove.CylinderPrimitive` (a cone has `top_scale` 0).
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct CylinderPrimitive {
    /// Centre and orientation; the axis is z.
    #[prost(message, optional, tag = "1")]
    pub pose: Option<Pose>,
    /// Bounding-box size.
    #[prost(message, optional, tag = "2")]
    pub size: Option<Vector3>,
    /// Bottom radius as a fraction of the box.
    #[prost(double, tag = "3")]
    pub bottom_scale: f64,
    /// Top radius as a fraction of the box.
    #[prost(double, tag = "4")]
    pub top_scale: f64,
    /// Colour.
    #[prost(message, optional, tag = "5")]
    pub color: Option<Color>,
}

/// `foxglove.SceneEntity` (the primitive kinds a dump uses).
#[derive(Clone, PartialEq, prost::Message)]
pub struct SceneEntity {
    /// Timestamp of the entity.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// Coordinate frame.
    #[prost(string, tag = "2")]
    pub frame_id: String,
    /// Entity id.
    #[prost(string, tag = "3")]
    pub id: String,
    /// Whether the entity moves with its coordinate frame.
    #[prost(bool, tag = "5")]
    pub frame_locked: bool,
    /// Cubes.
    #[prost(message, repeated, tag = "8")]
    pub cubes: Vec<CubePrimitive>,
    /// Spheres.
    #[prost(message, repeated, tag = "9")]
    pub spheres: Vec<SpherePrimitive>,
    /// Cylinders and cones.
    #[prost(message, repeated, tag = "10")]
    pub cylinders: Vec<CylinderPrimitive>,
}

/// `foxglove.SceneUpdate` (entities only; a dump deletes nothing).
#[derive(Clone, PartialEq, prost::Message)]
pub struct SceneUpdate {
    /// Entities to add or replace.
    #[prost(message, repeated, tag = "2")]
    pub entities: Vec<SceneEntity>,
}
