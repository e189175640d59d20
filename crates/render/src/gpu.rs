//! `Gpu`: adapter choice and device creation, kept apart from any drawing.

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

fn adapters_of(backends: wgpu::Backends) -> Vec<wgpu::Adapter> {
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
            // No hardware Vulkan: a hardware GL adapter still beats software Vulkan.
            let best_gl = adapters_of(wgpu::Backends::GL).into_iter().next();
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
