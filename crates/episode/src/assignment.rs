//! Rectangular linear sum assignment (Hungarian matching), for one cost matrix or a batch.
//!
//! The solver is the shortest-augmenting-path method of Jonker and Volgenant (1987) in the
//! form Crouse (2016, "On implementing 2D rectangular assignment algorithms") gives it, which
//! is what SciPy's `linear_sum_assignment` runs (`rectangular_lsap.cpp`). It was chosen over
//! the classic O(n⁴) Hungarian method and over auction algorithms because it is O(n³) worst
//! case, exact (no ε-scaling), and handles rectangular matrices and forbidden (+inf) entries
//! natively.
//!
//! Square matrices without forbidden entries first get Jonker and Volgenant's own
//! initialisation (column reduction, reduction transfer, two rounds of augmenting row
//! reduction), which on random dense matrices leaves almost no row for the Dijkstra sweeps
//! and roughly halves the time. Rectangular matrices and matrices with forbidden entries go
//! straight to the sweeps, exactly as SciPy does (column reduction would break the
//! optimality conditions of the rectangular problem, and inf − inf is NaN). The total cost
//! always equals SciPy's; when several assignments are optimal (ties), the pairs may differ
//! from SciPy's on the initialised path and match its choice on the other.
//!
//! Conventions follow SciPy: a `rows × cols` row-major matrix yields `min(rows, cols)` pairs
//! with row indices strictly ascending; a tall matrix is transposed internally. Costs are
//! widened to f64 before solving. When minimising, +inf forbids a pair and −inf is an error;
//! when maximising, the roles swap (SciPy negates the matrix and applies the same rule). NaN
//! is always an error, and a matrix with no complete assignment avoiding forbidden entries is
//! [`EpisodeError::Infeasible`].
//!
//! Matrices at most 32 wide (after transposing) are solved by `small`, a vectorised
//! fixed-width version of the same method (AVX-512F, else AVX2, detected at runtime) that
//! interleaves several matrices of a batch, with column reduction alone as the square
//! start; what it declines (NaN, −inf, infeasible, no AVX2, wider) goes to the general
//! solver here, which raises every error. Both paths, on every backend the CPU has, are
//! checked against brute force and against each other.
//!
//! This module does not build cost matrices (the success rate builds position distances)
//! and does not solve sparse or min-cost-flow problems.

use rayon::prelude::*;

use crate::EpisodeError;

mod small;

/// Marks an unassigned row or column in the solver's index arrays.
const NONE: usize = usize::MAX;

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
    /// [`EpisodeError::Shape`] if `costs` is not `rows · cols` long or the pairs do not fit
    /// the matrix.
    pub fn total_cost<T: CostScalar>(
        &self,
        costs: &[T],
        rows: usize,
        cols: usize,
    ) -> Result<f64, EpisodeError> {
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
    /// [`EpisodeError::Shape`] if `costs` does not match `batch() × rows × cols` or the
    /// pairs do not fit the matrices.
    pub fn total_costs<T: CostScalar>(
        &self,
        costs: &[T],
        rows: usize,
        cols: usize,
    ) -> Result<Vec<f64>, EpisodeError> {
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
/// - [`EpisodeError::Shape`] if `costs.len() != rows · cols`;
/// - [`EpisodeError::InvalidCost`] for a NaN or −inf entry (the first in row-major order);
/// - [`EpisodeError::Infeasible`] if every complete assignment uses a +inf entry.
///
/// # Example
/// ```
/// use circumspect_episode::linear_sum_assignment;
/// let costs = [4.0_f64, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
/// let a = linear_sum_assignment(&costs, 3, 3)?;
/// assert_eq!(a.rows, [0, 1, 2]);
/// assert_eq!(a.cols, [1, 0, 2]);
/// assert_eq!(a.total_cost(&costs, 3, 3)?, 5.0);
/// # Ok::<(), circumspect_episode::EpisodeError>(())
/// ```
pub fn linear_sum_assignment<T: CostScalar>(
    costs: &[T],
    rows: usize,
    cols: usize,
) -> Result<Assignment, EpisodeError> {
    LsapSolver::new().solve(costs, rows, cols, Objective::Minimize)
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
) -> Result<Assignment, EpisodeError> {
    LsapSolver::new().solve(costs, rows, cols, objective)
}

/// Minimum-cost assignments of `batch` row-major `rows × cols` matrices laid out
/// `[batch, rows, cols]` in `costs`, solved in parallel over rayon's pool when the batch is
/// large enough ([`Parallelism::Auto`]).
///
/// # Errors
/// [`EpisodeError::Shape`] if `costs.len() != batch · rows · cols`; otherwise the error of
/// the lowest-indexed failing matrix, as [`linear_sum_assignment`] describes, with its
/// `matrix` field set.
pub fn linear_sum_assignment_batch<T: CostScalar>(
    costs: &[T],
    batch: usize,
    rows: usize,
    cols: usize,
) -> Result<Vec<Assignment>, EpisodeError> {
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
/// Each rayon task reuses one [`LsapSolver`]'s scratch buffers over its share of the batch.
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
) -> Result<BatchAssignment, EpisodeError> {
    solve_batch(
        costs,
        batch,
        (rows, cols),
        objective,
        parallelism,
        small::Backend::detect(),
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
    backend: small::Backend,
) -> Result<BatchAssignment, EpisodeError> {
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
        let solve_chunk = |solver: &mut LsapSolver,
                           index: usize,
                           c: &[T],
                           r: &mut [usize],
                           cc: &mut [usize]|
         -> Result<(), EpisodeError> {
            solver.solve_matrices(index * chunk, c, rows, cols, objective, r, cc)
        };
        let sequential = |out_rows: &mut [usize], out_cols: &mut [usize]| {
            let mut solver = LsapSolver::with_backend(backend);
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
                    || LsapSolver::with_backend(backend),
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

/// A reusable solver: keeps its scratch buffers between calls, so solving many matrices of
/// similar size allocates only on the first call (and [`LsapSolver::solve_into`] not at all
/// after that).
///
/// # Example
/// ```
/// use circumspect_episode::{LsapSolver, Objective};
/// let mut solver = LsapSolver::new();
/// let (mut rows, mut cols) = ([0_usize; 2], [0_usize; 2]);
/// for costs in [[1.0_f32, 2.0, 2.0, 1.0], [5.0, 1.0, 1.0, 5.0]] {
///     solver.solve_into(&costs, 2, 2, Objective::Minimize, &mut rows, &mut cols)?;
///     assert_eq!(rows, [0, 1]);
/// }
/// assert_eq!(cols, [1, 0]);
/// # Ok::<(), circumspect_episode::EpisodeError>(())
/// ```
#[derive(Clone, Debug, Default)]
pub struct LsapSolver {
    /// Working matrix, `n_rows × n_cols` with `n_rows <= n_cols` (transposed and/or negated).
    cost: Vec<f64>,
    /// Row duals.
    u: Vec<f64>,
    /// Column duals.
    v: Vec<f64>,
    /// Tentative shortest-path cost to each column in the current Dijkstra sweep.
    shortest: Vec<f64>,
    /// Predecessor row of each column on the shortest-path tree.
    path: Vec<usize>,
    /// Column matched to each row, or `NONE`.
    col4row: Vec<usize>,
    /// Row matched to each column, or `NONE`.
    row4col: Vec<usize>,
    /// Columns not yet scanned in this sweep first, scanned ones after `num_remaining`.
    remaining: Vec<usize>,
    /// For transposed problems: caller's row → caller's column, to emit rows in order.
    col_for_caller_row: Vec<usize>,
    /// Rows left unmatched by the initialisation, to be added by Dijkstra sweeps.
    free_rows: Vec<usize>,
    /// Rows that column reduction matched to exactly one column (reduction transfer).
    unique: Vec<bool>,
    /// Vector instruction set of the fixed-width path, detected at construction.
    backend: small::Backend,
    /// The fixed-width path's working matrices.
    fixed_cost: Vec<f64>,
    /// Matrices of a chunk the fixed-width path handed back.
    declined: Vec<usize>,
}

impl LsapSolver {
    /// A solver with empty scratch buffers; they grow on first use.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A solver whose fixed-width path runs on `backend`.
    fn with_backend(backend: small::Backend) -> Self {
        Self {
            backend,
            ..Self::default()
        }
    }

    /// Solve one row-major `rows × cols` matrix; see [`linear_sum_assignment_with`].
    ///
    /// # Errors
    /// As [`linear_sum_assignment_with`].
    pub fn solve<T: CostScalar>(
        &mut self,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
    ) -> Result<Assignment, EpisodeError> {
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
    /// [`EpisodeError::Shape`] if `costs` or an output buffer has the wrong length; otherwise
    /// as [`linear_sum_assignment_with`]. On error the output buffers hold unspecified values.
    pub fn solve_into<T: CostScalar>(
        &mut self,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), EpisodeError> {
        check_matrix_len(costs.len(), 1, rows, cols)?;
        let k = rows.min(cols);
        for (what, len) in [("out_rows", out_rows.len()), ("out_cols", out_cols.len())] {
            if len != k {
                return Err(EpisodeError::Shape {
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
    /// Matrices up to [`small::MAX_WIDTH`] wide go to the fixed-width solver; it hands back
    /// what it cannot solve (invalid entries, infeasible), so errors always come from the
    /// general solver here, the lowest-numbered first.
    #[allow(clippy::too_many_arguments)] // private: matrix index plus shape plus two outputs
    fn solve_matrices<T: CostScalar>(
        &mut self,
        first: usize,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), EpisodeError> {
        let mut declined = std::mem::take(&mut self.declined);
        declined.clear();
        small::solve(
            self.backend,
            &mut self.fixed_cost,
            small::Batch {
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
            self.solve_matrix_general(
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

    /// The general solver: heap scratch, any size, and every error.
    #[allow(clippy::too_many_arguments)] // private: matrix index plus shape plus two outputs
    fn solve_matrix_general<T: CostScalar>(
        &mut self,
        matrix: usize,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), EpisodeError> {
        let transpose = cols < rows;
        let (n_rows, n_cols) = if transpose {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let all_finite = self.load(matrix, costs, rows, cols, objective, transpose)?;
        self.reset(n_rows, n_cols);
        self.free_rows.clear();
        if n_rows == n_cols && all_finite {
            jv_initialise(
                n_rows,
                &self.cost,
                &mut self.u,
                &mut self.v,
                &mut self.col4row,
                &mut self.row4col,
                &mut self.free_rows,
                &mut self.unique,
            );
        } else {
            self.free_rows.extend(0..n_rows);
        }
        if !shortest_augmenting_paths(
            &self.free_rows,
            n_cols,
            &self.cost,
            &mut self.u,
            &mut self.v,
            &mut self.shortest,
            &mut self.path,
            &mut self.col4row,
            &mut self.row4col,
            &mut self.remaining,
        ) {
            return Err(EpisodeError::Infeasible { matrix });
        }
        if transpose {
            // Working row = caller's column; emit pairs sorted by the caller's row.
            self.col_for_caller_row.clear();
            self.col_for_caller_row.resize(rows, NONE);
            for (caller_col, &caller_row) in self.col4row.iter().enumerate() {
                self.col_for_caller_row[caller_row] = caller_col;
            }
            let matched = self
                .col_for_caller_row
                .iter()
                .enumerate()
                .filter(|&(_, &c)| c != NONE);
            for ((out_r, out_c), (caller_row, &caller_col)) in
                out_rows.iter_mut().zip(out_cols.iter_mut()).zip(matched)
            {
                *out_r = caller_row;
                *out_c = caller_col;
            }
        } else {
            for (row, ((out_r, out_c), &col)) in out_rows
                .iter_mut()
                .zip(out_cols.iter_mut())
                .zip(&self.col4row)
                .enumerate()
            {
                *out_r = row;
                *out_c = col;
            }
        }
        Ok(())
    }

    /// Copy `costs` into the f64 working matrix (transposed so rows ≤ cols, negated when
    /// maximising) and reject NaN and the non-forbidding infinity. Returns whether every
    /// entry is finite (no forbidden pair).
    fn load<T: CostScalar>(
        &mut self,
        matrix: usize,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        transpose: bool,
    ) -> Result<bool, EpisodeError> {
        let sign = match objective {
            Objective::Minimize => 1.0,
            Objective::Maximize => -1.0,
        };
        self.cost.clear();
        self.cost.resize(costs.len(), 0.0);
        // Valid entries satisfy `x > -inf` after the sign flip; NaN and −inf do not.
        let mut all_valid = true;
        let mut all_finite = true;
        if transpose {
            for (r, row) in costs.chunks_exact(cols).enumerate() {
                for (c, &x) in row.iter().enumerate() {
                    let x = sign * x.to_f64();
                    all_valid &= x > f64::NEG_INFINITY;
                    all_finite &= x < f64::INFINITY;
                    self.cost[c * rows + r] = x;
                }
            }
        } else {
            for (dst, &x) in self.cost.iter_mut().zip(costs) {
                let x = sign * x.to_f64();
                all_valid &= x > f64::NEG_INFINITY;
                all_finite &= x < f64::INFINITY;
                *dst = x;
            }
        }
        if all_valid {
            return Ok(all_finite);
        }
        let bad = costs
            .iter()
            .position(|&x| {
                let x = sign * x.to_f64();
                x.is_nan() || (x.is_infinite() && x < 0.0)
            })
            .unwrap_or(0);
        Err(EpisodeError::InvalidCost {
            matrix,
            row: bad / cols,
            col: bad % cols,
            value: costs.get(bad).map_or(f64::NAN, |&x| x.to_f64()),
        })
    }

    /// Size the scratch buffers for an `n_rows × n_cols` working matrix and clear the state.
    fn reset(&mut self, n_rows: usize, n_cols: usize) {
        for (buf, len) in [(&mut self.u, n_rows), (&mut self.v, n_cols)] {
            buf.clear();
            buf.resize(len, 0.0);
        }
        self.shortest.clear();
        self.shortest.resize(n_cols, f64::INFINITY);
        for (buf, len) in [
            (&mut self.path, n_cols),
            (&mut self.col4row, n_rows),
            (&mut self.row4col, n_cols),
            (&mut self.remaining, n_cols),
        ] {
            buf.clear();
            buf.resize(len, NONE);
        }
        self.unique.clear();
        self.unique.resize(n_rows, true);
    }
}

/// Crouse's Algorithm 1 (as in SciPy's `rectangular_lsap.cpp`) on a working matrix with
/// `n_cols` columns and no more rows than columns: for each row of `rows_to_add` in turn, a
/// Dijkstra sweep over reduced costs finds the shortest augmenting path to a free column;
/// the duals are updated and the matching is flipped along the path. Returns `false` if
/// some row can reach no free column through finite entries (the problem is infeasible).
///
/// Any start works whose duals are feasible (`cost − u − v >= 0` everywhere, `= 0` on
/// matched pairs); SciPy starts from zero duals and an empty matching, and so does this
/// crate except after [`jv_initialise`]. For a rectangular problem the zero start matters:
/// it keeps `v = 0` on columns left unmatched, which makes the result optimal.
///
/// SciPy's bookkeeping is kept, with two changes that do not alter results: scanned columns
/// are swapped behind `num_remaining` instead of overwritten (the unscanned order is
/// identical), which makes the scanned set a slice and removes the `SR`/`SC` flag arrays;
/// and the row duals are updated through `row4col` of the scanned columns, which are exactly
/// the rows SciPy flags in `SR`.
#[allow(clippy::too_many_arguments)] // private: split borrows of the solver's scratch
#[allow(clippy::float_cmp)] // exact tie test, as in SciPy, picks a free column among equals
fn shortest_augmenting_paths(
    rows_to_add: &[usize],
    n_cols: usize,
    cost: &[f64],
    u: &mut [f64],
    v: &mut [f64],
    shortest: &mut [f64],
    path: &mut [usize],
    col4row: &mut [usize],
    row4col: &mut [usize],
    remaining: &mut [usize],
) -> bool {
    for &cur_row in rows_to_add {
        // Reverse order makes a constant matrix come out as the identity (SciPy #11602).
        for (it, slot) in remaining.iter_mut().enumerate() {
            *slot = n_cols - 1 - it;
        }
        shortest.fill(f64::INFINITY);
        let mut num_remaining = n_cols;
        let mut min_val = 0.0_f64;
        let mut i = cur_row;
        let sink = loop {
            let row_costs = &cost[i * n_cols..(i + 1) * n_cols];
            let u_i = u[i];
            let mut lowest = f64::INFINITY;
            let mut index = 0;
            for (it, &j) in remaining[..num_remaining].iter().enumerate() {
                let reduced = min_val + row_costs[j] - u_i - v[j];
                if reduced < shortest[j] {
                    path[j] = i;
                    shortest[j] = reduced;
                }
                // Among equal costs prefer a free column: ends the sweep sooner, which
                // matters for small-integer matrices full of ties.
                let s = shortest[j];
                if s < lowest || (s == lowest && row4col[j] == NONE) {
                    lowest = s;
                    index = it;
                }
            }
            min_val = lowest;
            if min_val == f64::INFINITY {
                return false;
            }
            let j = remaining[index];
            num_remaining -= 1;
            remaining.swap(index, num_remaining);
            if row4col[j] == NONE {
                break j;
            }
            i = row4col[j];
        };

        // Dual update over the scanned columns and the rows matched to them.
        u[cur_row] += min_val;
        for &j in &remaining[num_remaining..] {
            let delta = min_val - shortest[j];
            v[j] -= delta;
            if j != sink {
                u[row4col[j]] += delta;
            }
        }

        // Flip the matching along the path from the sink back to `cur_row`.
        let mut j = sink;
        loop {
            let i = path[j];
            row4col[j] = i;
            std::mem::swap(&mut col4row[i], &mut j);
            if i == cur_row {
                break;
            }
        }
    }
    true
}

/// Jonker and Volgenant's initialisation of a square `n × n` working matrix whose entries
/// are all finite: column reduction, reduction transfer, and two rounds of augmenting row
/// reduction (their 1987 paper; the `lap` package's `_ccrrt_dense` and `_carr_dense`).
///
/// Leaves column duals `v`, a partial matching in which every matched row's column
/// minimises `cost[i, ·] − v` over that row, the row duals `u` that make those pairs tight
/// (`u = 0` for unmatched rows, whose `cost − v` stays non-negative because `v` only falls
/// below the column minima), and the unmatched rows in `free_rows`. Those are exactly the
/// feasible-dual preconditions of [`shortest_augmenting_paths`].
#[allow(clippy::too_many_arguments)] // private: split borrows of the solver's scratch
fn jv_initialise(
    n: usize,
    cost: &[f64],
    u: &mut [f64],
    v: &mut [f64],
    col4row: &mut [usize],
    row4col: &mut [usize],
    free_rows: &mut Vec<usize>,
    unique: &mut [bool],
) {
    // Column reduction: v_j = min_i cost[i, j]; each column's argmin row claims it, the
    // highest column winning when one row is the argmin of several.
    v.fill(f64::INFINITY);
    for (i, row) in cost.chunks_exact(n).enumerate() {
        for ((v_j, row_j), &c) in v.iter_mut().zip(row4col.iter_mut()).zip(row) {
            if c < *v_j {
                *v_j = c;
                *row_j = i;
            }
        }
    }
    for j in (0..n).rev() {
        let i = row4col[j];
        if col4row[i] == NONE {
            col4row[i] = j;
        } else {
            unique[i] = false;
            row4col[j] = NONE;
        }
    }

    // Reduction transfer: a row that claimed a single column moves its slack to it.
    free_rows.clear();
    for i in 0..n {
        let j = col4row[i];
        if j == NONE {
            free_rows.push(i);
        } else if unique[i] {
            let second = cost[i * n..(i + 1) * n]
                .iter()
                .zip(v.iter())
                .enumerate()
                .filter(|&(j2, _)| j2 != j)
                .map(|(_, (&c, &v_j2))| c - v_j2)
                .fold(f64::INFINITY, f64::min);
            if second < f64::INFINITY {
                v[j] -= second;
            }
        }
    }

    // Augmenting row reduction: a free row takes its cheapest column, lowering that
    // column's dual to its second-cheapest reduced cost, and evicts the previous owner.
    for _ in 0..2 {
        let n_free = free_rows.len();
        let mut current = 0;
        let mut new_free = 0;
        let mut reductions = 0;
        while current < n_free {
            reductions += 1;
            let free_i = free_rows[current];
            current += 1;
            let row = &cost[free_i * n..(free_i + 1) * n];
            let (v1, j1_first, v2, j2) = two_cheapest(row, v);
            let mut j1 = j1_first;
            // n >= 2 with finite entries keeps v2 finite; guard the n = 1 corner anyway.
            if j2 == NONE {
                free_rows[new_free] = free_i;
                new_free += 1;
                continue;
            }
            let mut i0 = row4col[j1];
            let v1_new = v[j1] - (v2 - v1);
            let v1_lowers = v1_new < v[j1];
            if reductions < current * n {
                if v1_lowers {
                    v[j1] = v1_new;
                } else if i0 != NONE {
                    j1 = j2;
                    i0 = row4col[j2];
                }
                if i0 != NONE {
                    if v1_lowers {
                        current -= 1;
                        free_rows[current] = i0;
                    } else {
                        free_rows[new_free] = i0;
                        new_free += 1;
                    }
                }
            } else if i0 != NONE {
                free_rows[new_free] = i0;
                new_free += 1;
            }
            col4row[free_i] = j1;
            row4col[j1] = free_i;
            if i0 != NONE {
                col4row[i0] = NONE;
            }
        }
        free_rows.truncate(new_free);
    }

    for (i, u_i) in u.iter_mut().enumerate() {
        let j = col4row[i];
        *u_i = if j == NONE {
            0.0
        } else {
            cost[i * n + j] - v[j]
        };
    }
}

/// Cheapest `(v1, j1)` and second-cheapest `(v2, j2)` reduced cost `row[j] − v[j]` of one
/// row (`j2 = NONE` for a one-column row), lowest index first among equals. Selected without
/// data-dependent branches: on random costs those mispredict and dominate the run time.
fn two_cheapest(row: &[f64], v: &[f64]) -> (f64, usize, f64, usize) {
    let (mut v1, mut j1) = (row[0] - v[0], 0);
    let (mut v2, mut j2) = (f64::INFINITY, NONE);
    for (j, (&c_j, &v_j)) in row.iter().zip(v).enumerate().skip(1) {
        let c = c_j - v_j;
        let below_first = c < v1;
        let below_second = c < v2;
        let next_v2 = if below_first {
            v1
        } else if below_second {
            c
        } else {
            v2
        };
        let next_j2 = if below_first {
            j1
        } else if below_second {
            j
        } else {
            j2
        };
        v1 = if below_first { c } else { v1 };
        j1 = if below_first { j } else { j1 };
        v2 = next_v2;
        j2 = next_j2;
    }
    (v1, j1, v2, j2)
}

/// Check that `len == batch · rows · cols` (without overflow); return `rows · cols`.
fn check_matrix_len(
    len: usize,
    batch: usize,
    rows: usize,
    cols: usize,
) -> Result<usize, EpisodeError> {
    let per_matrix = rows.checked_mul(cols);
    match per_matrix.and_then(|m| m.checked_mul(batch)) {
        Some(expected) if expected == len => Ok(per_matrix.unwrap_or(0)),
        _ => Err(EpisodeError::Shape {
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
) -> Result<f64, EpisodeError> {
    if pair_rows.len() != pair_cols.len() {
        return Err(EpisodeError::Shape {
            what: "assignment cols",
            expected: format!("{} entries, one per row index", pair_rows.len()),
            got: format!("{} entries", pair_cols.len()),
        });
    }
    let mut total = 0.0;
    for (&r, &c) in pair_rows.iter().zip(pair_cols) {
        if r >= rows || c >= cols {
            return Err(EpisodeError::Shape {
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
#[allow(clippy::float_cmp)] // integer-valued costs: totals are exact
mod tests {
    use super::*;

    /// `SplitMix64`: tiny, deterministic, good enough to draw test matrices.
    struct SplitMix64(u64);

    impl SplitMix64 {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1_u64 << 53) as f64
        }

        /// Uniform integer in 0..n.
        fn below(&mut self, n: u64) -> u64 {
            self.next_u64() % n
        }
    }

    /// Exhaustive optimum over every injection of the shorter side into the longer one;
    /// `f64::INFINITY` when every complete assignment uses an infinite entry.
    fn brute_force_min(costs: &[f64], rows: usize, cols: usize) -> f64 {
        fn recurse(
            at: &dyn Fn(usize, usize) -> f64,
            depth: usize,
            short: usize,
            long: usize,
            used: u32,
            partial: f64,
            best: &mut f64,
        ) {
            if depth == short {
                *best = best.min(partial);
                return;
            }
            for j in 0..long {
                if used & (1 << j) == 0 {
                    let c = at(depth, j);
                    if c < f64::INFINITY {
                        recurse(
                            at,
                            depth + 1,
                            short,
                            long,
                            used | (1 << j),
                            partial + c,
                            best,
                        );
                    }
                }
            }
        }
        let mut best = f64::INFINITY;
        if rows <= cols {
            let at = |i: usize, j: usize| costs[i * cols + j];
            recurse(&at, 0, rows, cols, 0, 0.0, &mut best);
        } else {
            let at = |i: usize, j: usize| costs[j * cols + i];
            recurse(&at, 0, cols, rows, 0, 0.0, &mut best);
        }
        best
    }

    /// Assert `a` is a valid SciPy-shaped assignment of a `rows × cols` matrix using only
    /// finite entries, and return its total cost.
    fn checked_total(a: &Assignment, costs: &[f64], rows: usize, cols: usize) -> f64 {
        let k = rows.min(cols);
        assert_eq!(a.rows.len(), k);
        assert_eq!(a.cols.len(), k);
        assert!(
            a.rows.windows(2).all(|w| w[0] < w[1]),
            "rows not ascending: {a:?}"
        );
        assert!(a.rows.iter().all(|&r| r < rows));
        assert!(a.cols.iter().all(|&c| c < cols));
        let mut seen = vec![false; cols];
        for &c in &a.cols {
            assert!(!seen[c], "column {c} used twice: {a:?}");
            seen[c] = true;
        }
        if rows > cols {
            // Tall: every column is matched.
            assert!(seen.iter().all(|&s| s));
        } else {
            assert_eq!(a.rows, (0..rows).collect::<Vec<_>>());
        }
        let total = a.total_cost(costs, rows, cols).unwrap();
        assert!(total.is_finite(), "used a forbidden entry: {a:?}");
        total
    }

    #[derive(Clone, Copy, Debug)]
    enum Kind {
        /// Continuous uniform costs in [0, 10).
        Uniform,
        /// Integers 0..3: many ties and many optimal assignments.
        SmallIntegers,
        /// Integers 0..5 with about a third of entries +inf (often infeasible).
        Forbidden,
        /// Signed costs in [-50, 50), a few of them +inf.
        SignedSparseInf,
        /// Integers 0..4 with half the entries +inf: feasibility is a coin toss.
        DenseForbidden,
    }

    fn random_matrix(rng: &mut SplitMix64, kind: Kind, len: usize) -> Vec<f64> {
        (0..len)
            .map(|_| match kind {
                Kind::Uniform => 10.0 * rng.unit(),
                Kind::SmallIntegers => rng.below(3) as f64,
                Kind::Forbidden => {
                    if rng.below(3) == 0 {
                        f64::INFINITY
                    } else {
                        rng.below(5) as f64
                    }
                }
                Kind::DenseForbidden => {
                    if rng.below(2) == 0 {
                        f64::INFINITY
                    } else {
                        rng.below(4) as f64
                    }
                }
                Kind::SignedSparseInf => {
                    if rng.below(10) == 0 {
                        f64::INFINITY
                    } else {
                        100.0 * rng.unit() - 50.0
                    }
                }
            })
            .collect()
    }

    /// Solve on the general (heap, any-size) path, bypassing the fixed-width solver.
    fn solve_general<T: CostScalar>(
        solver: &mut LsapSolver,
        costs: &[T],
        rows: usize,
        cols: usize,
    ) -> Result<Assignment, EpisodeError> {
        let k = rows.min(cols);
        let mut a = Assignment {
            rows: vec![0; k],
            cols: vec![0; k],
        };
        solver.solve_matrix_general(
            0,
            costs,
            rows,
            cols,
            Objective::Minimize,
            &mut a.rows,
            &mut a.cols,
        )?;
        Ok(a)
    }

    #[test]
    fn fixed_width_and_general_paths_agree_up_to_the_widest_fixed_width() {
        // Every fixed width (4..32 lanes) and the first general-only width, both
        // orientations, dense, integer-tied and forbidden-entry matrices.
        // Each vector backend the CPU has (AVX-512: widths 8..32; AVX2: 4..32), and none.
        for backend in small::Backend::available() {
            agree_with_general_path(backend);
        }
    }

    fn agree_with_general_path(backend: small::Backend) {
        let mut rng = SplitMix64(0x5eed_0009);
        let mut solver = LsapSolver::with_backend(backend);
        let mut compared = 0;
        for (rows, cols) in [
            (3, 4),
            (8, 8),
            (10, 10),
            (7, 12),
            (16, 16),
            (13, 9),
            (24, 24),
            (20, 31),
            (32, 32),
            (32, 5),
            (33, 33),
        ] {
            for kind in [Kind::Uniform, Kind::SmallIntegers, Kind::Forbidden] {
                for round in 0..40 {
                    let mut costs = random_matrix(&mut rng, kind, rows * cols);
                    // Every other matrix as f32 (the rows load through the f32 path).
                    let (fast, general) = if round % 2 == 0 {
                        let costs32: Vec<f32> = costs.iter().map(|&x| x as f32).collect();
                        costs = costs32.iter().map(|&x| f64::from(x)).collect();
                        (
                            solver.solve(&costs32, rows, cols, Objective::Minimize),
                            solve_general(&mut solver, &costs32, rows, cols),
                        )
                    } else {
                        (
                            solver.solve(&costs, rows, cols, Objective::Minimize),
                            solve_general(&mut solver, &costs, rows, cols),
                        )
                    };
                    match (fast, general) {
                        (Ok(a), Ok(b)) => {
                            let (ta, tb) = (
                                checked_total(&a, &costs, rows, cols),
                                checked_total(&b, &costs, rows, cols),
                            );
                            assert!(
                                (ta - tb).abs() <= 1e-9 * (1.0 + tb.abs()),
                                "{backend:?} {rows}x{cols} {kind:?}: {ta} vs {tb}"
                            );
                            compared += 1;
                        }
                        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
                        (a, b) => panic!("{backend:?} {rows}x{cols} {kind:?}: {a:?} vs {b:?}"),
                    }
                }
            }
        }
        assert!(compared > 1000, "{backend:?}: {compared}");
    }

    #[test]
    fn every_backend_the_cpu_has_is_tested() {
        let available: Vec<_> = small::Backend::available().collect();
        assert_eq!(available.first(), Some(&small::Backend::detect()));
        #[cfg(target_arch = "x86_64")]
        {
            let expected = 1
                + usize::from(std::arch::is_x86_feature_detected!("avx2"))
                + usize::from(std::arch::is_x86_feature_detected!("avx512f"));
            assert_eq!(available.len(), expected, "{available:?}");
        }
    }

    #[test]
    fn vector_backends_return_the_same_pairs_at_every_width() {
        // Same f64 operations per lane, ties to the lowest column: identical pairs, not
        // only identical totals, for every shape up to the widest fixed width.
        let mut solvers: Vec<LsapSolver> = small::Backend::available()
            .map(LsapSolver::with_backend)
            .collect();
        solvers.pop(); // the backend that declines everything
        let mut rng = SplitMix64(0x5eed_000b);
        for n in 1..=small::MAX_WIDTH {
            for (rows, cols) in [(n, n), (n, 1 + n / 2), (1 + n / 3, n)] {
                for kind in [Kind::Uniform, Kind::SmallIntegers, Kind::Forbidden] {
                    for _ in 0..8 {
                        let costs = random_matrix(&mut rng, kind, rows * cols);
                        let costs32: Vec<f32> = costs.iter().map(|&x| x as f32).collect();
                        for objective in [Objective::Minimize, Objective::Maximize] {
                            let mut results = solvers.iter_mut().map(|s| {
                                (
                                    s.solve(&costs, rows, cols, objective),
                                    s.solve(&costs32, rows, cols, objective),
                                )
                            });
                            let Some(first) = results.next() else { return };
                            for other in results {
                                assert_eq!(
                                    format!("{first:?}"),
                                    format!("{other:?}"),
                                    "{rows}x{cols} {kind:?} {objective:?}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn matches_brute_force_on_every_shape_up_to_7x7() {
        let mut rng = SplitMix64(0x5eed_0001);
        let mut solvers: Vec<(String, LsapSolver)> = small::Backend::available()
            .map(|b| (format!("fixed-width {b:?}"), LsapSolver::with_backend(b)))
            .collect();
        let mut general_solver = LsapSolver::new();
        let (mut solved, mut infeasible) = (0_usize, 0_usize);
        for rows in 1..=7 {
            for cols in 1..=7 {
                for kind in [
                    Kind::Uniform,
                    Kind::SmallIntegers,
                    Kind::Forbidden,
                    Kind::SignedSparseInf,
                    Kind::DenseForbidden,
                ] {
                    for _ in 0..50 {
                        let costs = random_matrix(&mut rng, kind, rows * cols);
                        let best = brute_force_min(&costs, rows, cols);
                        // The fixed-width path (what `solve` takes here) on every backend,
                        // and the general one.
                        let general = solve_general(&mut general_solver, &costs, rows, cols);
                        let fast = solvers.iter_mut().map(|(path, solver)| {
                            (
                                &**path,
                                solver.solve(&costs, rows, cols, Objective::Minimize),
                            )
                        });
                        for (path, got) in fast.chain([("general", general)]) {
                            if best == f64::INFINITY {
                                assert!(
                                    matches!(got, Err(EpisodeError::Infeasible { matrix: 0 })),
                                    "{path} {rows}x{cols} {kind:?} should be infeasible: \
                                     {costs:?} -> {got:?}"
                                );
                                continue;
                            }
                            let a = got.unwrap_or_else(|e| {
                                panic!("{path} {rows}x{cols} {kind:?} {costs:?}: {e}");
                            });
                            let total = checked_total(&a, &costs, rows, cols);
                            assert!(
                                (total - best).abs() <= 1e-9 * (1.0 + best.abs()),
                                "{path} {rows}x{cols} {kind:?}: got {total}, optimum {best}; \
                                 {costs:?} {a:?}"
                            );
                        }
                        if best == f64::INFINITY {
                            infeasible += 1;
                        } else {
                            solved += 1;
                        }
                    }
                }
            }
        }
        // The generator must exercise both outcomes heavily.
        assert!(solved > 9000, "{solved}");
        assert!(infeasible > 300, "{infeasible}");
    }

    #[test]
    fn maximize_matches_brute_force_on_negated_costs() {
        let mut rng = SplitMix64(0x5eed_0002);
        for rows in 1..=6 {
            for cols in 1..=6 {
                for _ in 0..30 {
                    let mut costs = random_matrix(&mut rng, Kind::Forbidden, rows * cols);
                    // Forbidden when maximising is -inf.
                    for x in &mut costs {
                        if x.is_infinite() {
                            *x = f64::NEG_INFINITY;
                        }
                    }
                    let negated: Vec<f64> = costs.iter().map(|x| -x).collect();
                    let best = -brute_force_min(&negated, rows, cols);
                    for backend in small::Backend::available() {
                        let got = LsapSolver::with_backend(backend).solve(
                            &costs,
                            rows,
                            cols,
                            Objective::Maximize,
                        );
                        if best == f64::NEG_INFINITY {
                            assert!(matches!(got, Err(EpisodeError::Infeasible { .. })));
                            continue;
                        }
                        let a = got.unwrap();
                        let total = checked_total(&a, &negated, rows, cols);
                        assert_eq!(-total, best, "{backend:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn scipy_documentation_example() {
        let costs = [4.0_f64, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        let a = linear_sum_assignment(&costs, 3, 3).unwrap();
        assert_eq!(a.rows, [0, 1, 2]);
        assert_eq!(a.cols, [1, 0, 2]);
        assert_eq!(a.total_cost(&costs, 3, 3).unwrap(), 5.0);
    }

    #[test]
    fn constant_matrix() {
        // Rectangular (and forbidden-entry) matrices take SciPy's path: identity, as SciPy.
        for (rows, cols) in [(3, 5), (5, 3)] {
            let a = linear_sum_assignment(&vec![1.0_f32; rows * cols], rows, cols).unwrap();
            let k = rows.min(cols);
            assert_eq!(a.rows, (0..k).collect::<Vec<_>>());
            assert_eq!(a.cols, (0..k).collect::<Vec<_>>());
        }
        // Square finite matrices are initialised; any permutation is optimal.
        let costs = vec![1.0_f64; 16];
        let a = linear_sum_assignment(&costs, 4, 4).unwrap();
        assert_eq!(checked_total(&a, &costs, 4, 4), 4.0);
    }

    #[test]
    fn square_matrices_larger_than_brute_force_agree_across_both_paths() {
        // The initialised path (finite square) against the sweep-only path, forced by one
        // extra column of prohibitive cost that no optimum uses.
        let mut rng = SplitMix64(0x5eed_0005);
        for n in [8, 10, 16, 30] {
            for integer in [false, true] {
                for _ in 0..50 {
                    let square: Vec<f64> = (0..n * n)
                        .map(|_| {
                            if integer {
                                rng.below(4) as f64
                            } else {
                                rng.unit()
                            }
                        })
                        .collect();
                    let mut padded = Vec::with_capacity(n * (n + 1));
                    for row in square.chunks_exact(n) {
                        padded.extend_from_slice(row);
                        padded.push(1e6);
                    }
                    let a = linear_sum_assignment(&square, n, n).unwrap();
                    let b = linear_sum_assignment(&padded, n, n + 1).unwrap();
                    let ta = checked_total(&a, &square, n, n);
                    let tb = checked_total(&b, &padded, n, n + 1);
                    assert!((ta - tb).abs() <= 1e-9, "n {n}: {ta} vs {tb}");
                }
            }
        }
    }

    #[test]
    fn tall_matrix_returns_sorted_caller_rows() {
        // 4 rows × 2 cols; optimum picks row 3 for col 0 and row 1 for col 1.
        let costs = [9.0_f32, 9.0, 9.0, 1.0, 9.0, 9.0, 1.0, 9.0];
        let a = linear_sum_assignment(&costs, 4, 2).unwrap();
        assert_eq!(a.rows, [1, 3]);
        assert_eq!(a.cols, [1, 0]);
        assert_eq!(a.total_cost(&costs, 4, 2).unwrap(), 2.0);
    }

    #[test]
    fn f32_and_f64_agree() {
        let mut rng = SplitMix64(0x5eed_0003);
        for _ in 0..200 {
            let costs64: Vec<f64> = (0..35).map(|_| f64::from(rng.unit() as f32)).collect();
            let costs32: Vec<f32> = costs64.iter().map(|&x| x as f32).collect();
            let a64 = linear_sum_assignment(&costs64, 5, 7).unwrap();
            let a32 = linear_sum_assignment(&costs32, 5, 7).unwrap();
            assert_eq!(a64, a32);
        }
    }

    #[test]
    fn nan_and_wrong_infinity_are_errors_naming_the_entry() {
        let mut costs = vec![1.0_f64; 12];
        costs[7] = f64::NAN; // row 1, col 3 of 3×4
        for (rows, cols, row, col) in [(3, 4, 1, 3), (4, 3, 2, 1)] {
            let err = linear_sum_assignment(&costs, rows, cols).unwrap_err();
            assert!(
                matches!(err, EpisodeError::InvalidCost { matrix: 0, row: r, col: c, value }
                    if r == row && c == col && value.is_nan()),
                "{err:?}"
            );
        }
        costs[7] = f64::NEG_INFINITY;
        let err = linear_sum_assignment(&costs, 3, 4).unwrap_err();
        assert!(matches!(
            err,
            EpisodeError::InvalidCost { row: 1, col: 3, .. }
        ));
        // Maximising: -inf is forbidden (fine here), +inf is the error.
        assert!(linear_sum_assignment_with(&costs, 3, 4, Objective::Maximize).is_ok());
        costs[7] = f64::INFINITY;
        let err = linear_sum_assignment_with(&costs, 3, 4, Objective::Maximize).unwrap_err();
        assert!(matches!(
            err,
            EpisodeError::InvalidCost { row: 1, col: 3, .. }
        ));
        // NaN in f32 too.
        let err = linear_sum_assignment(&[0.0_f32, f32::NAN], 1, 2).unwrap_err();
        assert!(matches!(
            err,
            EpisodeError::InvalidCost { row: 0, col: 1, .. }
        ));
    }

    #[test]
    fn empty_and_misshapen_inputs() {
        let empty: [f64; 0] = [];
        for (rows, cols) in [(0, 0), (0, 5), (5, 0)] {
            let a = linear_sum_assignment(&empty, rows, cols).unwrap();
            assert!(a.is_empty());
        }
        assert!(matches!(
            linear_sum_assignment(&[1.0_f64; 5], 2, 3),
            Err(EpisodeError::Shape { what: "costs", .. })
        ));
        assert!(matches!(
            linear_sum_assignment(&empty, usize::MAX, 2),
            Err(EpisodeError::Shape { .. })
        ));
        let b = linear_sum_assignment_batch(&empty, 3, 0, 4).unwrap();
        assert_eq!(b.len(), 3);
        assert!(b.iter().all(Assignment::is_empty));
        let mut solver = LsapSolver::new();
        let mut short = [0_usize; 1];
        let mut ok = [0_usize; 2];
        assert!(matches!(
            solver.solve_into(
                &[1.0_f64; 4],
                2,
                2,
                Objective::Minimize,
                &mut short,
                &mut ok
            ),
            Err(EpisodeError::Shape {
                what: "out_rows",
                ..
            })
        ));
    }

    #[test]
    fn batch_matches_single_solves_in_every_parallelism_mode() {
        let mut rng = SplitMix64(0x5eed_0004);
        let (batch, rows, cols) = (300, 6, 9);
        let costs: Vec<f32> = (0..batch * rows * cols)
            .map(|_| rng.below(20) as f32)
            .collect();
        let singles: Vec<Assignment> = costs
            .chunks_exact(rows * cols)
            .map(|m| linear_sum_assignment(m, rows, cols).unwrap())
            .collect();
        assert_eq!(
            linear_sum_assignment_batch(&costs, batch, rows, cols).unwrap(),
            singles
        );
        for parallelism in [
            Parallelism::Auto,
            Parallelism::Sequential,
            Parallelism::Parallel,
        ] {
            let flat = linear_sum_assignment_batch_with(
                &costs,
                batch,
                rows,
                cols,
                Objective::Minimize,
                parallelism,
            )
            .unwrap();
            assert_eq!(flat.batch(), batch);
            assert_eq!(flat.pairs_per_matrix(), rows);
            assert_eq!(flat.to_assignments(), singles);
            let totals = flat.total_costs(&costs, rows, cols).unwrap();
            for ((t, a), m) in totals
                .iter()
                .zip(&singles)
                .zip(costs.chunks_exact(rows * cols))
            {
                assert_eq!(*t, a.total_cost(m, rows, cols).unwrap());
            }
        }
        // Every backend: its batches (matrices interleaved) equal its own one-by-one solves.
        for backend in small::Backend::available() {
            let mut solver = LsapSolver::with_backend(backend);
            let singles: Vec<Assignment> = costs
                .chunks_exact(rows * cols)
                .map(|m| solver.solve(m, rows, cols, Objective::Minimize).unwrap())
                .collect();
            for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
                let flat = solve_batch(
                    &costs,
                    batch,
                    (rows, cols),
                    Objective::Minimize,
                    parallelism,
                    backend,
                )
                .unwrap();
                assert_eq!(flat.to_assignments(), singles, "{backend:?}");
            }
        }
    }

    #[test]
    fn odd_batches_and_failures_inside_an_interleaved_group() {
        // Matrices are interleaved four at a time, a lane taking the next matrix when its
        // own is done: any of them and a lone last matrix must report their own index, and
        // an odd batch must equal one-by-one solves, on every backend (width 4 or 8 here;
        // 10 and 16 take two AVX-512 vectors).
        for backend in small::Backend::available() {
            for n in [4, 10, 16] {
                odd_batch_and_second_of_pair_failures(backend, n);
            }
        }
    }

    fn odd_batch_and_second_of_pair_failures(backend: small::Backend, n: usize) {
        let mut rng = SplitMix64(0x5eed_000a);
        let (batch, rows, cols) = (7, n, n);
        let size = n * n;
        let mut costs: Vec<f64> = (0..batch * size).map(|_| rng.unit()).collect();
        let mut solver = LsapSolver::with_backend(backend);
        let singles: Vec<Assignment> = costs
            .chunks_exact(size)
            .map(|m| solver.solve(m, rows, cols, Objective::Minimize).unwrap())
            .collect();
        let solve = |costs: &[f64], parallelism| {
            solve_batch(
                costs,
                batch,
                (rows, cols),
                Objective::Minimize,
                parallelism,
                backend,
            )
        };
        for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
            let flat = solve(&costs, parallelism).unwrap();
            assert_eq!(flat.to_assignments(), singles, "{backend:?} {n}x{n}");
        }
        costs[5 * size + 2] = f64::NAN;
        costs[6 * size..6 * size + n].fill(f64::INFINITY);
        for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
            let err = solve(&costs, parallelism).unwrap_err();
            assert!(
                matches!(
                    err,
                    EpisodeError::InvalidCost {
                        matrix: 5,
                        row: 0,
                        col: 2,
                        ..
                    }
                ),
                "{backend:?} {n}x{n}: {err:?}"
            );
        }
        costs[5 * size + 2] = 0.5;
        for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
            let err = solve(&costs, parallelism).unwrap_err();
            assert!(
                matches!(err, EpisodeError::Infeasible { matrix: 6 }),
                "{backend:?} {n}x{n}: {err:?}"
            );
        }
        // The first of a pair failing leaves the second to the fixed-width path.
        costs[6 * size..6 * size + n].fill(0.25);
        costs[4 * size..4 * size + n].fill(f64::INFINITY);
        let err = solve(&costs, Parallelism::Sequential).unwrap_err();
        assert!(
            matches!(err, EpisodeError::Infeasible { matrix: 4 }),
            "{backend:?} {n}x{n}: {err:?}"
        );
        costs[4 * size..4 * size + n].fill(0.75);
        let flat = solve(&costs, Parallelism::Sequential).unwrap();
        for (b, (got, m)) in flat
            .to_assignments()
            .iter()
            .zip(costs.chunks_exact(size))
            .enumerate()
        {
            let want = solver.solve(m, rows, cols, Objective::Minimize).unwrap();
            assert_eq!(got, &want, "{backend:?} {n}x{n} matrix {b}");
        }
    }

    #[test]
    fn interleaved_batches_with_failures_match_single_solves() {
        // Lanes take the next matrix whenever theirs is done, so results come out of
        // order inside the solver: every batch size around the lane count, with invalid and
        // infeasible matrices anywhere, must equal one-by-one solves, and fail at the
        // lowest failing matrix.
        let mut rng = SplitMix64(0x5eed_000c);
        for backend in small::Backend::available() {
            let mut solver = LsapSolver::with_backend(backend);
            // 300 12×12 and 400 10×10 matrices span several chunks (rayon tasks).
            for (batch, n) in [
                (1, 5),
                (3, 5),
                (4, 9),
                (5, 5),
                (9, 12),
                (50, 16),
                (300, 12),
                (400, 10),
            ] {
                for round in 0..6 {
                    let kind = if round % 2 == 0 {
                        Kind::Uniform
                    } else {
                        Kind::Forbidden
                    };
                    let mut costs = random_matrix(&mut rng, kind, batch * n * n);
                    if round >= 4 {
                        costs[rng.below((batch * n * n) as u64) as usize] = f64::NAN;
                    }
                    let singles: Vec<_> = costs
                        .chunks_exact(n * n)
                        .map(|m| solver.solve(m, n, n, Objective::Minimize))
                        .collect();
                    let expected = singles.iter().position(Result::is_err).map_or_else(
                        || Ok(singles.iter().flatten().cloned().collect::<Vec<_>>()),
                        |b| {
                            Err(singles[b].as_ref().unwrap_err().to_string().replacen(
                                "matrix 0",
                                &format!("matrix {b}"),
                                1,
                            ))
                        },
                    );
                    for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
                        let got = solve_batch(
                            &costs,
                            batch,
                            (n, n),
                            Objective::Minimize,
                            parallelism,
                            backend,
                        )
                        .map(|flat| flat.to_assignments())
                        .map_err(|e| e.to_string());
                        assert_eq!(got, expected, "{backend:?} batch {batch} {n}x{n}");
                    }
                }
            }
        }
    }

    #[test]
    fn batch_reports_lowest_failing_matrix() {
        for backend in small::Backend::available() {
            lowest_failing_matrix_is_reported(backend);
        }
    }

    fn lowest_failing_matrix_is_reported(backend: small::Backend) {
        let (batch, rows, cols) = (2000, 3, 3);
        let mut costs = vec![1.0_f64; batch * rows * cols];
        // Matrix 1500: NaN; matrix 700: a whole row forbidden (infeasible).
        costs[1500 * 9 + 4] = f64::NAN;
        for x in &mut costs[700 * 9 + 3..700 * 9 + 6] {
            *x = f64::INFINITY;
        }
        let solve = |costs: &[f64], parallelism| {
            solve_batch(
                costs,
                batch,
                (rows, cols),
                Objective::Minimize,
                parallelism,
                backend,
            )
        };
        for parallelism in [Parallelism::Sequential, Parallelism::Parallel] {
            let err = solve(&costs, parallelism).unwrap_err();
            assert!(
                matches!(err, EpisodeError::Infeasible { matrix: 700 }),
                "{backend:?}: {err:?}"
            );
        }
        for x in &mut costs[700 * 9 + 3..700 * 9 + 6] {
            *x = 1.0;
        }
        let err = solve(&costs, Parallelism::Parallel).unwrap_err();
        assert!(matches!(
            err,
            EpisodeError::InvalidCost {
                matrix: 1500,
                row: 1,
                col: 1,
                ..
            }
        ));
    }
}
