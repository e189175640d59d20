//! `BatchEnv`: batched episodes with numpy observations and labels.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use circumspect_episode::{
    BatchEnv, EnvConfig, FrameSource, LiveSource, Move, Split, StepLabels, StepOutput,
    DEFAULT_VIEW_CACHE,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::arrays::{as_array_or, shape_of, slice_of, to_numpy};
use crate::errors::{error, IntoPyErr, Kind};
use crate::py_render::{backend_of, frames_dict};
use crate::py_scene::{PyScene, PySceneConfig};

use crate::fork_safe::ForkSafe;
use crate::process_pool::in_process_pool;

type DynEnv = BatchEnv<Box<dyn FrameSource>>;

/// `num_envs` active-vision episodes stepped together.
///
/// `BatchEnv(num_envs, config=SceneConfig(), steps=14, actions=(-5, -2, -1, 0, 1, 2, 5),
/// seed=0, split="train", source="live", backend=None, view_cache=8)`. Actions are ring
/// moves (ints) or, with several elevation rings, `(d_azimuth, d_ring)` pairs. `source` is
/// "live" (render on demand) or a dataset directory written by `circumspect dump`.
/// `view_cache` views per env are kept for revisits within an episode, so a view seen again
/// is copied, not rendered again (byte-identical; 0 turns the cache off). `split` is
/// "train", "val" or "test": disjoint scene index ranges, so validation and test scenes are
/// never trained on.
///
/// `reset(seed=None)`, `step(actions)` and `peek(actions)` return `(obs, labels)`: `obs` =
/// `{"rgb": uint8 [B,H,W,3], "depth": float32 [B,H,W], "mask": uint8 [B,H,W]}`, `labels` =
/// dict of numpy arrays (see `circumspect.LABEL_KEYS`) plus `frame` (int) and `done` (bool).
/// With `config.depth_noise`, the depth carries that sensor noise, seeded per (seed, scene,
/// view): the same bytes live and from a dump of the same config.
/// Each call renders all envs' views in one batch and releases the GIL meanwhile.
#[pyclass(name = "BatchEnv", module = "circumspect._core", frozen)]
pub struct PyBatchEnv {
    inner: Mutex<ForkSafe<DynEnv>>,
    config: circumspect_scene::SceneConfig,
    env_config: EnvConfig,
    source_info: String,
    /// Seconds (f64 bits) the last call spent in the Rust core, for overhead measurements.
    core_seconds: AtomicU64,
}

/// The error of a call on an env whose lock an earlier failure poisoned.
fn poisoned() -> PyErr {
    error(
        Kind::EpisodeState,
        "the env was poisoned by an earlier failure",
    )
}

fn parse_moves(actions: &Bound<'_, PyAny>) -> PyResult<Vec<Move>> {
    let items: Vec<Bound<'_, PyAny>> = actions
        .try_iter()
        .map_err(|_| {
            error(
                Kind::Input,
                "`actions` must be a sequence of ints or (d_azimuth, d_ring) pairs",
            )
        })?
        .collect::<PyResult<_>>()?;
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            if let Ok(d) = item.extract::<i64>() {
                return Ok(Move {
                    d_azimuth: d,
                    d_ring: 0,
                });
            }
            item.extract::<(i64, i64)>()
                .map(|(d_azimuth, d_ring)| Move { d_azimuth, d_ring })
                .map_err(|_| {
                    error(
                        Kind::Input,
                        format!(
                            "`actions[{i}]` must be an int or a (d_azimuth, d_ring) pair of ints"
                        ),
                    )
                })
        })
        .collect()
}

fn labels_dict(
    py: Python<'_>,
    labels: StepLabels,
    frame: usize,
    done: bool,
) -> PyResult<Bound<'_, PyDict>> {
    let b = labels.num_envs;
    let m = labels.max_objects;
    let d = PyDict::new(py);
    d.set_item("view", to_numpy(py, labels.view, &[b])?)?;
    d.set_item("count", to_numpy(py, labels.count, &[b])?)?;
    d.set_item("object_shape", to_numpy(py, labels.object_shape, &[b, m])?)?;
    d.set_item(
        "object_colour",
        to_numpy(py, labels.object_colour, &[b, m])?,
    )?;
    d.set_item(
        "object_position",
        to_numpy(py, labels.object_position, &[b, m, 3])?,
    )?;
    d.set_item("object_uv", to_numpy(py, labels.object_uv, &[b, m, 2])?)?;
    d.set_item(
        "object_in_frame",
        to_numpy(py, labels.object_in_frame, &[b, m])?,
    )?;
    d.set_item(
        "object_visible_pixels",
        to_numpy(py, labels.object_visible_pixels, &[b, m])?,
    )?;
    d.set_item("exists_query", to_numpy(py, labels.exists_query, &[b, 2])?)?;
    d.set_item("exists_answer", to_numpy(py, labels.exists_answer, &[b])?)?;
    d.set_item("locate_query", to_numpy(py, labels.locate_query, &[b, 2])?)?;
    d.set_item(
        "locate_answer",
        to_numpy(py, labels.locate_answer, &[b, 3])?,
    )?;
    d.set_item("on_top_query", to_numpy(py, labels.on_top_query, &[b, 2])?)?;
    d.set_item(
        "on_top_answer",
        to_numpy(py, labels.on_top_answer, &[b, 2])?,
    )?;
    d.set_item(
        "below_shape_query",
        to_numpy(py, labels.below_shape_query, &[b, 2])?,
    )?;
    d.set_item(
        "below_shape_answer",
        to_numpy(py, labels.below_shape_answer, &[b])?,
    )?;
    d.set_item("screen_query", to_numpy(py, labels.screen_query, &[b, 2])?)?;
    d.set_item("screen_uv", to_numpy(py, labels.screen_uv, &[b, 2])?)?;
    d.set_item("screen_visible", to_numpy(py, labels.screen_visible, &[b])?)?;
    d.set_item("frame", frame)?;
    d.set_item("done", done)?;
    Ok(d)
}

fn output(py: Python<'_>, out: StepOutput) -> PyResult<Bound<'_, PyTuple>> {
    let obs = frames_dict(py, out.frames)?;
    let labels = labels_dict(py, out.labels, out.frame, out.done)?;
    PyTuple::new(py, [obs.into_any(), labels.into_any()])
}

impl PyBatchEnv {
    fn actions_of(&self, actions: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
        let array = as_array_or::<i64>(actions, "actions", "iu", "int64", Kind::Action)?;
        let shape = shape_of(&array);
        if shape.as_slice() != [self.env_config.num_envs] {
            return Err(error(
                Kind::Action,
                format!(
                    "`actions` must have shape [{}] (one action index per env), got {shape:?}",
                    self.env_config.num_envs
                ),
            ));
        }
        let n = self.env_config.actions.len();
        slice_of(&array, "actions")?
            .iter()
            .enumerate()
            .map(|(env, &a)| {
                usize::try_from(a).ok().filter(|&a| a < n).ok_or_else(|| {
                    error(
                        Kind::Action,
                        format!(
                            "action {a} of env {env} is out of range: valid actions are 0..{n}"
                        ),
                    )
                })
            })
            .collect()
    }

    fn with_env<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut DynEnv) -> T + Send,
    ) -> PyResult<T> {
        let result = py.detach(|| {
            in_process_pool(|| {
                let start = Instant::now();
                let out = self.inner.lock().ok().map(|mut env| f(&mut env));
                self.core_seconds
                    .store(start.elapsed().as_secs_f64().to_bits(), Ordering::Relaxed);
                out
            })
        })?;
        result.ok_or_else(poisoned)
    }
}

#[pymethods]
impl PyBatchEnv {
    #[new]
    #[pyo3(signature = (num_envs, config = None, steps = 14, actions = None, seed = 0, split = "train", source = std::path::PathBuf::from("live"), backend = None, view_cache = DEFAULT_VIEW_CACHE),
        text_signature = "(num_envs, config=None, steps=14, actions=None, seed=0, split='train', source='live', backend=None, view_cache=8)")]
    #[allow(clippy::too_many_arguments)] // mirrors the documented Python signature
    fn new(
        py: Python<'_>,
        #[pyo3(from_py_with = crate::args::num_envs)] num_envs: usize,
        config: Option<&Bound<'_, PySceneConfig>>,
        #[pyo3(from_py_with = crate::args::steps)] steps: usize,
        actions: Option<&Bound<'_, PyAny>>,
        #[pyo3(from_py_with = crate::args::seed)] seed: u64,
        split: &str,
        source: std::path::PathBuf,
        backend: Option<&str>,
        #[pyo3(from_py_with = crate::args::view_cache)] view_cache: usize,
    ) -> PyResult<Self> {
        let config = config.map(|c| c.get().inner.clone()).unwrap_or_default();
        let mut env_config = EnvConfig {
            num_envs,
            steps,
            seed,
            split: Split::from_name(split).py()?,
            view_cache,
            ..EnvConfig::default()
        };
        if let Some(actions) = actions {
            env_config.actions = parse_moves(actions)?;
        }
        let backend = backend_of(backend)?;
        let frame_source: Box<dyn FrameSource> = if source.as_os_str() == "live" {
            Box::new(py.detach(|| LiveSource::new(backend)).py()?)
        } else {
            crate::py_dataset::open_source(py, &source, &config)?
        };
        let source_info = frame_source.describe();
        let env = BatchEnv::new(config.clone(), env_config.clone(), frame_source).py()?;
        Ok(Self {
            inner: Mutex::new(ForkSafe::new(env)),
            config,
            env_config,
            source_info,
            core_seconds: AtomicU64::new(0),
        })
    }

    /// Start new episodes (optionally re-seeding the scene sequence) → `(obs, labels)`.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        #[pyo3(from_py_with = crate::args::optional_seed)] seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let out = self.with_env(py, |env| env.reset(seed))?.py()?;
        output(py, out)
    }

    /// Apply one action index per env → `(obs, labels)`. Out-of-range or mis-shaped actions
    /// raise `ActionError`; stepping past the last frame raises `EpisodeStateError`.
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let actions = self.actions_of(actions)?;
        let out = self.with_env(py, |env| env.step(&actions))?.py()?;
        output(py, out)
    }

    /// What `step(actions)` would observe, without moving → `(obs, labels)`.
    fn peek<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let actions = self.actions_of(actions)?;
        let out = self.with_env(py, |env| env.peek(&actions))?.py()?;
        output(py, out)
    }

    /// The scenes of the current episodes.
    fn scenes(&self, py: Python<'_>) -> PyResult<Vec<PyScene>> {
        let scenes = self.with_env(py, |env| env.scenes())?;
        Ok(scenes
            .into_iter()
            .map(|scene| PyScene {
                scene,
                config: self.config.clone(),
            })
            .collect())
    }

    /// Current view of each env.
    fn views(&self, py: Python<'_>) -> PyResult<Vec<usize>> {
        self.with_env(py, |env| env.views())
    }

    /// int64 `[total_views, n_actions]`: the view that action `a` leads to from view `v`
    /// (azimuth wraps around the ring, rings are clamped), the rule `step` applies.
    fn view_table<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArrayDyn<i64>>> {
        let table = self.with_env(py, |env| env.view_table())?;
        let (rows, cols) = (table.len(), self.env_config.actions.len());
        let flat: Vec<i64> = table.into_iter().flatten().map(|v| v as i64).collect();
        to_numpy(py, flat, &[rows, cols])
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.env_config.num_envs
    }
    #[getter]
    fn steps(&self) -> usize {
        self.env_config.steps
    }
    #[getter]
    fn n_actions(&self) -> usize {
        self.env_config.actions.len()
    }
    /// The action set: ints for one ring, `(d_azimuth, d_ring)` pairs otherwise.
    #[getter]
    fn actions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        if self.config.n_rings() == 1 {
            PyTuple::new(py, self.env_config.actions.iter().map(|m| m.d_azimuth))
        } else {
            PyTuple::new(
                py,
                self.env_config
                    .actions
                    .iter()
                    .map(|m| (m.d_azimuth, m.d_ring)),
            )
        }
    }
    #[getter]
    fn max_objects(&self) -> usize {
        self.config.max_objects
    }
    #[getter]
    fn resolution(&self) -> (u32, u32) {
        (self.config.resolution[0], self.config.resolution[1])
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.env_config.seed
    }
    #[getter]
    fn split(&self) -> &'static str {
        self.env_config.split.name()
    }
    #[getter]
    fn config(&self) -> PySceneConfig {
        PySceneConfig {
            inner: self.config.clone(),
        }
    }
    /// What the frames come from (adapter or dataset directory).
    #[getter]
    fn source_info(&self) -> String {
        self.source_info.clone()
    }
    /// Seconds the last `reset`/`step`/`peek` spent in the Rust core (with the GIL released);
    /// the rest of its wall time is the binding's conversion work.
    #[getter]
    fn core_seconds(&self) -> f64 {
        f64::from_bits(self.core_seconds.load(Ordering::Relaxed))
    }
    /// Views kept per env for revisits within an episode (0: off).
    #[getter]
    fn view_cache(&self) -> usize {
        self.env_config.view_cache
    }
    /// `{"hits": int, "misses": int}`: observed views copied from the view cache, and
    /// fetched from the source (rendered or read), since the env was built.
    fn view_cache_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        // Not through `with_env`: reading the counters must not overwrite `core_seconds`.
        let stats = py
            .detach(|| self.inner.lock().ok().map(|env| env.view_cache_stats()))
            .ok_or_else(poisoned)?;
        let dict = PyDict::new(py);
        dict.set_item("hits", stats.hits)?;
        dict.set_item("misses", stats.misses)?;
        Ok(dict)
    }
    /// Frame number of the current episodes (0 after reset).
    fn frame(&self, py: Python<'_>) -> PyResult<usize> {
        self.with_env(py, |env| env.frame())
    }
}
