//! Settled scenes per second: placement + rapier settling + validity checks, one thread and
//! over all cores (parallel over scenes with rayon).

use std::time::Instant;

use circumspect_scene::{generate_scene, generate_scenes, SceneConfig, Setup};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const BATCH: u64 = 512;

fn settle(c: &mut Criterion) {
    let mut group = c.benchmark_group("settle");
    group.throughput(Throughput::Elements(BATCH));
    group.sample_size(10);
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig::for_setup(setup);
        let mut next = 0u64;
        group.bench_function(format!("{}/single_thread", setup.name()), |b| {
            b.iter(|| {
                for _ in 0..BATCH {
                    let scene = generate_scene(&config, 0, next);
                    next += 1;
                    std::hint::black_box(scene.is_ok());
                }
            });
        });
        let mut next = 1u64 << 32;
        group.bench_function(format!("{}/all_cores", setup.name()), |b| {
            b.iter(|| {
                let indices: Vec<u64> = (next..next + BATCH).collect();
                next += BATCH;
                std::hint::black_box(generate_scenes(&config, 0, &indices).map(|v| v.len()).ok());
            });
        });
    }
    group.finish();

    // A plain summary line per setup in the unit users care about.
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig::for_setup(setup);
        let n = 4096u64;
        let start = Instant::now();
        for i in 0..n / 4 {
            let _ = generate_scene(&config, 1, i);
        }
        let single = (n / 4) as f64 / start.elapsed().as_secs_f64();
        let indices: Vec<u64> = (n..2 * n).collect();
        let start = Instant::now();
        let _ = generate_scenes(&config, 1, &indices);
        let all = n as f64 / start.elapsed().as_secs_f64();
        println!(
            "settle {}: {single:.0} scenes/s single thread, {all:.0} scenes/s over {} threads",
            setup.name(),
            rayon::current_num_threads()
        );
    }
}

criterion_group!(benches, settle);
criterion_main!(benches);
