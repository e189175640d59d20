//! The general solver: Crouse's shortest augmenting paths (as SciPy's
//! `rectangular_lsap.cpp`) on heap scratch, for matrices of any size, raising every error
//! (invalid entries, infeasible matrices) for both paths.
//!
//! Square matrices without forbidden entries first get Jonker and Volgenant's own
//! initialisation (column reduction, reduction transfer, two rounds of augmenting row
//! reduction), which on random dense matrices leaves almost no row for the Dijkstra sweeps
//! and roughly halves the time. Rectangular matrices and matrices with forbidden entries go
//! straight to the sweeps, exactly as SciPy does (column reduction would break the
//! optimality conditions of the rectangular problem, and inf − inf is NaN).

use crate::{AssignmentError, CostScalar, Objective};

/// Marks an unassigned row or column in the solver's index arrays.
const NONE: usize = usize::MAX;

/// The general solver's scratch buffers, kept between calls by [`crate::AssignmentSolver`].
#[derive(Clone, Debug, Default)]
pub(crate) struct General {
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
}

impl General {
    /// Solve one matrix (numbered `matrix` in errors) into `out_rows`/`out_cols` (each
    /// `min(rows, cols)` long; both dimensions non-zero).
    #[allow(clippy::too_many_arguments)] // private: matrix index plus shape plus two outputs
    pub(crate) fn solve<T: CostScalar>(
        &mut self,
        matrix: usize,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Result<(), AssignmentError> {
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
            return Err(AssignmentError::Infeasible { matrix });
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
    ) -> Result<bool, AssignmentError> {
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
        Err(AssignmentError::InvalidCost {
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
