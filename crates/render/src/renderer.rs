//! `Renderer`: one or more devices ("lanes") plus their drawing resources, created once and
//! reused.
//!
//! On a software adapter one device rasterises in one driver thread at a time, and the CPU
//! work around it (planning, readback) runs while that thread waits: a single device keeps
//! about one core busy. The renderer therefore opens one device per core (at most
//! [`MAX_LANES`]) on software adapters and splits a batch into contiguous runs of views,
//! one per lane, drawn in parallel threads straight into the caller's `Frames`. Each
//! view's pixels do not depend on the batch it is drawn in (tested), so the split changes
//! no byte. Hardware adapters get one lane. It does not schedule work across calls.

use circumspect_scene::Intrinsics;

use crate::adapter_summary::AdapterSummary;
use crate::backend::Backend;
use crate::error::RenderError;
use crate::frames::{FrameParts, Frames};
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
    lanes: Vec<Lane>,
}

/// One device and its drawing resources.
#[derive(Debug)]
struct Lane {
    gpu: Gpu,
    drawer: SceneDrawer,
}

impl Lane {
    fn new(gpu: Gpu) -> Result<Lane, RenderError> {
        let drawer = SceneDrawer::new(&gpu.device, gpu.summary.views_per_pass)?;
        Ok(Lane { gpu, drawer })
    }
}

/// Environment variable that sets the number of lanes (devices drawing in parallel);
/// unset = one per core, at most [`MAX_LANES`], on software adapters and 1 on hardware.
pub const LANES_ENV: &str = "CIRCUMSPECT_RENDER_LANES";
/// Most lanes opened by default.
pub const MAX_LANES: usize = 4;
/// A batch is split only into runs of at least this many views.
const MIN_VIEWS_PER_LANE: usize = 2;

/// Lanes for an adapter: `CIRCUMSPECT_RENDER_LANES` if set, else one per core on software.
fn lane_count(software: bool) -> Result<usize, RenderError> {
    match std::env::var(LANES_ENV) {
        Ok(value) => match value.trim().parse::<usize>() {
            Ok(n) if (1..=64).contains(&n) => Ok(n),
            _ => Err(RenderError::InvalidSetting {
                name: LANES_ENV,
                value,
                expected: "an integer from 1 to 64",
            }),
        },
        Err(_) if software => Ok(std::thread::available_parallelism()
            .map_or(1, std::num::NonZeroUsize::get)
            .min(MAX_LANES)),
        Err(_) => Ok(1),
    }
}

/// `error` of a lane whose first request is request `offset` of the whole batch, with its
/// request index made batch-wide.
fn offset_request(error: RenderError, offset: usize) -> RenderError {
    match error {
        RenderError::InvalidPose { request, reason } => RenderError::InvalidPose {
            request: request + offset,
            reason,
        },
        RenderError::InvalidScene {
            request,
            object,
            reason,
        } => RenderError::InvalidScene {
            request: request + offset,
            object,
            reason,
        },
        RenderError::TooManyObjects {
            request,
            count,
            max,
        } => RenderError::TooManyObjects {
            request: request + offset,
            count,
            max,
        },
        other => other,
    }
}

impl Renderer {
    /// Create the devices on the adapter `backend` picks (see [`Backend`]), as many as
    /// [`LANES_ENV`] or the default says (module doc), and build the pipeline and meshes.
    ///
    /// # Errors
    /// `UnknownBackend`, `NoAdapter` (with what to install), `RequestDevice`, or
    /// `InvalidSetting` for a bad `CIRCUMSPECT_RENDER_LANES`.
    pub fn new(backend: Backend) -> Result<Renderer, RenderError> {
        let first = Lane::new(Gpu::new(backend)?)?;
        let count = lane_count(first.gpu.summary.software)?;
        let mut lanes = vec![first];
        while lanes.len() < count {
            let gpu = Gpu::new(backend)?;
            if gpu.summary != lanes[0].gpu.summary {
                break; // the adapter choice changed under us: stay on one kind of device
            }
            lanes.push(Lane::new(gpu)?);
        }
        Ok(Renderer { lanes })
    }

    /// A renderer on an existing device (created with `MULTIVIEW` when
    /// `gpu.summary.views_per_pass > 1`): one lane.
    ///
    /// # Errors
    /// `Device` when the device rejects the pipeline.
    pub fn from_gpu(gpu: Gpu) -> Result<Renderer, RenderError> {
        Ok(Renderer {
            lanes: vec![Lane::new(gpu)?],
        })
    }

    /// The adapter in use.
    #[must_use]
    pub fn adapter_info(&self) -> &AdapterSummary {
        &self.lanes[0].gpu.summary
    }

    /// Number of devices that draw a batch in parallel (module doc).
    #[must_use]
    pub fn lanes(&self) -> usize {
        self.lanes.len()
    }

    /// The (first) device and queue, e.g. to share them.
    #[must_use]
    pub fn gpu(&self) -> &Gpu {
        &self.lanes[0].gpu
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
        let used = self
            .lanes
            .len()
            .min(requests.len() / MIN_VIEWS_PER_LANE)
            .max(1);
        if used == 1 {
            let lane = &mut self.lanes[0];
            return lane.drawer.draw(
                &lane.gpu.device,
                &lane.gpu.queue,
                intrinsics,
                requests,
                frames,
            );
        }
        self.lanes[0].drawer.check_call(intrinsics, requests)?;
        let pixels = intrinsics.width as usize * intrinsics.height as usize;
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let threads = cores.div_ceil(used);
        let per_lane = requests.len().div_ceil(used);
        let mut rest: FrameParts<'_> =
            frames.resize_for(intrinsics.width, intrinsics.height, requests.len());
        let mut work = Vec::with_capacity(used);
        for (index, (lane, chunk)) in self
            .lanes
            .iter_mut()
            .zip(requests.chunks(per_lane))
            .enumerate()
        {
            let (part, tail) = rest.split_views(chunk.len(), pixels);
            rest = tail;
            work.push((index * per_lane, lane, chunk, part));
        }
        let draw = |(offset, lane, chunk, part): (
            usize,
            &mut Lane,
            &[RenderRequest<'_>],
            FrameParts<'_>,
        )| {
            lane.drawer
                .draw_into(
                    &lane.gpu.device,
                    &lane.gpu.queue,
                    intrinsics,
                    chunk,
                    part,
                    threads,
                )
                .map_err(|e| offset_request(e, offset))
        };
        std::thread::scope(|scope| {
            let mut work = work.into_iter();
            let first = work.next();
            let handles: Vec<_> = work.map(|w| scope.spawn(move || draw(w))).collect();
            // The calling thread draws the first run itself; errors in request order.
            let mut result = first.map_or(Ok(()), draw);
            for handle in handles {
                let lane_result = handle.join().unwrap_or_else(|_| {
                    Err(RenderError::Device {
                        operation: "render lane",
                        message: "a drawing thread panicked".into(),
                    })
                });
                if result.is_ok() {
                    result = lane_result;
                }
            }
            result
        })
    }
}
