//! The fixed-width solver's core, written once over the vector backend [`Simd`]: Crouse's
//! shortest augmenting paths (as the general solver) on stack arrays of `N` lanes, `R`
//! vectors of `S::WIDTH`, for working matrices up to `N` columns.
//!
//! Each Dijkstra step updates every column's tentative distance and predecessor with
//! vector blends, finds the minimum with a vector reduction, and keeps the column sets as
//! bit masks, so no per-column branch depends on the costs. Rows are kept by the column
//! they are matched to, with their duals, so the row a step relaxes next is found without
//! a dependent lookup. A square matrix without forbidden entries starts from
//! Jonker–Volgenant column reduction alone (`v_j = min_i c_ij`; each column's argmin row
//! claims it while still free): exact in floating point (every `c − v ≥ 0`, `= 0` on the
//! claimed pairs), so `u = 0` completes a feasible dual and the branchy reduction transfer
//! and augmenting row reduction of the general path are not needed. Rectangular matrices
//! and matrices with +inf entries start from zero duals and an empty matching, as SciPy
//! does.
//!
//! A step is one long chain of dependent instructions, so [`MAX_LOCKSTEP`] matrices of a
//! batch are solved in lockstep, one step of each in turn, and a lane whose matrix is done
//! takes the next one at once. What cannot be solved here (NaN, the non-forbidding
//! infinity, no feasible assignment) is reported as declined.

// Inlined into the backends' `#[target_feature]` entry points, to be compiled for them.
#![allow(clippy::inline_always)]

use super::simd::Simd;
use super::{Batch, CostScalar, Objective, MAX_WIDTH};
use crate::sealed::Costs;

/// Marks an unmatched row or column.
const FREE: usize = usize::MAX;

/// Hops of the flip at the end of a sweep that run unconditionally (more run only for
/// longer paths).
const FIXED_HOPS: usize = 3;

/// The low `n ≤ 32` bits set.
fn lane_mask(n: usize) -> u32 {
    if n >= 32 {
        u32::MAX
    } else {
        (1_u32 << n) - 1
    }
}

/// One matrix: its working costs and duals, the matching, and the rows still to add.
/// `N = R · S::WIDTH` lanes in `R` vectors.
///
/// Rows are kept twice over: `by_row[i]` holds working row `i` as loaded (rows
/// `≥ n_rows` are never read), and `by_col[j]` the row matched to column `j`, slot `N`
/// the row being added. A Dijkstra step scans a column and next relaxes the row matched
/// to it, so indexing rows (and their duals, `u_by_col`) by column keeps the lookup of
/// that row out of the step's chain of dependent instructions.
struct Problem<'a, S: Simd, const N: usize, const R: usize> {
    simd: S,
    /// Lanes `≥ n_cols` hold 0 and are never candidates.
    by_row: &'a mut [[f64; N]],
    /// `N + 1` rows; those of unmatched columns hold stale values and are never read.
    by_col: &'a mut [[f64; N]],
    st: &'a mut State<N>,
}

/// A problem's state besides its rows; reset from [`State::NEW`] for each matrix a lane
/// takes.
#[derive(Clone, Copy)]
struct State<const N: usize> {
    v: [f64; N],
    /// Dual of the row matched to column `j` (slot `N`: the row being added, always 0).
    u_by_col: [f64; MAX_WIDTH + 1],
    /// Column of each row; slot `MAX_WIDTH` takes writes that must go nowhere.
    col4row: [usize; MAX_WIDTH + 1],
    /// Row of each column; slot `N` holds the row being added while a sweep finishes.
    row4col: [usize; MAX_WIDTH + 1],
    /// In a sweep, the column whose row last lowered each column's distance (`N`: the
    /// row being added), as i64 bit patterns; slot `N` points to itself. Stored with
    /// masks rather than kept in registers: read only when a sweep ends. Lanes left
    /// from earlier sweeps are never read, as the path runs through columns reached in
    /// this one.
    path: [f64; MAX_WIDTH + 1],
    /// Bit `j` set for every real column `j < n_cols`.
    lanes: u32,
    /// Bit `j` set while column `j` is unmatched.
    free_cols: u32,
    transpose: bool,
    n_cols: usize,
    free_rows: [usize; N],
    n_free: usize,
    next_free: usize,
}

/// One sweep (Crouse's Algorithm 1, as the general solver) in registers: per lane, the
/// tentative distance of an unscanned column or the final one of a scanned column.
#[derive(Clone, Copy)]
pub(super) struct Sweep<S: Simd, const R: usize> {
    key: [S::F; R],
    /// Distance of the column scanned last, in every lane.
    min_val: S::F,
    /// Column whose row the next step relaxes (`N`: the row being added).
    from: usize,
    scanned: u32,
    /// Scanned columns and lanes past the last column.
    blocked: u32,
    /// Row being added.
    cur_row: usize,
}

/// What one Dijkstra step did.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Scanned a matched column; the sweep goes on.
    Continue,
    /// Reached a free column; duals updated, matching flipped.
    SweepDone,
    /// No free column reachable through finite entries.
    Infeasible,
}

/// Most matrices solved in lockstep.
const MAX_LOCKSTEP: usize = 4;

/// `body` once for each lane index `m` in `0..MAX_LOCKSTEP`, written out rather than
/// looped: with constant indices the compiler keeps each lane's sweep apart, mostly in
/// registers (a loop over the lanes measured about 25% slower).
macro_rules! each_lane {
    ($m:ident => $body:block) => {{
        {
            let $m = 0_usize;
            $body
        }
        {
            let $m = 1_usize;
            $body
        }
        {
            let $m = 2_usize;
            $body
        }
        {
            let $m = 3_usize;
            $body
        }
    }};
}

/// The matrices of `batch` solved [`MAX_LOCKSTEP`] at a time in lockstep, one Dijkstra
/// step of each in turn: a step is one long chain of dependent instructions, and the
/// other matrices' chains fill the gaps. Every scan comes before any branch on their
/// outcomes, so a mispredicted sweep end of one matrix does not throw away the others'
/// scans. A lane whose matrix is done (solved, or declined as invalid or infeasible)
/// takes the next matrix of the batch at once.
#[inline(always)]
pub(super) fn solve_fixed<T: CostScalar, S: Simd, const N: usize, const R: usize>(
    simd: S,
    scratch: &mut Vec<f64>,
    mut batch: Batch<'_, T>,
    declined: &mut Vec<usize>,
) {
    const { assert!(N == R * S::WIDTH && N <= MAX_WIDTH) };
    let first_declined = declined.len();
    let rows_per_matrix = 2 * N + 1;
    let need = MAX_LOCKSTEP * rows_per_matrix * N;
    if scratch.len() < need {
        scratch.resize(need, 0.0);
    }
    let mut blocks = scratch[..need]
        .as_chunks_mut::<N>()
        .0
        .chunks_exact_mut(rows_per_matrix);
    let mut states = [State::<N>::NEW; MAX_LOCKSTEP];
    let mut problems: [Problem<'_, S, N, R>; MAX_LOCKSTEP] = states
        .each_mut()
        .map(|st| Problem::new(simd, blocks.next().unwrap_or_default(), st));
    // Per lane: its sweep and the matrix in it.
    let mut sweeps: [Option<Sweep<S, R>>; MAX_LOCKSTEP] = [None; MAX_LOCKSTEP];
    let mut current = [0; MAX_LOCKSTEP];
    let mut next = 0;
    each_lane!(m => {
        let p = &mut problems[m];
        let lane = Lane {
            p: &mut *p,
            batch: &mut batch,
            next: &mut next,
            current: &mut current[m],
            declined,
        };
        if simd.take_next(lane) {
            sweeps[m] = p.begin();
        }
    });
    loop {
        let mut live = 0;
        each_lane!(m => {
            live += usize::from(sweeps[m].is_some());
        });
        if live == 0 {
            break;
        }
        let mut scans = [(0, 0.0); MAX_LOCKSTEP];
        each_lane!(m => {
            if let Some(sweep) = &mut sweeps[m] {
                scans[m] = problems[m].scan(sweep);
            }
        });
        each_lane!(m => {
            if let Some(sweep) = &mut sweeps[m] {
                let p = &mut problems[m];
                let done = match p.advance(sweep, scans[m]) {
                    Step::Continue => false,
                    Step::SweepDone => {
                        sweeps[m] = p.begin();
                        if sweeps[m].is_none() {
                            batch.write(p, current[m]);
                        }
                        sweeps[m].is_none()
                    }
                    Step::Infeasible => {
                        declined.push(current[m]);
                        true
                    }
                };
                if done {
                    let lane = Lane {
                        p: &mut *p,
                        batch: &mut batch,
                        next: &mut next,
                        current: &mut current[m],
                        declined,
                    };
                    sweeps[m] = if simd.take_next(lane) { p.begin() } else { None };
                }
            }
        });
    }
    declined[first_declined..].sort_unstable();
}

/// A lane of the lockstep to refill: its problem, the batch, the next matrix to take
/// and the one the lane holds, and where declined matrices go.
pub(super) struct Lane<'p, 'a, 'b, T, S: Simd, const N: usize, const R: usize> {
    p: &'p mut Problem<'a, S, N, R>,
    batch: &'p mut Batch<'b, T>,
    next: &'p mut usize,
    current: &'p mut usize,
    declined: &'p mut Vec<usize>,
}

/// Load the next matrix of the batch (from `*next` on) that needs a sweep into the
/// lane, its index into `current`; `false` when the batch is used up. Matrices that
/// fail to load go to `declined`; those solved by the start alone are written out.
#[inline(always)]
pub(super) fn take_next<T: CostScalar, S: Simd, const N: usize, const R: usize>(
    Lane {
        p,
        batch,
        next,
        current,
        declined,
    }: Lane<'_, '_, '_, T, S, N, R>,
) -> bool {
    let per_matrix = batch.rows * batch.cols;
    while let Some(costs) = batch
        .costs
        .get(*next * per_matrix..(*next + 1) * per_matrix)
    {
        let b = *next;
        *next += 1;
        *p.st = State::NEW;
        if !p.load(costs, batch.rows, batch.cols, batch.objective) {
            declined.push(b);
            continue;
        }
        if p.st.next_free < p.st.n_free {
            *current = b;
            return true;
        }
        batch.write(p, b);
    }
    false
}

impl<T> Batch<'_, T> {
    /// Write the pairs of matrix `b`, solved in `p`.
    #[inline(always)]
    fn write<S: Simd, const N: usize, const R: usize>(
        &mut self,
        p: &Problem<'_, S, N, R>,
        b: usize,
    ) {
        let k = self.rows.min(self.cols);
        p.write(
            &mut self.out_rows[b * k..(b + 1) * k],
            &mut self.out_cols[b * k..(b + 1) * k],
        );
    }
}

impl<const N: usize> State<N> {
    const NEW: Self = Self {
        v: [0.0; N],
        u_by_col: [0.0; MAX_WIDTH + 1],
        col4row: [FREE; MAX_WIDTH + 1],
        row4col: [FREE; MAX_WIDTH + 1],
        path: [f64::from_bits(N as u64); MAX_WIDTH + 1],
        lanes: 0,
        free_cols: 0,
        transpose: false,
        n_cols: 0,
        free_rows: [0; N],
        n_free: 0,
        next_free: 0,
    };
}

impl<'a, S: Simd, const N: usize, const R: usize> Problem<'a, S, N, R> {
    /// A problem on `2N + 1` scratch rows, before [`Self::load`].
    #[inline(always)]
    fn new(simd: S, rows: &'a mut [[f64; N]], st: &'a mut State<N>) -> Self {
        let (by_row, by_col) = rows.split_at_mut(N);
        Self {
            simd,
            by_row,
            by_col,
            st,
        }
    }

    /// Load a matrix (transposing so rows ≤ columns, negating when maximising) and
    /// initialise; `false` if an entry is NaN or the non-forbidding infinity.
    #[inline(always)]
    fn load<T: CostScalar>(
        &mut self,
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
    ) -> bool {
        let simd = self.simd;
        let transpose = cols < rows;
        let (n_rows, n_cols) = if transpose {
            (cols, rows)
        } else {
            (rows, cols)
        };
        self.st.transpose = transpose;
        self.st.n_cols = n_cols;
        self.st.lanes = lane_mask(n_cols);
        self.st.free_cols = self.st.lanes;
        let negate = matches!(objective, Objective::Maximize);
        if transpose {
            // The caller's columns become working rows, scattered here and read back
            // below.
            for row in &mut self.by_row[..n_rows] {
                *row = [0.0; N];
            }
            for (r, row) in costs.chunks_exact(cols).enumerate() {
                for (c, &x) in row.iter().enumerate() {
                    self.by_row[c][r] = x.to_f64();
                }
            }
        }
        // One pass over the rows in registers: widen, negate when maximising (as SciPy)
        // or add +0 (so no −0 is left and equal values have equal bits), check, store,
        // and take the column minima with their argmin rows (the lowest index among
        // equals; i64 bit patterns in f64 lanes) for column reduction. Valid entries
        // satisfy `x > -inf` (NaN and −inf do not); +inf forbids a pair.
        let (zero, neg_inf, pos_inf) = (
            simd.splat(0.0),
            simd.splat(f64::NEG_INFINITY),
            simd.splat(f64::INFINITY),
        );
        let (mut valid, mut finite) = (S::ALL, S::ALL);
        let mut v = [pos_inf; R];
        let mut argmin = [simd.splat_index(0); R];
        for (i, row) in self.by_row.iter_mut().enumerate().take(n_rows) {
            let row_index = simd.splat_index(i);
            for k in 0..R {
                let x = if transpose {
                    simd.load(row, k)
                } else {
                    load_source(simd, &costs[i * cols..][..cols], k)
                };
                let x = if negate {
                    simd.sub(zero, x)
                } else {
                    simd.add(x, zero)
                };
                valid &= simd.gt_bits(x, neg_inf);
                finite &= simd.lt_bits(x, pos_inf);
                simd.store(row, k, x);
                let lower = simd.lt(x, v[k]);
                v[k] = simd.select(lower, v[k], x);
                argmin[k] = simd.select(lower, argmin[k], row_index);
            }
        }
        if valid != S::ALL {
            return false;
        }
        if n_rows == n_cols && finite == S::ALL {
            self.column_reduction(v, argmin, n_rows);
        } else {
            for (i, slot) in self.st.free_rows.iter_mut().enumerate().take(n_rows) {
                *slot = i;
            }
            self.st.n_free = n_rows;
        }
        true
    }

    /// Column reduction of a square finite `n × n` problem from its column minima `v`
    /// and their argmin rows: `v` becomes the column duals (`u = 0`), and each row
    /// claims the highest column whose argmin it is. Records the unmatched rows.
    #[inline(always)]
    fn column_reduction(&mut self, v: [S::F; R], argmin: [S::F; R], n: usize) {
        let simd = self.simd;
        let mut argmin_lanes = [0.0_f64; N];
        for k in 0..R {
            simd.store(&mut self.st.v, k, v[k]);
            simd.store(&mut argmin_lanes, k, argmin[k]);
        }
        // Stores in column order, so the highest column wins; then each column checks
        // whether it won. No branch on which rows win: that is data-dependent and
        // would mispredict.
        for (j, a) in argmin_lanes.iter().enumerate().take(n) {
            self.st.col4row[a.to_bits() as usize] = j;
        }
        let mut claimed = 0_u32;
        for (j, a) in argmin_lanes.iter().enumerate().take(n) {
            let i = a.to_bits() as usize;
            let wins = self.st.col4row[i] == j;
            self.st.row4col[j] = if wins { i } else { FREE };
            claimed |= u32::from(wins) << j;
            // Copied whether or not it won: a free column's row is never read.
            self.by_col[j] = self.by_row[i];
        }
        self.st.free_cols &= !claimed;
        let mut n_free = 0;
        for i in 0..n {
            self.st.free_rows[n_free] = i;
            n_free += usize::from(self.st.col4row[i] == FREE);
        }
        self.st.n_free = n_free;
    }

    /// The sweep of the next row to add, or `None` when every row is matched.
    #[inline(always)]
    fn begin(&mut self) -> Option<Sweep<S, R>> {
        if self.st.next_free == self.st.n_free {
            return None;
        }
        let row = self.st.free_rows[self.st.next_free];
        self.st.next_free += 1;
        self.by_col[N] = self.by_row[row];
        let simd = self.simd;
        Some(Sweep {
            key: [simd.splat(f64::INFINITY); R],
            min_val: simd.splat(0.0),
            from: N,
            scanned: 0,
            blocked: !self.st.lanes,
            cur_row: row,
        })
    }

    /// The first half of a Dijkstra step, without branches: relax the columns from the
    /// row matched to column `from` and find the nearest unscanned column (a free one
    /// among equals) and its distance.
    #[inline(always)]
    fn scan(&mut self, sweep: &mut Sweep<S, R>) -> (usize, f64) {
        let simd = self.simd;
        let from = sweep.from;
        let infinity = simd.splat(f64::INFINITY);
        // (c − v) + (min − u): the cost-dependent part first, off the critical path.
        let base = simd.sub(sweep.min_val, simd.splat(self.st.u_by_col[from]));
        let from_index = simd.splat_index(from);
        let row = &self.by_col[from];
        let mut candidate = [infinity; R];
        for (k, (candidate, key)) in candidate.iter_mut().zip(&mut sweep.key).enumerate() {
            let reduced = simd.add(simd.sub(simd.load(row, k), simd.load(&self.st.v, k)), base);
            let blocked = simd.mask(sweep.blocked >> (S::WIDTH * k));
            let better = simd.lt_unless(blocked, reduced, *key);
            simd.store_where(&mut self.st.path, k, better, from_index);
            *candidate = simd.min_unless(blocked, *key, reduced, infinity);
            // Scanned lanes keep their distance for the dual update.
            *key = simd.min_unless(blocked, *key, reduced, *key);
        }
        let target = simd.min_all(candidate);
        let mut at_lowest = 0_u32;
        for (k, &c) in candidate.iter().enumerate() {
            at_lowest |= simd.eq_bits(c, target) << (S::WIDTH * k);
        }
        let free_at_lowest = at_lowest & self.st.free_cols;
        let pick = if free_at_lowest != 0 {
            free_at_lowest
        } else {
            at_lowest
        };
        sweep.min_val = target;
        (pick.trailing_zeros() as usize, simd.first(target))
    }

    /// The second half of a Dijkstra step on the outcome `(j, lowest)` of
    /// [`Self::scan`]: scan column `j`; if it is free, finish the sweep.
    #[inline(always)]
    #[allow(clippy::float_cmp)] // exact: +inf means nothing reachable
    fn advance(&mut self, sweep: &mut Sweep<S, R>, (j, lowest): (usize, f64)) -> Step {
        if lowest == f64::INFINITY {
            return Step::Infeasible;
        }
        sweep.scanned |= 1 << j;
        sweep.blocked |= 1 << j;
        if self.st.free_cols & (1 << j) == 0 {
            sweep.from = j;
            return Step::Continue;
        }
        self.finish(sweep, j, lowest);
        Step::SweepDone
    }

    /// End of a sweep at the free column `sink` at distance `min_val`: over the scanned
    /// columns `v_j −= min − d_j` and the dual of the row on `j` `+= min − d_j` (in
    /// vectors, masked), the added row's dual becomes `min`, and the matching (with the
    /// rows and duals kept by column) flips along the path from the sink.
    #[inline(always)]
    fn finish(&mut self, sweep: &Sweep<S, R>, sink: usize, min_val: f64) {
        let simd = self.simd;
        for k in 0..R {
            let scanned = simd.mask(sweep.scanned >> (S::WIDTH * k));
            let delta = simd.sub(sweep.min_val, sweep.key[k]);
            let (v, u) = (simd.load(&self.st.v, k), simd.load(&self.st.u_by_col, k));
            simd.store(
                &mut self.st.v,
                k,
                simd.select(scanned, v, simd.sub(v, delta)),
            );
            simd.store(
                &mut self.st.u_by_col,
                k,
                simd.select(scanned, u, simd.add(u, delta)),
            );
        }
        self.st.free_cols &= !(1 << sink);
        // The added row waits in slot `N` with its new dual, so every hop back from
        // the sink moves a row, its dual and its index the same way. The first hops
        // run a fixed number of times (once back at slot `N`, a hop changes nothing):
        // a loop exit on the path length, which is random, would mispredict.
        self.st.u_by_col[N] = min_val;
        self.st.row4col[N] = sweep.cur_row;
        let mut j = sink;
        let mut hop = |j: usize| {
            let from = self.st.path[j].to_bits() as usize;
            let i = self.st.row4col[from];
            self.by_col[j] = self.by_col[from];
            self.st.u_by_col[j] = self.st.u_by_col[from];
            self.st.row4col[j] = i;
            self.st.col4row[if j == N { MAX_WIDTH } else { i }] = j;
            from
        };
        for _ in 0..FIXED_HOPS {
            j = hop(j);
        }
        while j != N {
            j = hop(j);
        }
        self.st.u_by_col[N] = 0.0;
    }

    /// The pairs, rows ascending in the caller's orientation.
    #[inline(always)]
    fn write(&self, out_rows: &mut [usize], out_cols: &mut [usize]) {
        if self.st.transpose {
            // Working column = caller's row, ascending; each matched one yields a pair.
            let pairs = (0..self.st.n_cols).filter_map(|j| {
                let i = self.st.row4col[j];
                (i != FREE).then_some((j, i))
            });
            for ((out_r, out_c), (r, c)) in out_rows.iter_mut().zip(out_cols.iter_mut()).zip(pairs)
            {
                *out_r = r;
                *out_c = c;
            }
        } else {
            for (i, (out_r, out_c)) in out_rows.iter_mut().zip(out_cols.iter_mut()).enumerate() {
                *out_r = i;
                *out_c = self.st.col4row[i];
            }
        }
    }
}

/// Lanes `k·WIDTH ..` of one row of the caller's matrix, widened to f64 (0 past its end).
#[inline(always)]
fn load_source<S: Simd, T: CostScalar>(simd: S, row: &[T], k: usize) -> S::F {
    match T::slice(row) {
        Costs::F32(row) => simd.load_f32(row, k),
        Costs::F64(row) => simd.load_f64(row, k),
    }
}
