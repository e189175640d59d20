//! The GPU resources a `SceneDrawer` keeps between calls: the shader and its pipelines (one
//! per views-per-pass count), the render targets with their attachment views, and the
//! instance, ground, uniform and readback buffers, each created or grown only when a batch
//! needs more. It does not decide what is drawn or record any pass.

use std::collections::HashMap;
use std::num::NonZeroU32;

use wgpu::util::DeviceExt;

use super::geometry::InstanceRaw;
use super::plan::Plan;
use super::{SceneDrawer, PASS_VIEWS_BYTES};
use crate::gpu::MAX_VIEWS_PER_PASS;
use crate::mesh::Vertex;

/// The render targets: a colour texture with one array layer per view of a chunk, and a
/// depth buffer with one layer per view of a pass, cleared by every pass.
#[derive(Debug)]
pub(super) struct Targets {
    /// One texture of `layers` layers with multiview, else `layers` textures of one.
    pub(super) colour: Vec<wgpu::Texture>,
    pub(super) layers: u32,
    /// Colour attachments by (first layer, layer count).
    pub(super) colour_views: HashMap<(u32, u32), wgpu::TextureView>,
    /// Depth attachments by layer count - 1.
    pub(super) depth_views: Vec<wgpu::TextureView>,
    pub(super) width: u32,
    pub(super) height: u32,
}

/// The per-pass view matrices and their bind group.
#[derive(Debug)]
pub(super) struct PassUniforms {
    pub(super) buffer: wgpu::Buffer,
    pub(super) bind_group: wgpu::BindGroup,
}

pub(super) fn create_buffer_init(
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

/// The shader, for multiview passes or for one view per pass.
pub(super) fn shader_source(multiview: bool) -> String {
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

impl SceneDrawer {
    pub(super) fn multiview_mask(&self, views: u32) -> Option<NonZeroU32> {
        if self.multiview {
            NonZeroU32::new((1 << views) - 1)
        } else {
            None
        }
    }

    pub(super) fn ensure_pipeline(&mut self, device: &wgpu::Device, views: u32) {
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

    /// Colour layers for at least `layers` views of `width × height`, the depth layers, and
    /// the attachment views that `plan` needs.
    pub(super) fn ensure_targets(
        &mut self,
        device: &wgpu::Device,
        width: u32,
        height: u32,
        plan: &Plan,
    ) {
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

    pub(super) fn ensure_buffers(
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
