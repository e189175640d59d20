//! One mapping of every Rust error onto the `circumspect` exception hierarchy.
//!
//! The classes live in `circumspect/errors.py` (so that they can also subclass `ValueError`,
//! `OSError` or `RuntimeError`); this module looks them up once and raises them.

use circumspect_dataset::DatasetError;
use circumspect_episode::{AssignmentError, EpisodeError};
use circumspect_render::RenderError;
use circumspect_scene::SceneError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;

/// The exception classes of `circumspect.errors`.
#[derive(Debug, Clone, Copy)]
pub enum Kind {
    /// Invalid `SceneConfig` field (`ValueError`).
    Config,
    /// Bad argument: dtype, shape, range, NaN (`ValueError`).
    Input,
    /// Action index out of range or of the wrong shape (`ValueError`).
    Action,
    /// `step` after the last frame or before `reset` (`RuntimeError`).
    EpisodeState,
    /// No complete assignment avoids the forbidden (+inf) pairs (`ValueError`).
    Infeasible,
    /// No valid scene within the attempt budget (`RuntimeError`).
    SceneGeneration,
    /// No usable graphics adapter (`RuntimeError`).
    Adapter,
    /// The graphics device failed (`RuntimeError`).
    Render,
    /// Missing, truncated or foreign dataset files (`OSError`).
    Dataset,
}

impl Kind {
    fn class_name(self) -> &'static str {
        match self {
            Kind::Config => "ConfigError",
            Kind::Input => "InvalidInputError",
            Kind::Action => "ActionError",
            Kind::EpisodeState => "EpisodeStateError",
            Kind::Infeasible => "InfeasibleError",
            Kind::SceneGeneration => "SceneGenerationError",
            Kind::Adapter => "AdapterError",
            Kind::Render => "RenderError",
            Kind::Dataset => "DatasetError",
        }
    }
}

static ERRORS_MODULE: PyOnceLock<Py<PyModule>> = PyOnceLock::new();

/// A `circumspect.errors` exception of `kind` with `message`.
pub fn error(kind: Kind, message: impl Into<String>) -> PyErr {
    let message = message.into();
    Python::attach(|py| {
        let module = ERRORS_MODULE
            .get_or_try_init(py, || py.import("circumspect.errors").map(Bound::unbind));
        let class = module
            .and_then(|m| m.bind(py).getattr(kind.class_name()))
            .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
        match class {
            Ok(class) => PyErr::from_type(class, message),
            // The package is broken if its errors module is missing; say so, keep the message.
            Err(e) => pyo3::exceptions::PyRuntimeError::new_err(format!(
                "{message} (and circumspect.errors could not be loaded: {e})"
            )),
        }
    })
}

fn scene_kind(e: &SceneError) -> Kind {
    match e {
        SceneError::InvalidConfig { .. } => Kind::Config,
        SceneError::Unsatisfiable { .. } => Kind::SceneGeneration,
        SceneError::ViewOutOfRange { .. } | SceneError::DepthShape { .. } => Kind::Input,
    }
}

fn render_kind(e: &RenderError) -> Kind {
    match e {
        RenderError::NoAdapter { .. } | RenderError::RequestDevice { .. } => Kind::Adapter,
        RenderError::UnknownBackend { .. }
        | RenderError::InvalidSetting { .. }
        | RenderError::EmptyRequest
        | RenderError::InvalidIntrinsics { .. }
        | RenderError::InvalidPose { .. }
        | RenderError::InvalidScene { .. }
        | RenderError::TooManyObjects { .. }
        | RenderError::BatchTooLarge { .. } => Kind::Input,
        RenderError::Device { .. } | RenderError::Poll { .. } | RenderError::Readback { .. } => {
            Kind::Render
        }
    }
}

fn assignment_kind(e: &AssignmentError) -> Kind {
    match e {
        AssignmentError::InvalidCost { .. } | AssignmentError::Shape { .. } => Kind::Input,
        AssignmentError::Infeasible { .. } => Kind::Infeasible,
    }
}

fn dataset_kind(e: &DatasetError) -> Kind {
    match e {
        DatasetError::File { .. } => Kind::Dataset,
        DatasetError::Shape { .. } | DatasetError::InvalidArgument { .. } => Kind::Input,
    }
}

fn episode_kind(e: &EpisodeError) -> Kind {
    match e {
        EpisodeError::Shape { .. }
        | EpisodeError::InvalidArgument { .. }
        | EpisodeError::NonFinite { .. } => Kind::Input,
        EpisodeError::InvalidAction { .. } => Kind::Action,
        EpisodeError::EpisodeOver { .. } | EpisodeError::NotReset => Kind::EpisodeState,
        EpisodeError::Scene(inner) => scene_kind(inner),
        EpisodeError::Render(inner) => render_kind(inner),
        EpisodeError::Assignment(inner) => assignment_kind(inner),
        EpisodeError::Dataset(inner) => dataset_kind(inner),
        EpisodeError::DatasetMismatch { .. } => Kind::Dataset,
    }
}

/// Conversion of crate errors into Python exceptions (`?` works in `#[pyfunction]`s).
pub trait IntoPyErr<T> {
    /// Map the error.
    ///
    /// # Errors
    /// The mapped Python exception.
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPyErr<T> for Result<T, SceneError> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| error(scene_kind(&e), e.to_string()))
    }
}

impl<T> IntoPyErr<T> for Result<T, RenderError> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| error(render_kind(&e), e.to_string()))
    }
}

impl<T> IntoPyErr<T> for Result<T, AssignmentError> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| error(assignment_kind(&e), e.to_string()))
    }
}

impl<T> IntoPyErr<T> for Result<T, DatasetError> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| error(dataset_kind(&e), e.to_string()))
    }
}

impl<T> IntoPyErr<T> for Result<T, EpisodeError> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| error(episode_kind(&e), e.to_string()))
    }
}
