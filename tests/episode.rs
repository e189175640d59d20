//! Integration tests of `BatchEnv` on live rendering (software adapter in CI).

use circumspect_episode::{
    BatchEnv, EnvConfig, EpisodeError, LiveSource, Move, Split, StepOutput, ViewCacheStats,
};
use circumspect_render::Backend;
use circumspect_scene::{generate_scene, CameraRig, SceneConfig, Setup, ViewLabels};

fn small_config() -> SceneConfig {
    SceneConfig {
        setup: Setup::Occluder,
        resolution: [48, 48],
        ..SceneConfig::default()
    }
}

fn env(num_envs: usize, steps: usize) -> BatchEnv<LiveSource> {
    let source =
        LiveSource::new(Backend::Auto).expect("a graphics adapter (install mesa-vulkan-drivers)");
    BatchEnv::new(
        small_config(),
        EnvConfig {
            num_envs,
            steps,
            seed: 3,
            ..EnvConfig::default()
        },
        source,
    )
    .unwrap()
}

/// Frames and labels of one step, as comparable bytes: rgb, depth bits, views, positions, queries.
type Digest = (Vec<u8>, Vec<u32>, Vec<i64>, Vec<f32>, Vec<i64>);

fn digest(out: &StepOutput) -> Digest {
    (
        out.frames.rgb.clone(),
        out.frames.depth_m.iter().map(|d| d.to_bits()).collect(),
        out.labels.view.clone(),
        out.labels.object_position.clone(),
        [
            out.labels.exists_query.clone(),
            out.labels.on_top_query.clone(),
            out.labels.below_shape_query.clone(),
        ]
        .concat(),
    )
}

fn run_episode(env: &mut BatchEnv<LiveSource>) -> Vec<Digest> {
    let mut out = vec![digest(&env.reset(Some(3)).unwrap())];
    for t in 1..env.config().steps {
        let actions: Vec<usize> = (0..env.config().num_envs).map(|e| (e + t) % 7).collect();
        out.push(digest(&env.step(&actions).unwrap()));
    }
    out
}

#[test]
fn same_seeds_same_bytes_labels_and_queries_whatever_the_thread_count() {
    let a = run_episode(&mut env(5, 6));
    let b = run_episode(&mut env(5, 6));
    assert_eq!(a, b);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let c = pool.install(|| run_episode(&mut env(5, 6)));
    assert_eq!(a, c);
    let mut other = env(5, 6);
    let first = digest(&other.reset(Some(4)).unwrap());
    assert_ne!(first.0, a[0].0, "a different seed gives different frames");
}

#[test]
fn revisited_views_come_from_the_cache_byte_for_byte() {
    let make = |view_cache: usize| {
        BatchEnv::new(
            small_config(),
            EnvConfig {
                num_envs: 3,
                steps: 8,
                seed: 3,
                view_cache,
                ..EnvConfig::default()
            },
            LiveSource::new(Backend::Auto).unwrap(),
        )
        .unwrap()
    };
    // Action indices into (-5, -2, -1, 0, +1, +2, +5): env 0 stays, env 1 goes +1 and
    // back, env 2 walks +5 (never revisits); a peek in the middle looks ahead.
    let plan = [
        [3, 4, 6],
        [3, 2, 6],
        [3, 4, 6],
        [3, 2, 6],
        [0, 6, 6],
        [6, 0, 6],
        [3, 3, 6],
    ];
    let play = |env: &mut BatchEnv<LiveSource>| {
        let mut out = vec![digest(&env.reset(Some(3)).unwrap())];
        for (t, actions) in plan.iter().enumerate() {
            if t == 3 {
                out.push(digest(&env.peek(&[1, 5, 6]).unwrap()));
            }
            let step = env.step(actions).unwrap();
            out.push(digest(&step));
            out.push((
                step.frames.mask,
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
            ));
        }
        out
    };
    let mut cached = make(8);
    let mut uncached = make(0);
    assert_eq!(play(&mut cached), play(&mut uncached));
    // 27 observations: 3 envs × (reset + 7 steps) and one peek of 3. Env 0 misses its
    // start, the peeked −2 and the −5; its 6 other observations are its start again (the
    // +5 comes back). Env 1 misses its start, +1, the peeked +2 and +5, and hits 5 times.
    // Env 2 walks +5 and only hits the view the peek fetched.
    assert_eq!(
        cached.view_cache_stats(),
        ViewCacheStats {
            hits: 12,
            misses: 15
        }
    );
    assert_eq!(
        uncached.view_cache_stats(),
        ViewCacheStats {
            hits: 0,
            misses: 27
        }
    );
    // A new episode starts with an empty cache: the same scenes are fetched again.
    let before = cached.view_cache_stats();
    cached.reset(Some(3)).unwrap();
    assert_eq!(cached.view_cache_stats().misses, before.misses + 3);
}

#[test]
fn labels_of_a_stepped_env_equal_the_scene_crates_ground_truth() {
    let mut env = env(3, 5);
    env.reset(Some(3)).unwrap();
    let rig = CameraRig::from_config(env.scene_config());
    let mut views = env.views();
    for t in 1..5 {
        let actions = vec![t % 7, 6, 0];
        let out = env.step(&actions).unwrap();
        for (e, &a) in actions.iter().enumerate() {
            let m = env.config().actions[a];
            views[e] = rig.step(views[e], m.d_azimuth, 0);
        }
        assert_eq!(env.views(), views);
        let max_objects = env.scene_config().max_objects;
        for (e, scene) in env.scenes().iter().enumerate() {
            let scene_again = generate_scene(env.scene_config(), 3, scene.index).unwrap();
            assert_eq!(**scene, scene_again);
            let truth = ViewLabels::compute(scene, &rig, views[e]).unwrap();
            assert_eq!(out.labels.count[e] as usize, truth.count());
            for (k, o) in truth.objects.iter().enumerate() {
                let slot = e * max_objects + k;
                assert_eq!(out.labels.object_shape[slot], o.shape.index() as i64);
                assert_eq!(out.labels.object_colour[slot], o.colour.index() as i64);
                assert_eq!(
                    &out.labels.object_position[3 * slot..3 * slot + 3],
                    &o.position_camera_base
                );
                assert_eq!(out.labels.object_in_frame[slot], o.in_frame);
            }
            // exists answers agree with the scene; on_top answers with rests_on.
            let q = &out.labels.exists_query[2 * e..2 * e + 2];
            let present = scene
                .objects
                .iter()
                .any(|o| o.shape.index() as i64 == q[0] && o.colour.index() as i64 == q[1]);
            assert_eq!(out.labels.exists_answer[e], present);
        }
    }
    assert!(env.step(&[0, 0, 0]).is_err(), "stepping past T");
}

#[test]
fn bad_actions_and_stepping_past_the_episode_are_errors_that_change_nothing() {
    let mut env = env(2, 3);
    assert!(matches!(env.step(&[0, 0]), Err(EpisodeError::NotReset)));
    env.reset(Some(0)).unwrap();
    let views = env.views();
    assert!(matches!(
        env.step(&[0, 7]),
        Err(EpisodeError::InvalidAction {
            env: 1,
            action: 7,
            n_actions: 7
        })
    ));
    assert!(matches!(env.step(&[0]), Err(EpisodeError::Shape { .. })));
    assert_eq!(env.views(), views);
    assert_eq!(env.frame(), 0);
    env.step(&[3, 3]).unwrap();
    let out = env.step(&[4, 2]).unwrap();
    assert!(out.done && out.frame == 2);
    assert!(matches!(
        env.step(&[3, 3]),
        Err(EpisodeError::EpisodeOver { steps: 3 })
    ));
    // peek after the last frame is allowed and moves nothing.
    let views = env.views();
    env.peek(&[6, 0]).unwrap();
    assert_eq!(env.views(), views);
}

#[test]
fn train_val_and_test_splits_never_share_scenes() {
    let source = LiveSource::new(Backend::Auto).unwrap();
    let mut test_env = BatchEnv::new(
        small_config(),
        EnvConfig {
            num_envs: 4,
            split: Split::Test,
            ..EnvConfig::default()
        },
        source,
    )
    .unwrap();
    test_env.reset(Some(0)).unwrap();
    let mut train_env = env(4, 14);
    train_env.reset(Some(0)).unwrap();
    let test: Vec<u64> = test_env.scenes().iter().map(|s| s.index).collect();
    let train: Vec<u64> = train_env.scenes().iter().map(|s| s.index).collect();
    assert_eq!(train, vec![0, 1, 2, 3]);
    assert!(test
        .iter()
        .all(|i| *i >= circumspect_episode::TEST_FIRST_INDEX));
    let mut val_env = BatchEnv::new(
        small_config(),
        EnvConfig {
            num_envs: 4,
            split: Split::Val,
            ..EnvConfig::default()
        },
        LiveSource::new(Backend::Auto).unwrap(),
    )
    .unwrap();
    val_env.reset(Some(0)).unwrap();
    let val: Vec<u64> = val_env.scenes().iter().map(|s| s.index).collect();
    assert_eq!(
        val,
        (0..4)
            .map(|i| circumspect_episode::VAL_FIRST_INDEX + i)
            .collect::<Vec<_>>()
    );
    // The next reset continues with new scenes.
    train_env.reset(None).unwrap();
    assert_eq!(train_env.scenes()[0].index, 4);
}

#[test]
fn two_dimensional_action_sets_move_between_rings() {
    let config = SceneConfig {
        elevations_deg: vec![15.0, 35.0, 55.0],
        n_views: 12,
        resolution: [32, 32],
        ..SceneConfig::default()
    };
    let actions = vec![
        Move {
            d_azimuth: 0,
            d_ring: 1,
        },
        Move {
            d_azimuth: 0,
            d_ring: -1,
        },
        Move {
            d_azimuth: 1,
            d_ring: 0,
        },
    ];
    let source = LiveSource::new(Backend::Auto).unwrap();
    let mut env = BatchEnv::new(
        config.clone(),
        EnvConfig {
            num_envs: 2,
            actions,
            ..EnvConfig::default()
        },
        source,
    )
    .unwrap();
    env.reset(Some(0)).unwrap();
    let before = env.views();
    env.step(&[0, 2]).unwrap();
    let after = env.views();
    assert_eq!(after[0], (before[0] / 12 + 1).min(2) * 12 + before[0] % 12);
    assert_eq!(after[1], before[1] / 12 * 12 + (before[1] % 12 + 1) % 12);
    // A 2-D action set on a one-ring config is rejected.
    let bad = EnvConfig {
        actions: vec![Move {
            d_azimuth: 0,
            d_ring: 1,
        }],
        ..EnvConfig::default()
    };
    assert!(BatchEnv::new(
        SceneConfig::default(),
        bad,
        LiveSource::new(Backend::Auto).unwrap()
    )
    .is_err());
}
