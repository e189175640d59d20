//! `Renderer`: RGB-D + instance-mask views of a scene, as numpy arrays.

use std::str::FromStr;
use std::sync::Mutex;

use circumspect_render::{Backend, Frames, RenderRequest, Renderer};

use crate::fork_safe::ForkSafe;
use circumspect_episode::add_depth_noise_on_this_thread;
use circumspect_scene::{CameraRig, Mat4, Scene};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{as_array, shape_of, slice_of, to_numpy};
use crate::errors::{error, IntoPyErr, Kind};
use crate::json::to_py;
use crate::py_scene::PyScene;

/// Parse an optional backend name (`None` = auto, honouring `CIRCUMSPECT_BACKEND`).
pub fn backend_of(name: Option<&str>) -> PyResult<Backend> {
    match name {
        None => Ok(Backend::Auto),
        Some(name) => Backend::from_str(name).py(),
    }
}

/// `{"rgb": uint8 [N,H,W,3], "depth": float32 [N,H,W], "mask": uint8 [N,H,W]}` without copies.
pub fn frames_dict(py: Python<'_>, frames: Frames) -> PyResult<Bound<'_, PyDict>> {
    let (n, h, w) = (frames.count, frames.height as usize, frames.width as usize);
    let dict = PyDict::new(py);
    dict.set_item("rgb", to_numpy(py, frames.rgb, &[n, h, w, 3])?)?;
    dict.set_item("depth", to_numpy(py, frames.depth_m, &[n, h, w])?)?;
    dict.set_item("mask", to_numpy(py, frames.mask, &[n, h, w])?)?;
    Ok(dict)
}

/// A headless renderer: `Renderer(backend=None)` with backend "vulkan", "gl" or None (auto:
/// hardware if any, else lavapipe, else llvmpipe). No adapter raises `AdapterError` saying
/// what to install.
#[pyclass(name = "Renderer", module = "circumspect._core", frozen)]
pub struct PyRenderer {
    inner: Mutex<ForkSafe<Renderer>>,
    info: serde_json::Value,
}

#[pymethods]
impl PyRenderer {
    #[new]
    #[pyo3(signature = (backend = None))]
    fn new(py: Python<'_>, backend: Option<&str>) -> PyResult<Self> {
        let backend = backend_of(backend)?;
        let renderer = py.detach(|| Renderer::new(backend)).py()?;
        let info = serde_json::to_value(renderer.adapter_info())
            .map_err(|e| error(Kind::Render, e.to_string()))?;
        Ok(Self {
            inner: Mutex::new(ForkSafe::new(renderer)),
            info,
        })
    }

    /// The adapter in use: name, backend, device_type, driver, driver_info, software.
    #[getter]
    fn adapter_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.info)
    }

    /// Render `scene` from rig views `views` (default: all) or from arbitrary camera
    /// `poses` (`[N, 4, 4]` world_from_camera, OpenCV camera frame), all in one
    /// submission. Returns `{"rgb": uint8 [N,H,W,3], "depth": float32 [N,H,W] metres
    /// (camera z, 0 = no hit), "mask": uint8 [N,H,W] (0 sky, id+1 objects, 254 occluder,
    /// 255 ground)}`; the arrays are handed over without copies. The depth is exact unless
    /// `depth_noise=True`, which adds the config's `depth_noise` sensor exactly as
    /// `BatchEnv` and `dump` do (seeded per scene and rig view, so only with `views`), on
    /// the calling thread (safe in a forked `DataLoader` worker). Releases the GIL.
    #[pyo3(signature = (scene, views = None, poses = None, depth_noise = false))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        scene: &PyScene,
        views: Option<Vec<i64>>,
        poses: Option<&Bound<'py, PyAny>>,
        depth_noise: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rig = CameraRig::from_config(&scene.config);
        let noisy = depth_noise && rig.depth_noise.is_some();
        if noisy && poses.is_some() {
            return Err(error(
                Kind::Input,
                "`depth_noise=True` needs `views`: the sensor noise is seeded per rig view, and a free pose has none",
            ));
        }
        let mut view_indices: Vec<usize> = Vec::new();
        let world_from_camera: Vec<Mat4> = match (views, poses) {
            (Some(_), Some(_)) => {
                return Err(error(
                    Kind::Input,
                    "pass either `views` or `poses`, not both",
                ))
            }
            (None, Some(poses)) => {
                let array = as_array::<f32>(poses, "poses", "fiu", "float32")?;
                let shape = shape_of(&array);
                let n = match shape.as_slice() {
                    [n, 4, 4] => *n,
                    [4, 4] => 1,
                    other => {
                        return Err(error(
                            Kind::Input,
                            format!("`poses` must be [N, 4, 4] world_from_camera matrices, got shape {other:?}"),
                        ))
                    }
                };
                let data = slice_of(&array, "poses")?;
                (0..n)
                    .map(|i| Mat4::from_cols_slice(&data[16 * i..16 * i + 16]).transpose())
                    .collect()
            }
            (views, None) => {
                let views: Vec<i64> =
                    views.unwrap_or_else(|| (0..rig.views.len() as i64).collect());
                view_indices = views
                    .iter()
                    .map(|&v| {
                        usize::try_from(v)
                            .ok()
                            .filter(|&v| v < rig.views.len())
                            .ok_or_else(|| {
                                error(
                                    Kind::Input,
                                    format!(
                                        "`views`: view {v} is outside the rig of {} views",
                                        rig.views.len()
                                    ),
                                )
                            })
                    })
                    .collect::<PyResult<_>>()?;
                view_indices
                    .iter()
                    .map(|&v| rig.views[v].world_from_camera)
                    .collect()
            }
        };
        if world_from_camera.is_empty() {
            return Err(error(
                Kind::Input,
                "`views`/`poses` is empty: nothing to render",
            ));
        }
        let requests: Vec<RenderRequest<'_>> = world_from_camera
            .iter()
            .map(|&m| RenderRequest {
                scene: scene.scene.as_ref(),
                world_from_camera: m,
            })
            .collect();
        let mut frames = py
            .detach(|| {
                self.inner
                    .lock()
                    .ok()
                    .map(|mut r| r.render(&rig.intrinsics, &requests))
            })
            .ok_or_else(|| {
                error(
                    Kind::Render,
                    "the renderer was poisoned by an earlier failure",
                )
            })?
            .py()?;
        if noisy {
            let pairs: Vec<(&Scene, usize)> = view_indices
                .iter()
                .map(|&v| (scene.scene.as_ref(), v))
                .collect();
            py.detach(|| add_depth_noise_on_this_thread(&rig, &pairs, &mut frames))
                .py()?;
        }
        frames_dict(py, frames)
    }

    fn __repr__(&self) -> String {
        format!(
            "Renderer(adapter={}, backend={})",
            self.info["name"], self.info["backend"]
        )
    }
}
