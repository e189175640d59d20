//! `SceneDrawer`: the pipeline, meshes and reusable buffers, and the drawing of a batch of
//! views into a tiled atlas with one submission and one readback.
//!
//! It takes `&wgpu::Device, &wgpu::Queue` for everything, so any device can be injected.

use std::ops::Range;
use std::sync::mpsc;

use bytemuck::{Pod, Zeroable};
use circumspect_scene::rapier3d::glamx::Vec4;
use circumspect_scene::{Colour, Intrinsics, Mat4, Quat, Scene, Shape, Vec3};
use wgpu::util::DeviceExt;

use crate::error::RenderError;
use crate::frames::{Frames, MASK_GROUND, MASK_OCCLUDER, MAX_OBJECTS};
use crate::mesh::{Mesh, Vertex};
use crate::render_request::RenderRequest;

/// Near clipping plane, metres: surfaces closer to the camera are not drawn.
pub const NEAR_M: f32 = 0.01;
/// Far clipping plane, metres.
pub const FAR_M: f32 = 100.0;
/// Colour of pixels where nothing was hit.
pub const SKY_RGB: [u8; 3] = [170, 190, 215];
/// Direction towards the (directional) light, world frame, before normalisation.
pub const LIGHT_TOWARDS_WORLD: [f32; 3] = [0.4, 0.25, 1.0];

/// Mesh kinds: the six shapes in catalog order, then the occluder, then the ground, which
/// is drawn last so that the depth test rejects most of it early.
const KINDS: usize = 8;
const KIND_OCCLUDER: usize = 6;
const KIND_GROUND: usize = 7;
/// Bytes per atlas texel: depth bits + packed colour and mask.
const TEXEL_BYTES: u32 = 8;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct InstanceRaw {
    /// Rows of `clip_from_object` (the atlas projection of the instance's view).
    clip_rows: [[f32; 4]; 4],
    /// The view's tile in normalised device coordinates: x0, x1, y0, y1.
    tile_ndc: [f32; 4],
    /// Direction towards the light, object frame.
    light_obj: [f32; 3],
    /// Albedo r | g << 8 | b << 16 | mask << 24.
    colour: u32,
}

#[derive(Debug, Clone)]
struct MeshRange {
    indices: Range<u32>,
    base_vertex: i32,
}

/// How a batch of views is laid out: `cols × rows` tiles of `width × height` per chunk,
/// chunks rendered one after another into the same atlas within one submission.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Layout {
    width: u32,
    height: u32,
    cols: u32,
    rows: u32,
    chunks: u32,
    bytes_per_row: u32,
}

impl Layout {
    /// One view per chunk (render pass): every view is rasterised in the same pixel
    /// coordinates whatever else the batch holds, so its bytes do not depend on its
    /// batch-mates (a dataset dump and a live env render the same view identically).
    fn new(n_views: usize, width: u32, height: u32) -> Layout {
        let bytes_per_row =
            (width * TEXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        Layout {
            width,
            height,
            cols: 1,
            rows: 1,
            chunks: n_views as u32,
            bytes_per_row,
        }
    }

    fn atlas_size(&self) -> (u32, u32) {
        (self.cols * self.width, self.rows * self.height)
    }

    fn views_per_chunk(&self) -> usize {
        (self.cols * self.rows) as usize
    }

    fn chunk_bytes(&self) -> u64 {
        u64::from(self.bytes_per_row) * u64::from(self.rows * self.height)
    }

    /// (chunk, tile column, tile row) of view `v`.
    fn tile(&self, v: usize) -> (usize, u32, u32) {
        let per_chunk = self.views_per_chunk();
        let t = (v % per_chunk) as u32;
        (v / per_chunk, t % self.cols, t / self.cols)
    }
}

#[derive(Debug)]
struct Atlas {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    width: u32,
    height: u32,
}

/// Everything created once per device and reused by every render call.
#[derive(Debug)]
pub struct SceneDrawer {
    pipeline: wgpu::RenderPipeline,
    merged_draws: bool,
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    meshes: Vec<MeshRange>,
    instance_buffer: Option<wgpu::Buffer>,
    atlas: Option<Atlas>,
    staging: Option<wgpu::Buffer>,
    instances: Vec<InstanceRaw>,
    max_texture_dim: u32,
    max_buffer_size: u64,
}

fn packed_colour(rgb: [u8; 3], mask: u8) -> u32 {
    u32::from(rgb[0]) | u32::from(rgb[1]) << 8 | u32::from(rgb[2]) << 16 | u32::from(mask) << 24
}

fn rows_of(m: Mat4) -> [[f32; 4]; 4] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
        t.w_axis.to_array(),
    ]
}

fn create_buffer_init(
    device: &wgpu::Device,
    label: &str,
    usage: wgpu::BufferUsages,
    bytes: &[u8],
) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytes,
        usage,
    })
}

fn invalid_intrinsics(field: &'static str, value: f64, reason: impl Into<String>) -> RenderError {
    RenderError::InvalidIntrinsics {
        field,
        value,
        reason: reason.into(),
    }
}

fn validate_intrinsics(k: &Intrinsics, max_dim: u32) -> Result<(), RenderError> {
    for (field, value) in [("width", k.width), ("height", k.height)] {
        if value == 0 || value > max_dim {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                format!("must be in 1..={max_dim} (the device's largest texture)"),
            ));
        }
    }
    for (field, value) in [("fx", k.fx), ("fy", k.fy)] {
        if !value.is_finite() || value <= 0.0 {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                "must be finite and > 0",
            ));
        }
    }
    for (field, value) in [("cx", k.cx), ("cy", k.cy)] {
        if !value.is_finite() {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                "must be finite",
            ));
        }
    }
    Ok(())
}

fn validate_scene(request: usize, scene: &Scene) -> Result<(), RenderError> {
    if scene.objects.len() > MAX_OBJECTS {
        return Err(RenderError::TooManyObjects {
            request,
            count: scene.objects.len(),
            max: MAX_OBJECTS,
        });
    }
    let bad = |object: usize, reason: String| RenderError::InvalidScene {
        request,
        object,
        reason,
    };
    for (k, o) in scene.objects.iter().enumerate() {
        if o.id != k {
            return Err(bad(
                k,
                format!(
                    "has id {} at position {k} (ids must be 0..n in order)",
                    o.id
                ),
            ));
        }
        if !o.size_m.is_finite() || o.size_m <= 0.0 {
            return Err(bad(
                k,
                format!("size {} m must be finite and > 0", o.size_m),
            ));
        }
        if !o.position_world.iter().all(|v| v.is_finite()) {
            return Err(bad(
                k,
                format!("position {:?} is not finite", o.position_world),
            ));
        }
        let q = Quat::from_array(o.rotation);
        if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
            return Err(bad(
                k,
                format!("rotation {:?} is not a unit quaternion", o.rotation),
            ));
        }
    }
    if let Some(occ) = &scene.occluder {
        if !occ.position_world.iter().all(|v| v.is_finite())
            || !occ.half_extents_m.iter().all(|v| v.is_finite() && *v > 0.0)
        {
            return Err(bad(
                usize::MAX,
                format!("occluder {occ:?} is not finite with positive extents"),
            ));
        }
    }
    Ok(())
}

/// `camera_from_world` of a request's pose, checked.
fn camera_from_world(request: usize, world_from_camera: Mat4) -> Result<Mat4, RenderError> {
    if !world_from_camera.is_finite() {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is not finite",
        });
    }
    let bottom = world_from_camera.row(3);
    if bottom != Vec4::new(0.0, 0.0, 0.0, 1.0) {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is not affine (bottom row must be 0 0 0 1)",
        });
    }
    if world_from_camera.determinant().abs() < 1e-6 {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is singular",
        });
    }
    Ok(world_from_camera.inverse())
}

/// The projection of K into tile `(tx, ty)` of an `atlas_w × atlas_h` atlas: camera-frame
/// point → clip coordinates, with `w` = camera z and the pixel grid of K exactly (pixel
/// `(i, j)` of the tile covers `[i, i+1) × [j, j+1)` in K's image coordinates).
fn clip_from_camera(k: &Intrinsics, tx: u32, ty: u32, atlas_w: u32, atlas_h: u32) -> Mat4 {
    let (aw, ah) = (atlas_w as f32, atlas_h as f32);
    let ox = k.cx + (tx * k.width) as f32;
    let oy = k.cy + (ty * k.height) as f32;
    let a = FAR_M / (FAR_M - NEAR_M);
    let b = -FAR_M * NEAR_M / (FAR_M - NEAR_M);
    Mat4::from_cols_array_2d(&[
        [2.0 * k.fx / aw, 0.0, 2.0 * ox / aw - 1.0, 0.0],
        [0.0, -2.0 * k.fy / ah, 1.0 - 2.0 * oy / ah, 0.0],
        [0.0, 0.0, a, b],
        [0.0, 0.0, 1.0, 0.0],
    ])
    .transpose()
}

/// The one render pipeline: instanced meshes, back faces culled, depth test, one
/// `Rg32Uint` target; with `merged_draws`, instances are clipped to their view's tile.
fn create_pipeline(device: &wgpu::Device, merged_draws: bool) -> wgpu::RenderPipeline {
    let template = include_str!("shader.wgsl");
    let source = if merged_draws {
        format!(
            "enable clip_distances;\n{}",
            template
                .replace("CLIP_FIELD", "@builtin(clip_distances) clip_distances: array<f32, 4>,")
                .replace(
                    "CLIP_ASSIGN",
                    "out.clip_distances = array<f32, 4>(clip.x - tile_ndc.x * clip.w, tile_ndc.y * clip.w - clip.x, \
                     clip.y - tile_ndc.z * clip.w, tile_ndc.w * clip.w - clip.y);",
                )
        )
    } else {
        template
            .replace("CLIP_FIELD", "")
            .replace("CLIP_ASSIGN", "")
    };
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("circumspect scene shader"),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("circumspect scene layout"),
        bind_group_layouts: &[],
        immediate_size: 0,
    });
    let vertex_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    let instance_attributes = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
        6 => Float32x4, 7 => Float32x3, 8 => Uint32
    ];
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("circumspect scene pipeline"),
        layout: Some(&layout),
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs_main"),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            buffers: &[
                Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &vertex_attributes,
                }),
                Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<InstanceRaw>() as u64,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &instance_attributes,
                }),
            ],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: Some(wgpu::Face::Back),
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        }),
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module: &module,
            entry_point: Some("fs_main"),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: wgpu::TextureFormat::Rg32Uint,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}

impl SceneDrawer {
    /// Compile the pipeline and upload the meshes. `merged_draws` needs a device created
    /// with `Features::CLIP_DISTANCES`.
    ///
    /// # Errors
    /// `Device` when the device rejects the shader or pipeline.
    pub fn new(device: &wgpu::Device, merged_draws: bool) -> Result<SceneDrawer, RenderError> {
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = create_pipeline(device, merged_draws);

        let mut meshes_cpu: Vec<Mesh> = Shape::ALL.iter().map(|&s| Mesh::of_shape(s)).collect();
        meshes_cpu.push(Mesh::cuboid(Vec3::splat(0.5)));
        meshes_cpu.push(Mesh::ground());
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
        if let Some(error) = pollster::block_on(validation.pop()) {
            return Err(RenderError::Device {
                operation: "creating the scene pipeline",
                message: error.to_string(),
            });
        }
        let limits = device.limits();
        Ok(SceneDrawer {
            pipeline,
            merged_draws,
            vertex_buffer,
            index_buffer,
            meshes,
            instance_buffer: None,
            atlas: None,
            staging: None,
            instances: Vec::new(),
            max_texture_dim: limits.max_texture_dimension_2d,
            max_buffer_size: limits.max_buffer_size,
        })
    }

    /// Fill `self.instances` for every request in layout order (chunk, kind, view) and
    /// return each view's instance range per kind.
    fn build_instances(
        &mut self,
        k: &Intrinsics,
        requests: &[RenderRequest<'_>],
        layout: &Layout,
    ) -> Result<Vec<[Range<u32>; KINDS]>, RenderError> {
        let (atlas_w, atlas_h) = layout.atlas_size();
        let light_world = Vec3::from_array(LIGHT_TOWARDS_WORLD).normalize();
        let mut clip_from_world = Vec::with_capacity(requests.len());
        let mut tiles = Vec::with_capacity(requests.len());
        for (r, request) in requests.iter().enumerate() {
            validate_scene(r, request.scene)?;
            let camera_from_world = camera_from_world(r, request.world_from_camera)?;
            let (_, tx, ty) = layout.tile(r);
            clip_from_world.push(clip_from_camera(k, tx, ty, atlas_w, atlas_h) * camera_from_world);
            let (aw, ah) = (atlas_w as f32, atlas_h as f32);
            let x0 = 2.0 * (tx * k.width) as f32 / aw - 1.0;
            let x1 = 2.0 * ((tx + 1) * k.width) as f32 / aw - 1.0;
            let y1 = 1.0 - 2.0 * (ty * k.height) as f32 / ah;
            let y0 = 1.0 - 2.0 * ((ty + 1) * k.height) as f32 / ah;
            tiles.push([x0, x1, y0, y1]);
        }
        let empty = || std::array::from_fn::<Range<u32>, KINDS, _>(|_| 0..0);
        let mut ranges: Vec<[Range<u32>; KINDS]> = (0..requests.len()).map(|_| empty()).collect();
        self.instances.clear();
        let per_chunk = layout.views_per_chunk();
        for chunk_start in (0..requests.len()).step_by(per_chunk) {
            let chunk = chunk_start..(chunk_start + per_chunk).min(requests.len());
            // `kind` both indexes the ranges and selects what to draw.
            #[allow(clippy::needless_range_loop)]
            for kind in 0..KINDS {
                for v in chunk.clone() {
                    let start = self.instances.len() as u32;
                    let scene = requests[v].scene;
                    let mut push = |world_from_mesh: Mat4, light_obj: Vec3, colour: u32| {
                        self.instances.push(InstanceRaw {
                            clip_rows: rows_of(clip_from_world[v] * world_from_mesh),
                            tile_ndc: tiles[v],
                            light_obj: light_obj.to_array(),
                            colour,
                        });
                    };
                    match kind {
                        KIND_GROUND => push(
                            Mat4::IDENTITY,
                            light_world,
                            packed_colour(Colour::GROUND_RGB, MASK_GROUND),
                        ),
                        KIND_OCCLUDER => {
                            if let Some(occ) = &scene.occluder {
                                let scale = Vec3::from_array(occ.half_extents_m) * 2.0;
                                let world_from_mesh = Mat4::from_scale_rotation_translation(
                                    scale,
                                    Quat::IDENTITY,
                                    Vec3::from_array(occ.position_world),
                                );
                                push(
                                    world_from_mesh,
                                    light_world,
                                    packed_colour(Colour::OCCLUDER_RGB, MASK_OCCLUDER),
                                );
                            }
                        }
                        _ => {
                            for o in scene.objects.iter().filter(|o| o.shape.index() == kind) {
                                let rotation = Quat::from_array(o.rotation).normalize();
                                let world_from_mesh = Mat4::from_scale_rotation_translation(
                                    Vec3::splat(o.size_m),
                                    rotation,
                                    Vec3::from_array(o.position_world),
                                );
                                push(
                                    world_from_mesh,
                                    rotation.inverse() * light_world,
                                    packed_colour(o.colour.rgb(), (o.id + 1) as u8),
                                );
                            }
                        }
                    }
                    ranges[v][kind] = start..self.instances.len() as u32;
                }
            }
        }
        Ok(ranges)
    }

    fn ensure_atlas(&mut self, device: &wgpu::Device, width: u32, height: u32) {
        let fits = self.atlas.as_ref().is_some_and(|a| {
            a.width >= width
                && a.height >= height
                && u64::from(a.width) * u64::from(a.height)
                    <= 2 * u64::from(width) * u64::from(height)
        });
        if fits {
            return;
        }
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("circumspect atlas"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rg32Uint,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("circumspect atlas depth"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        self.atlas = Some(Atlas {
            view: texture.create_view(&wgpu::TextureViewDescriptor::default()),
            depth_view: depth.create_view(&wgpu::TextureViewDescriptor::default()),
            texture,
            width,
            height,
        });
    }

    fn ensure_buffers(&mut self, device: &wgpu::Device, instance_bytes: u64, staging_bytes: u64) {
        if self
            .instance_buffer
            .as_ref()
            .is_none_or(|b| b.size() < instance_bytes)
        {
            let size = instance_bytes
                .next_power_of_two()
                .min(self.max_buffer_size)
                .max(instance_bytes);
            self.instance_buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("circumspect instances"),
                size,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        if self
            .staging
            .as_ref()
            .is_none_or(|b| b.size() < staging_bytes)
        {
            self.staging = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("circumspect readback"),
                size: staging_bytes,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            }));
        }
    }

    /// Record every chunk's render pass and its copy into the readback buffer.
    fn encode_chunks(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        layout: &Layout,
        ranges: &[[Range<u32>; KINDS]],
        k: &Intrinsics,
        n_requests: usize,
    ) {
        let (Some(atlas), Some(instance_buffer), Some(staging)) =
            (&self.atlas, &self.instance_buffer, &self.staging)
        else {
            return;
        };
        let (atlas_w, atlas_h) = layout.atlas_size();
        let sky = packed_colour(SKY_RGB, 0);
        let per_chunk = layout.views_per_chunk();
        for chunk in 0..layout.chunks as usize {
            let views = chunk * per_chunk..((chunk + 1) * per_chunk).min(n_requests);
            {
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("circumspect views"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &atlas.view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color {
                                r: 0.0,
                                g: f64::from(sky),
                                b: 0.0,
                                a: 0.0,
                            }),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &atlas.depth_view,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_vertex_buffer(0, self.vertex_buffer.slice(..));
                pass.set_vertex_buffer(1, instance_buffer.slice(..));
                pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint16);
                if self.merged_draws {
                    for (kind, mesh) in self.meshes.iter().enumerate() {
                        let instances =
                            ranges[views.start][kind].start..ranges[views.end - 1][kind].end;
                        if !instances.is_empty() {
                            pass.draw_indexed(mesh.indices.clone(), mesh.base_vertex, instances);
                        }
                    }
                } else {
                    for v in views.clone() {
                        let (_, tx, ty) = layout.tile(v);
                        pass.set_scissor_rect(tx * k.width, ty * k.height, k.width, k.height);
                        for (kind, mesh) in self.meshes.iter().enumerate() {
                            let instances = ranges[v][kind].clone();
                            if !instances.is_empty() {
                                pass.draw_indexed(
                                    mesh.indices.clone(),
                                    mesh.base_vertex,
                                    instances,
                                );
                            }
                        }
                    }
                }
            }
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &atlas.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: staging,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: chunk as u64 * layout.chunk_bytes(),
                        bytes_per_row: Some(layout.bytes_per_row),
                        rows_per_image: Some(atlas_h),
                    },
                },
                wgpu::Extent3d {
                    width: atlas_w,
                    height: atlas_h,
                    depth_or_array_layers: 1,
                },
            );
        }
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
        if requests.is_empty() {
            return Err(RenderError::EmptyRequest);
        }
        validate_intrinsics(k, self.max_texture_dim)?;
        let layout = Layout::new(requests.len(), k.width, k.height);
        let staging_bytes = layout.chunk_bytes() * u64::from(layout.chunks);
        if staging_bytes > self.max_buffer_size {
            return Err(RenderError::BatchTooLarge {
                views: requests.len(),
                width: k.width,
                height: k.height,
                bytes: staging_bytes,
                max_bytes: self.max_buffer_size,
            });
        }
        let ranges = self.build_instances(k, requests, &layout)?;
        let instance_bytes = std::mem::size_of_val(self.instances.as_slice()) as u64;
        if instance_bytes > self.max_buffer_size {
            return Err(RenderError::BatchTooLarge {
                views: requests.len(),
                width: k.width,
                height: k.height,
                bytes: instance_bytes,
                max_bytes: self.max_buffer_size,
            });
        }
        let (atlas_w, atlas_h) = layout.atlas_size();

        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        self.ensure_atlas(device, atlas_w, atlas_h);
        self.ensure_buffers(device, instance_bytes, staging_bytes);
        let (Some(instance_buffer), Some(staging)) = (&self.instance_buffer, &self.staging) else {
            return Err(RenderError::Device {
                operation: "allocating buffers",
                message: "buffers missing after allocation".into(),
            });
        };
        queue.write_buffer(instance_buffer, 0, bytemuck::cast_slice(&self.instances));
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("circumspect render"),
        });
        self.encode_chunks(&mut encoder, &layout, &ranges, k, requests.len());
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
        device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(submission),
                timeout: None,
            })
            .map_err(|source| RenderError::Poll { source })?;
        match receiver.recv() {
            Ok(Ok(())) => {}
            Ok(Err(source)) => return Err(RenderError::Readback { source }),
            Err(_) => {
                return Err(RenderError::Device {
                    operation: "readback",
                    message: "the map callback was never called".into(),
                })
            }
        }
        {
            let mapped = slice.get_mapped_range().map_err(|e| RenderError::Device {
                operation: "readback",
                message: e.to_string(),
            })?;
            unpack(&mapped, &layout, requests.len(), frames);
        }
        staging.unmap();
        Ok(())
    }
}

/// De-tile the mapped atlas rows into `frames`, split over the available cores by view
/// (the rasteriser threads are idle by now).
fn unpack(data: &[u8], layout: &Layout, count: usize, frames: &mut Frames) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    let n = w * h;
    frames.width = layout.width;
    frames.height = layout.height;
    frames.count = count;
    frames.rgb.resize(3 * n * count, 0);
    frames.depth_m.resize(n * count, 0.0);
    frames.mask.resize(n * count, 0);
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let views_per_thread = count.div_ceil(threads.min(count).max(1));
    let parts = frames
        .rgb
        .chunks_mut(3 * n * views_per_thread)
        .zip(frames.depth_m.chunks_mut(n * views_per_thread))
        .zip(frames.mask.chunks_mut(n * views_per_thread))
        .enumerate();
    std::thread::scope(|scope| {
        for (part, ((rgb, depth), mask)) in parts {
            let first = part * views_per_thread;
            let mut work = move || {
                for (k, ((rgb, depth), mask)) in rgb
                    .chunks_exact_mut(3 * n)
                    .zip(depth.chunks_exact_mut(n))
                    .zip(mask.chunks_exact_mut(n))
                    .enumerate()
                {
                    unpack_view(data, layout, first + k, rgb, depth, mask);
                }
            };
            if part == 0 {
                // The calling thread takes the first share itself.
                work();
            } else {
                scope.spawn(work);
            }
        }
    });
}

fn unpack_view(
    data: &[u8],
    layout: &Layout,
    v: usize,
    rgb: &mut [u8],
    depth: &mut [f32],
    mask: &mut [u8],
) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    let bpr = layout.bytes_per_row as usize;
    let (chunk, tx, ty) = layout.tile(v);
    let base = chunk * layout.chunk_bytes() as usize
        + ty as usize * h * bpr
        + tx as usize * w * TEXEL_BYTES as usize;
    for y in 0..h {
        let start = base + y * bpr;
        let row = &data[start..start + w * TEXEL_BYTES as usize];
        let depth_row = &mut depth[y * w..(y + 1) * w];
        let rgb_row = &mut rgb[3 * y * w..3 * (y + 1) * w];
        let mask_row = &mut mask[y * w..(y + 1) * w];
        for (((texel, z), c), m) in row
            .chunks_exact(TEXEL_BYTES as usize)
            .zip(depth_row.iter_mut())
            .zip(rgb_row.chunks_exact_mut(3))
            .zip(mask_row.iter_mut())
        {
            *z = f32::from_le_bytes([texel[0], texel[1], texel[2], texel[3]]);
            c[0] = texel[4];
            c[1] = texel[5];
            c[2] = texel[6];
            *m = texel[7];
        }
    }
}
