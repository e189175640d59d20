//! `Frames`: the colour, depth and instance-mask images of one render call.

/// Mask value of pixels where nothing was hit (sky).
pub const MASK_BACKGROUND: u8 = 0;
/// Mask value of the occluder.
pub const MASK_OCCLUDER: u8 = 254;
/// Mask value of the ground.
pub const MASK_GROUND: u8 = 255;
/// The most objects a scene may have: ids 0..253 map to mask values 1..=253.
pub const MAX_OBJECTS: usize = 253;

/// Images of `count` views, row-major, view-major: colour `rgb8` `[N, H, W, 3]`, depth
/// `f32` metres `[N, H, W]` (camera-frame z, 0 where nothing was hit) and instance mask
/// `u8` `[N, H, W]` (0 background, `id + 1` objects, 254 occluder, 255 ground).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frames {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Number of views.
    pub count: usize,
    /// Colour, `[N, H, W, 3]`.
    pub rgb: Vec<u8>,
    /// Depth in metres, `[N, H, W]`.
    pub depth_m: Vec<f32>,
    /// Instance mask, `[N, H, W]`.
    pub mask: Vec<u8>,
}

/// The images of one view, borrowed from [`Frames`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameView<'a> {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Colour, `[H, W, 3]`.
    pub rgb: &'a [u8],
    /// Depth in metres, `[H, W]`.
    pub depth_m: &'a [f32],
    /// Instance mask, `[H, W]`.
    pub mask: &'a [u8],
}

/// Mutable colour, depth and mask slices of a run of consecutive views of [`Frames`]
/// (what one drawing lane fills).
#[derive(Debug)]
pub struct FrameParts<'a> {
    /// Colour, `[n, H, W, 3]`.
    pub rgb: &'a mut [u8],
    /// Depth in metres, `[n, H, W]`.
    pub depth_m: &'a mut [f32],
    /// Instance mask, `[n, H, W]`.
    pub mask: &'a mut [u8],
}

impl FrameParts<'_> {
    /// Split off the first `views` views (of `pixels` pixels each): `(head, rest)`.
    pub(crate) fn split_views(self, views: usize, pixels: usize) -> (Self, Self) {
        let (rgb, rgb_rest) = self.rgb.split_at_mut(3 * pixels * views);
        let (depth_m, depth_rest) = self.depth_m.split_at_mut(pixels * views);
        let (mask, mask_rest) = self.mask.split_at_mut(pixels * views);
        (
            FrameParts { rgb, depth_m, mask },
            FrameParts {
                rgb: rgb_rest,
                depth_m: depth_rest,
                mask: mask_rest,
            },
        )
    }
}

impl Frames {
    /// Size `self` for `count` views of `width × height` (reusing its allocations) and
    /// lend out all of its images.
    pub(crate) fn resize_for(&mut self, width: u32, height: u32, count: usize) -> FrameParts<'_> {
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.count = count;
        self.rgb.resize(3 * n * count, 0);
        self.depth_m.resize(n * count, 0.0);
        self.mask.resize(n * count, 0);
        FrameParts {
            rgb: &mut self.rgb,
            depth_m: &mut self.depth_m,
            mask: &mut self.mask,
        }
    }

    /// Pixels per view.
    #[must_use]
    pub fn pixels_per_view(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The images of view `index`, or `None` past the end.
    #[must_use]
    pub fn view(&self, index: usize) -> Option<FrameView<'_>> {
        if index >= self.count {
            return None;
        }
        let n = self.pixels_per_view();
        Some(FrameView {
            width: self.width,
            height: self.height,
            rgb: self.rgb.get(3 * n * index..3 * n * (index + 1))?,
            depth_m: self.depth_m.get(n * index..n * (index + 1))?,
            mask: self.mask.get(n * index..n * (index + 1))?,
        })
    }
}

/// Up to this many objects, [`visible_pixels`] counts each id in its own vectorised pass;
/// beyond, one histogram pass is cheaper.
const COUNT_PASSES_UP_TO: usize = 12;

/// Visible pixel count of each object `0..n_objects` in one view's instance mask.
#[must_use]
pub fn visible_pixels(mask_of_one_view: &[u8], n_objects: usize) -> Vec<u32> {
    let n = n_objects.min(MAX_OBJECTS);
    let mut counts = if n <= COUNT_PASSES_UP_TO {
        // A compare-and-add per byte, which the compiler vectorises: a scene has a few
        // objects, and a histogram's increments of the same bin (the ground, mostly) wait
        // on each other.
        (0..n)
            .map(|id| count_equal(mask_of_one_view, (id + 1) as u8))
            .collect()
    } else {
        histogram_counts(mask_of_one_view, n)
    };
    counts.resize(n_objects, 0);
    counts
}

fn count_equal(mask: &[u8], value: u8) -> u32 {
    // Byte-wide partial sums over blocks of 255 cannot overflow and keep the vector lanes
    // narrow.
    mask.chunks(255)
        .map(|block| u32::from(block.iter().fold(0u8, |acc, &v| acc + u8::from(v == value))))
        .sum()
}

/// Counts of mask values `1..=n`, from four interleaved histograms (independent increments).
fn histogram_counts(mask: &[u8], n: usize) -> Vec<u32> {
    let mut histograms = [[0u32; 256]; 4];
    let mut quads = mask.chunks_exact(4);
    for quad in &mut quads {
        for (histogram, &value) in histograms.iter_mut().zip(quad) {
            histogram[value as usize] += 1;
        }
    }
    for &value in quads.remainder() {
        histograms[0][value as usize] += 1;
    }
    (1..=n)
        .map(|value| histograms.iter().map(|h| h[value]).sum())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain definition: one histogram, read at `id + 1`.
    fn reference(mask: &[u8], n_objects: usize) -> Vec<u32> {
        let mut histogram = [0u32; 256];
        for &v in mask {
            histogram[v as usize] += 1;
        }
        (0..n_objects)
            .map(|id| {
                if id < MAX_OBJECTS {
                    histogram[id + 1]
                } else {
                    0
                }
            })
            .collect()
    }

    #[test]
    fn both_counting_paths_agree_with_the_histogram_definition() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) as u32
        };
        for len in [0, 1, 3, 254, 255, 256, 511, 4096, 16_384, 16_387] {
            for n_objects in [
                0,
                1,
                6,
                COUNT_PASSES_UP_TO,
                COUNT_PASSES_UP_TO + 1,
                253,
                260,
            ] {
                // Mostly ground and sky, some objects, every value possible.
                let mask: Vec<u8> = (0..len)
                    .map(|_| match next() % 8 {
                        0..=3 => MASK_GROUND,
                        4 => MASK_BACKGROUND,
                        5 => MASK_OCCLUDER,
                        _ => next() as u8,
                    })
                    .collect();
                assert_eq!(
                    visible_pixels(&mask, n_objects),
                    reference(&mask, n_objects),
                    "len {len}, {n_objects} objects"
                );
            }
        }
        // One value repeated past a block of 255 (the byte-wide partial sums).
        assert_eq!(visible_pixels(&[1; 1000], 1), vec![1000]);
        assert_eq!(histogram_counts(&[2; 1001], 3), vec![0, 1001, 0]);
    }
}
