//! The recording of a planned batch: for every pass, the render pass that clears its layers
//! and draws its instances and grounds, and after each chunk the copy of its layers into the
//! readback buffer. It records into an encoder only; it does not allocate, submit or read
//! back.

use std::num::NonZeroU32;

use super::geometry::packed_colour;
use super::plan::Plan;
use super::readback::Layout;
use super::{SceneDrawer, SKY_RGB};

impl SceneDrawer {
    /// Record every pass of `plan` and, after each chunk, the copy of its layers into the
    /// readback buffer.
    pub(super) fn encode(&self, encoder: &mut wgpu::CommandEncoder, layout: &Layout, plan: &Plan) {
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
