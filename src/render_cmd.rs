//! `circumspect render` and `circumspect info`.

use anyhow::{bail, Result};
use circumspect_scene::{Scene, SceneConfig};

/// Visible pixel counts `[view][object id]` of every rig view of `scene`.
pub fn visible_pixels_per_view(_config: &SceneConfig, _scene: &Scene) -> Result<Vec<Vec<u32>>> {
    bail!("rendering is not built yet")
}
