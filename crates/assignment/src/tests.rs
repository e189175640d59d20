//! Tests of the solver: both paths, on every fixed-width backend the CPU has, against brute
//! force, against each other and against SciPy's documented example; errors, shapes and
//! batches in every parallelism mode.

#![allow(clippy::float_cmp)] // integer-valued costs: totals are exact

use crate::fixed_width;
use crate::*;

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
    solver: &mut AssignmentSolver,
    costs: &[T],
    rows: usize,
    cols: usize,
) -> Result<Assignment, AssignmentError> {
    let k = rows.min(cols);
    let mut a = Assignment {
        rows: vec![0; k],
        cols: vec![0; k],
    };
    solver.general.solve(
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
    for backend in fixed_width::Backend::available() {
        agree_with_general_path(backend);
    }
}

fn agree_with_general_path(backend: fixed_width::Backend) {
    let mut rng = SplitMix64(0x5eed_0009);
    let mut solver = AssignmentSolver::with_backend(backend);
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
    let available: Vec<_> = fixed_width::Backend::available().collect();
    assert_eq!(available.first(), Some(&fixed_width::Backend::detect()));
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
    let mut solvers: Vec<AssignmentSolver> = fixed_width::Backend::available()
        .map(AssignmentSolver::with_backend)
        .collect();
    solvers.pop(); // the backend that declines everything
    let mut rng = SplitMix64(0x5eed_000b);
    for n in 1..=fixed_width::MAX_WIDTH {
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
    let mut solvers: Vec<(String, AssignmentSolver)> = fixed_width::Backend::available()
        .map(|b| {
            (
                format!("fixed-width {b:?}"),
                AssignmentSolver::with_backend(b),
            )
        })
        .collect();
    let mut general_solver = AssignmentSolver::new();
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
                                matches!(got, Err(AssignmentError::Infeasible { matrix: 0 })),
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
                for backend in fixed_width::Backend::available() {
                    let got = AssignmentSolver::with_backend(backend).solve(
                        &costs,
                        rows,
                        cols,
                        Objective::Maximize,
                    );
                    if best == f64::NEG_INFINITY {
                        assert!(matches!(got, Err(AssignmentError::Infeasible { .. })));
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
            matches!(err, AssignmentError::InvalidCost { matrix: 0, row: r, col: c, value }
                if r == row && c == col && value.is_nan()),
            "{err:?}"
        );
    }
    costs[7] = f64::NEG_INFINITY;
    let err = linear_sum_assignment(&costs, 3, 4).unwrap_err();
    assert!(matches!(
        err,
        AssignmentError::InvalidCost { row: 1, col: 3, .. }
    ));
    // Maximising: -inf is forbidden (fine here), +inf is the error.
    assert!(linear_sum_assignment_with(&costs, 3, 4, Objective::Maximize).is_ok());
    costs[7] = f64::INFINITY;
    let err = linear_sum_assignment_with(&costs, 3, 4, Objective::Maximize).unwrap_err();
    assert!(matches!(
        err,
        AssignmentError::InvalidCost { row: 1, col: 3, .. }
    ));
    // NaN in f32 too.
    let err = linear_sum_assignment(&[0.0_f32, f32::NAN], 1, 2).unwrap_err();
    assert!(matches!(
        err,
        AssignmentError::InvalidCost { row: 0, col: 1, .. }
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
        Err(AssignmentError::Shape { what: "costs", .. })
    ));
    assert!(matches!(
        linear_sum_assignment(&empty, usize::MAX, 2),
        Err(AssignmentError::Shape { .. })
    ));
    let b = linear_sum_assignment_batch(&empty, 3, 0, 4).unwrap();
    assert_eq!(b.len(), 3);
    assert!(b.iter().all(Assignment::is_empty));
    let mut solver = AssignmentSolver::new();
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
        Err(AssignmentError::Shape {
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
    for backend in fixed_width::Backend::available() {
        let mut solver = AssignmentSolver::with_backend(backend);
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
    for backend in fixed_width::Backend::available() {
        for n in [4, 10, 16] {
            odd_batch_and_second_of_pair_failures(backend, n);
        }
    }
}

fn odd_batch_and_second_of_pair_failures(backend: fixed_width::Backend, n: usize) {
    let mut rng = SplitMix64(0x5eed_000a);
    let (batch, rows, cols) = (7, n, n);
    let size = n * n;
    let mut costs: Vec<f64> = (0..batch * size).map(|_| rng.unit()).collect();
    let mut solver = AssignmentSolver::with_backend(backend);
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
                AssignmentError::InvalidCost {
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
            matches!(err, AssignmentError::Infeasible { matrix: 6 }),
            "{backend:?} {n}x{n}: {err:?}"
        );
    }
    // The first of a pair failing leaves the second to the fixed-width path.
    costs[6 * size..6 * size + n].fill(0.25);
    costs[4 * size..4 * size + n].fill(f64::INFINITY);
    let err = solve(&costs, Parallelism::Sequential).unwrap_err();
    assert!(
        matches!(err, AssignmentError::Infeasible { matrix: 4 }),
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
    for backend in fixed_width::Backend::available() {
        let mut solver = AssignmentSolver::with_backend(backend);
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
    for backend in fixed_width::Backend::available() {
        lowest_failing_matrix_is_reported(backend);
    }
}

fn lowest_failing_matrix_is_reported(backend: fixed_width::Backend) {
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
            matches!(err, AssignmentError::Infeasible { matrix: 700 }),
            "{backend:?}: {err:?}"
        );
    }
    for x in &mut costs[700 * 9 + 3..700 * 9 + 6] {
        *x = 1.0;
    }
    let err = solve(&costs, Parallelism::Parallel).unwrap_err();
    assert!(matches!(
        err,
        AssignmentError::InvalidCost {
            matrix: 1500,
            row: 1,
            col: 1,
            ..
        }
    ));
}
