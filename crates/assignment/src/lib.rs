//! Rectangular linear sum assignment (Hungarian matching), SciPy-compatible, for one cost matrix or a batch.
//!
//! This file holds the public types ([`Objective`], [`Parallelism`], [`Assignment`],
//! [`BatchAssignment`], [`CostScalar`]) and the entry points: [`linear_sum_assignment`]
//! and its `_with` / `_batch` forms, which split a batch over rayon's pool, and the
//! reusable [`AssignmentSolver`]. The crate does not build cost matrices (the episode
//! crate's success rate builds position distances) and does not solve sparse or
//! min-cost-flow problems.
//!
//! The method is the shortest-augmenting-path method of Jonker and Volgenant (1987) in the
//! form Crouse (2016, "On implementing 2D rectangular assignment algorithms") gives it, which
//! is what SciPy's `linear_sum_assignment` runs (`rectangular_lsap.cpp`). It was chosen over
//! the classic O(n⁴) Hungarian method and over auction algorithms because it is O(n³) worst
//! case, exact (no ε-scaling), and handles rectangular matrices and forbidden (+inf) entries
//! natively. Two paths run it:
//!
//! - `general`, the general solver: heap scratch, any size, Jonker–Volgenant's
//!   initialisation on square matrices without forbidden entries, and every error;
//! - `fixed_width`, the fixed-width solver: matrices at most 32 wide (after transposing),
//!   vectorised (AVX-512F, else AVX2, detected at runtime), several matrices of a batch
//!   interleaved, column reduction alone as the square start. What it declines (NaN, −inf,
//!   infeasible, no AVX2, wider) goes to the general solver, which raises every error.
//!
//! Both paths, on every backend the CPU has, are checked against brute force and against
//! each other. The total cost always equals SciPy's; when several assignments are optimal
//! (ties), the pairs may differ from SciPy's on the initialised path and match its choice on
//! the other.
//!
//! Conventions follow SciPy: a `rows × cols` row-major matrix yields `min(rows, cols)` pairs
//! with row indices strictly ascending; a tall matrix is transposed internally. Costs are
//! widened to f64 before solving. When minimising, +inf forbids a pair and −inf is an error;
//! when maximising, the roles swap (SciPy negates the matrix and applies the same rule). NaN
//! is always an error, and a matrix with no complete assignment avoiding forbidden entries is
//! [`AssignmentError::Infeasible`].

pub use assignment_solver::AssignmentSolver;
pub use error::AssignmentError;

mod assignment_solver;
mod error;
mod fixed_width;
mod general;

use rayon::prelude::*;

/// Work units (`rows · cols · min(rows, cols)` summed over a batch) below which
/// [`Parallelism::Auto`] stays on the calling thread: spreading less than this over rayon's
/// pool costs more in wake-ups than it saves (about forty 10×10 matrices).
const PARALLEL_MIN_WORK: usize = 1 << 15;

/// Work units per chunk of a batch (one rayon task): enough matrices that the fixed-width
/// solver's lanes stay full (it interleaves several and refills them from the chunk), few
/// enough to balance the threads.
const CHUNK_WORK: usize = 1 << 17;

mod sealed {
    /// A cost slice by its element type.
    pub enum Costs<'a> {
        F32(&'a [f32]),
        F64(&'a [f64]),
    }

    /// Seals [`super::CostScalar`], and gives the fixed-width solver the concrete slice type
    /// so it can load rows with vector conversions.
    pub trait Sealed: Sized {
        fn slice(costs: &[Self]) -> Costs<'_>;
    }

    impl Sealed for f32 {
        #[inline]
        fn slice(costs: &[f32]) -> Costs<'_> {
            Costs::F32(costs)
        }
    }

    impl Sealed for f64 {
        #[inline]
        fn slice(costs: &[f64]) -> Costs<'_> {
            Costs::F64(costs)
        }
    }
}

/// Element type of a cost matrix: `f32` or `f64`. Sealed; costs are widened to f64 to solve.
pub trait CostScalar: Copy + Send + Sync + sealed::Sealed {
    /// The value as f64 (exact for both implementors).
    fn to_f64(self) -> f64;
}

impl CostScalar for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}

impl CostScalar for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
}

/// Whether the assignment minimises or maximises the summed cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Objective {
    /// Smallest total cost; +inf entries are forbidden pairs.
    #[default]
    Minimize,
    /// Largest total cost; −inf entries are forbidden pairs.
    Maximize,
}

/// How a batched solve uses threads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Parallelism {
    /// Use rayon's pool only when the batch holds enough work to pay for it.
    #[default]
    Auto,
    /// Solve every matrix on the calling thread.
    Sequential,
    /// Always split the batch over rayon's pool.
    Parallel,
}

/// An optimal assignment of one matrix: pair `k` matches row `rows[k]` with column `cols[k]`.
///
/// Holds `min(rows, cols)` pairs with `rows` strictly ascending, as SciPy returns them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct Assignment {
    /// Row index of each pair, strictly ascending.
    pub rows: Vec<usize>,
    /// Column index of each pair; all distinct.
    pub cols: Vec<usize>,
}

impl Assignment {
    /// Number of matched pairs.
    #[must_use]
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no pair is matched (the matrix had zero rows or zero columns).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The `(row, col)` pairs in ascending row order.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.rows.iter().copied().zip(self.cols.iter().copied())
    }

    /// Sum of `costs[row, col]` over the pairs, in f64, for the row-major `rows × cols`
    /// matrix `costs`.
    ///
    /// # Errors
    /// [`AssignmentError::Shape`] if `costs` is not `rows · cols` long or the pairs do not fit
    /// the matrix.
    pub fn total_cost<T: CostScalar>(
        &self,
        costs: &[T],
        rows: usize,
        cols: usize,
    ) -> Result<f64, AssignmentError> {
        check_matrix_len(costs.len(), 1, rows, cols)?;
        pair_cost_sum(&self.rows, &self.cols, costs, rows, cols)
    }
}

/// Optimal assignments of a batch of equally shaped matrices, stored flat.
///
/// Matrix `b`'s pairs are `rows()[b·k .. (b+1)·k]` and `cols()[b·k .. (b+1)·k]` with
/// `k = pairs_per_matrix()`: the `[batch, k]` layout numpy bindings want.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct BatchAssignment {
    batch: usize,
    pairs_per_matrix: usize,
    rows: Vec<usize>,
    cols: Vec<usize>,
}

impl BatchAssignment {
    /// Number of matrices.
    #[must_use]
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Pairs per matrix, `min(rows, cols)`.
    #[must_use]
    pub fn pairs_per_matrix(&self) -> usize {
        self.pairs_per_matrix
    }

    /// Row indices, `[batch, pairs_per_matrix]` row-major; ascending within each matrix.
    #[must_use]
    pub fn rows(&self) -> &[usize] {
        &self.rows
    }

    /// Column indices, `[batch, pairs_per_matrix]` row-major.
    #[must_use]
    pub fn cols(&self) -> &[usize] {
        &self.cols
    }

    /// Row and column indices of matrix `b`, or `None` if `b >= batch()`.
    #[must_use]
    pub fn get(&self, b: usize) -> Option<(&[usize], &[usize])> {
        if b >= self.batch {
            return None;
        }
        let k = self.pairs_per_matrix;
        Some((
            &self.rows[b * k..(b + 1) * k],
            &self.cols[b * k..(b + 1) * k],
        ))
    }

    /// One [`Assignment`] per matrix (allocates two vectors per matrix).
    #[must_use]
    pub fn to_assignments(&self) -> Vec<Assignment> {
        (0..self.batch)
            .filter_map(|b| self.get(b))
            .map(|(rows, cols)| Assignment {
                rows: rows.to_vec(),
                cols: cols.to_vec(),
            })
            .collect()
    }

    /// The flat `(rows, cols)` index vectors, `[batch, pairs_per_matrix]` each.
    #[must_use]
    pub fn into_parts(self) -> (Vec<usize>, Vec<usize>) {
        (self.rows, self.cols)
    }

    /// Total cost of each matrix's assignment, in f64, for the `[batch, rows, cols]`
    /// row-major `costs` the assignment was solved on.
    ///
    /// # Errors
    /// [`AssignmentError::Shape`] if `costs` does not match `batch() × rows × cols` or the
    /// pairs do not fit the matrices.
    pub fn total_costs<T: CostScalar>(
        &self,
        costs: &[T],
        rows: usize,
        cols: usize,
    ) -> Result<Vec<f64>, AssignmentError> {
        let per_matrix = check_matrix_len(costs.len(), self.batch, rows, cols)?;
        (0..self.batch)
            .map(|b| {
                let (r, c) = self.get(b).unwrap_or((&[], &[]));
                pair_cost_sum(
                    r,
                    c,
                    &costs[b * per_matrix..(b + 1) * per_matrix],
                    rows,
                    cols,
                )
            })
            .collect()
    }
}

/// Minimum-cost assignment of the row-major `rows × cols` matrix `costs`, like
/// `scipy.optimize.linear_sum_assignment(costs)`.
///
/// Returns `min(rows, cols)` pairs with ascending rows; an empty assignment when either
/// dimension is zero.
///
/// # Errors
/// - [`AssignmentError::Shape`] if `costs.len() != rows · cols`;
/// - [`AssignmentError::InvalidCost`] for a NaN or −inf entry (the first in row-major order);
/// - [`AssignmentError::Infeasible`] if every complete assignment uses a +inf entry.
///
/// # Example
/// ```
/// use circumspect_assignment::linear_sum_assignment;
/// let costs = [4.0_f64, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
/// let a = linear_sum_assignment(&costs, 3, 3)?;
/// assert_eq!(a.rows, [0, 1, 2]);
/// assert_eq!(a.cols, [1, 0, 2]);
/// assert_eq!(a.total_cost(&costs, 3, 3)?, 5.0);
/// # Ok::<(), circumspect_assignment::AssignmentError>(())
/// ```
pub fn linear_sum_assignment<T: CostScalar>(
    costs: &[T],
    rows: usize,
    cols: usize,
) -> Result<Assignment, AssignmentError> {
    AssignmentSolver::new().solve(costs, rows, cols, Objective::Minimize)
}

/// [`linear_sum_assignment`] with a chosen [`Objective`]; `Objective::Maximize` matches
/// SciPy's `maximize=True` (−inf forbidden, +inf an error).
///
/// # Errors
/// As [`linear_sum_assignment`], with the infinities' roles swapped when maximising.
pub fn linear_sum_assignment_with<T: CostScalar>(
    costs: &[T],
    rows: usize,
    cols: usize,
    objective: Objective,
) -> Result<Assignment, AssignmentError> {
    AssignmentSolver::new().solve(costs, rows, cols, objective)
}

/// Minimum-cost assignments of `batch` row-major `rows × cols` matrices laid out
/// `[batch, rows, cols]` in `costs`, solved in parallel over rayon's pool when the batch is
/// large enough ([`Parallelism::Auto`]).
///
/// # Errors
/// [`AssignmentError::Shape`] if `costs.len() != batch · rows · cols`; otherwise the error of
/// the lowest-indexed failing matrix, as [`linear_sum_assignment`] describes, with its
/// `matrix` field set.
pub fn linear_sum_assignment_batch<T: CostScalar>(
    costs: &[T],
    batch: usize,
    rows: usize,
    cols: usize,
) -> Result<Vec<Assignment>, AssignmentError> {
    linear_sum_assignment_batch_with(
        costs,
        batch,
        rows,
        cols,
        Objective::Minimize,
        Parallelism::Auto,
    )
    .map(|solved| solved.to_assignments())
}

/// Batched assignment with a chosen [`Objective`] and [`Parallelism`], returning the flat
/// [`BatchAssignment`]: no allocation per matrix, so this is the fast path.
///
/// Each rayon task reuses one [`AssignmentSolver`]'s scratch buffers over its share of the batch.
/// Errors are deterministic: whichever thread fails first, the lowest failing matrix index is
/// reported.
///
/// # Errors
/// As [`linear_sum_assignment_batch`].
pub fn linear_sum_assignment_batch_with<T: CostScalar>(
    costs: &[T],
    batch: usize,
    rows: usize,
    cols: usize,
    objective: Objective,
    parallelism: Parallelism,
) -> Result<BatchAssignment, AssignmentError> {
    solve_batch(
        costs,
        batch,
        (rows, cols),
        objective,
        parallelism,
        fixed_width::Backend::detect(),
    )
}

/// [`linear_sum_assignment_batch_with`] on a chosen fixed-width backend (tests run every
/// backend the CPU has).
fn solve_batch<T: CostScalar>(
    costs: &[T],
    batch: usize,
    (rows, cols): (usize, usize),
    objective: Objective,
    parallelism: Parallelism,
    backend: fixed_width::Backend,
) -> Result<BatchAssignment, AssignmentError> {
    let per_matrix = check_matrix_len(costs.len(), batch, rows, cols)?;
    let k = rows.min(cols);
    let mut out_rows = vec![0_usize; batch * k];
    let mut out_cols = vec![0_usize; batch * k];
    if k > 0 {
        let work_per_matrix = per_matrix * k;
        let parallel = match parallelism {
            Parallelism::Sequential => false,
            Parallelism::Parallel => true,
            Parallelism::Auto => {
                rayon::current_num_threads() > 1
                    && batch.saturating_mul(work_per_matrix) >= PARALLEL_MIN_WORK
            }
        };
        let chunk = (CHUNK_WORK / work_per_matrix).max(1);
        let solve_chunk = |solver: &mut AssignmentSolver,
                           index: usize,
                           c: &[T],
                           r: &mut [usize],
                           cc: &mut [usize]|
         -> Result<(), AssignmentError> {
            solver.solve_matrices(index * chunk, c, rows, cols, objective, r, cc)
        };
        let sequential = |out_rows: &mut [usize], out_cols: &mut [usize]| {
            let mut solver = AssignmentSolver::with_backend(backend);
            costs
                .chunks(chunk * per_matrix)
                .zip(out_rows.chunks_mut(chunk * k))
                .zip(out_cols.chunks_mut(chunk * k))
                .enumerate()
                .try_for_each(|(index, ((c, r), cc))| solve_chunk(&mut solver, index, c, r, cc))
        };
        if parallel {
            let outcome = costs
                .par_chunks(chunk * per_matrix)
                .zip(out_rows.par_chunks_mut(chunk * k))
                .zip(out_cols.par_chunks_mut(chunk * k))
                .enumerate()
                .try_for_each_init(
                    || AssignmentSolver::with_backend(backend),
                    |solver, (index, ((c, r), cc))| solve_chunk(solver, index, c, r, cc),
                );
            if outcome.is_err() {
                // Rayon reports whichever failure it met first; redo the batch in order so
                // the caller always sees the lowest failing matrix.
                sequential(&mut out_rows, &mut out_cols)?;
            }
        } else {
            sequential(&mut out_rows, &mut out_cols)?;
        }
    }
    Ok(BatchAssignment {
        batch,
        pairs_per_matrix: k,
        rows: out_rows,
        cols: out_cols,
    })
}

/// Check that `len == batch · rows · cols` (without overflow); return `rows · cols`.
fn check_matrix_len(
    len: usize,
    batch: usize,
    rows: usize,
    cols: usize,
) -> Result<usize, AssignmentError> {
    let per_matrix = rows.checked_mul(cols);
    match per_matrix.and_then(|m| m.checked_mul(batch)) {
        Some(expected) if expected == len => Ok(per_matrix.unwrap_or(0)),
        _ => Err(AssignmentError::Shape {
            what: "costs",
            expected: format!("[batch {batch}, rows {rows}, cols {cols}] row-major"),
            got: format!("{len} elements"),
        }),
    }
}

/// Sum `costs[r, c]` over the pairs of one matrix, rejecting pairs outside it.
fn pair_cost_sum<T: CostScalar>(
    pair_rows: &[usize],
    pair_cols: &[usize],
    costs: &[T],
    rows: usize,
    cols: usize,
) -> Result<f64, AssignmentError> {
    if pair_rows.len() != pair_cols.len() {
        return Err(AssignmentError::Shape {
            what: "assignment cols",
            expected: format!("{} entries, one per row index", pair_rows.len()),
            got: format!("{} entries", pair_cols.len()),
        });
    }
    let mut total = 0.0;
    for (&r, &c) in pair_rows.iter().zip(pair_cols) {
        if r >= rows || c >= cols {
            return Err(AssignmentError::Shape {
                what: "assignment pair",
                expected: format!("row < {rows}, col < {cols}"),
                got: format!("({r}, {c})"),
            });
        }
        total += costs[r * cols + c].to_f64();
    }
    Ok(total)
}

#[cfg(test)]
mod tests;
