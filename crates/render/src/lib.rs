//! Headless RGB-D and instance-mask rendering of circumspect scenes with wgpu.
