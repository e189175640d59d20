//! `FrameSource`: where an episode's scenes and frames come from.
//!
//! `LiveSource` generates scenes with the scene crate, renders the requested views with
//! the render crate and adds the config's depth noise ([`add_depth_noise`], which `dump`
//! applies too); a dataset source reads both from dumped shards. `BatchEnv` sees only this
//! trait, so both give the same episodes.

use std::sync::Arc;

use circumspect_render::{Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{generate_scenes, CameraRig, DepthNoise, Scene, SceneConfig};
use rayon::prelude::*;

use crate::error::EpisodeError;

/// The error of a source asked for a view the rig does not have.
pub(crate) fn view_outside_rig(view: usize, rig: &CameraRig) -> EpisodeError {
    EpisodeError::InvalidArgument {
        name: "view",
        reason: format!(
            "view {view} is outside the rig of {} views",
            rig.views.len()
        ),
    }
}

/// Add the rig's depth-sensor noise (`SceneConfig::depth_noise`) to freshly rendered
/// `frames`, whose view `k` shows `views[k] = (scene, view index)`: view `k` is seeded with
/// [`DepthNoise::view_seed`]`(scene.seed, scene.index, view)`, so its bytes depend neither on
/// the batch it was rendered in nor on its place there. Without noise nothing changes.
/// Views are processed in parallel on rayon's pool.
///
/// # Errors
/// `InvalidArgument` when `frames` does not hold `views.len()` views; `Scene` for invalid
/// noise parameters.
pub fn add_depth_noise(
    rig: &CameraRig,
    views: &[(&Scene, usize)],
    frames: &mut Frames,
) -> Result<(), EpisodeError> {
    apply_depth_noise(rig, views, frames, true)
}

/// [`add_depth_noise`] on the calling thread alone, with the same bytes. For callers that
/// may run in a process forked from one whose rayon pool was running (a Python `DataLoader`
/// worker): the child inherits the pool but not its threads, and work sent there never runs.
///
/// # Errors
/// As [`add_depth_noise`].
pub fn add_depth_noise_on_this_thread(
    rig: &CameraRig,
    views: &[(&Scene, usize)],
    frames: &mut Frames,
) -> Result<(), EpisodeError> {
    apply_depth_noise(rig, views, frames, false)
}

fn apply_depth_noise(
    rig: &CameraRig,
    views: &[(&Scene, usize)],
    frames: &mut Frames,
    parallel: bool,
) -> Result<(), EpisodeError> {
    let Some(noise) = &rig.depth_noise else {
        return Ok(());
    };
    let (width, height) = (frames.width as usize, frames.height as usize);
    let pixels = frames.pixels_per_view();
    if frames.count != views.len() || frames.depth_m.len() != pixels * views.len() {
        return Err(EpisodeError::InvalidArgument {
            name: "frames",
            reason: format!(
                "{} views of depth for {} (scene, view) pairs",
                frames.count,
                views.len()
            ),
        });
    }
    if pixels == 0 {
        return Ok(());
    }
    let apply = |(depth_m, &(scene, view)): (&mut [f32], &(&Scene, usize))| {
        let seed = DepthNoise::view_seed(scene.seed, scene.index, view);
        noise.apply(depth_m, width, height, seed)
    };
    if parallel {
        frames
            .depth_m
            .par_chunks_mut(pixels)
            .zip(views.par_iter())
            .try_for_each(apply)?;
    } else {
        frames
            .depth_m
            .chunks_mut(pixels)
            .zip(views.iter())
            .try_for_each(apply)?;
    }
    Ok(())
}

/// Scenes by index and frames of (scene, view) pairs.
pub trait FrameSource: Send {
    /// Scenes `indices` of generator `seed` under `config`, in order.
    ///
    /// # Errors
    /// When a scene cannot be produced (generation failure, missing or corrupt data).
    fn scenes(
        &mut self,
        config: &SceneConfig,
        seed: u64,
        indices: &[u64],
    ) -> Result<Vec<Arc<Scene>>, EpisodeError>;

    /// The frames of `views[k] = (scene, view index)` in one batch.
    ///
    /// # Errors
    /// When rendering or reading fails.
    fn frames(
        &mut self,
        rig: &CameraRig,
        views: &[(&Scene, usize)],
    ) -> Result<Frames, EpisodeError>;

    /// One line saying what this source is (adapter, or dataset directory).
    fn describe(&self) -> String;
}

/// Scenes generated on demand, frames rendered live (only the views that are asked for),
/// with the rig's depth noise added.
pub struct LiveSource {
    renderer: Renderer,
}

impl LiveSource {
    /// A live source on a renderer of the given backend.
    ///
    /// # Errors
    /// `Render` when no adapter is available.
    pub fn new(backend: Backend) -> Result<Self, EpisodeError> {
        Ok(Self::from_renderer(Renderer::new(backend)?))
    }

    /// A live source on an existing renderer.
    #[must_use]
    pub fn from_renderer(renderer: Renderer) -> Self {
        Self { renderer }
    }

    /// The renderer.
    #[must_use]
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// Adapter name and backend, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) / vulkan`.
    #[must_use]
    pub fn describe_adapter(&self) -> String {
        let info = self.renderer.adapter_info();
        format!("{} / {}", info.name, info.backend)
    }
}

impl FrameSource for LiveSource {
    fn scenes(
        &mut self,
        config: &SceneConfig,
        seed: u64,
        indices: &[u64],
    ) -> Result<Vec<Arc<Scene>>, EpisodeError> {
        generate_scenes(config, seed, indices)?
            .into_iter()
            .map(|s| s.map(Arc::new).map_err(EpisodeError::from))
            .collect()
    }

    fn frames(
        &mut self,
        rig: &CameraRig,
        views: &[(&Scene, usize)],
    ) -> Result<Frames, EpisodeError> {
        let requests = views
            .iter()
            .map(|&(scene, view)| {
                let pose = rig
                    .views
                    .get(view)
                    .ok_or_else(|| view_outside_rig(view, rig))?;
                Ok(RenderRequest {
                    scene,
                    world_from_camera: pose.world_from_camera,
                })
            })
            .collect::<Result<Vec<_>, EpisodeError>>()?;
        let mut frames = self.renderer.render(&rig.intrinsics, &requests)?;
        add_depth_noise(rig, views, &mut frames)?;
        Ok(frames)
    }

    fn describe(&self) -> String {
        let info = self.renderer.adapter_info();
        format!("live rendering on {} ({})", info.name, info.backend)
    }
}

impl<S: FrameSource + ?Sized> FrameSource for Box<S> {
    fn scenes(
        &mut self,
        config: &SceneConfig,
        seed: u64,
        indices: &[u64],
    ) -> Result<Vec<Arc<Scene>>, EpisodeError> {
        (**self).scenes(config, seed, indices)
    }

    fn frames(
        &mut self,
        rig: &CameraRig,
        views: &[(&Scene, usize)],
    ) -> Result<Frames, EpisodeError> {
        (**self).frames(rig, views)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}
