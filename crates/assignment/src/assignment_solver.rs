//! [`AssignmentSolver`]: the reusable solver, owning the scratch of both paths, and the
//! dispatch between them: a chunk of same-shaped matrices goes to the fixed-width solver
//! first, and whatever it declines to the general solver, which raises every error.

use crate::fixed_width;
use crate::general::General;
use crate::{check_matrix_len, Assignment, AssignmentError, CostScalar, Objective};

/// A reusable solver: keeps its scratch buffers between calls, so solving many matrices of
/// similar size allocates only on the first call (and [`AssignmentSolver::solve_into`] not
/// at all after that).
///
/// # Example
/// ```
/// use circumspect_assignment::{AssignmentSolver, Objective};
/// let mut solver = AssignmentSolver::new();
/// let (mut rows, mut cols) = ([0_usize; 2], [0_usize; 2]);
/// for costs in [[1.0_f32, 2.0, 2.0, 1.0], [5.0, 1.0, 1.0, 5.0]] {
///     solver.solve_into(&costs, 2, 2, Objective::Minimize, &mut rows, &mut cols)?;
///     assert_eq!(rows, [0, 1]);
/// }
/// assert_eq!(cols, [1, 0]);
/// # Ok::<(), circumspect_assignment::AssignmentError>(())
/// ```
#[derive(Clone, Debug, Default)]
pub struct AssignmentSolver {
    /// The general path's scratch (any size, every error).
    pub(crate) general: General,
    /// Vector instruction set of the fixed-width path, detected at construction.
    backend: fixed_width::Backend,
    /// The fixed-width path's working matrices.
    fixed_cost: Vec<f64>,
    /// Matrices of a chunk the fixed-width path handed back.
    declined: Vec<usize>,
}

impl AssignmentSolver {
    /// A solver with empty scratch buffers; they grow on first use.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A solver whose fixed-width path runs on `backend`.
    pub(crate) fn with_backend(backend: fixed_width::Backend) -> Self {
        Self {
            backend,
            ..Self::default()
        }
    }

    /// Solve one row-major `rows × cols` matrix; see [`linear_sum_assignment_with`].
    ///
    /// # Errors
    /// As [`linear_sum_assignment_with`].
    ///
    /// [`linear_sum_assignment_with`]: crate::linear_sum_assignment_with
    pub fn solve<T: CostScalar>(
        &mut self,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
    ) -> Result<Assignment, AssignmentError> {
        check_matrix_len(costs.len(), 1, rows, cols)?;
        let k = rows.min(cols);
        let mut assignment = Assignment {
            rows: vec![0; k],
            cols: vec![0; k],
        };
        if k > 0 {
            self.solve_matrices(
                0,
                costs,
                rows,
                cols,
                objective,
                &mut assignment.rows,
                &mut assignment.cols,
            )?;
        }
        Ok(assignment)
    }

    /// Solve one matrix into caller-provided index buffers of length `min(rows, cols)`,
    /// without allocating once the scratch buffers have grown to the matrix size.
    ///
    /// # Errors
    /// [`AssignmentError::Shape`] if `costs` or an output buffer has the wrong length;
    /// otherwise as [`linear_sum_assignment_with`]. On error the output buffers hold
    /// unspecified values.
    ///
    /// [`linear_sum_assignment_with`]: crate::linear_sum_assignment_with
    pub fn solve_into<T: CostScalar>(
        &mut self,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), AssignmentError> {
        check_matrix_len(costs.len(), 1, rows, cols)?;
        let k = rows.min(cols);
        for (what, len) in [("out_rows", out_rows.len()), ("out_cols", out_cols.len())] {
            if len != k {
                return Err(AssignmentError::Shape {
                    what,
                    expected: format!("min(rows, cols) = {k} entries"),
                    got: format!("{len} entries"),
                });
            }
        }
        if k == 0 {
            return Ok(());
        }
        self.solve_matrices(0, costs, rows, cols, objective, out_rows, out_cols)
    }

    /// Core solve of the same-shaped matrices `costs` (`[count, rows, cols]`, the first of
    /// them numbered `first` in errors) into `out_rows`/`out_cols` (`[count, min(rows,
    /// cols)]`). Preconditions (checked by every caller): those lengths, both dimensions
    /// non-zero.
    /// Matrices up to [`fixed_width::MAX_WIDTH`] wide go to the fixed-width solver; it hands back
    /// what it cannot solve (invalid entries, infeasible), so errors always come from the
    /// general solver here, the lowest-numbered first.
    #[allow(clippy::too_many_arguments)] // private: matrix index plus shape plus two outputs
    pub(crate) fn solve_matrices<T: CostScalar>(
        &mut self,
        first: usize,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), AssignmentError> {
        let mut declined = std::mem::take(&mut self.declined);
        declined.clear();
        fixed_width::solve(
            self.backend,
            &mut self.fixed_cost,
            fixed_width::Batch {
                costs,
                rows,
                cols,
                objective,
                out_rows: &mut *out_rows,
                out_cols: &mut *out_cols,
            },
            &mut declined,
        );
        let (per_matrix, k) = (rows * cols, rows.min(cols));
        let outcome = declined.iter().try_for_each(|&b| {
            self.general.solve(
                first + b,
                &costs[b * per_matrix..(b + 1) * per_matrix],
                rows,
                cols,
                objective,
                &mut out_rows[b * k..(b + 1) * k],
                &mut out_cols[b * k..(b + 1) * k],
            )
        });
        self.declined = declined;
        outcome
    }
}
