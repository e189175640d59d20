//! `RenderError`: everything that can go wrong between a render request and its frames.

use crate::backend::Backend;

/// An error of the render crate. Variants carry the offending value or context.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A backend name that is none of `auto`, `vulkan`, `gl`.
    #[error("unknown backend `{name}` (expected auto, vulkan or gl){source_hint}")]
    UnknownBackend {
        /// The name as given.
        name: String,
        /// Where the name came from, e.g. `" (from CIRCUMSPECT_BACKEND)"`.
        source_hint: String,
    },
    /// No graphics adapter for the requested backend.
    #[error(
        "no graphics adapter for backend {backend} (tried: {tried}); install a software \
         adapter: `apt-get install mesa-vulkan-drivers` (Vulkan, lavapipe) or \
         `apt-get install libegl1-mesa libgl1-mesa-dri` (GL, llvmpipe)"
    )]
    NoAdapter {
        /// The backend that was asked for (after the environment override).
        backend: Backend,
        /// The wgpu backends that were enumerated.
        tried: String,
    },
    /// The adapter refused to create a device.
    #[error("adapter `{adapter}` refused to create a device: {source}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// The wgpu error.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// An environment setting of the renderer with a value it cannot use.
    #[error("{name}={value:?}: expected {expected}")]
    InvalidSetting {
        /// The variable.
        name: &'static str,
        /// Its value.
        value: String,
        /// What it accepts.
        expected: &'static str,
    },
    /// `render` was called with no requests.
    #[error("render: the request list is empty (pass at least one scene and pose)")]
    EmptyRequest,
    /// Intrinsics that cannot be rendered.
    #[error("intrinsics: `{field}` = {value} {reason}")]
    InvalidIntrinsics {
        /// The field of `Intrinsics`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Why it is rejected.
        reason: String,
    },
    /// A camera pose that is not a finite, invertible rigid-ish transform.
    #[error("request {request}: world_from_camera {reason}")]
    InvalidPose {
        /// Index of the request.
        request: usize,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// A scene whose geometry cannot be rendered.
    #[error("request {request}: object {object}: {reason}")]
    InvalidScene {
        /// Index of the request.
        request: usize,
        /// Object id (or `usize::MAX` for the occluder).
        object: usize,
        /// Why it is rejected.
        reason: String,
    },
    /// More objects than the 8-bit instance mask can label.
    #[error("request {request}: {count} objects, but the instance mask holds at most {max}")]
    TooManyObjects {
        /// Index of the request.
        request: usize,
        /// Objects in the scene.
        count: usize,
        /// The most the mask can label.
        max: usize,
    },
    /// The batch needs a bigger readback buffer than the device allows.
    #[error(
        "batch of {views} views at {width}x{height} needs {bytes} bytes of readback, the \
         device allows {max_bytes}; split the batch"
    )]
    BatchTooLarge {
        /// Views in the batch.
        views: usize,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// Bytes needed.
        bytes: u64,
        /// Bytes allowed.
        max_bytes: u64,
    },
    /// The device reported an error (validation, out of memory) during `operation`.
    #[error("graphics device error during {operation}: {message}")]
    Device {
        /// What was being done.
        operation: &'static str,
        /// The device's message.
        message: String,
    },
    /// Waiting for the submission failed.
    #[error("waiting for the GPU failed: {source}")]
    Poll {
        /// The wgpu error.
        #[source]
        source: wgpu::PollError,
    },
    /// Mapping the readback buffer failed.
    #[error("mapping the readback buffer failed: {source}")]
    Readback {
        /// The wgpu error.
        #[source]
        source: wgpu::BufferAsyncError,
    },
}
