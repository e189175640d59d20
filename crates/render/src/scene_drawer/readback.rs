//! The readback of a batch: how the views lie in the mapped buffer, the wait for the
//! submission and the mapping, and the unpacking of each view's texels (depth bits, colour,
//! mask) into `FrameParts`, in request order and over several threads. It does not render
//! or decide the order of the layers.

use std::sync::mpsc;

use crate::error::RenderError;
use crate::frames::FrameParts;

/// Bytes per target texel: depth bits + packed colour and mask.
const TEXEL_BYTES: u32 = 8;

/// How the views of a batch lie in the readback buffer: one `width × height` image per
/// layer, rows padded to the copy alignment, layers one after another.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Layout {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) bytes_per_row: u32,
}

impl Layout {
    pub(super) fn new(width: u32, height: u32) -> Layout {
        let bytes_per_row =
            (width * TEXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        Layout {
            width,
            height,
            bytes_per_row,
        }
    }

    pub(super) fn view_bytes(&self) -> u64 {
        u64::from(self.bytes_per_row) * u64::from(self.height)
    }
}

/// Wait for `submission` and the mapping of the readback that `receiver` reports.
pub(super) fn wait_for_map(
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

/// Split the mapped readback into `out`: layer `l` holds request `order[l]`. Split over
/// `threads` threads by view (the rasteriser threads are idle by now).
pub(super) fn unpack(
    data: &[u8],
    layout: &Layout,
    order: &[usize],
    out: FrameParts<'_>,
    threads: usize,
) {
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

    #[test]
    fn rows_are_padded_to_the_copy_alignment() {
        // 8 bytes a texel, rows a multiple of 256 bytes.
        for (width, height, bytes_per_row, view_bytes) in [
            (1, 3, 256, 768),
            (32, 2, 256, 512),
            (33, 1, 512, 512),
            (100, 10, 1024, 10_240),
        ] {
            let layout = Layout::new(width, height);
            assert_eq!(layout.bytes_per_row, bytes_per_row, "width {width}");
            assert_eq!(layout.view_bytes(), view_bytes, "{width}x{height}");
        }
    }

    #[test]
    fn unpack_puts_each_layer_in_the_place_of_its_request() {
        // Layer l, pixel p: depth 100 l + p, colour (l, p, 7), mask 10 + l; row padding 0xaa.
        let layout = Layout::new(3, 2);
        let mut data = vec![0xaa_u8; 3 * 512];
        for layer in 0..3 {
            for p in 0..6 {
                let at = layer * 512 + (p / 3) * 256 + 8 * (p % 3);
                let depth = (100 * layer + p) as f32;
                data[at..at + 4].copy_from_slice(&depth.to_le_bytes());
                data[at + 4..at + 8].copy_from_slice(&[layer as u8, p as u8, 7, 10 + layer as u8]);
            }
        }
        // Layer 0 holds request 2, layer 1 request 0, layer 2 request 1.
        let order = [2, 0, 1];
        let layer_of_request = [1, 2, 0];
        for threads in [1, 2, 3, 8] {
            let (mut rgb, mut depth_m, mut mask) = (vec![0; 3 * 18], vec![0.0; 18], vec![0; 18]);
            let out = FrameParts {
                rgb: &mut rgb,
                depth_m: &mut depth_m,
                mask: &mut mask,
            };
            unpack(&data, &layout, &order, out, threads);
            for (request, layer) in layer_of_request.into_iter().enumerate() {
                for p in 0..6 {
                    let i = 6 * request + p;
                    assert_eq!(
                        depth_m[i].to_bits(),
                        ((100 * layer + p) as f32).to_bits(),
                        "{threads} threads"
                    );
                    assert_eq!(&rgb[3 * i..3 * i + 3], &[layer as u8, p as u8, 7]);
                    assert_eq!(mask[i], 10 + layer as u8);
                }
            }
        }
    }
}
