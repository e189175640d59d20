//! `SceneDrawer`: the pipelines, meshes and reusable buffers of one device, and the drawing
//! of a batch of views with one submission and one readback. This file holds the drawer,
//! its constants and its entry points (`new`, `check_call`, `draw`, `draw_into`), which
//! tie the steps together: validation, the CPU plan and geometry, the GPU resources, the
//! recording, the readback. It takes `&wgpu::Device, &wgpu::Queue` for everything, so any
//! device can be injected; it does not create devices or choose adapters.

use std::ops::Range;
use std::sync::mpsc;

use circumspect_scene::{Intrinsics, Shape, Vec3};

use crate::error::RenderError;
use crate::frames::{FrameParts, Frames};
use crate::gpu::MAX_VIEWS_PER_PASS;
use crate::mesh::{Mesh, Vertex};
use crate::render_request::RenderRequest;

use geometry::InstanceRaw;
use readback::{unpack, wait_for_map, Layout};
use resources::{create_buffer_init, shader_source, PassUniforms, Targets};
use validation::validate_intrinsics;

mod encode;
mod geometry;
mod plan;
mod readback;
mod resources;
mod validation;

/// Near clipping plane, metres: surfaces closer to the camera are not drawn.
pub const NEAR_M: f32 = 0.01;
/// Far clipping plane, metres.
pub const FAR_M: f32 = 100.0;
/// Colour of pixels where nothing was hit.
pub const SKY_RGB: [u8; 3] = [170, 190, 215];
/// Direction towards the (directional) light in the world coordinate frame, before
/// normalisation.
pub const LIGHT_TOWARDS_WORLD: [f32; 3] = [0.4, 0.25, 1.0];

/// Mesh kinds: the six shapes in catalog order, then the occluder. The ground is drawn
/// after them (so that the depth test rejects most of it early), per view, as the part of
/// its disk inside that view's frustum.
const KINDS: usize = 7;
const KIND_OCCLUDER: usize = 6;
/// `InstanceRaw::only_view` of an instance drawn in every view of its pass.
const ALL_VIEWS: u32 = u32::MAX;
/// Bytes of one pass's `PassViews` uniform (`MAX_VIEWS_PER_PASS` matrices).
const PASS_VIEWS_BYTES: u64 = 64 * MAX_VIEWS_PER_PASS as u64;

#[derive(Debug, Clone)]
struct MeshRange {
    indices: Range<u32>,
    base_vertex: i32,
}

/// Everything created once per device and reused by every render call.
///
/// Every view is rasterised on its own array layer of the colour target, in the same pixel
/// coordinates and with the same arithmetic whatever else the batch holds, so its bytes
/// do not depend on its batch-mates (a dataset dump and a live env render the same view
/// identically). Views of the same scene share a render pass where the device has
/// multiview (up to `views_per_pass` of them, one layer each): a software rasteriser then
/// sets up one job for several views instead of one per view. Passes are recorded before
/// the chunk's one copy into the readback buffer.
#[derive(Debug)]
pub struct SceneDrawer {
    module: wgpu::ShaderModule,
    pipeline_layout: wgpu::PipelineLayout,
    bind_group_layout: wgpu::BindGroupLayout,
    /// Pipelines by views per pass - 1 (multiview masks must match the pass's).
    pipelines: Vec<Option<wgpu::RenderPipeline>>,
    multiview: bool,
    views_per_pass: u32,
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    meshes: Vec<MeshRange>,
    instance_buffer: Option<wgpu::Buffer>,
    uniforms: Option<PassUniforms>,
    targets: Option<Targets>,
    staging: Option<wgpu::Buffer>,
    instances: Vec<InstanceRaw>,
    ground_buffer: Option<wgpu::Buffer>,
    ground_vertices: Vec<Vertex>,
    /// The ground disk's outline (world coordinate frame), cut to each view's frustum per
    /// render.
    ground_ring: Vec<Vec3>,
    pass_views: Vec<u8>,
    /// Radius of each unit-size mesh about its origin.
    unit_radius: [f32; KINDS],
    uniform_stride: u64,
    max_texture_dim: u32,
    max_layers: u32,
    max_buffer_size: u64,
}

impl SceneDrawer {
    /// Compile the shader and upload the meshes; passes hold up to `views_per_pass` views
    /// (clamped to `1..=MAX_VIEWS_PER_PASS`; above 1 needs a device created with
    /// `Features::MULTIVIEW` and a `max_multiview_view_count` at least as large).
    ///
    /// # Errors
    /// `Device` when the device rejects the shader or pipeline.
    pub fn new(device: &wgpu::Device, views_per_pass: u32) -> Result<SceneDrawer, RenderError> {
        let views_per_pass = views_per_pass.clamp(1, MAX_VIEWS_PER_PASS);
        let multiview = views_per_pass > 1;
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("circumspect scene shader"),
            source: wgpu::ShaderSource::Wgsl(shader_source(multiview).into()),
        });
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("circumspect pass views"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(PASS_VIEWS_BYTES),
                },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("circumspect scene layout"),
            bind_group_layouts: &[Some(&bind_group_layout)],
            immediate_size: 0,
        });

        let mut meshes_cpu: Vec<Mesh> = Shape::ALL.iter().map(|&s| Mesh::of_shape(s)).collect();
        meshes_cpu.push(Mesh::cuboid(Vec3::splat(0.5)));
        let mut unit_radius = [0.0; KINDS];
        for (radius, mesh) in unit_radius.iter_mut().zip(&meshes_cpu) {
            *radius = mesh
                .vertices
                .iter()
                .map(|v| Vec3::from_array(v.position).length())
                .fold(0.0, f32::max);
        }
        let mut vertices: Vec<Vertex> = Vec::new();
        let mut indices: Vec<u16> = Vec::new();
        let mut meshes = Vec::with_capacity(KINDS);
        for mesh in &meshes_cpu {
            let first = indices.len() as u32;
            meshes.push(MeshRange {
                indices: first..first + mesh.indices.len() as u32,
                base_vertex: vertices.len() as i32,
            });
            vertices.extend_from_slice(&mesh.vertices);
            indices.extend_from_slice(&mesh.indices);
        }
        let vertex_buffer = create_buffer_init(
            device,
            "circumspect vertices",
            wgpu::BufferUsages::VERTEX,
            bytemuck::cast_slice(&vertices),
        );
        let index_buffer = create_buffer_init(
            device,
            "circumspect indices",
            wgpu::BufferUsages::INDEX,
            bytemuck::cast_slice(&indices),
        );
        let limits = device.limits();
        let mut drawer = SceneDrawer {
            module,
            pipeline_layout,
            bind_group_layout,
            pipelines: (0..views_per_pass).map(|_| None).collect(),
            multiview,
            views_per_pass,
            vertex_buffer,
            index_buffer,
            meshes,
            instance_buffer: None,
            uniforms: None,
            targets: None,
            staging: None,
            instances: Vec::new(),
            ground_buffer: None,
            ground_vertices: Vec::new(),
            ground_ring: Mesh::ground()
                .vertices
                .iter()
                .map(|v| Vec3::from_array(v.position))
                .collect(),
            pass_views: Vec::new(),
            unit_radius,
            uniform_stride: PASS_VIEWS_BYTES
                .next_multiple_of(u64::from(limits.min_uniform_buffer_offset_alignment.max(1))),
            max_texture_dim: limits.max_texture_dimension_2d,
            max_layers: limits.max_texture_array_layers.max(1),
            max_buffer_size: limits.max_buffer_size,
        };
        // The one-view pipeline (every lone render) and the fullest one, so that a device
        // that rejects them says so here.
        drawer.ensure_pipeline(device, 1);
        drawer.ensure_pipeline(device, views_per_pass);
        if let Some(error) = pollster::block_on(validation.pop()) {
            return Err(RenderError::Device {
                operation: "creating the scene pipeline",
                message: error.to_string(),
            });
        }
        Ok(drawer)
    }

    /// Render every request with intrinsics `k` into `frames` (resized, reused): one
    /// submission, one readback.
    ///
    /// # Errors
    /// `EmptyRequest`, `InvalidIntrinsics`, `InvalidPose`, `InvalidScene`,
    /// `TooManyObjects`, `BatchTooLarge` for bad input (checked before any GPU work);
    /// `Device`, `Poll`, `Readback` when the device fails.
    pub fn draw(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        k: &Intrinsics,
        requests: &[RenderRequest<'_>],
        frames: &mut Frames,
    ) -> Result<(), RenderError> {
        self.check_call(k, requests)?;
        let threads = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let parts = frames.resize_for(k.width, k.height, requests.len());
        self.draw_into(device, queue, k, requests, parts, threads)
    }

    /// The checks of [`SceneDrawer::draw`] that come before any allocation: a non-empty
    /// request list and renderable intrinsics.
    ///
    /// # Errors
    /// `EmptyRequest`, `InvalidIntrinsics`.
    pub fn check_call(
        &self,
        k: &Intrinsics,
        requests: &[RenderRequest<'_>],
    ) -> Result<(), RenderError> {
        if requests.is_empty() {
            return Err(RenderError::EmptyRequest);
        }
        validate_intrinsics(k, self.max_texture_dim)
    }

    /// As [`SceneDrawer::draw`], into `out` (sized for `requests.len()` views at `k`'s size,
    /// after [`SceneDrawer::check_call`]), splitting the readback over `threads` threads.
    ///
    /// # Errors
    /// As [`SceneDrawer::draw`].
    pub fn draw_into(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        k: &Intrinsics,
        requests: &[RenderRequest<'_>],
        out: FrameParts<'_>,
        threads: usize,
    ) -> Result<(), RenderError> {
        self.check_call(k, requests)?;
        let layout = Layout::new(k.width, k.height);
        let max_bytes = self.max_buffer_size;
        let too_large = |bytes: u64| RenderError::BatchTooLarge {
            views: requests.len(),
            width: k.width,
            height: k.height,
            bytes,
            max_bytes,
        };
        let staging_bytes = layout.view_bytes() * requests.len() as u64;
        if staging_bytes > max_bytes {
            return Err(too_large(staging_bytes));
        }
        let plan = self.plan(k, requests, &layout)?;
        let instance_bytes = std::mem::size_of_val(self.instances.as_slice()) as u64;
        let uniform_bytes = self.pass_views.len() as u64;
        let ground_bytes = (std::mem::size_of_val(self.ground_vertices.as_slice()) as u64).max(4);
        for bytes in [instance_bytes, uniform_bytes, ground_bytes] {
            if bytes > max_bytes {
                return Err(too_large(bytes));
            }
        }

        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        for views in 1..=self.views_per_pass {
            if plan.chunks.iter().flatten().any(|p| p.views == views) {
                self.ensure_pipeline(device, views);
            }
        }
        self.ensure_targets(device, k.width, k.height, &plan);
        self.ensure_buffers(
            device,
            instance_bytes,
            uniform_bytes,
            ground_bytes,
            staging_bytes,
        );
        let (Some(instance_buffer), Some(ground_buffer), Some(uniforms), Some(staging)) = (
            &self.instance_buffer,
            &self.ground_buffer,
            &self.uniforms,
            &self.staging,
        ) else {
            return Err(RenderError::Device {
                operation: "allocating buffers",
                message: "buffers missing after allocation".into(),
            });
        };
        queue.write_buffer(instance_buffer, 0, bytemuck::cast_slice(&self.instances));
        queue.write_buffer(&uniforms.buffer, 0, &self.pass_views);
        if !self.ground_vertices.is_empty() {
            queue.write_buffer(
                ground_buffer,
                0,
                bytemuck::cast_slice(&self.ground_vertices),
            );
        }
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("circumspect render"),
        });
        self.encode(&mut encoder, &layout, &plan);
        let submission = queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        let slice = staging.slice(..staging_bytes);
        slice.map_async(wgpu::MapMode::Read, move |result| {
            // The receiver outlives the poll below; a send error cannot happen.
            let _ = sender.send(result);
        });
        if let Some(error) = pollster::block_on(out_of_memory.pop()) {
            return Err(RenderError::Device {
                operation: "render (out of memory)",
                message: error.to_string(),
            });
        }
        if let Some(error) = pollster::block_on(validation.pop()) {
            return Err(RenderError::Device {
                operation: "render",
                message: error.to_string(),
            });
        }
        wait_for_map(device, submission, &receiver)?;
        {
            let mapped = slice.get_mapped_range().map_err(|e| RenderError::Device {
                operation: "readback",
                message: e.to_string(),
            })?;
            unpack(&mapped, &layout, &plan.order, out, threads);
        }
        staging.unmap();
        Ok(())
    }
}

/// Scenes built by hand for the unit tests of this module.
#[cfg(test)]
mod testing {
    use circumspect_scene::{Colour, Occluder, Scene, SceneObject, Setup, Shape};

    /// An object with mask id `id`, no rotation unless `rotation` says otherwise.
    pub(super) fn object(
        id: usize,
        shape: Shape,
        size_m: f32,
        position_world: [f32; 3],
        rotation: [f32; 4],
    ) -> SceneObject {
        SceneObject {
            id,
            shape,
            colour: Colour::ALL[id % Colour::ALL.len()],
            size_m,
            position_world,
            rotation_world_from_object: rotation,
        }
    }

    /// A scene of `objects` and `occluder`, nothing resting on anything.
    pub(super) fn scene(objects: Vec<SceneObject>, occluder: Option<Occluder>) -> Scene {
        Scene {
            seed: 0,
            index: 0,
            setup: if occluder.is_some() {
                Setup::Occluder
            } else {
                Setup::Plain
            },
            objects,
            rests_on: Vec::new(),
            occluder,
            attempts: 1,
        }
    }
}
