//! Hungarian-matching throughput: matrices/s for batches of 4,096 random f32 cost matrices
//! (10×10 and 16×16, uniform in [0, 1)), solved on one thread and over rayon's pool.
//!
//! `cargo bench --bench assignment`. After criterion's report, prints one matrices/s line
//! per configuration (best of several timed batches).

use std::hint::black_box;
use std::time::{Duration, Instant};

use circumspect_assignment::{
    linear_sum_assignment_batch, linear_sum_assignment_batch_with, Objective, Parallelism,
};
use criterion::{BenchmarkId, Criterion, Throughput};

const BATCH: usize = 4096;
const SIZES: [usize; 2] = [10, 16];

/// `[BATCH, n, n]` costs uniform in [0, 1) from a fixed SplitMix64 stream.
fn random_costs(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    (0..BATCH * n * n)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 40) as f32 / (1_u64 << 24) as f32
        })
        .collect()
}

/// The three solve modes measured: flat output on one thread, flat output over the pool,
/// and the `Vec<Assignment>` convenience API over the pool.
const MODES: [(&str, Option<Parallelism>); 3] = [
    ("sequential", Some(Parallelism::Sequential)),
    ("parallel", Some(Parallelism::Parallel)),
    ("parallel_vec", None),
];

fn solve(costs: &[f32], n: usize, mode: Option<Parallelism>) -> usize {
    match mode {
        Some(parallelism) => {
            linear_sum_assignment_batch_with(costs, BATCH, n, n, Objective::Minimize, parallelism)
                .map_or(0, |a| a.cols().len())
        }
        None => linear_sum_assignment_batch(costs, BATCH, n, n).map_or(0, |a| a.len()),
    }
}

/// Best-of-`repeats` seconds for one batch.
fn best_batch_seconds(costs: &[f32], n: usize, mode: Option<Parallelism>, repeats: usize) -> f64 {
    (0..repeats)
        .map(|_| {
            let start = Instant::now();
            black_box(solve(black_box(costs), n, mode));
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let inputs: Vec<(usize, Vec<f32>)> = SIZES
        .iter()
        .map(|&n| (n, random_costs(n, 0xA551_6E00 + n as u64)))
        .collect();

    let mut criterion = Criterion::default()
        .configure_from_args()
        .sample_size(30)
        .measurement_time(Duration::from_secs(3));
    for (n, costs) in &inputs {
        let mut group = criterion.benchmark_group(format!("assignment_{n}x{n}_f32_batch{BATCH}"));
        group.throughput(Throughput::Elements(BATCH as u64));
        for (name, mode) in MODES {
            group.bench_with_input(BenchmarkId::from_parameter(name), costs, |b, costs| {
                b.iter(|| solve(black_box(costs), *n, mode));
            });
        }
        group.finish();
    }
    criterion.final_summary();

    // Only when run as a benchmark, not as `cargo test --benches`.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    println!(
        "\nassignment throughput (best of 200 batches of {BATCH}, rayon threads: {})",
        rayon::current_num_threads()
    );
    for (n, costs) in &inputs {
        for (name, mode) in MODES {
            let seconds = best_batch_seconds(costs, *n, mode, 200);
            println!(
                "  {n:>2}x{n:<2} f32 {name:<13} {:>8.1} µs/batch  {:>7.1} ns/matrix  {:>6.2} M matrices/s",
                seconds * 1e6,
                seconds * 1e9 / BATCH as f64,
                BATCH as f64 / seconds / 1e6
            );
        }
    }
}
