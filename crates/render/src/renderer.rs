//! `Renderer`: a device plus the drawing resources, created once and reused.

use circumspect_scene::Intrinsics;

use crate::adapter_summary::AdapterSummary;
use crate::backend::Backend;
use crate::error::RenderError;
use crate::frames::Frames;
use crate::gpu::Gpu;
use crate::render_request::RenderRequest;
use crate::scene_drawer::SceneDrawer;

/// Renders batches of views of settled scenes: colour, depth and instance mask.
///
/// # Example
/// ```no_run
/// use circumspect_render::{Backend, RenderRequest, Renderer};
/// use circumspect_scene::{generate_scene, CameraRig, SceneConfig};
///
/// let config = SceneConfig::default();
/// let scene = generate_scene(&config, 0, 0)?;
/// let rig = CameraRig::from_config(&config);
/// let mut renderer = Renderer::new(Backend::Auto)?;
/// let requests: Vec<RenderRequest> = rig
///     .views
///     .iter()
///     .map(|v| RenderRequest { scene: &scene, world_from_camera: v.world_from_camera })
///     .collect();
/// let frames = renderer.render(&rig.intrinsics, &requests)?;
/// assert_eq!(frames.count, 36);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct Renderer {
    gpu: Gpu,
    drawer: SceneDrawer,
}

impl Renderer {
    /// Create the device on the adapter `backend` picks (see [`Backend`]) and build the
    /// pipeline and meshes.
    ///
    /// # Errors
    /// `UnknownBackend`, `NoAdapter` (with what to install) or `RequestDevice`.
    pub fn new(backend: Backend) -> Result<Renderer, RenderError> {
        Renderer::from_gpu(Gpu::new(backend)?)
    }

    /// A renderer on an existing device (created with `MULTIVIEW` when
    /// `gpu.summary.views_per_pass > 1`).
    ///
    /// # Errors
    /// `Device` when the device rejects the pipeline.
    pub fn from_gpu(gpu: Gpu) -> Result<Renderer, RenderError> {
        let drawer = SceneDrawer::new(&gpu.device, gpu.summary.views_per_pass)?;
        Ok(Renderer { gpu, drawer })
    }

    /// The adapter in use.
    #[must_use]
    pub fn adapter_info(&self) -> &AdapterSummary {
        &self.gpu.summary
    }

    /// The device and queue, e.g. to share them.
    #[must_use]
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Render all `requests` (any mix of scenes and poses) with intrinsics `intrinsics`, in
    /// one submission with one readback.
    ///
    /// # Errors
    /// `EmptyRequest`, `InvalidIntrinsics`, `InvalidPose`, `InvalidScene`,
    /// `TooManyObjects`, `BatchTooLarge` for bad input, before any GPU work; `Device`,
    /// `Poll`, `Readback` when the device fails.
    pub fn render(
        &mut self,
        intrinsics: &Intrinsics,
        requests: &[RenderRequest<'_>],
    ) -> Result<Frames, RenderError> {
        let mut frames = Frames::default();
        self.render_into(intrinsics, requests, &mut frames)?;
        Ok(frames)
    }

    /// As [`Renderer::render`], reusing the allocations of `frames`.
    ///
    /// # Errors
    /// As [`Renderer::render`].
    pub fn render_into(
        &mut self,
        intrinsics: &Intrinsics,
        requests: &[RenderRequest<'_>],
        frames: &mut Frames,
    ) -> Result<(), RenderError> {
        self.drawer.draw(
            &self.gpu.device,
            &self.gpu.queue,
            intrinsics,
            requests,
            frames,
        )
    }
}
