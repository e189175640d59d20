//! The error type of the episode crate: one enum whose variants name the offending input.
//!
//! Every fallible public function in `circumspect-episode` returns [`EpisodeError`]. Each
//! variant carries enough to find the bad value without a debugger (matrix, row and column
//! of a bad cost; env and step of a bad loss). The enum is deliberately not
//! `#[non_exhaustive]`, so the Python bindings can map it with one exhaustive `match`;
//! adding a variant is a visible change there, which is the point.

/// Everything that can go wrong in assignment, reward bookkeeping, scoring and episodes.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// A cost matrix holds NaN, or the infinity that is not the forbidding one
    /// (−inf when minimising, +inf when maximising).
    #[error(
        "cost matrix {matrix}: entry (row {row}, col {col}) is {value}; costs must be finite, \
         or +inf (forbidden) when minimising / -inf (forbidden) when maximising"
    )]
    InvalidCost {
        /// Index of the matrix in its batch (0 for a single matrix).
        matrix: usize,
        /// Row of the bad entry, in the caller's orientation.
        row: usize,
        /// Column of the bad entry, in the caller's orientation.
        col: usize,
        /// The bad value, widened to f64.
        value: f64,
    },

    /// No assignment of `min(rows, cols)` pairs avoids every forbidden (infinite) entry.
    #[error(
        "cost matrix {matrix} is infeasible: every complete assignment uses a forbidden entry"
    )]
    Infeasible {
        /// Index of the matrix in its batch (0 for a single matrix).
        matrix: usize,
    },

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

    /// A dataset file is missing, truncated, foreign or malformed, or cannot be written.
    #[error("dataset file {}: {reason}", path.display())]
    Dataset {
        /// The file (shard or manifest) at fault.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },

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
