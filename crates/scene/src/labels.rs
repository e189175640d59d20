//! Per-view labels of the question streams that need no pixels.
//!
//! `count`, `exists`, `on_top` and `below_shape` do not depend on the view and live on
//! [`Scene`]; what does depend on it (positions in the current camera-base frame, screen
//! coordinates) is here. Visible-pixel counts need the renderer and live there.

use rapier3d::glamx::{Vec3, Vec4};
use serde::{Deserialize, Serialize};

use crate::camera::CameraRig;
use crate::catalog::{Colour, Shape};
use crate::error::SceneError;
use crate::scene::Scene;

/// One object as seen from one view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectViewLabel {
    /// Object id.
    pub id: usize,
    /// Shape.
    pub shape: Shape,
    /// Colour.
    pub colour: Colour,
    /// Object position in the view's camera-base frame, metres.
    pub position_camera_base: [f32; 3],
    /// Projected object position, pixels (NaN behind the camera).
    pub uv: [f32; 2],
    /// Whether the projected position lies inside the image (and in front of the camera).
    pub in_frame: bool,
}

/// The view-dependent labels of one view of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewLabels {
    /// View index in the rig.
    pub view: usize,
    /// Every object, in id order (the `enumerate` stream's answer, before matching).
    pub objects: Vec<ObjectViewLabel>,
}

impl ViewLabels {
    /// Labels of `scene` seen from view `view` of `rig`.
    ///
    /// # Errors
    /// `ViewOutOfRange` if the rig has no such view.
    pub fn compute(scene: &Scene, rig: &CameraRig, view: usize) -> Result<Self, SceneError> {
        let pose = rig.views.get(view).ok_or(SceneError::ViewOutOfRange {
            view,
            n_views: rig.views.len(),
        })?;
        let base_from_world = pose.camera_base_from_world();
        let camera_from_world = pose.camera_from_world();
        let objects = scene
            .objects
            .iter()
            .map(|o| {
                let p_world = Vec4::from((Vec3::from_array(o.position_world), 1.0));
                let p_base = (base_from_world * p_world).truncate();
                let p_camera = (camera_from_world * p_world).truncate();
                let uv = rig.intrinsics.project(p_camera);
                ObjectViewLabel {
                    id: o.id,
                    shape: o.shape,
                    colour: o.colour,
                    position_camera_base: p_base.to_array(),
                    uv: uv.map_or([f32::NAN; 2], |uv| uv.to_array()),
                    in_frame: uv.is_some_and(|uv| rig.intrinsics.contains(uv)),
                }
            })
            .collect();
        Ok(Self { view, objects })
    }

    /// Number of objects (the `count` stream).
    #[must_use]
    pub fn count(&self) -> usize {
        self.objects.len()
    }
}
