//! `BatchEnv` throughput: env-steps/s with live rendering for 64 envs, and the cost of the
//! non-rendering part of a step (labels, bookkeeping) per env-step. The main figures render
//! every view (`view_cache: 0`, fixed actions); a last line compares random actions with the
//! view cache on and off.

use std::time::Instant;

use circumspect_episode::{BatchEnv, EnvConfig, LiveSource, Queries, StepLabels};
use circumspect_render::{Backend, RenderRequest, Renderer};
use circumspect_scene::{generate_scenes, CameraRig, SceneConfig, SceneRng, Setup};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const NUM_ENVS: usize = 64;

fn step(c: &mut Criterion) {
    let scene_config = SceneConfig::for_setup(Setup::Occluder);
    let config = EnvConfig {
        num_envs: NUM_ENVS,
        steps: 14,
        view_cache: 0,
        ..EnvConfig::default()
    };
    let Ok(source) = LiveSource::new(Backend::Auto) else {
        eprintln!("step bench skipped: no graphics adapter");
        return;
    };
    let adapter = source.describe_adapter();
    let Ok(mut env) = BatchEnv::new(scene_config.clone(), config.clone(), source) else {
        return;
    };
    let actions: Vec<usize> = (0..NUM_ENVS).map(|e| e % 7).collect();
    let mut group = c.benchmark_group("step");
    group.throughput(Throughput::Elements(NUM_ENVS as u64));
    group.sample_size(20);
    let _ = env.reset(Some(0));
    group.bench_function("live_64_envs", |b| {
        b.iter(|| {
            if env.frame() + 1 >= 14 {
                let _ = env.reset(None);
            }
            std::hint::black_box(env.step(&actions).map(|o| o.frame).ok());
        });
    });

    // The parts, for the summary below.
    let rig = CameraRig::from_config(&scene_config);
    let indices: Vec<u64> = (0..NUM_ENVS as u64).collect();
    let scenes: Vec<_> = generate_scenes(&scene_config, 0, &indices)
        .map(|v| v.into_iter().filter_map(Result::ok).collect())
        .unwrap_or_default();
    let Ok(mut renderer) = Renderer::new(Backend::Auto) else {
        return;
    };
    let requests: Vec<RenderRequest<'_>> = scenes
        .iter()
        .enumerate()
        .map(|(k, scene)| RenderRequest {
            scene,
            world_from_camera: rig.views[k % rig.views.len()].world_from_camera,
        })
        .collect();
    let Ok(frames) = renderer.render(&rig.intrinsics, &requests) else {
        return;
    };
    let queries: Vec<Queries> = scenes
        .iter()
        .map(|s| Queries::draw(s, &scene_config, &mut SceneRng::new(0, s.index, 1)))
        .collect();
    let label_all = || {
        let mut labels = StepLabels::with_capacity(NUM_ENVS, scene_config.max_objects);
        let n = frames.pixels_per_view();
        for (k, scene) in scenes.iter().enumerate() {
            let _ = labels.push(
                scene,
                &rig,
                k % rig.views.len(),
                &queries[k],
                &frames.mask[k * n..(k + 1) * n],
            );
        }
        labels
    };
    group.bench_function("labels_only_64_envs", |b| {
        b.iter(|| std::hint::black_box(label_all().count.len()));
    });
    group.finish();

    let rounds = 30;
    let start = Instant::now();
    let mut steps = 0usize;
    let _ = env.reset(Some(1));
    for _ in 0..rounds {
        if env.frame() + 1 >= 14 {
            let _ = env.reset(None);
        }
        if env.step(&actions).is_ok() {
            steps += NUM_ENVS;
        }
    }
    let env_rate = steps as f64 / start.elapsed().as_secs_f64();
    let start = Instant::now();
    for _ in 0..rounds {
        let _ = renderer.render(&rig.intrinsics, &requests);
    }
    let render_s = start.elapsed().as_secs_f64() / (rounds * NUM_ENVS) as f64;
    let start = Instant::now();
    for _ in 0..rounds {
        std::hint::black_box(label_all());
    }
    let labels_s = start.elapsed().as_secs_f64() / (rounds * NUM_ENVS) as f64;
    println!(
        "step ({adapter}, {NUM_ENVS} envs, 128x128): {env_rate:.0} env-steps/s live; render {:.1} us/env-step, labels {:.2} us/env-step",
        render_s * 1e6,
        labels_s * 1e6
    );
    random_actions_with_and_without_cache(&scene_config, &config);
}

/// Env-steps/s over episodes of random actions (a fixed LCG, the same for both envs), view
/// cache off and on. The two envs take turns, episode by episode, so that drifts of a
/// shared machine hit both alike; only `step` calls are timed.
fn random_actions_with_and_without_cache(scene_config: &SceneConfig, config: &EnvConfig) {
    let mut envs = Vec::new();
    for view_cache in [0, circumspect_episode::DEFAULT_VIEW_CACHE] {
        let config = EnvConfig {
            view_cache,
            ..config.clone()
        };
        let Ok(live) = LiveSource::new(Backend::Auto) else {
            return;
        };
        let Ok(env) = BatchEnv::new(scene_config.clone(), config, live) else {
            return;
        };
        envs.push((env, 0.0f64, 0usize));
    }
    let n_actions = config.actions.len() as u64;
    for episode in 0..9u64 {
        for (env, seconds, steps) in &mut envs {
            let mut state = 0x2545_f491_4f6c_dd1d_u64 ^ episode;
            if env.reset(Some(episode)).is_err() {
                return;
            }
            for _ in 1..config.steps {
                let actions: Vec<usize> = (0..NUM_ENVS)
                    .map(|_| {
                        state = state
                            .wrapping_mul(6_364_136_223_846_793_005)
                            .wrapping_add(1);
                        ((state >> 33) % n_actions) as usize
                    })
                    .collect();
                let start = Instant::now();
                let ok = env.step(&actions).is_ok();
                // The first episode warms the device and the allocations: not counted.
                if ok && episode > 0 {
                    *seconds += start.elapsed().as_secs_f64();
                    *steps += NUM_ENVS;
                }
            }
        }
    }
    for (env, seconds, steps) in &envs {
        let stats = env.view_cache_stats();
        println!(
            "step, random actions, view_cache {}: {:.0} env-steps/s, {:.0} % of views from the cache",
            env.config().view_cache,
            *steps as f64 / seconds.max(1e-9),
            100.0 * stats.hits as f64 / (stats.hits + stats.misses).max(1) as f64
        );
    }
}

criterion_group!(benches, step);
criterion_main!(benches);
