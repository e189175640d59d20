//! Dataset directories written by `circumspect dump`: the `Dataset` class, and dump
//! directories as `BatchEnv` sources.
//!
//! Argument conversion and GIL release only: reading is `circumspect-dataset`'s
//! `DatasetReader`, the config and seed check `circumspect-episode`'s `DatasetSource`. Python
//! cannot write dumps (that is `circumspect dump`).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use circumspect_dataset::{DatasetError, DatasetReader};
use circumspect_episode::{DatasetSource, FrameSource};
use circumspect_scene::SceneConfig;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{error, IntoPyErr, Kind};
use crate::py_render::frames_dict;
use crate::py_scene::{PyScene, PySceneConfig};

/// Open a dump directory as a frame source. The config and seed are checked against the
/// manifest when the first scenes are read (`DatasetError` naming the manifest otherwise).
pub fn open_source(
    _py: Python<'_>,
    directory: &Path,
    _config: &SceneConfig,
) -> PyResult<Box<dyn FrameSource>> {
    Ok(Box::new(DatasetSource::open(directory).py()?))
}

/// A dump directory of `circumspect dump`: `Dataset(directory)`. Missing, truncated or
/// foreign files raise `DatasetError` (an `OSError`) naming the file.
#[pyclass(name = "Dataset", module = "circumspect._core", frozen)]
pub struct PyDataset {
    inner: Mutex<DatasetReader>,
    directory: PathBuf,
    config: SceneConfig,
    seed: u64,
    indices: Vec<u64>,
}

impl PyDataset {
    fn with_reader<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut DatasetReader) -> Result<T, DatasetError> + Send,
    ) -> PyResult<T> {
        py.detach(|| match self.inner.lock() {
            Ok(mut reader) => Ok(f(&mut reader)),
            Err(_) => Err(()),
        })
        .map_err(|()| {
            error(
                Kind::Dataset,
                "the dataset reader was poisoned by an earlier panic",
            )
        })?
        .py()
    }
}

#[pymethods]
impl PyDataset {
    #[new]
    fn new(py: Python<'_>, directory: PathBuf) -> PyResult<Self> {
        let dir = directory.clone();
        let reader = py.detach(move || DatasetReader::open(dir)).py()?;
        Ok(Self {
            config: reader.config().clone(),
            seed: reader.seed(),
            indices: reader.scene_indices(),
            inner: Mutex::new(reader),
            directory,
        })
    }

    /// Scene indices of the finished shards, ascending.
    #[getter]
    fn scene_indices(&self) -> Vec<u64> {
        self.indices.clone()
    }

    /// The SceneConfig of the dump.
    #[getter]
    fn config(&self) -> PySceneConfig {
        PySceneConfig {
            inner: self.config.clone(),
        }
    }

    /// The generator seed of the dump.
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    /// The dump directory.
    #[getter]
    fn directory(&self) -> PathBuf {
        self.directory.clone()
    }

    fn __len__(&self) -> usize {
        self.indices.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Dataset({:?}, scenes={}, seed={})",
            self.directory.display().to_string(),
            self.indices.len(),
            self.seed
        )
    }

    /// Scene `index`'s ground truth, read from its shard. Releases the GIL.
    fn scene(
        &self,
        py: Python<'_>,
        #[pyo3(from_py_with = crate::args::index)] index: u64,
    ) -> PyResult<PyScene> {
        let scene = self.with_reader(py, |r| r.scene(index))?;
        Ok(PyScene {
            scene: Arc::new(scene),
            config: self.config.clone(),
        })
    }

    /// Stored frames of `views` (default: every view) of scene `index` as
    /// `{"rgb": uint8 [N,H,W,3], "depth": float32 [N,H,W], "mask": uint8 [N,H,W]}`.
    /// Reads only the chunks holding those views; releases the GIL.
    #[pyo3(signature = (index, views = None))]
    fn views<'py>(
        &self,
        py: Python<'py>,
        #[pyo3(from_py_with = crate::args::index)] index: u64,
        #[pyo3(from_py_with = crate::args::optional_views)] views: Option<Vec<usize>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let views = views.unwrap_or_else(|| (0..self.config.total_views()).collect());
        if let Some(&bad) = views.iter().find(|&&v| v >= self.config.total_views()) {
            return Err(error(
                Kind::Input,
                format!(
                    "view {bad} is outside the rig of {} views",
                    self.config.total_views()
                ),
            ));
        }
        let frames = self.with_reader(py, |r| r.frames(index, &views))?;
        frames_dict(py, frames)
    }
}
