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

/// Visible pixel count of each object `0..n_objects` in one view's instance mask.
#[must_use]
pub fn visible_pixels(mask_of_one_view: &[u8], n_objects: usize) -> Vec<u32> {
    let mut histogram = [0u32; 256];
    for &value in mask_of_one_view {
        histogram[value as usize] += 1;
    }
    (0..n_objects)
        .map(|id| {
            histogram
                .get(id + 1)
                .copied()
                .filter(|_| id < MAX_OBJECTS)
                .unwrap_or(0)
        })
        .collect()
}
