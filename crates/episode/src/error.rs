//! The error type of the episode crate: one enum whose variants name the offending input.
//!
//! Every fallible public function in `circumspect-episode` returns [`EpisodeError`]. Each
//! variant carries enough to find the bad value without a debugger (env and step of a bad
//! loss; the wrapped assignment errors name the matrix, row and column of a bad cost, the
//! wrapped dataset errors the file at fault). The
//! enum is deliberately not `#[non_exhaustive]`, so the Python bindings can map it with one
//! exhaustive `match`; adding a variant is a visible change there, which is the point.

/// Everything that can go wrong in assignment, reward bookkeeping, scoring and episodes.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// An input buffer or list does not have the length its stated shape implies.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which input, e.g. `"costs"` or `"deltas"`.
        what: &'static str,
        /// The expected shape or length, human readable.
        expected: String,
        /// The shape or length actually passed.
        got: String,
    },

    /// A scalar argument is outside its domain (e.g. a discount outside `[0, 1]`).
    #[error("invalid argument `{name}`: {reason}")]
    InvalidArgument {
        /// The argument's name as it appears in the function signature.
        name: &'static str,
        /// Why the value is rejected, including the value.
        reason: String,
    },

    /// A per-env, per-index input value is NaN or infinite where a finite number is required.
    #[error("{what} of env {env} at index {index} is {value}; expected a finite number")]
    NonFinite {
        /// Which input, e.g. `"deltas"` or `"prediction position_m"`.
        what: &'static str,
        /// The env (batch row) holding the value.
        env: usize,
        /// The position within that env: a step for losses, an object for positions.
        index: usize,
        /// The bad value, widened to f64.
        value: f64,
    },

    /// An action index outside the action set.
    #[error("action {action} of env {env} is out of range: the action set has {n_actions} actions (valid: 0..{n_actions})")]
    InvalidAction {
        /// The env.
        env: usize,
        /// The action as given.
        action: i64,
        /// Size of the action set.
        n_actions: usize,
    },

    /// `step` after the episode showed all its frames.
    #[error("the episode is over: it already showed all {steps} frames; call reset()")]
    EpisodeOver {
        /// Frames per episode.
        steps: usize,
    },

    /// `step` or `peek` before the first `reset`.
    #[error("call reset() before step()")]
    NotReset,

    /// Scene generation failed (includes invalid scene configs).
    #[error(transparent)]
    Scene(#[from] circumspect_scene::SceneError),

    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] circumspect_render::RenderError),

    /// An assignment failed: a bad cost, no feasible assignment, or a misshapen cost matrix.
    #[error(transparent)]
    Assignment(#[from] circumspect_assignment::AssignmentError),

    /// Reading a dump failed: a dataset file is missing, truncated, foreign or malformed.
    #[error(transparent)]
    Dataset(#[from] circumspect_dataset::DatasetError),

    /// A dataset was dumped with another config or seed than the one asked for.
    #[error("dataset {}: {what} differs: asked for {expected}, the dump holds {found}", path.display())]
    DatasetMismatch {
        /// The manifest.
        path: std::path::PathBuf,
        /// `config` or `seed`.
        what: &'static str,
        /// The value asked for.
        expected: String,
        /// The value in the manifest.
        found: String,
    },
}
