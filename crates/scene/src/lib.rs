//! Random scenes of primitive objects, settled with rapier, with ground truth, cameras and
//! question labels.
//!
//! This crate owns everything that is a pure function of `(SceneConfig, seed, index)`: the
//! catalog of shapes and colours, placement, physical settling, the ground truth read from
//! the settled state, the camera ring and its frames, the per-view labels of the seven
//! question streams that do not need pixels, and the seeded model of the depth sensor's
//! noise (applied to rendered depth by whoever renders). It does not render, does not know
//! about episodes or policies, and does no I/O beyond (de)serialising its own types.

pub use camera::{CameraRig, Intrinsics, ViewPose};
pub use catalog::{Colour, Shape, ShapeDims};
pub use depth_noise::DepthNoise;
pub use error::SceneError;
pub use labels::{ObjectViewLabel, ViewLabels};
pub use rng::SceneRng;
pub use scene::{generate_scene, generate_scenes, Occluder, Scene, SceneObject};
pub use scene_config::{SceneConfig, Setup, FIELD_NAMES};

/// Re-export of the math types used in the public API (glam via rapier's `glamx`).
pub use rapier3d::glamx::{Mat3, Mat4, Quat, Vec2, Vec3};
/// Re-export of the physics/geometry crates, so that dependants use the very same versions.
pub use rapier3d::{self, parry};

mod camera;
mod catalog;
mod depth_noise;
mod error;
mod labels;
mod rng;
mod scene;
mod scene_config;
mod settle;
