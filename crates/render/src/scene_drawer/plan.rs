//! The plan of a batch: which layer each request is drawn on (views grouped by scene), how
//! the layers split into chunks and the chunks into render passes, and the instances,
//! ground vertices and view matrices those passes read. It works on the CPU only; it does
//! not allocate GPU resources or record commands.

use std::ops::Range;

use circumspect_scene::{Colour, Intrinsics, Mat4, Vec3};

use super::geometry::{
    clip_from_camera, frustum_planes, instance, nothing_clipped, packed_colour, placements,
    push_ground, push_scene_instances,
};
use super::readback::Layout;
use super::validation::{camera_from_world, validate_scene};
use super::{SceneDrawer, KINDS, LIGHT_TOWARDS_WORLD};
use crate::error::RenderError;
use crate::frames::MASK_GROUND;
use crate::render_request::RenderRequest;

/// How far inside the image border the ground is cut, pixels (pixel centres lie 0.5 px
/// inside, so every pixel the disk covers is still covered).
const GROUND_INSET_PX: f32 = 0.25;
/// The most colour-target bytes kept for one chunk of views (a batch larger than this is
/// drawn as several chunks, each followed by its copy, in the same submission). 8 MiB
/// (64 views of 128×128) measured faster at 256 views per submit than 64 MiB (cache).
const MAX_CHUNK_BYTES: u64 = 8 << 20;

/// One render pass: `views` views of one scene, on layers `first_layer..` of the chunk,
/// drawn with `instances` (per kind) and then each view's own ground (vertices of
/// `ground_vertices`, one instance).
#[derive(Debug, Clone)]
pub(super) struct Pass {
    pub(super) first_layer: u32,
    pub(super) views: u32,
    pub(super) instances: [Range<u32>; KINDS],
    pub(super) ground: Vec<(Range<u32>, u32)>,
}

/// Which views go where: `order[layer]` is the request drawn on `layer` (requests grouped
/// by scene), and each chunk of `chunk_layers` layers has its passes.
#[derive(Debug, Default)]
pub(super) struct Plan {
    pub(super) order: Vec<usize>,
    pub(super) chunk_layers: u32,
    pub(super) chunks: Vec<Vec<Pass>>,
}

impl SceneDrawer {
    /// Layers per chunk for `n_views` views.
    fn chunk_layers(&self, n_views: usize, layout: &Layout) -> u32 {
        let by_bytes = (MAX_CHUNK_BYTES / layout.view_bytes()).max(1);
        let by_bytes = u32::try_from(by_bytes).unwrap_or(u32::MAX);
        let n_views = u32::try_from(n_views).unwrap_or(u32::MAX);
        n_views
            .min(self.max_layers)
            .min(by_bytes)
            .max(self.views_per_pass.min(n_views))
            .max(1)
    }

    /// Check every request, group the views by scene into passes, and fill
    /// `self.instances` (per pass, kind by kind) and `self.pass_views` (per pass, one
    /// `clip_from_world` per view, `uniform_stride` apart).
    pub(super) fn plan(
        &mut self,
        k: &Intrinsics,
        requests: &[RenderRequest<'_>],
        layout: &Layout,
    ) -> Result<Plan, RenderError> {
        let clip_from_camera = clip_from_camera(k);
        let clip_planes = frustum_planes(k, 0.0);
        let ground_planes = frustum_planes(k, GROUND_INSET_PX);
        let mut camera_from_world_of = Vec::with_capacity(requests.len());
        let mut shareable = Vec::with_capacity(requests.len());
        for (r, request) in requests.iter().enumerate() {
            validate_scene(r, request.scene)?;
            let camera_from_world = camera_from_world(r, request.world_from_camera)?;
            shareable.push(
                self.multiview
                    && nothing_clipped(
                        camera_from_world,
                        &clip_planes,
                        &placements(request.scene, &self.unit_radius),
                    ),
            );
            camera_from_world_of.push(camera_from_world);
        }
        let scene_key = |r: usize| std::ptr::from_ref(requests[r].scene).addr();
        let mut order: Vec<usize> = (0..requests.len()).collect();
        order.sort_by_key(|&r| (scene_key(r), !shareable[r]));
        let chunk_layers = self.chunk_layers(requests.len(), layout);
        self.instances.clear();
        self.ground_vertices.clear();
        self.pass_views.clear();
        let stride = self.uniform_stride as usize;
        let light_world = Vec3::from_array(LIGHT_TOWARDS_WORLD).normalize();
        let ground_colour = packed_colour(Colour::GROUND_RGB, MASK_GROUND);
        let mut chunks = Vec::new();
        for chunk in order.chunks(chunk_layers as usize) {
            let mut passes = Vec::new();
            let mut first = 0;
            while first < chunk.len() {
                let key = scene_key(chunk[first]);
                let mut end = first + 1;
                if shareable[chunk[first]] {
                    while end < chunk.len()
                        && end - first < self.views_per_pass as usize
                        && scene_key(chunk[end]) == key
                        && shareable[chunk[end]]
                    {
                        end += 1;
                    }
                }
                let instances =
                    push_scene_instances(requests[chunk[first]].scene, &mut self.instances);
                let base = self.pass_views.len();
                self.pass_views.resize(base + stride, 0);
                let mut ground = Vec::with_capacity(end - first);
                for (slot, &r) in chunk[first..end].iter().enumerate() {
                    let clip_from_world = clip_from_camera * camera_from_world_of[r];
                    let at = base + 64 * slot;
                    self.pass_views[at..at + 64]
                        .copy_from_slice(bytemuck::bytes_of(&clip_from_world.to_cols_array()));
                    let vertices = push_ground(
                        camera_from_world_of[r],
                        &ground_planes,
                        &self.ground_ring,
                        &mut self.ground_vertices,
                    );
                    ground.push((vertices, self.instances.len() as u32));
                    self.instances.push(instance(
                        Mat4::IDENTITY,
                        light_world,
                        ground_colour,
                        slot as u32,
                    ));
                }
                passes.push(Pass {
                    first_layer: first as u32,
                    views: (end - first) as u32,
                    instances,
                    ground,
                });
                first = end;
            }
            chunks.push(passes);
        }
        Ok(Plan {
            order,
            chunk_layers,
            chunks,
        })
    }
}
