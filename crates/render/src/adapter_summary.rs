//! `AdapterSummary`: which adapter the renderer runs on, in words a user can report.

use serde::Serialize;

/// The adapter a [`crate::Renderer`] uses.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AdapterSummary {
    /// Adapter name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Graphics API: `vulkan` or `gl`.
    pub backend: String,
    /// `cpu` (software), `integrated_gpu`, `discrete_gpu`, `virtual_gpu` or `other`.
    pub device_type: String,
    /// Driver name, e.g. `llvmpipe`.
    pub driver: String,
    /// Driver version string.
    pub driver_info: String,
    /// Whether this is a software (CPU) adapter.
    pub software: bool,
    /// The most views of one scene drawn in one render pass: above 1 where the device has
    /// multiview (each view on its own array layer), 1 otherwise.
    pub views_per_pass: u32,
}

impl AdapterSummary {
    pub(crate) fn from_info(info: &wgpu::AdapterInfo, views_per_pass: u32) -> Self {
        let device_type = match info.device_type {
            wgpu::DeviceType::Cpu => "cpu",
            wgpu::DeviceType::IntegratedGpu => "integrated_gpu",
            wgpu::DeviceType::DiscreteGpu => "discrete_gpu",
            wgpu::DeviceType::VirtualGpu => "virtual_gpu",
            wgpu::DeviceType::Other => "other",
        };
        Self {
            name: info.name.clone(),
            backend: info.backend.to_str().to_owned(),
            device_type: device_type.to_owned(),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            software: is_software(info),
            views_per_pass,
        }
    }
}

/// Software rasterisers: reported as CPU, or recognisable by name (wgpu's GL backend
/// reports llvmpipe as `Cpu`, but be robust to drivers that report `Other`).
pub(crate) fn is_software(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_ascii_lowercase();
    info.device_type == wgpu::DeviceType::Cpu
        || name.contains("llvmpipe")
        || name.contains("lavapipe")
        || name.contains("softpipe")
        || name.contains("swiftshader")
}
