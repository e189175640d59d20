//! `Gpu`: adapter choice and device creation, kept apart from any drawing.
//!
//! Which backends are probed matters beyond speed. Mesa's EGL loads its GL driver
//! (`swrast_dri.so`, or any Mesa hardware driver) with `RTLD_GLOBAL`, and that driver links
//! Mesa's `libLLVM`, so from then on Mesa's LLVM symbols sit in the process's global symbol
//! scope. A library loaded afterwards that carries its own LLVM build and exports it
//! without binding it to itself (triton's `libtriton.so`, which `torch._dynamo` and so every
//! `torch.optim` optimizer imports) then resolves part of its LLVM against Mesa's and crashes.
//! The Vulkan loader opens its drivers `RTLD_LOCAL`, so lavapipe does not do this. Hence
//! [`Backend::Auto`] probes GL only where a hardware GL adapter could exist or nothing
//! else works, and [`set_before_gl_init`] lets the embedding process (the Python bindings)
//! load such libraries first, right before a GL driver is initialised.

use std::path::Path;
use std::sync::OnceLock;

use crate::adapter_summary::{is_software, AdapterSummary};
use crate::backend::Backend;
use crate::error::RenderError;

/// Set to `0` to draw one view per render pass even where the device has multiview.
pub const MULTIVIEW_ENV: &str = "CIRCUMSPECT_MULTIVIEW";
/// The most views of one scene drawn in one (multiview) render pass.
pub const MAX_VIEWS_PER_PASS: u32 = 8;

/// A wgpu device and queue on the chosen adapter, with a summary of that adapter.
#[derive(Debug)]
pub struct Gpu {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter, in words.
    pub summary: AdapterSummary,
}

/// Preference of an adapter for `Auto`: hardware before software, discrete before
/// integrated; lower is better.
fn hardware_rank(info: &wgpu::AdapterInfo) -> u8 {
    if is_software(info) {
        return 9;
    }
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 9,
    }
}

static BEFORE_GL_INIT: OnceLock<fn()> = OnceLock::new();

/// Register `hook` to run right before this process initialises a GL (EGL) driver, each
/// time the GL backend is probed. Returns `false` (and keeps the first) when a hook is
/// already set. The Python bindings use it to load LLVM-bundling libraries before Mesa's
/// GL driver puts its LLVM into the global symbol scope (module doc).
pub fn set_before_gl_init(hook: fn()) -> bool {
    BEFORE_GL_INIT.set(hook).is_ok()
}

/// Whether this machine has a device node through which a hardware GL driver could reach
/// a GPU (`/dev/dri/renderD*` or `card*`, NVIDIA's `/dev/nvidiactl`, WSL's `/dev/dxg`).
/// Without one, every GL adapter is llvmpipe. Outside Linux: assume there is.
fn gpu_device_nodes_present() -> bool {
    if !cfg!(target_os = "linux") {
        return true;
    }
    let dri = std::fs::read_dir("/dev/dri").is_ok_and(|entries| {
        entries.flatten().any(|entry| {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            name.starts_with("renderD") || name.starts_with("card")
        })
    });
    dri || Path::new("/dev/nvidiactl").exists() || Path::new("/dev/dxg").exists()
}

fn adapters_of(backends: wgpu::Backends) -> Vec<wgpu::Adapter> {
    if backends.contains(wgpu::Backends::GL) {
        if let Some(hook) = BEFORE_GL_INIT.get() {
            hook();
        }
    }
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends,
        flags: wgpu::InstanceFlags::empty().with_env(),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    adapters.sort_by_key(|a| hardware_rank(&a.get_info()));
    adapters
}

/// The adapter `backend` asks for, or `NoAdapter`.
fn choose_adapter(backend: Backend) -> Result<wgpu::Adapter, RenderError> {
    let no_adapter = |tried: &str| RenderError::NoAdapter {
        backend,
        tried: tried.to_owned(),
    };
    match backend {
        Backend::Vulkan => adapters_of(wgpu::Backends::VULKAN)
            .into_iter()
            .next()
            .ok_or_else(|| no_adapter("vulkan")),
        Backend::Gl => adapters_of(wgpu::Backends::GL)
            .into_iter()
            .next()
            .ok_or_else(|| no_adapter("gl")),
        Backend::Auto => {
            let mut vulkan = adapters_of(wgpu::Backends::VULKAN).into_iter();
            let best_vulkan = vulkan.next();
            if let Some(adapter) = &best_vulkan {
                if !is_software(&adapter.get_info()) {
                    return best_vulkan.ok_or_else(|| no_adapter("vulkan"));
                }
            }
            // No hardware Vulkan: a hardware GL adapter still beats software Vulkan. Without
            // a GPU device node there is none to find, and probing GL would load Mesa's GL
            // driver for nothing (module doc), so then GL is probed only when Vulkan has
            // no adapter at all.
            let best_gl = if best_vulkan.is_none() || gpu_device_nodes_present() {
                adapters_of(wgpu::Backends::GL).into_iter().next()
            } else {
                None
            };
            match (best_vulkan, best_gl) {
                (_, Some(gl)) if !is_software(&gl.get_info()) => Ok(gl),
                (Some(vk), _) => Ok(vk),
                (None, Some(gl)) => Ok(gl),
                (None, None) => Err(no_adapter("vulkan, gl")),
            }
        }
    }
}

impl Gpu {
    /// Pick an adapter for `backend` (`Auto` after the `CIRCUMSPECT_BACKEND` override) and
    /// create a device on it with the adapter's own limits.
    ///
    /// # Errors
    /// `UnknownBackend` for a bad `CIRCUMSPECT_BACKEND`, `NoAdapter` when nothing fits (the
    /// message says what to install), `RequestDevice` when the adapter refuses.
    pub fn new(backend: Backend) -> Result<Self, RenderError> {
        let backend = backend.resolve_env()?;
        let adapter = choose_adapter(backend)?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let views_per_pass = if adapter.features().contains(wgpu::Features::MULTIVIEW)
            && std::env::var(MULTIVIEW_ENV).map_or(true, |v| v != "0")
        {
            limits.max_multiview_view_count.clamp(1, MAX_VIEWS_PER_PASS)
        } else {
            1
        };
        let required_features = if views_per_pass > 1 {
            wgpu::Features::MULTIVIEW
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("circumspect-render"),
            required_features,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|source| RenderError::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        Ok(Self {
            device,
            queue,
            summary: AdapterSummary::from_info(&info, views_per_pass),
        })
    }
}
