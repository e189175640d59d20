//! Batched active-vision episodes: views, labels, Hungarian matching, rewards, success rate.
//!
//! `BatchEnv` steps `num_envs` episodes together over a `FrameSource` (live rendering, or
//! the stored frames of a dump, `DatasetSource`), moving each env's camera along the rig and
//! producing the labels of the seven question streams as padded arrays. Beside it sit the
//! pieces of bookkeeping the learner needs and that must be fast and exact: a
//! SciPy-compatible `linear_sum_assignment` (re-exported from `circumspect-assignment`),
//! rewards and Monte-Carlo returns, and the success rate. It does not learn, hold models, or
//! compute losses: δ comes in from the learner. Nor does it know the dump format: writing
//! and reading shards is `circumspect-dataset`, whose reader and error it re-exports.

pub use batch_env::{
    BatchEnv, EnvConfig, Move, Split, StepOutput, TEST_FIRST_INDEX, VAL_FIRST_INDEX,
};
pub use circumspect_assignment::{
    linear_sum_assignment, linear_sum_assignment_batch, linear_sum_assignment_batch_with,
    linear_sum_assignment_with, Assignment, AssignmentError, AssignmentSolver, BatchAssignment,
    CostScalar, Objective, Parallelism,
};
pub use circumspect_dataset::{DatasetError, DatasetReader};
pub use dataset_source::DatasetSource;
pub use error::EpisodeError;
pub use frame_source::{add_depth_noise, add_depth_noise_on_this_thread, FrameSource, LiveSource};
pub use queries::Queries;
pub use returns::{mc_returns, rewards};
pub use step_labels::StepLabels;
pub use success::{
    match_counts, match_counts_batch, success_rate, success_rate_batch, MatchCounts, ObjectGuess,
    DEFAULT_TOLERANCE_M,
};
pub use view_cache::{ViewCacheStats, DEFAULT_VIEW_CACHE};

mod batch_env;
mod dataset_source;
mod error;
mod frame_source;
mod queries;
mod returns;
mod step_labels;
mod success;
mod view_cache;
