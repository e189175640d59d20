//! Headless RGB-D and instance-mask rendering of circumspect scenes with wgpu.
//!
//! This crate's one job is to turn settled scenes and camera poses into pixels: colour
//! `rgb8`, camera-frame depth in metres (0 where nothing was hit) and an instance mask
//! (0 background, `id + 1` objects, 254 occluder, 255 ground), for many views at once in
//! one GPU submission, on a hardware adapter or on the Mesa software adapters (lavapipe,
//! llvmpipe). The depth is exact: the sensor's noise (`circumspect_scene::DepthNoise`) is
//! added by the callers that simulate a sensor (episodes, dumps). It does not generate or
//! settle scenes (that is `circumspect-scene`), does no file I/O or image encoding, and
//! knows nothing of episodes or questions.

pub use adapter_summary::AdapterSummary;
pub use backend::{Backend, BACKEND_ENV};
pub use error::RenderError;
pub use frames::{
    visible_pixels, FrameParts, FrameView, Frames, MASK_BACKGROUND, MASK_GROUND, MASK_OCCLUDER,
    MAX_OBJECTS,
};
pub use gpu::{set_before_gl_init, Gpu};
pub use mesh::{Mesh, Vertex, GROUND_RADIUS_M};
pub use render_request::RenderRequest;
pub use renderer::{Renderer, LANES_ENV, MAX_LANES};
pub use scene_drawer::{SceneDrawer, FAR_M, LIGHT_TOWARDS_WORLD, NEAR_M, SKY_RGB};

/// The wgpu version this crate is built against (pinned exactly in the workspace).
pub const WGPU_VERSION: &str = "30.0.2";

mod adapter_summary;
mod backend;
mod error;
mod frames;
mod gpu;
mod mesh;
mod render_request;
mod renderer;
mod scene_drawer;
