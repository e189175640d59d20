//! Errors of scene generation.

/// What went wrong while validating a config or generating a scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A config field has a value that cannot work; names the field.
    #[error("invalid config field `{field}`: {reason}")]
    InvalidConfig {
        /// The `SceneConfig` field at fault.
        field: &'static str,
        /// Why the value is rejected.
        reason: String,
    },
    /// No valid settled scene was found within the attempt budget.
    #[error("scene {index} (seed {seed}): no valid settled arrangement after {attempts} attempts; relax the config (fewer objects, larger area_radius_m)")]
    Unsatisfiable {
        /// Generator seed.
        seed: u64,
        /// Scene index.
        index: u64,
        /// Attempts made.
        attempts: u32,
    },
    /// A depth image whose length does not match its stated size (`DepthNoise::apply`).
    #[error("depth noise: a depth image of {len} pixels is not {width}x{height}")]
    DepthShape {
        /// Pixels in the image.
        len: usize,
        /// Stated width.
        width: usize,
        /// Stated height.
        height: usize,
    },
    /// A view index outside the camera rig.
    #[error("view index {view} out of range: the rig has {n_views} views")]
    ViewOutOfRange {
        /// The requested view.
        view: usize,
        /// Views in the rig.
        n_views: usize,
    },
}
