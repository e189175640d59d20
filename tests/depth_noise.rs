//! Depth-sensor noise end to end: the model's statistics against its written-out definition,
//! noise off by default leaving the bytes of a default config unchanged, and the seeding by
//! `(seed, scene index, view)` that makes `BatchEnv` (and `dump`, which uses the same
//! `add_depth_noise`) independent of batching.

use circumspect_episode::{BatchEnv, EnvConfig, LiveSource, StepOutput};
use circumspect_render::{Backend, Frames, RenderRequest, Renderer};
use circumspect_scene::{CameraRig, DepthNoise, Scene, SceneConfig, Setup};

/// `serde_json::to_string(&SceneConfig::default())`, as printed by `SceneConfig().to_json()`
/// of the wheel built from commit 12161ae, before `depth_noise` existed (2026-12-16): a
/// config without noise must keep reading and writing this JSON (dump manifests, shard
/// metadata and ground truth embed it).
const DEFAULT_CONFIG_JSON: &str = r#"{"setup":"plain","min_objects":3,"max_objects":6,"stack_prob":0.35,"area_radius_m":0.6,"size_jitter":0.0,"object_size_m":0.16,"occluder_size_m":[0.3,0.3,0.5],"shapes":["cube","sphere","cylinder","cone","capsule","pyramid"],"colours":["red","green","blue","yellow","cyan","magenta","orange","white"],"n_views":36,"ring_radius_m":1.6,"ring_height_m":1.0,"elevations_deg":[],"fov_y_deg":45.0,"resolution":[128,128]}"#;

/// FNV-1a over rgb, depth (f32 little-endian) and mask of `reset(seed=0)` then
/// `step([6, 2])` of `BatchEnv(2, config=SceneConfig(), steps=3, seed=0)`, computed with the
/// wheel built from commit 12161ae (before `depth_noise` existed) on [`REFERENCE_ADAPTER`].
const DEFAULT_FRAMES_FNV1A: u64 = 0x4d3f_f935_fd03_e81f;
/// The adapter (`LiveSource::describe_adapter`) that [`DEFAULT_FRAMES_FNV1A`] was computed on;
/// other adapters may round differently, so there only the adapter-independent checks run.
const REFERENCE_ADAPTER: &str = "llvmpipe (LLVM 15.0.6, 256 bits) / vulkan";

fn fnv1a(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

fn frames_fnv1a(hash: u64, frames: &Frames) -> u64 {
    let depth: Vec<u8> = frames
        .depth_m
        .iter()
        .flat_map(|z| z.to_le_bytes())
        .collect();
    fnv1a(fnv1a(fnv1a(hash, &frames.rgb), &depth), &frames.mask)
}

fn live_env(config: &SceneConfig, num_envs: usize, seed: u64) -> BatchEnv<LiveSource> {
    let source =
        LiveSource::new(Backend::Auto).expect("a graphics adapter (install mesa-vulkan-drivers)");
    BatchEnv::new(
        config.clone(),
        EnvConfig {
            num_envs,
            steps: 3,
            seed,
            ..EnvConfig::default()
        },
        source,
    )
    .unwrap()
}

/// The exact (noise-free) frames of `(scene, view)` pairs, from the renderer alone.
fn clean_frames(config: &SceneConfig, views: &[(&Scene, usize)]) -> Frames {
    let rig = CameraRig::from_config(config);
    let requests: Vec<RenderRequest<'_>> = views
        .iter()
        .map(|&(scene, view)| RenderRequest {
            scene,
            world_from_camera: rig.views[view].world_from_camera,
        })
        .collect();
    let mut renderer = Renderer::new(Backend::Auto).unwrap();
    renderer.render(&rig.intrinsics, &requests).unwrap()
}

/// The `(scene, view)` pairs an env batch observed in `out`.
fn observed<'a>(scenes: &'a [std::sync::Arc<Scene>], out: &StepOutput) -> Vec<(&'a Scene, usize)> {
    scenes
        .iter()
        .zip(&out.labels.view)
        .map(|(scene, &view)| (scene.as_ref(), usize::try_from(view).unwrap()))
        .collect()
}

/// Mean and unbiased variance, in f64.
fn mean_var(errors: &[f64]) -> (f64, f64) {
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var)
}

#[test]
fn depth_noise_statistics_match_the_model_definition_at_every_depth() {
    // Flat images have no discontinuity, so by the model every pixel gets an independent error
    // e = noisy − z with mean 0 and standard deviation σ(z) = sigma_a_m + sigma_b_per_m · z²
    // (written out here, not taken from the model's code). Rounding to quantisation_m = q
    // adds a nearly uniform, independent error: the variance becomes σ² + q²/12 (Sheppard),
    // off by terms of order exp(−2π²σ²/q²) < 1e-16 here (σ ≥ 1.37 mm, q = 1 mm).
    // Bounds, n = 512² pixels: 5 standard errors, σ_tot/√n for the mean and σ_tot²·√(2/(n−1))
    // for the variance of a Gaussian sample, 5·√(p(1−p)/n) for a dropout fraction. A correct
    // model misses one with probability < 6e-7, and the draws are seeded, so the outcome is
    // fixed; the variance bound is 1.4 % of σ², the rounding term at 0.3 m is 4.4 %.
    let (w, h) = (512, 512);
    let n = (w * h) as f64;
    let five_se = |sigma_tot: f64| {
        (
            5.0 * sigma_tot / n.sqrt(),
            5.0 * sigma_tot.powi(2) * (2.0 / (n - 1.0)).sqrt(),
        )
    };
    for quantisation_m in [0.0_f32, 0.001] {
        let noise = DepthNoise {
            sigma_a_m: 0.0012,
            sigma_b_per_m: 0.0019,
            quantisation_m,
            ..DepthNoise::default()
        };
        for (k, z) in [0.3_f32, 0.8, 1.6, 2.5, 4.0, 6.0].into_iter().enumerate() {
            let mut depth = vec![z; w * h];
            noise
                .apply(&mut depth, w, h, DepthNoise::view_seed(5, k as u64, 0))
                .unwrap();
            assert!(
                depth.iter().all(|d| *d > 0.0),
                "a flat pixel was dropped at {z} m"
            );
            let errors: Vec<f64> = depth.iter().map(|&d| f64::from(d) - f64::from(z)).collect();
            let (mean, var) = mean_var(&errors);
            let (a, b, q) = (0.0012_f64, 0.0019_f64, f64::from(quantisation_m));
            let sigma = a + b * f64::from(z).powi(2);
            let expected_var = sigma * sigma + q * q / 12.0;
            let (mean_bound, var_bound) = five_se(expected_var.sqrt());
            assert!(
                mean.abs() < mean_bound,
                "q {q}, z {z}: mean error {mean} beyond {mean_bound}"
            );
            assert!(
                (var - expected_var).abs() < var_bound,
                "q {q}, z {z}: variance {var} vs {expected_var} ± {var_bound}"
            );
            if q > 0.0 {
                for d in &depth {
                    let steps = f64::from(*d) / q;
                    assert!(
                        (steps - steps.round()).abs() < 1e-3,
                        "{d} is not a multiple of {q}"
                    );
                }
            }
        }
    }
    // Columns alternating between 1.0 m and 1.5 m: every pixel is at a jump above
    // edge_jump_m, so each is dropped with probability p, independently.
    let p = 0.3;
    let noise = DepthNoise {
        edge_dropout_prob: p,
        ..DepthNoise::default()
    };
    let mut stripes: Vec<f32> = (0..w * h)
        .map(|i| if i % 2 == 0 { 1.0 } else { 1.5 })
        .collect();
    noise.apply(&mut stripes, w, h, 11).unwrap();
    let dropped = stripes.iter().filter(|d| **d == 0.0).count() as f64 / n;
    let p = f64::from(p);
    let bound = 5.0 * (p * (1.0 - p) / n).sqrt();
    assert!(
        (dropped - p).abs() < bound,
        "dropped {dropped} vs {p} ± {bound}"
    );
}

#[test]
fn depth_noise_is_off_by_default_and_leaves_default_frames_unchanged() {
    let config = SceneConfig::default();
    assert_eq!(config.depth_noise, None);
    assert_eq!(serde_json::to_string(&config).unwrap(), DEFAULT_CONFIG_JSON);
    let mut env = live_env(&config, 2, 0);
    let adapter = env.source().describe_adapter();
    let first = env.reset(Some(0)).unwrap();
    let scenes = env.scenes();
    let second = env.step(&[6, 2]).unwrap();
    // Adapter-independent: without noise the env's frames are the renderer's, byte for byte.
    let views: Vec<(&Scene, usize)> = [&first, &second]
        .into_iter()
        .flat_map(|out| observed(&scenes, out))
        .collect();
    let clean = clean_frames(&config, &views);
    let mut depth = first.frames.depth_m.clone();
    depth.extend(&second.frames.depth_m);
    assert!(
        depth
            .iter()
            .zip(&clean.depth_m)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "noise-free env depth differs from the renderer's"
    );
    // The same bytes as before depth noise existed, on the adapter the hash was taken on.
    let hash = frames_fnv1a(
        frames_fnv1a(0xCBF2_9CE4_8422_2325, &first.frames),
        &second.frames,
    );
    if adapter == REFERENCE_ADAPTER {
        assert_eq!(
            hash, DEFAULT_FRAMES_FNV1A,
            "default frames changed on {adapter}"
        );
    } else {
        eprintln!(
            "the frame hash was taken on {REFERENCE_ADAPTER}, this is {adapter} (hash {hash:#x}): only the adapter-independent checks ran"
        );
    }
}

#[test]
fn noisy_depth_is_a_function_of_seed_scene_and_view_not_of_the_batch() {
    let config = SceneConfig {
        setup: Setup::Occluder,
        resolution: [48, 48],
        depth_noise: Some(DepthNoise::default()),
        ..SceneConfig::default()
    };
    let noise = DepthNoise::default();
    // Three envs, two envs, and three again: envs 0 and 1 see the same scenes and views.
    let run = |num_envs: usize, seed: u64| {
        let mut env = live_env(&config, num_envs, seed);
        let outs = vec![env.reset(Some(seed)).unwrap(), {
            let actions: Vec<usize> = (0..num_envs).map(|e| (e * 2 + 1) % 7).collect();
            env.step(&actions).unwrap()
        }];
        (env.scenes(), outs)
    };
    let (scenes, three) = run(3, 7);
    let (_, again) = run(3, 7);
    let (_, two) = run(2, 7);
    let px = 48 * 48;
    for (k, out) in three.iter().enumerate() {
        let bits = |f: &Frames| f.depth_m.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&out.frames),
            bits(&again[k].frames),
            "same seed, other bytes"
        );
        assert_eq!(
            bits(&out.frames)[..2 * px],
            bits(&two[k].frames)[..],
            "the batch size changed the noise"
        );
        // The definition: the renderer's exact depth, then `DepthNoise::apply` seeded with
        // `view_seed(seed, scene index, view)`, one view at a time.
        let views = observed(&scenes, out);
        let clean = clean_frames(&config, &views);
        let mut changed = 0;
        for (v, &(scene, view)) in views.iter().enumerate() {
            let mut expected = clean.depth_m[v * px..(v + 1) * px].to_vec();
            noise
                .apply(
                    &mut expected,
                    48,
                    48,
                    DepthNoise::view_seed(7, scene.index, view),
                )
                .unwrap();
            let got = &out.frames.depth_m[v * px..(v + 1) * px];
            assert!(
                got.iter()
                    .zip(&expected)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "frame {k}, env {v}: not the noise of (7, {}, {view})",
                scene.index
            );
            changed += got
                .iter()
                .zip(&clean.depth_m[v * px..])
                .filter(|(a, b)| a != b)
                .count();
        }
        assert!(
            changed > views.len() * px / 4,
            "only {changed} pixels noisy"
        );
        // Another seed (or scene, or view) draws other noise on the same exact depth.
        let (scene, view) = views[0];
        let exact = &clean.depth_m[..px];
        let noisy = |seed: u64, index: u64, view: usize| {
            let mut depth = exact.to_vec();
            noise
                .apply(&mut depth, 48, 48, DepthNoise::view_seed(seed, index, view))
                .unwrap();
            depth
        };
        let reference = noisy(7, scene.index, view);
        assert_eq!(reference, &out.frames.depth_m[..px]);
        for other in [
            noisy(8, scene.index, view),
            noisy(7, scene.index + 1, view),
            noisy(7, scene.index, view + 1),
        ] {
            let differ = other.iter().zip(&reference).filter(|(a, b)| a != b).count();
            assert!(differ > px / 4, "only {differ} pixels differ");
        }
    }
}
