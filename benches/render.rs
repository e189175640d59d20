//! Rendering throughput: views/s at 128×128 (colour + depth + mask, readback included),
//! one view per submission and batches of 36, 64 and 256 views per submission.
//!
//! `cargo bench --bench render`. Set `CIRCUMSPECT_BACKEND=gl` to measure the GL backend.

use std::time::{Duration, Instant};

use circumspect_render::{Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{generate_scene, CameraRig, Scene, SceneConfig, Setup};
use criterion::{BenchmarkId, Criterion, Throughput};

fn scenes() -> Vec<Scene> {
    let mut scenes = Vec::new();
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig {
            setup,
            ..SceneConfig::default()
        };
        for index in 0..4 {
            scenes.push(generate_scene(&config, 0, index).expect("bench scene"));
        }
    }
    scenes
}

fn requests<'a>(scenes: &'a [Scene], rig: &CameraRig, n: usize) -> Vec<RenderRequest<'a>> {
    (0..n)
        .map(|i| RenderRequest {
            scene: &scenes[i % scenes.len()],
            world_from_camera: rig.views[(i * 5) % rig.views.len()].world_from_camera,
        })
        .collect()
}

/// Views per second over `duration`, rendering `batch` views per call.
fn views_per_second(
    renderer: &mut Renderer,
    rig: &CameraRig,
    batch: &[RenderRequest<'_>],
    duration: Duration,
) -> f64 {
    let mut frames = Frames::default();
    let start = Instant::now();
    let mut views = 0usize;
    while start.elapsed() < duration {
        renderer
            .render_into(&rig.intrinsics, batch, &mut frames)
            .expect("render");
        views += batch.len();
    }
    views as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    let mut renderer =
        Renderer::new(Backend::Auto).expect("no graphics adapter: install mesa-vulkan-drivers");
    let info = renderer.adapter_info().clone();
    println!(
        "render bench on {} ({}, {}, {})",
        info.name, info.backend, info.device_type, info.driver_info
    );
    let scenes = scenes();
    let rig = CameraRig::from_config(&SceneConfig::default());
    assert_eq!(rig.intrinsics.width, 128);

    let mut criterion = Criterion::default()
        .configure_from_args()
        .sample_size(10)
        .measurement_time(Duration::from_secs(4));
    let mut group = criterion.benchmark_group("render_128");
    for batch in [1usize, 36, 64, 256] {
        let reqs = requests(&scenes, &rig, batch);
        let mut frames = Frames::default();
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_with_input(
            BenchmarkId::new("views_per_submit", batch),
            &reqs,
            |b, reqs| {
                b.iter(|| {
                    renderer
                        .render_into(&rig.intrinsics, reqs, &mut frames)
                        .expect("render");
                });
            },
        );
    }
    group.finish();

    // A plain summary in the unit that matters, with `render` (fresh output buffers) too.
    println!(
        "\nviews/s at 128x128, colour + depth + mask incl. readback ({}):",
        info.name
    );
    let mut one = 0.0;
    for batch in [1usize, 36, 64, 256] {
        let reqs = requests(&scenes, &rig, batch);
        let rate = views_per_second(&mut renderer, &rig, &reqs, Duration::from_secs(3));
        if batch == 1 {
            one = rate;
        }
        let fresh = {
            let start = Instant::now();
            let mut views = 0;
            while start.elapsed() < Duration::from_secs(2) {
                let frames = renderer.render(&rig.intrinsics, &reqs).expect("render");
                views += frames.count;
            }
            views as f64 / start.elapsed().as_secs_f64()
        };
        println!(
            "  {batch:>3} views/submit: {rate:>8.0} views/s (render_into), {fresh:>8.0} views/s (render){}",
            if batch > 1 { format!(", {:.1}x one-per-submit", rate / one) } else { String::new() }
        );
    }
}
