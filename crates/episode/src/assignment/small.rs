//! Vectorised solver for small assignment problems (at most [`MAX_WIDTH`] columns after
//! transposition): the sizes the enumerate stream and the success rate produce.
//!
//! It runs the general solver's shortest-augmenting-path method, but on stack arrays whose
//! width `N` is a compile-time multiple of four (4, 8, 12, 16, 24 or 32 lanes), processed as
//! AVX2 vectors of four f64: each Dijkstra step updates every column's tentative distance and
//! predecessor with vector blends, finds the minimum with a vector reduction, and keeps the
//! column sets as bit masks, so no per-column branch depends on the costs. A square matrix
//! without forbidden entries starts from Jonker–Volgenant column reduction alone
//! (`v_j = min_i c_ij`; each column's argmin row claims it while still free): exact in
//! floating point (every `c − v ≥ 0`, `= 0` on the claimed pairs), so `u = 0` completes a
//! feasible dual and the branchy reduction transfer / augmenting row reduction of the general
//! path are not needed. Rectangular matrices and matrices with +inf entries start from zero
//! duals and an empty matching, as SciPy does. Costs are widened to f64, as everywhere.
//!
//! It reports no errors: a matrix holding NaN or a non-forbidding infinity, or with no
//! feasible assignment, is handed back (`Small::Declined`) to the general solver, which names
//! the problem; so is everything on a CPU without AVX2 (or not x86-64). On ties the chosen
//! optimum may differ from the general path's, never the total cost.
//!
//! `unsafe` here, with its reason: the AVX2 functions are entered only after
//! `is_x86_feature_detected!("avx2")`, and the only other `unsafe` operations are unaligned
//! loads and stores of exactly one `[f64; 4]` array.

use super::{CostScalar, Objective};

/// Widest working matrix (columns, after transposing so rows ≤ columns) solved here.
pub(super) const MAX_WIDTH: usize = 32;

/// Outcome of a fixed-width solve.
pub(super) enum Small {
    /// Solved; the output buffers hold the pairs.
    Solved,
    /// Not solved here (too wide, invalid entry, infeasible, or no AVX2): use the general
    /// solver.
    Declined,
}

/// Solve a `rows × cols` matrix into `out_rows`/`out_cols` (`min(rows, cols)` long), or
/// decline. Preconditions as `LsapSolver::solve_matrix`: lengths checked, both dims ≥ 1.
pub(super) fn solve<T: CostScalar>(
    costs: &[T],
    rows: usize,
    cols: usize,
    objective: Objective,
    out_rows: &mut [usize],
    out_cols: &mut [usize],
) -> Small {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        return avx2::solve(costs, rows, cols, objective, out_rows, out_cols);
    }
    let _ = (costs, rows, cols, objective, out_rows, out_cols);
    Small::Declined
}

/// Two same-shaped matrices at once (see `avx2::solve_pair_fixed`); each result as
/// [`solve`]'s.
pub(super) fn solve_pair<T: CostScalar>(
    costs: [&[T]; 2],
    rows: usize,
    cols: usize,
    objective: Objective,
    out_rows: [&mut [usize]; 2],
    out_cols: [&mut [usize]; 2],
) -> [Small; 2] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        return avx2::solve_pair(costs, rows, cols, objective, out_rows, out_cols);
    }
    let _ = (costs, rows, cols, objective, out_rows, out_cols);
    [Small::Declined, Small::Declined]
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // reason in the module doc: AVX2 behind runtime detection
mod avx2 {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_andnot_pd, _mm256_blendv_pd, _mm256_castpd256_pd128,
        _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_extractf128_pd, _mm256_loadu_pd, _mm256_min_pd,
        _mm256_movemask_pd, _mm256_set1_epi64x, _mm256_set1_pd, _mm256_setzero_pd,
        _mm256_storeu_pd, _mm256_sub_pd, _mm_cvtsd_f64, _mm_min_pd, _mm_min_sd, _mm_unpackhi_pd,
        _CMP_EQ_OQ, _CMP_GT_OQ, _CMP_LT_OQ,
    };

    use super::{CostScalar, Objective, Small, MAX_WIDTH};

    /// Marks an unmatched row or column.
    const FREE: usize = usize::MAX;

    pub(super) fn solve<T: CostScalar>(
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Small {
        let run = match rows.max(cols) {
            0..=4 => solve_fixed::<T, 4, 1>,
            5..=8 => solve_fixed::<T, 8, 2>,
            9..=12 => solve_fixed::<T, 12, 3>,
            13..=16 => solve_fixed::<T, 16, 4>,
            17..=24 => solve_fixed::<T, 24, 6>,
            25..=MAX_WIDTH => solve_fixed::<T, 32, 8>,
            _ => return Small::Declined,
        };
        // SAFETY: the caller checked `is_x86_feature_detected!("avx2")`.
        unsafe { run(costs, rows, cols, objective, out_rows, out_cols) }
    }

    pub(super) fn solve_pair<T: CostScalar>(
        costs: [&[T]; 2],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: [&mut [usize]; 2],
        out_cols: [&mut [usize]; 2],
    ) -> [Small; 2] {
        let run = match rows.max(cols) {
            0..=4 => solve_pair_fixed::<T, 4, 1>,
            5..=8 => solve_pair_fixed::<T, 8, 2>,
            9..=12 => solve_pair_fixed::<T, 12, 3>,
            13..=16 => solve_pair_fixed::<T, 16, 4>,
            17..=24 => solve_pair_fixed::<T, 24, 6>,
            25..=MAX_WIDTH => solve_pair_fixed::<T, 32, 8>,
            _ => return [Small::Declined, Small::Declined],
        };
        // SAFETY: the caller checked `is_x86_feature_detected!("avx2")`.
        unsafe { run(costs, rows, cols, objective, out_rows, out_cols) }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn load(lanes: &[f64; 4]) -> __m256d {
        // SAFETY: reads exactly the four f64 of `lanes`; no alignment required.
        unsafe { _mm256_loadu_pd(lanes.as_ptr()) }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn store(lanes: &mut [f64; 4], x: __m256d) {
        // SAFETY: writes exactly the four f64 of `lanes`; no alignment required.
        unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), x) }
    }

    /// Smallest of the four lanes (no NaN reaches here).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn lane_min(x: __m256d) -> f64 {
        let half = _mm_min_pd(_mm256_castpd256_pd128(x), _mm256_extractf128_pd::<1>(x));
        _mm_cvtsd_f64(_mm_min_sd(half, _mm_unpackhi_pd(half, half)))
    }

    /// Lane masks by 4-bit pattern: all bits set in the lanes whose bit is set.
    static LANE_MASKS: [[f64; 4]; 16] = {
        let mut table = [[0.0; 4]; 16];
        let mut bits = 0;
        while bits < 16 {
            let mut lane = 0;
            while lane < 4 {
                if bits & (1 << lane) != 0 {
                    table[bits][lane] = f64::from_bits(u64::MAX);
                }
                lane += 1;
            }
            bits += 1;
        }
        table
    };

    /// Four-lane views of an `N`-lane array (`N` is a multiple of four).
    fn quads<const N: usize>(a: &[f64; N]) -> &[[f64; 4]] {
        a.as_chunks::<4>().0
    }

    fn quads_mut<const N: usize>(a: &mut [f64; N]) -> &mut [[f64; 4]] {
        a.as_chunks_mut::<4>().0
    }

    /// Solver state for a working matrix of `n_rows ≤ n_cols ≤ N`.
    struct Fixed<const N: usize> {
        /// Working costs, one `N`-lane row per working row; lanes `≥ n_cols` hold 0 and are
        /// never candidates.
        cost: [[f64; N]; N],
        u: [f64; N],
        v: [f64; N],
        col4row: [usize; N],
        row4col: [usize; N],
        /// Bit `j` set for every real column `j < n_cols`.
        lanes: u32,
        /// Bit `j` set while column `j` is unmatched.
        free_cols: u32,
    }

    /// The low `n ≤ 32` bits set.
    fn lane_mask(n: usize) -> u32 {
        if n >= 32 {
            u32::MAX
        } else {
            (1_u32 << n) - 1
        }
    }

    /// One matrix in flight: its working state, the rows still to add, and the Dijkstra
    /// sweep in progress.
    struct Problem<const N: usize, const V: usize> {
        s: Fixed<N>,
        transpose: bool,
        n_cols: usize,
        free_rows: [usize; N],
        n_free: usize,
        next_free: usize,
        sweep: Sweep<N, V>,
    }

    /// State of one sweep (Crouse's Algorithm 1, as the general solver), per four-lane
    /// group in registers: tentative distances of the unscanned columns (+inf on scanned
    /// lanes and lanes past the last column), and predecessor rows as i64 bit patterns in
    /// f64 lanes (blends keep them exact).
    struct Sweep<const N: usize, const V: usize> {
        key: [__m256d; V],
        path: [__m256d; V],
        /// Distance of each scanned column: the minimum at the step it was scanned.
        dist: [f64; N],
        /// Scanned columns and lanes past the last column.
        blocked_bits: u32,
        scanned: u32,
        min_val: f64,
        /// Row whose reduced costs the next step relaxes.
        i: usize,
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

    #[target_feature(enable = "avx2")]
    fn solve_fixed<T: CostScalar, const N: usize, const V: usize>(
        costs: &[T],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: &mut [usize],
        out_cols: &mut [usize],
    ) -> Small {
        let mut p = Problem::<N, V>::new();
        if !p.load(costs, rows, cols, objective) {
            return Small::Declined;
        }
        while p.begin() {
            loop {
                match p.step() {
                    Step::Continue => {}
                    Step::SweepDone => break,
                    Step::Infeasible => return Small::Declined,
                }
            }
        }
        p.write(out_rows, out_cols);
        Small::Solved
    }

    /// Two same-shaped matrices solved in lockstep, one Dijkstra step of each in turn: a
    /// step is one long chain of dependent instructions, and the other matrix's chain fills
    /// the gaps, so a pair takes far less than twice one matrix.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)] // private: two matrices' inputs and outputs
    fn solve_pair_fixed<T: CostScalar, const N: usize, const V: usize>(
        costs: [&[T]; 2],
        rows: usize,
        cols: usize,
        objective: Objective,
        out_rows: [&mut [usize]; 2],
        out_cols: [&mut [usize]; 2],
    ) -> [Small; 2] {
        let [out_rows_a, out_rows_b] = out_rows;
        let [out_cols_a, out_cols_b] = out_cols;
        let (mut a, mut b) = (Problem::<N, V>::new(), Problem::<N, V>::new());
        if !(a.load(costs[0], rows, cols, objective) && b.load(costs[1], rows, cols, objective)) {
            return [
                solve_fixed::<T, N, V>(costs[0], rows, cols, objective, out_rows_a, out_cols_a),
                solve_fixed::<T, N, V>(costs[1], rows, cols, objective, out_rows_b, out_cols_b),
            ];
        }
        let (mut live_a, mut live_b) = (a.begin(), b.begin());
        let (mut failed_a, mut failed_b) = (false, false);
        while live_a || live_b {
            if live_a {
                match a.step() {
                    Step::Continue => {}
                    Step::SweepDone => live_a = a.begin(),
                    Step::Infeasible => (live_a, failed_a) = (false, true),
                }
            }
            if live_b {
                match b.step() {
                    Step::Continue => {}
                    Step::SweepDone => live_b = b.begin(),
                    Step::Infeasible => (live_b, failed_b) = (false, true),
                }
            }
        }
        let finish = |p: &Problem<N, V>, failed: bool, r: &mut [usize], c: &mut [usize]| {
            if failed {
                Small::Declined
            } else {
                p.write(r, c);
                Small::Solved
            }
        };
        [
            finish(&a, failed_a, out_rows_a, out_cols_a),
            finish(&b, failed_b, out_rows_b, out_cols_b),
        ]
    }

    impl<const N: usize, const V: usize> Problem<N, V> {
        /// Load (transposing so rows ≤ columns, negating when maximising) and initialise;
        /// `None` if an entry is NaN or the non-forbidding infinity.
        #[target_feature(enable = "avx2")]
        fn new() -> Self {
            const { assert!(N == 4 * V) };
            let infinity = _mm256_set1_pd(f64::INFINITY);
            Self {
                s: Fixed {
                    cost: [[0.0; N]; N],
                    u: [0.0; N],
                    v: [0.0; N],
                    col4row: [FREE; N],
                    row4col: [FREE; N],
                    lanes: 0,
                    free_cols: 0,
                },
                transpose: false,
                n_cols: 0,
                free_rows: [0; N],
                n_free: 0,
                next_free: 0,
                sweep: Sweep {
                    key: [infinity; V],
                    path: [_mm256_setzero_pd(); V],
                    dist: [0.0; N],
                    blocked_bits: 0,
                    scanned: 0,
                    min_val: 0.0,
                    i: 0,
                    cur_row: 0,
                },
            }
        }

        /// Load a matrix into a fresh [`Self::new`] (transposing so rows ≤ columns,
        /// negating when maximising) and initialise; `false` if an entry is NaN or the
        /// non-forbidding infinity.
        #[target_feature(enable = "avx2")]
        fn load<T: CostScalar>(
            &mut self,
            costs: &[T],
            rows: usize,
            cols: usize,
            objective: Objective,
        ) -> bool {
            let transpose = cols < rows;
            let (n_rows, n_cols) = if transpose {
                (cols, rows)
            } else {
                (rows, cols)
            };
            self.transpose = transpose;
            self.n_cols = n_cols;
            let s = &mut self.s;
            s.lanes = lane_mask(n_cols);
            s.free_cols = s.lanes;
            if transpose {
                for (r, row) in costs.chunks_exact(cols).enumerate() {
                    for (c, &x) in row.iter().enumerate() {
                        s.cost[c][r] = x.to_f64();
                    }
                }
            } else {
                for (dst, row) in s.cost.iter_mut().zip(costs.chunks_exact(cols)) {
                    let (src_quads, tail) = row.as_chunks::<4>();
                    for (d, q) in quads_mut(dst).iter_mut().zip(src_quads) {
                        *d = [q[0].to_f64(), q[1].to_f64(), q[2].to_f64(), q[3].to_f64()];
                    }
                    let done = 4 * src_quads.len();
                    for (d, &x) in dst[done..].iter_mut().zip(tail) {
                        *d = x.to_f64();
                    }
                }
            }
            // Maximising negates (as SciPy). Valid entries then satisfy `x > -inf` (NaN
            // and −inf do not); +inf forbids a pair.
            let negate = matches!(objective, Objective::Maximize);
            let (neg_inf, pos_inf) = (
                _mm256_set1_pd(f64::NEG_INFINITY),
                _mm256_set1_pd(f64::INFINITY),
            );
            let (mut valid, mut finite) = (0b1111, 0b1111);
            for row in &mut s.cost[..n_rows] {
                for quad in quads_mut(row) {
                    let mut x = load(quad);
                    if negate {
                        x = _mm256_sub_pd(_mm256_setzero_pd(), x);
                        store(quad, x);
                    }
                    valid &= _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(x, neg_inf));
                    finite &= _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(x, pos_inf));
                }
            }
            if valid != 0b1111 {
                return false;
            }
            self.n_free = if n_rows == n_cols && finite == 0b1111 {
                s.column_reduction::<V>(n_rows, &mut self.free_rows)
            } else {
                for (i, slot) in self.free_rows.iter_mut().enumerate().take(n_rows) {
                    *slot = i;
                }
                n_rows
            };
            true
        }

        /// Start the sweep of the next row to add; `false` when every row is matched.
        #[target_feature(enable = "avx2")]
        fn begin(&mut self) -> bool {
            if self.next_free == self.n_free {
                return false;
            }
            let row = self.free_rows[self.next_free];
            self.next_free += 1;
            let sweep = &mut self.sweep;
            sweep.key = [_mm256_set1_pd(f64::INFINITY); V];
            sweep.path = [_mm256_setzero_pd(); V];
            sweep.blocked_bits = !self.s.lanes;
            sweep.scanned = 0;
            sweep.min_val = 0.0;
            sweep.i = row;
            sweep.cur_row = row;
            true
        }

        /// One Dijkstra step of the current sweep: relax the columns from row `i`, scan the
        /// nearest unscanned column (a free one among equals); if it is free, finish the
        /// sweep (dual update, flip of the matching along the path).
        #[target_feature(enable = "avx2")]
        #[allow(clippy::float_cmp)] // exact: +inf means nothing reachable
        fn step(&mut self) -> Step {
            let (s, sweep) = (&mut self.s, &mut self.sweep);
            let i = sweep.i;
            let infinity = _mm256_set1_pd(f64::INFINITY);
            // (c − v) + (min − u_i): the cost-dependent part first, off the critical path.
            let base = _mm256_sub_pd(_mm256_set1_pd(sweep.min_val), _mm256_set1_pd(s.u[i]));
            let row_index = _mm256_castsi256_pd(_mm256_set1_epi64x(i as i64));
            let mut lowest = infinity;
            let (row, v) = (quads(&s.cost[i]), quads(&s.v));
            for k in 0..V {
                let reduced = _mm256_add_pd(_mm256_sub_pd(load(&row[k]), load(&v[k])), base);
                let blocked =
                    load(&LANE_MASKS[((sweep.blocked_bits >> (4 * k)) & 0b1111) as usize]);
                let better =
                    _mm256_andnot_pd(blocked, _mm256_cmp_pd::<_CMP_LT_OQ>(reduced, sweep.key[k]));
                sweep.path[k] = _mm256_blendv_pd(sweep.path[k], row_index, better);
                sweep.key[k] =
                    _mm256_blendv_pd(_mm256_min_pd(sweep.key[k], reduced), infinity, blocked);
                lowest = _mm256_min_pd(lowest, sweep.key[k]);
            }
            let lowest = lane_min(lowest);
            if lowest == f64::INFINITY {
                return Step::Infeasible;
            }
            let target = _mm256_set1_pd(lowest);
            let mut at_lowest = 0_u32;
            for k in 0..V {
                let equal = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(sweep.key[k], target));
                at_lowest |= (equal as u32) << (4 * k);
            }
            let free_at_lowest = at_lowest & s.free_cols;
            let pick = if free_at_lowest != 0 {
                free_at_lowest
            } else {
                at_lowest
            };
            let j = pick.trailing_zeros() as usize;
            sweep.min_val = lowest;
            sweep.dist[j] = lowest;
            sweep.scanned |= 1 << j;
            sweep.blocked_bits |= 1 << j;
            if s.free_cols & (1 << j) == 0 {
                sweep.i = s.row4col[j];
                return Step::Continue;
            }
            let (sink, min_val, cur_row) = (j, lowest, sweep.cur_row);
            let mut path_lanes = [0.0_f64; N];
            for (p_q, &p) in quads_mut(&mut path_lanes).iter_mut().zip(&sweep.path) {
                store(p_q, p);
            }

            // Dual update over the scanned columns and the rows matched to them.
            s.u[cur_row] += min_val;
            let mut rest = sweep.scanned;
            while rest != 0 {
                let j = rest.trailing_zeros() as usize;
                rest &= rest - 1;
                let delta = min_val - sweep.dist[j];
                s.v[j] -= delta;
                if j != sink {
                    s.u[s.row4col[j]] += delta;
                }
            }

            // Flip the matching along the path from the sink back to `cur_row`.
            s.free_cols &= !(1 << sink);
            let mut j = sink;
            loop {
                let i = path_lanes[j].to_bits() as usize;
                s.row4col[j] = i;
                std::mem::swap(&mut s.col4row[i], &mut j);
                if i == cur_row {
                    break;
                }
            }
            Step::SweepDone
        }

        /// The pairs, rows ascending in the caller's orientation.
        fn write(&self, out_rows: &mut [usize], out_cols: &mut [usize]) {
            if self.transpose {
                // Working column = caller's row, ascending; each matched one yields a pair.
                let pairs = (0..self.n_cols).filter_map(|j| {
                    let i = self.s.row4col[j];
                    (i != FREE).then_some((j, i))
                });
                for ((out_r, out_c), (r, c)) in
                    out_rows.iter_mut().zip(out_cols.iter_mut()).zip(pairs)
                {
                    *out_r = r;
                    *out_c = c;
                }
            } else {
                for (i, (out_r, out_c)) in out_rows.iter_mut().zip(out_cols.iter_mut()).enumerate()
                {
                    *out_r = i;
                    *out_c = self.s.col4row[i];
                }
            }
        }
    }

    impl<const N: usize> Fixed<N> {
        /// Column reduction of a square finite `n × n` problem: `v_j` is the minimum of
        /// column `j`, and the argmin row (lowest index among equals) of each column, taken
        /// from the last column down, claims it if that row is still free. Writes the
        /// unmatched rows to `free_rows` and returns their number.
        #[target_feature(enable = "avx2")]
        fn column_reduction<const V: usize>(
            &mut self,
            n: usize,
            free_rows: &mut [usize; N],
        ) -> usize {
            const { assert!(N == 4 * V) };
            // Column minima and argmin rows (as i64 bit patterns in f64 lanes, so blends
            // keep them exact), in registers over the rows.
            let mut v = [_mm256_setzero_pd(); V];
            let mut argmin = [_mm256_setzero_pd(); V];
            let first = quads(&self.cost[0]);
            for k in 0..V {
                v[k] = load(&first[k]);
            }
            for i in 1..n {
                let row = quads(&self.cost[i]);
                let row_index = _mm256_castsi256_pd(_mm256_set1_epi64x(i as i64));
                for k in 0..V {
                    let c = load(&row[k]);
                    let lower = _mm256_cmp_pd::<_CMP_LT_OQ>(c, v[k]);
                    v[k] = _mm256_blendv_pd(v[k], c, lower);
                    argmin[k] = _mm256_blendv_pd(argmin[k], row_index, lower);
                }
            }
            let mut argmin_lanes = [0.0_f64; N];
            {
                let (dst_v, dst_a) = (quads_mut(&mut self.v), quads_mut(&mut argmin_lanes));
                for k in 0..V {
                    store(&mut dst_v[k], v[k]);
                    store(&mut dst_a[k], argmin[k]);
                }
            }
            // Each row claims the highest column whose argmin it is. Built from bit masks,
            // without branches: which rows win is data-dependent and would mispredict.
            let mut columns_of = [0_u32; N];
            for j in 0..n {
                columns_of[argmin_lanes[j].to_bits() as usize] |= 1 << j;
            }
            // Slot `MAX_WIDTH` takes the writes of rows that claim nothing.
            let mut row4col = [FREE; MAX_WIDTH + 1];
            for (i, (&columns, col)) in columns_of.iter().zip(self.col4row.iter_mut()).enumerate() {
                let claims = columns != 0;
                let j = (31 - columns.leading_zeros().min(31)) as usize;
                *col = if claims { j } else { FREE };
                row4col[if claims { j } else { MAX_WIDTH }] = i;
                self.free_cols &= !(u32::from(claims) << (j % 32));
            }
            self.row4col.copy_from_slice(&row4col[..N]);
            let mut n_free = 0;
            for i in 0..n {
                free_rows[n_free] = i;
                n_free += usize::from(self.col4row[i] == FREE);
            }
            n_free
        }
    }
}
