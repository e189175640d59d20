//! `RenderRequest`: one view to render, a scene and a camera pose.

use circumspect_scene::{Mat4, Scene};

/// One view: a settled scene seen from a camera pose. Requests of one render call may mix
/// scenes and poses freely; they share the intrinsics of the call.
#[derive(Debug, Clone, Copy)]
pub struct RenderRequest<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// Camera pose: maps OpenCV camera-frame points (x right, y down, z forward) to world
    /// points.
    pub world_from_camera: Mat4,
}
