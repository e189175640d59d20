//! The error type of the assignment crate: one enum whose variants name the offending input.
//!
//! Every fallible public function in `circumspect-assignment` returns [`AssignmentError`]:
//! a bad cost names its matrix, row and column; a wrong length names the buffer. The enum is
//! deliberately not `#[non_exhaustive]`, so callers (the episode crate, the Python bindings)
//! can map it with one exhaustive `match`.

/// Everything that can go wrong in an assignment: a bad entry, no feasible assignment, or a
/// buffer of the wrong length.
#[derive(Debug, thiserror::Error)]
pub enum AssignmentError {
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

    /// A cost buffer, an output buffer or an assignment does not have the length or range
    /// its stated shape implies.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which input, e.g. `"costs"` or `"out_rows"`.
        what: &'static str,
        /// The expected shape or length, human readable.
        expected: String,
        /// The shape or length actually passed.
        got: String,
    },
}
