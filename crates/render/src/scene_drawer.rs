//! `SceneDrawer`: the pipelines, meshes and reusable buffers, and the drawing of a batch of
//! views with one submission and one readback.
//!
//! Every view is rasterised on its own array layer of the colour target, in the same pixel
//! coordinates and with the same arithmetic whatever else the batch holds, so its bytes
//! do not depend on its batch-mates (a dataset dump and a live env render the same view
//! identically). Views of the same scene share a render pass where the device has
//! multiview (up to `views_per_pass` of them, one layer each): a software rasteriser then
//! sets up one job for several views instead of one per view. Passes are recorded before
//! the chunk's one copy into the readback buffer.
//!
//! It takes `&wgpu::Device, &wgpu::Queue` for everything, so any device can be injected.

use std::collections::HashMap;
use std::num::NonZeroU32;
use std::ops::Range;
use std::sync::mpsc;

use bytemuck::{Pod, Zeroable};
use circumspect_scene::rapier3d::glamx::Vec4;
use circumspect_scene::{
    Colour, Intrinsics, Mat4, Occluder, Quat, Scene, SceneObject, Shape, Vec3,
};
use wgpu::util::DeviceExt;

use crate::error::RenderError;
use crate::frames::{FrameParts, Frames, MASK_GROUND, MASK_OCCLUDER, MAX_OBJECTS};
use crate::gpu::MAX_VIEWS_PER_PASS;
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

/// Mesh kinds: the six shapes in catalog order, then the occluder. The ground is drawn
/// after them (so that the depth test rejects most of it early), per view, as the part of
/// its disk inside that view's frustum.
const KINDS: usize = 7;
const KIND_OCCLUDER: usize = 6;
/// `InstanceRaw::only_view` of an instance drawn in every view of its pass.
const ALL_VIEWS: u32 = u32::MAX;
/// How far inside the image border the ground is cut, pixels (pixel centres lie 0.5 px
/// inside, so every pixel the disk covers is still covered).
const GROUND_INSET_PX: f32 = 0.25;
/// Bytes per target texel: depth bits + packed colour and mask.
const TEXEL_BYTES: u32 = 8;
/// The most colour-target bytes kept for one chunk of views (a batch larger than this is
/// drawn as several chunks, each followed by its copy, in the same submission). 8 MiB
/// (64 views of 128×128) measured faster at 256 views per submit than 64 MiB (cache).
const MAX_CHUNK_BYTES: u64 = 8 << 20;
/// Bytes of one pass's `PassViews` uniform (`MAX_VIEWS_PER_PASS` matrices).
const PASS_VIEWS_BYTES: u64 = 64 * MAX_VIEWS_PER_PASS as u64;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct InstanceRaw {
    /// The first three rows of `world_from_object`.
    world_rows: [[f32; 4]; 3],
    /// Direction towards the light, object frame.
    light_obj: [f32; 3],
    /// Albedo r | g << 8 | b << 16 | mask << 24.
    colour: u32,
    /// The view of the pass this instance is drawn in, or `ALL_VIEWS`.
    only_view: u32,
}

#[derive(Debug, Clone)]
struct MeshRange {
    indices: Range<u32>,
    base_vertex: i32,
}

/// How the views of a batch lie in the readback buffer: one `width × height` image per
/// layer, rows padded to the copy alignment, layers one after another.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Layout {
    width: u32,
    height: u32,
    bytes_per_row: u32,
}

impl Layout {
    fn new(width: u32, height: u32) -> Layout {
        let bytes_per_row =
            (width * TEXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        Layout {
            width,
            height,
            bytes_per_row,
        }
    }

    fn view_bytes(&self) -> u64 {
        u64::from(self.bytes_per_row) * u64::from(self.height)
    }
}

/// One render pass: `views` views of one scene, on layers `first_layer..` of the chunk,
/// drawn with `instances` (per kind) and then each view's own ground (vertices of
/// `ground_vertices`, one instance).
#[derive(Debug, Clone)]
struct Pass {
    first_layer: u32,
    views: u32,
    instances: [Range<u32>; KINDS],
    ground: Vec<(Range<u32>, u32)>,
}

/// The render targets: a colour texture with one array layer per view of a chunk, and a
/// depth buffer with one layer per view of a pass, cleared by every pass.
#[derive(Debug)]
struct Targets {
    /// One texture of `layers` layers with multiview, else `layers` textures of one.
    colour: Vec<wgpu::Texture>,
    layers: u32,
    /// Colour attachments by (first layer, layer count).
    colour_views: HashMap<(u32, u32), wgpu::TextureView>,
    /// Depth attachments by layer count - 1.
    depth_views: Vec<wgpu::TextureView>,
    width: u32,
    height: u32,
}

/// The per-pass view matrices and their bind group.
#[derive(Debug)]
struct PassUniforms {
    buffer: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

/// Everything created once per device and reused by every render call.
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
    /// The ground disk's outline (world frame), cut to each view's frustum per render.
    ground_ring: Vec<Vec3>,
    pass_views: Vec<u8>,
    /// Radius of each unit-size mesh about its origin.
    unit_radius: [f32; KINDS],
    uniform_stride: u64,
    max_texture_dim: u32,
    max_layers: u32,
    max_buffer_size: u64,
}

fn packed_colour(rgb: [u8; 3], mask: u8) -> u32 {
    u32::from(rgb[0]) | u32::from(rgb[1]) << 8 | u32::from(rgb[2]) << 16 | u32::from(mask) << 24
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

/// The projection of K: camera-frame point → clip coordinates, with `w` = camera z and the
/// pixel grid of K exactly (pixel `(i, j)` covers `[i, i+1) × [j, j+1)` in K's image
/// coordinates).
fn clip_from_camera(k: &Intrinsics) -> Mat4 {
    let (w, h) = (k.width as f32, k.height as f32);
    let a = FAR_M / (FAR_M - NEAR_M);
    let b = -FAR_M * NEAR_M / (FAR_M - NEAR_M);
    Mat4::from_cols_array_2d(&[
        [2.0 * k.fx / w, 0.0, 2.0 * k.cx / w - 1.0, 0.0],
        [0.0, -2.0 * k.fy / h, 1.0 - 2.0 * k.cy / h, 0.0],
        [0.0, 0.0, a, b],
        [0.0, 0.0, 1.0, 0.0],
    ])
    .transpose()
}

/// The shader, for multiview passes or for one view per pass.
fn shader_source(multiview: bool) -> String {
    let (param, index) = if multiview {
        ("@builtin(view_index) view_index: u32,", "view_index")
    } else {
        ("", "0u")
    };
    include_str!("shader.wgsl")
        .replace("MAX_VIEWS", &MAX_VIEWS_PER_PASS.to_string())
        .replace("VIEW_INDEX_PARAM", param)
        .replace("VIEW_INDEX", index)
}

/// The render pipeline for passes of `views` views (`multiview_mask` of that many bits, or
/// none without multiview): instanced meshes, back faces culled, depth test, one
/// `Rg32Uint` target.
fn create_pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::PipelineLayout,
    multiview_mask: Option<NonZeroU32>,
) -> wgpu::RenderPipeline {
    let vertex_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
    let instance_attributes = wgpu::vertex_attr_array![
        2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x3, 6 => Uint32,
        7 => Uint32
    ];
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("circumspect scene pipeline"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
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
            module,
            entry_point: Some("fs_main"),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: wgpu::TextureFormat::Rg32Uint,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask,
        cache: None,
    })
}

/// Which views go where: `order[layer]` is the request drawn on `layer` (requests grouped
/// by scene), and each chunk of `chunk_layers` layers has its passes.
#[derive(Debug, Default)]
struct Plan {
    order: Vec<usize>,
    chunk_layers: u32,
    chunks: Vec<Vec<Pass>>,
}

/// The instance of a mesh placed by `world_from_mesh`.
fn instance(world_from_mesh: Mat4, light_obj: Vec3, colour: u32, only_view: u32) -> InstanceRaw {
    let t = world_from_mesh.transpose();
    InstanceRaw {
        world_rows: [
            t.x_axis.to_array(),
            t.y_axis.to_array(),
            t.z_axis.to_array(),
        ],
        light_obj: light_obj.to_array(),
        colour,
        only_view,
    }
}

/// `world_from_mesh` of each object and the occluder of `scene`, with its kind and the
/// radius of a sphere about its origin that holds it.
fn placements(scene: &Scene, unit_radius: &[f32; KINDS]) -> Vec<(usize, Mat4, f32)> {
    let mut out: Vec<(usize, Mat4, f32)> = scene
        .objects
        .iter()
        .map(|o| {
            let kind = o.shape.index();
            (
                kind,
                object_world_from_mesh(o).1,
                unit_radius[kind] * o.size_m,
            )
        })
        .collect();
    if let Some(occ) = &scene.occluder {
        let (scale, world_from_mesh) = occluder_world_from_mesh(occ);
        out.push((KIND_OCCLUDER, world_from_mesh, 0.5 * scale.length()));
    }
    out
}

/// An object's rotation and its unit mesh's placement in the world.
fn object_world_from_mesh(o: &SceneObject) -> (Quat, Mat4) {
    let rotation = Quat::from_array(o.rotation).normalize();
    let world_from_mesh = Mat4::from_scale_rotation_translation(
        Vec3::splat(o.size_m),
        rotation,
        Vec3::from_array(o.position_world),
    );
    (rotation, world_from_mesh)
}

/// The occluder's full extents and its unit cube's placement in the world.
fn occluder_world_from_mesh(occ: &Occluder) -> (Vec3, Mat4) {
    let scale = Vec3::from_array(occ.half_extents_m) * 2.0;
    let world_from_mesh = Mat4::from_scale_rotation_translation(
        scale,
        Quat::IDENTITY,
        Vec3::from_array(occ.position_world),
    );
    (scale, world_from_mesh)
}

/// Append the instances of `scene` (objects and occluder, drawn in every view of a pass)
/// to `out`, kind by kind, and return each kind's range.
fn push_scene_instances(scene: &Scene, out: &mut Vec<InstanceRaw>) -> [Range<u32>; KINDS] {
    let light_world = Vec3::from_array(LIGHT_TOWARDS_WORLD).normalize();
    std::array::from_fn(|kind| {
        let start = out.len() as u32;
        if kind == KIND_OCCLUDER {
            if let Some(occ) = &scene.occluder {
                out.push(instance(
                    occluder_world_from_mesh(occ).1,
                    light_world,
                    packed_colour(Colour::OCCLUDER_RGB, MASK_OCCLUDER),
                    ALL_VIEWS,
                ));
            }
        } else {
            for o in scene.objects.iter().filter(|o| o.shape.index() == kind) {
                let (rotation, world_from_mesh) = object_world_from_mesh(o);
                out.push(instance(
                    world_from_mesh,
                    rotation.inverse() * light_world,
                    packed_colour(o.colour.rgb(), (o.id + 1) as u8),
                    ALL_VIEWS,
                ));
            }
        }
        start..out.len() as u32
    })
}

/// The frustum of K as planes `(n, d)` in the camera frame, inside where `n·p + d >= 0`,
/// `inset_px` inside the image border and in front of twice the near plane.
fn frustum_planes(k: &Intrinsics, inset_px: f32) -> [(Vec3, f32); 5] {
    let (w, h) = (k.width as f32, k.height as f32);
    let e = inset_px;
    [
        (Vec3::new(0.0, 0.0, 1.0), -2.0 * NEAR_M),
        (Vec3::new(k.fx, 0.0, k.cx - e), 0.0),
        (Vec3::new(-k.fx, 0.0, w - e - k.cx), 0.0),
        (Vec3::new(0.0, k.fy, k.cy - e), 0.0),
        (Vec3::new(0.0, -k.fy, h - e - k.cy), 0.0),
    ]
}

/// Whether every object and the occluder lie inside the view's clip volume, so that the
/// rasteriser clips none of their triangles. Multiview passes hold only such views: a
/// software rasteriser (Mesa 22's llvmpipe) loses the layer of the vertices that clipping
/// makes, which would put those pieces on another view's layer.
fn nothing_clipped(
    camera_from_world: Mat4,
    planes: &[(Vec3, f32); 5],
    placed: &[(usize, Mat4, f32)],
) -> bool {
    placed.iter().all(|&(_, world_from_mesh, radius)| {
        let centre = camera_from_world.transform_point3(world_from_mesh.w_axis.truncate());
        centre.z + radius < 0.5 * FAR_M
            && planes
                .iter()
                .all(|&(n, d)| (n.dot(centre) + d) / n.length() > radius * 1.01 + 1e-4)
    })
}

/// The ground disk's part inside the view's frustum (cut `GROUND_INSET_PX` inside the
/// image border and in front of the near plane, so the rasteriser clips none of it), as
/// a triangle fan appended to `out` in the world frame.
fn push_ground(
    camera_from_world: Mat4,
    planes: &[(Vec3, f32); 5],
    ground_ring: &[Vec3],
    out: &mut Vec<Vertex>,
) -> Range<u32> {
    let start = out.len() as u32;
    let world_from_camera = camera_from_world.inverse();
    let mut polygon: Vec<Vec3> = ground_ring
        .iter()
        .map(|&p| camera_from_world.transform_point3(p))
        .collect();
    for &(n, d) in planes {
        let mut cut = Vec::with_capacity(polygon.len() + 1);
        for (i, &a) in polygon.iter().enumerate() {
            let b = polygon[(i + 1) % polygon.len()];
            let (da, db) = (n.dot(a) + d, n.dot(b) + d);
            if da >= 0.0 {
                cut.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                cut.push(a + (b - a) * (da / (da - db)));
            }
        }
        polygon = cut;
        if polygon.len() < 3 {
            return start..start;
        }
    }
    let world: Vec<[f32; 3]> = polygon
        .iter()
        .map(|&p| {
            let mut p = world_from_camera.transform_point3(p);
            p.z = 0.0;
            p.to_array()
        })
        .collect();
    let vertex = |position: [f32; 3]| Vertex {
        position,
        normal: [0.0, 0.0, 1.0],
    };
    for i in 1..world.len() - 1 {
        out.extend([vertex(world[0]), vertex(world[i]), vertex(world[i + 1])]);
    }
    start..out.len() as u32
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

    fn multiview_mask(&self, views: u32) -> Option<NonZeroU32> {
        if self.multiview {
            NonZeroU32::new((1 << views) - 1)
        } else {
            None
        }
    }

    fn ensure_pipeline(&mut self, device: &wgpu::Device, views: u32) {
        let mask = self.multiview_mask(views);
        if let Some(slot @ None) = self.pipelines.get_mut(views as usize - 1) {
            *slot = Some(create_pipeline(
                device,
                &self.module,
                &self.pipeline_layout,
                mask,
            ));
        }
    }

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
    fn plan(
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

    /// Colour layers for at least `layers` views of `width × height`, the depth layers, and
    /// the attachment views that `plan` needs.
    fn ensure_targets(&mut self, device: &wgpu::Device, width: u32, height: u32, plan: &Plan) {
        let fits = self.targets.as_ref().is_some_and(|t| {
            t.width == width && t.height == height && t.layers >= plan.chunk_layers
        });
        if !fits {
            let layers = plan.chunk_layers;
            let texture = |label, format, usage, layers| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size: wgpu::Extent3d {
                        width,
                        height,
                        depth_or_array_layers: layers,
                    },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
            };
            // One array texture for multiview; separate 2D textures otherwise (wgpu's GL
            // backend on Mesa draws nothing into a layer of an array texture).
            let colour_texture = |layers| {
                texture(
                    "circumspect views",
                    wgpu::TextureFormat::Rg32Uint,
                    wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                    layers,
                )
            };
            let colour = if self.multiview {
                vec![colour_texture(layers)]
            } else {
                (0..layers).map(|_| colour_texture(1)).collect()
            };
            let depth = texture(
                "circumspect depth",
                wgpu::TextureFormat::Depth32Float,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
                self.views_per_pass,
            );
            let depth_views = (1..=self.views_per_pass)
                .map(|count| layer_view(&depth, 0, count, self.multiview))
                .collect();
            self.targets = Some(Targets {
                colour,
                layers,
                colour_views: HashMap::new(),
                depth_views,
                width,
                height,
            });
        }
        if let Some(targets) = &mut self.targets {
            for pass in plan.chunks.iter().flatten() {
                targets
                    .colour_views
                    .entry((pass.first_layer, pass.views))
                    .or_insert_with(|| {
                        if self.multiview {
                            layer_view(&targets.colour[0], pass.first_layer, pass.views, true)
                        } else {
                            layer_view(&targets.colour[pass.first_layer as usize], 0, 1, false)
                        }
                    });
            }
        }
    }

    fn ensure_buffers(
        &mut self,
        device: &wgpu::Device,
        instance_bytes: u64,
        uniform_bytes: u64,
        ground_bytes: u64,
        staging_bytes: u64,
    ) {
        let grown = |needed: u64| {
            needed
                .next_power_of_two()
                .min(self.max_buffer_size)
                .max(needed)
        };
        if self
            .instance_buffer
            .as_ref()
            .is_none_or(|b| b.size() < instance_bytes)
        {
            self.instance_buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("circumspect instances"),
                size: grown(instance_bytes),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        if self
            .ground_buffer
            .as_ref()
            .is_none_or(|b| b.size() < ground_bytes)
        {
            self.ground_buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("circumspect ground"),
                size: grown(ground_bytes),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        if self
            .uniforms
            .as_ref()
            .is_none_or(|u| u.buffer.size() < uniform_bytes)
        {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("circumspect pass views"),
                size: grown(uniform_bytes),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("circumspect pass views"),
                layout: &self.bind_group_layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &buffer,
                        offset: 0,
                        size: wgpu::BufferSize::new(PASS_VIEWS_BYTES),
                    }),
                }],
            });
            self.uniforms = Some(PassUniforms { buffer, bind_group });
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

    /// Record every pass of `plan` and, after each chunk, the copy of its layers into the
    /// readback buffer.
    fn encode(&self, encoder: &mut wgpu::CommandEncoder, layout: &Layout, plan: &Plan) {
        let (
            Some(targets),
            Some(instance_buffer),
            Some(ground_buffer),
            Some(uniforms),
            Some(staging),
        ) = (
            &self.targets,
            &self.instance_buffer,
            &self.ground_buffer,
            &self.uniforms,
            &self.staging,
        )
        else {
            return;
        };
        let mut pass_index = 0u64;
        for (chunk, passes) in plan.chunks.iter().enumerate() {
            let first_layer = chunk as u64 * u64::from(plan.chunk_layers);
            let mut chunk_views = 0;
            for pass in passes {
                chunk_views += pass.views;
                let offset = u32::try_from(pass_index * self.uniform_stride).unwrap_or(u32::MAX);
                pass_index += 1;
                let (Some(colour_view), Some(depth_view), Some(Some(pipeline))) = (
                    targets.colour_views.get(&(pass.first_layer, pass.views)),
                    targets.depth_views.get(pass.views as usize - 1),
                    self.pipelines.get(pass.views as usize - 1),
                ) else {
                    continue;
                };
                let mut render_pass = begin_pass(
                    encoder,
                    colour_view,
                    depth_view,
                    self.multiview_mask(pass.views),
                );
                render_pass.set_pipeline(pipeline);
                render_pass.set_bind_group(0, &uniforms.bind_group, &[offset]);
                render_pass.set_vertex_buffer(0, self.vertex_buffer.slice(..));
                render_pass.set_vertex_buffer(1, instance_buffer.slice(..));
                render_pass
                    .set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint16);
                for (mesh, instances) in self.meshes.iter().zip(&pass.instances) {
                    if !instances.is_empty() {
                        render_pass.draw_indexed(
                            mesh.indices.clone(),
                            mesh.base_vertex,
                            instances.clone(),
                        );
                    }
                }
                render_pass.set_vertex_buffer(0, ground_buffer.slice(..));
                for (vertices, instance) in &pass.ground {
                    if !vertices.is_empty() {
                        render_pass.draw(vertices.clone(), *instance..*instance + 1);
                    }
                }
                drop(render_pass);
                if !self.multiview {
                    copy_layers(
                        encoder,
                        &targets.colour[pass.first_layer as usize],
                        staging,
                        layout,
                        (first_layer + u64::from(pass.first_layer)) * layout.view_bytes(),
                        1,
                    );
                }
            }
            if self.multiview {
                copy_layers(
                    encoder,
                    &targets.colour[0],
                    staging,
                    layout,
                    first_layer * layout.view_bytes(),
                    chunk_views,
                );
            }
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

/// Wait for `submission` and the mapping of the readback that `receiver` reports.
fn wait_for_map(
    device: &wgpu::Device,
    submission: wgpu::SubmissionIndex,
    receiver: &mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
) -> Result<(), RenderError> {
    device
        .poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: None,
        })
        .map_err(|source| RenderError::Poll { source })?;
    match receiver.recv() {
        Ok(Ok(())) => Ok(()),
        Ok(Err(source)) => Err(RenderError::Readback { source }),
        Err(_) => Err(RenderError::Device {
            operation: "readback",
            message: "the map callback was never called".into(),
        }),
    }
}

/// Begin a pass that clears `colour` to the sky and `depth` to the far plane.
fn begin_pass<'e>(
    encoder: &'e mut wgpu::CommandEncoder,
    colour: &wgpu::TextureView,
    depth: &wgpu::TextureView,
    multiview_mask: Option<NonZeroU32>,
) -> wgpu::RenderPass<'e> {
    let sky = packed_colour(SKY_RGB, 0);
    encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("circumspect views"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view: colour,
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
            view: depth,
            depth_ops: Some(wgpu::Operations {
                load: wgpu::LoadOp::Clear(1.0),
                store: wgpu::StoreOp::Discard,
            }),
            stencil_ops: None,
        }),
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask,
    })
}

/// Record the copy of layers `0..layers` of `texture` into `staging` from `offset`.
fn copy_layers(
    encoder: &mut wgpu::CommandEncoder,
    texture: &wgpu::Texture,
    staging: &wgpu::Buffer,
    layout: &Layout,
    offset: u64,
    layers: u32,
) {
    encoder.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer: staging,
            layout: wgpu::TexelCopyBufferLayout {
                offset,
                bytes_per_row: Some(layout.bytes_per_row),
                rows_per_image: Some(layout.height),
            },
        },
        wgpu::Extent3d {
            width: layout.width,
            height: layout.height,
            depth_or_array_layers: layers,
        },
    );
}

/// A view of `count` layers of `texture` from `first`: a 2D array where passes are
/// multiview, plain 2D otherwise.
fn layer_view(
    texture: &wgpu::Texture,
    first: u32,
    count: u32,
    multiview: bool,
) -> wgpu::TextureView {
    texture.create_view(&wgpu::TextureViewDescriptor {
        label: Some("circumspect layers"),
        dimension: Some(if multiview {
            wgpu::TextureViewDimension::D2Array
        } else {
            wgpu::TextureViewDimension::D2
        }),
        base_array_layer: first,
        array_layer_count: Some(count),
        ..Default::default()
    })
}

/// Split the mapped readback into `out`: layer `l` holds request `order[l]`. Split over
/// `threads` threads by view (the rasteriser threads are idle by now).
fn unpack(data: &[u8], layout: &Layout, order: &[usize], out: FrameParts<'_>, threads: usize) {
    let FrameParts { rgb, depth_m, mask } = out;
    let count = order.len();
    let n = layout.width as usize * layout.height as usize;
    let view_bytes = layout.view_bytes() as usize;
    let mut layer_of = vec![0; count];
    for (layer, &r) in order.iter().enumerate() {
        layer_of[r] = layer;
    }
    let views_per_thread = count.div_ceil(threads.min(count).max(1));
    let parts = layer_of
        .chunks(views_per_thread)
        .zip(rgb.chunks_mut(3 * n * views_per_thread))
        .zip(depth_m.chunks_mut(n * views_per_thread))
        .zip(mask.chunks_mut(n * views_per_thread))
        .enumerate();
    std::thread::scope(|scope| {
        for (part, (((layers, rgb), depth), mask)) in parts {
            let mut work = move || {
                for (((&layer, rgb), depth), mask) in layers
                    .iter()
                    .zip(rgb.chunks_exact_mut(3 * n))
                    .zip(depth.chunks_exact_mut(n))
                    .zip(mask.chunks_exact_mut(n))
                {
                    let texels = &data[layer * view_bytes..(layer + 1) * view_bytes];
                    unpack_view(texels, layout, rgb, depth, mask);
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

/// One view's rows of texels (depth bits, r, g, b, mask) into its colour, depth and mask.
fn unpack_view(data: &[u8], layout: &Layout, rgb: &mut [u8], depth: &mut [f32], mask: &mut [u8]) {
    let w = layout.width as usize;
    let row_bytes = w * TEXEL_BYTES as usize;
    for (((row, depth_row), rgb_row), mask_row) in data
        .chunks_exact(layout.bytes_per_row as usize)
        .zip(depth.chunks_exact_mut(w))
        .zip(rgb.chunks_exact_mut(3 * w))
        .zip(mask.chunks_exact_mut(w))
    {
        // `[u8; 8]` has alignment 1, and a row is a whole number of texels.
        let texels: &[[u8; 8]] = bytemuck::cast_slice(&row[..row_bytes]);
        for ((&texel, z), m) in texels.iter().zip(depth_row).zip(mask_row) {
            let bits = u64::from_le_bytes(texel);
            *z = f32::from_bits(bits as u32);
            *m = (bits >> 56) as u8;
        }
        // Colour four texels (12 bytes) at a time, then the rest one by one.
        let quads = texels.chunks_exact(4);
        let rest = quads.remainder();
        for (quad, out) in quads.zip(rgb_row.chunks_exact_mut(12)) {
            let c = |i: usize| (u64::from_le_bytes(quad[i]) >> 32) & 0xff_ffff;
            let low = c(0) | c(1) << 24 | c(2) << 48;
            let high = (c(2) >> 16 | c(3) << 8) as u32;
            out[..8].copy_from_slice(&low.to_le_bytes());
            out[8..].copy_from_slice(&high.to_le_bytes());
        }
        let done = 3 * (w - rest.len());
        for (texel, out) in rest.iter().zip(rgb_row[done..].chunks_exact_mut(3)) {
            out.copy_from_slice(&texel[4..7]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpack_splits_texels_into_depth_colour_and_mask() {
        for width in [1u32, 3, 4, 5, 33] {
            let layout = Layout::new(width, 2);
            let data: Vec<u8> = (0..layout.view_bytes())
                .map(|i| (i * 7 % 251) as u8)
                .collect();
            let n = 2 * width as usize;
            let (mut rgb, mut depth, mut mask) = (vec![0; 3 * n], vec![0.0; n], vec![0; n]);
            unpack_view(&data, &layout, &mut rgb, &mut depth, &mut mask);
            for p in 0..n {
                let (x, y) = (p % width as usize, p / width as usize);
                let t = &data[y * layout.bytes_per_row as usize + 8 * x..][..8];
                assert_eq!(
                    depth[p].to_bits(),
                    u32::from_le_bytes([t[0], t[1], t[2], t[3]])
                );
                assert_eq!(&rgb[3 * p..3 * p + 3], &t[4..7], "width {width} pixel {p}");
                assert_eq!(mask[p], t[7]);
            }
        }
    }
}
