//! `SceneConfig`, `Scene` and `generate_scene`.

use std::sync::Arc;

use circumspect_scene::{
    generate_scene as rust_generate_scene, generate_scenes, CameraRig, Scene, SceneConfig,
    ViewLabels, ViewPose,
};
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::to_numpy;
use crate::errors::{error, IntoPyErr, Kind};
use crate::json::{from_py, to_py};
use crate::process_pool::in_process_pool;

/// Configuration of the scene generator and camera rig: `SceneConfig(**fields)`.
///
/// Fields (all optional): setup ("plain" | "occluder"), min_objects, max_objects,
/// stack_prob, area_radius_m, size_jitter, object_size_m, occluder_size_m, shapes, colours,
/// n_views, ring_radius_m, ring_height_m, elevations_deg, fov_y_deg, resolution (int or
/// (width, height)), depth_noise (None: exact depth, the default; True or a dict of
/// sigma_a_m, sigma_b_per_m, edge_jump_m, edge_dropout_prob, quantisation_m, missing keys
/// taking the default sensor's values: the sensor noise `BatchEnv` and `circumspect dump`
/// add to the depth). Invalid values raise `ConfigError` naming the field.
#[pyclass(name = "SceneConfig", module = "circumspect._core", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PySceneConfig {
    pub inner: SceneConfig,
}

fn config_from_fields(
    base: &SceneConfig,
    fields: Option<&Bound<'_, PyDict>>,
) -> PyResult<SceneConfig> {
    let Ok(serde_json::Value::Object(mut map)) = serde_json::to_value(base) else {
        return Err(error(Kind::Config, "cannot serialise the base config"));
    };
    if let Some(fields) = fields {
        for (key, value) in fields.iter() {
            let key: String = key.extract()?;
            let mut v = from_py(&value, &key, Kind::Config)?;
            if key == "resolution" {
                if let Some(n) = v.as_u64() {
                    v = serde_json::json!([n, n]);
                }
            }
            if key == "depth_noise" {
                match v {
                    serde_json::Value::Bool(true) => v = serde_json::json!({}),
                    serde_json::Value::Bool(false) => v = serde_json::Value::Null,
                    _ => {}
                }
            }
            if !circumspect_scene::FIELD_NAMES.contains(&key.as_str()) {
                return Err(error(
                    Kind::Config,
                    format!(
                        "invalid config field `{key}`: unknown field; known fields: {}",
                        circumspect_scene::FIELD_NAMES.join(", ")
                    ),
                ));
            }
            map.insert(key, v);
        }
    }
    SceneConfig::from_json_value(serde_json::Value::Object(map)).py()
}

#[pymethods]
impl PySceneConfig {
    #[new]
    #[pyo3(signature = (**fields))]
    fn new(fields: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Ok(Self {
            inner: config_from_fields(&SceneConfig::default(), fields)?,
        })
    }

    /// A copy with some fields changed.
    #[pyo3(signature = (**fields))]
    fn replace(&self, fields: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Ok(Self {
            inner: config_from_fields(&self.inner, fields)?,
        })
    }

    /// The config as a JSON object string.
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.inner).map_err(|e| error(Kind::Config, e.to_string()))
    }

    /// Parse a JSON object string (missing fields take defaults).
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Self> {
        Ok(Self {
            inner: SceneConfig::from_json(text).py()?,
        })
    }

    /// The fields as a dict.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.inner)
    }

    /// Pickle (and `copy.deepcopy`) support: rebuilt from its JSON.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let from_json = slf.get_type().getattr("from_json")?;
        Ok((from_json, (slf.get().to_json()?,)))
    }

    fn __repr__(&self) -> String {
        let text = serde_json::to_string(&self.inner).unwrap_or_default();
        format!("SceneConfig({text})")
    }

    #[getter]
    fn setup(&self) -> &'static str {
        self.inner.setup.name()
    }
    #[getter]
    fn min_objects(&self) -> usize {
        self.inner.min_objects
    }
    #[getter]
    fn max_objects(&self) -> usize {
        self.inner.max_objects
    }
    #[getter]
    fn stack_prob(&self) -> f32 {
        self.inner.stack_prob
    }
    #[getter]
    fn area_radius_m(&self) -> f32 {
        self.inner.area_radius_m
    }
    #[getter]
    fn size_jitter(&self) -> f32 {
        self.inner.size_jitter
    }
    #[getter]
    fn object_size_m(&self) -> f32 {
        self.inner.object_size_m
    }
    #[getter]
    fn occluder_size_m(&self) -> (f32, f32, f32) {
        let [x, y, z] = self.inner.occluder_size_m;
        (x, y, z)
    }
    #[getter]
    fn shapes(&self) -> Vec<&'static str> {
        self.inner.shapes.iter().map(|s| s.name()).collect()
    }
    #[getter]
    fn colours(&self) -> Vec<&'static str> {
        self.inner.colours.iter().map(|c| c.name()).collect()
    }
    #[getter]
    fn n_views(&self) -> usize {
        self.inner.n_views
    }
    #[getter]
    fn ring_radius_m(&self) -> f32 {
        self.inner.ring_radius_m
    }
    #[getter]
    fn ring_height_m(&self) -> f32 {
        self.inner.ring_height_m
    }
    #[getter]
    fn elevations_deg(&self) -> Vec<f32> {
        self.inner.elevations_deg.clone()
    }
    #[getter]
    fn fov_y_deg(&self) -> f32 {
        self.inner.fov_y_deg
    }
    #[getter]
    fn resolution(&self) -> (u32, u32) {
        (self.inner.resolution[0], self.inner.resolution[1])
    }
    /// The depth-sensor noise as a dict of its five parameters, or None (exact depth).
    #[getter]
    fn depth_noise<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.inner.depth_noise)
    }
    /// Views over all rings: `n_views × max(1, len(elevations_deg))`.
    #[getter]
    fn total_views(&self) -> usize {
        self.inner.total_views()
    }
    /// Every view's `world_from_camera` pose (OpenCV camera frame), float32 `[V, 4, 4]`
    /// row-major, V = `total_views`; the same as `Scene.camera_poses()` of its scenes.
    fn camera_poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let rig = CameraRig::from_config(&self.inner);
        let rows: Vec<[[f32; 4]; 4]> = rig
            .views
            .iter()
            .map(ViewPose::world_from_camera_rows)
            .collect();
        poses_array(py, &rows)
    }
    /// Every view's camera-base frame (origin at the camera's ground projection, +y the
    /// horizontal viewing direction, +z up) as `world_from_camera_base`, float32 `[V, 4, 4]`
    /// row-major: the frame that position answers are given in.
    fn camera_base_poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let rig = CameraRig::from_config(&self.inner);
        let rows: Vec<[[f32; 4]; 4]> = rig
            .views
            .iter()
            .map(ViewPose::world_from_camera_base_rows)
            .collect();
        poses_array(py, &rows)
    }
    /// The intrinsics matrix K shared by every view, float32 `[3, 3]`.
    fn intrinsics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let rig = CameraRig::from_config(&self.inner);
        to_numpy(
            py,
            rig.intrinsics.k_rows().into_iter().flatten().collect(),
            &[3, 3],
        )
    }
}

fn poses_array<'py>(
    py: Python<'py>,
    rows: &[[[f32; 4]; 4]],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let data: Vec<f32> = rows
        .iter()
        .flat_map(|m| m.iter().flatten().copied())
        .collect();
    to_numpy(py, data, &[rows.len(), 4, 4])
}

/// A settled scene: objects, stacking relation, occluder, and the camera rig of its config.
#[pyclass(name = "Scene", module = "circumspect._core", frozen)]
pub struct PyScene {
    pub scene: Arc<Scene>,
    pub config: SceneConfig,
}

#[pymethods]
impl PyScene {
    /// Generator seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.scene.seed
    }
    /// Scene index.
    #[getter]
    fn index(&self) -> u64 {
        self.scene.index
    }
    /// "plain" or "occluder".
    #[getter]
    fn setup(&self) -> &'static str {
        self.scene.setup.name()
    }
    /// Number of objects.
    #[getter]
    fn count(&self) -> usize {
        self.scene.objects.len()
    }
    /// Objects as dicts: id, shape, colour, size, position_world, rotation ([x, y, z, w]).
    #[getter]
    fn objects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.scene.objects)
    }
    /// `(top, base)` id pairs: top rests on base.
    #[getter]
    fn rests_on(&self) -> Vec<(usize, usize)> {
        self.scene.rests_on.clone()
    }
    /// The occluder as a dict (position_world, half_extents_m), or None.
    #[getter]
    fn occluder<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.scene.occluder)
    }
    /// The scene's config.
    #[getter]
    fn config(&self) -> PySceneConfig {
        PySceneConfig {
            inner: self.config.clone(),
        }
    }
    /// `world_from_camera` of every rig view, float32 `[V, 4, 4]`.
    fn camera_poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let rig = CameraRig::from_config(&self.config);
        let data: Vec<f32> = rig
            .views
            .iter()
            .flat_map(|v| v.world_from_camera_rows().into_iter().flatten())
            .collect();
        to_numpy(py, data, &[rig.views.len(), 4, 4])
    }
    /// The intrinsics matrix K, float32 `[3, 3]`.
    fn intrinsics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let rig = CameraRig::from_config(&self.config);
        to_numpy(
            py,
            rig.intrinsics.k_rows().into_iter().flatten().collect(),
            &[3, 3],
        )
    }
    /// Per-object labels of one view: list of dicts (id, shape, colour,
    /// position_camera_base, uv, in_frame).
    fn view_labels<'py>(&self, py: Python<'py>, view: usize) -> PyResult<Bound<'py, PyAny>> {
        let rig = CameraRig::from_config(&self.config);
        let labels = ViewLabels::compute(&self.scene, &rig, view).py()?;
        to_py(py, &labels.objects)
    }
    /// The ground truth and config as one JSON document.
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string(&serde_json::json!({ "config": self.config, "scene": &*self.scene }))
            .map_err(|e| error(Kind::Input, e.to_string()))
    }
    fn __repr__(&self) -> String {
        format!(
            "Scene(setup={:?}, seed={}, index={}, objects={})",
            self.scene.setup.name(),
            self.scene.seed,
            self.scene.index,
            self.scene.objects.len()
        )
    }
}

/// Generate scene `index` of generator `seed`: a pure function of (config, seed, index).
/// Releases the GIL while settling.
#[pyfunction]
#[pyo3(signature = (config, seed = 0, index = 0))]
pub fn generate_scene(
    py: Python<'_>,
    config: &PySceneConfig,
    #[pyo3(from_py_with = crate::args::seed)] seed: u64,
    #[pyo3(from_py_with = crate::args::index)] index: u64,
) -> PyResult<PyScene> {
    let inner = config.inner.clone();
    let scene = py
        .detach(|| rust_generate_scene(&inner, seed, index))
        .py()?;
    Ok(PyScene {
        scene: Arc::new(scene),
        config: inner,
    })
}

/// Generate many scenes in parallel (over scenes); element k is scene `indices[k]`.
/// Releases the GIL.
#[pyfunction]
#[pyo3(signature = (config, seed, indices))]
pub fn generate_scenes_batch<'py>(
    py: Python<'py>,
    config: &PySceneConfig,
    #[pyo3(from_py_with = crate::args::seed)] seed: u64,
    #[pyo3(from_py_with = crate::args::indices)] indices: Vec<u64>,
) -> PyResult<Bound<'py, PyList>> {
    let inner = config.inner.clone();
    let scenes = py
        .detach(|| in_process_pool(|| generate_scenes(&inner, seed, &indices)))?
        .py()?;
    let items = scenes
        .into_iter()
        .map(|s| {
            s.py().map(|scene| PyScene {
                scene: Arc::new(scene),
                config: inner.clone(),
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}
