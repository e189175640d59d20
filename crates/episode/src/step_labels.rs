//! `StepLabels`: the per-view question labels for every env's current view, as padded,
//! fixed-shape, row-major arrays with counts.
//!
//! Shapes use `B = num_envs` and `M = max_objects`; object slots past an env's count hold
//! `-1` (classes), `0.0` (positions) and `false`. "None" answers are `-1`.

use circumspect_render::visible_pixels;
use circumspect_scene::{CameraRig, Scene, ViewLabels};

use crate::error::EpisodeError;
use crate::queries::Queries;

/// Labels of one step of a batch.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepLabels {
    /// `B`.
    pub num_envs: usize,
    /// `M`: object slots per env.
    pub max_objects: usize,
    /// Current view of each env, `[B]`.
    pub view: Vec<i64>,
    /// `count`: objects in each scene, `[B]`.
    pub count: Vec<i64>,
    /// `enumerate`: shape class per object slot, `[B, M]`, `-1` past the count.
    pub object_shape: Vec<i64>,
    /// `enumerate`: colour class per object slot, `[B, M]`, `-1` past the count.
    pub object_colour: Vec<i64>,
    /// `enumerate`: position in the current camera-base frame, metres, `[B, M, 3]`.
    pub object_position: Vec<f32>,
    /// Projected position, pixels, `[B, M, 2]` (NaN behind the camera, 0 past the count).
    pub object_uv: Vec<f32>,
    /// Projected position inside the image, `[B, M]`.
    pub object_in_frame: Vec<bool>,
    /// Visible pixels in the current image (from the instance mask), `[B, M]`.
    pub object_visible_pixels: Vec<u32>,
    /// `exists` query (shape, colour), `[B, 2]`.
    pub exists_query: Vec<i64>,
    /// `exists` answer, `[B]`.
    pub exists_answer: Vec<bool>,
    /// `locate` query (shape, colour), `[B, 2]`.
    pub locate_query: Vec<i64>,
    /// `locate` answer: position in the current camera-base frame, metres, `[B, 3]`.
    pub locate_answer: Vec<f32>,
    /// `on_top` query (shape, colour), `[B, 2]`.
    pub on_top_query: Vec<i64>,
    /// `on_top` answer: (shape, colour) of the object resting on it, or `(-1, -1)`, `[B, 2]`.
    pub on_top_answer: Vec<i64>,
    /// `below_shape` query (shape, colour), `[B, 2]`.
    pub below_shape_query: Vec<i64>,
    /// `below_shape` answer: shape class of the object it rests on, or `-1`, `[B]`.
    pub below_shape_answer: Vec<i64>,
    /// `screen` query (shape, colour), `[B, 2]`.
    pub screen_query: Vec<i64>,
    /// `screen` answer: projected position, pixels, `[B, 2]`.
    pub screen_uv: Vec<f32>,
    /// `screen` answer: whether any pixel of it is visible in the current image, `[B]`.
    pub screen_visible: Vec<bool>,
}

fn pair(scene: &Scene, id: usize) -> [i64; 2] {
    let o = &scene.objects[id];
    [o.shape.index() as i64, o.colour.index() as i64]
}

impl StepLabels {
    /// Empty arrays for `num_envs` envs with `max_objects` slots each.
    #[must_use]
    pub fn with_capacity(num_envs: usize, max_objects: usize) -> Self {
        Self {
            num_envs: 0,
            max_objects,
            view: Vec::with_capacity(num_envs),
            ..Self::default()
        }
    }

    /// Append the labels of one env: `scene` seen from `view`, with the episode's
    /// `queries` and the view's instance `mask`.
    ///
    /// # Errors
    /// `InvalidArgument` when the scene has more objects than `max_objects` or the view is
    /// outside the rig.
    pub fn push(
        &mut self,
        scene: &Scene,
        rig: &CameraRig,
        view: usize,
        queries: &Queries,
        mask: &[u8],
    ) -> Result<(), EpisodeError> {
        let m = self.max_objects;
        let n = scene.objects.len();
        if n > m {
            return Err(EpisodeError::InvalidArgument {
                name: "max_objects",
                reason: format!(
                    "scene {} has {n} objects, more than the {m} label slots",
                    scene.index
                ),
            });
        }
        let labels = ViewLabels::compute(scene, rig, view)?;
        let visible = visible_pixels(mask, n);
        self.num_envs += 1;
        self.view.push(view as i64);
        self.count.push(n as i64);
        for (o, &pixels) in labels.objects.iter().zip(&visible) {
            self.object_shape.push(o.shape.index() as i64);
            self.object_colour.push(o.colour.index() as i64);
            self.object_position
                .extend_from_slice(&o.position_camera_base);
            self.object_uv.extend_from_slice(&o.uv);
            self.object_in_frame.push(o.in_frame);
            self.object_visible_pixels.push(pixels);
        }
        // Empty slots up to max_objects.
        for _ in labels.objects.len()..m {
            self.object_shape.push(-1);
            self.object_colour.push(-1);
            self.object_position.extend_from_slice(&[0.0; 3]);
            self.object_uv.extend_from_slice(&[0.0; 2]);
            self.object_in_frame.push(false);
            self.object_visible_pixels.push(0);
        }
        let (shape, colour) = queries.exists;
        self.exists_query
            .extend_from_slice(&[shape.index() as i64, colour.index() as i64]);
        self.exists_answer.push(scene.exists(shape, colour));

        self.locate_query
            .extend_from_slice(&pair(scene, queries.locate));
        self.locate_answer
            .extend_from_slice(&labels.objects[queries.locate].position_camera_base);

        self.on_top_query
            .extend_from_slice(&pair(scene, queries.on_top));
        match scene.on_top_of(queries.on_top) {
            Some(top) => self.on_top_answer.extend_from_slice(&pair(scene, top)),
            None => self.on_top_answer.extend_from_slice(&[-1, -1]),
        }

        self.below_shape_query
            .extend_from_slice(&pair(scene, queries.below_shape));
        self.below_shape_answer.push(
            scene
                .below_shape(queries.below_shape)
                .map_or(-1, |s| s.index() as i64),
        );

        self.screen_query
            .extend_from_slice(&pair(scene, queries.screen));
        self.screen_uv
            .extend_from_slice(&labels.objects[queries.screen].uv);
        self.screen_visible.push(visible[queries.screen] > 0);
        Ok(())
    }
}
