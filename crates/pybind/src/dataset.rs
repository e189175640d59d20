//! Dataset directories as episode sources (filled in by the dataset work).

use circumspect_episode::FrameSource;
use circumspect_scene::SceneConfig;
use pyo3::prelude::*;

use crate::errors::{error, Kind};

/// Open a dump directory as a frame source.
pub fn open_source(
    _py: Python<'_>,
    directory: &std::path::Path,
    _config: &SceneConfig,
) -> PyResult<Box<dyn FrameSource>> {
    Err(error(
        Kind::Dataset,
        format!(
            "source `{}`: dataset sources are not available in this build; use source=\"live\"",
            directory.display()
        ),
    ))
}
