//! Integration tests of the scene crate: determinism, physical validity of settled scenes
//! (checked with independent parry queries and a fresh rapier world), configs, labels.

use circumspect_scene::parry::query;
use circumspect_scene::rapier3d::prelude::{ColliderBuilder, PhysicsWorld, RigidBodyBuilder};
use circumspect_scene::{
    generate_scene, generate_scenes, CameraRig, Colour, Quat, Scene, SceneConfig, SceneError,
    SceneObject, Setup, Shape, Vec3, ViewLabels,
};

fn contact_dist(
    a: &SceneObject,
    b: &(
        circumspect_scene::parry::shape::SharedShape,
        circumspect_scene::rapier3d::prelude::Pose,
    ),
    prediction: f32,
) -> Option<query::Contact> {
    let (sa, pa) = a.world_shape();
    query::contact(&pa, sa.as_ref(), &b.1, b.0.as_ref(), prediction).unwrap()
}

/// Every check of issue "physically settled scenes", on one scene.
fn assert_valid(config: &SceneConfig, scene: &Scene) {
    let n = scene.objects.len();
    assert!(
        (config.min_objects..=config.max_objects).contains(&n),
        "count {n}"
    );
    let mut pairs: Vec<(Shape, Colour)> =
        scene.objects.iter().map(|o| (o.shape, o.colour)).collect();
    pairs.sort();
    pairs.dedup();
    assert_eq!(pairs.len(), n, "(shape, colour) pairs not unique");
    for (i, o) in scene.objects.iter().enumerate() {
        assert_eq!(o.id, i);
        let p = Vec3::from_array(o.position_world);
        assert!(
            p.x.hypot(p.y) <= config.area_radius_m,
            "object {i} left the area: {p:?}"
        );
        assert!(p.z > 0.0 && p.z < 0.5, "object {i} height {p:?}");
        assert!((Quat::from_array(o.rotation).length() - 1.0).abs() < 1e-4);
    }
    // No interpenetration between objects, with the ground, or with the occluder.
    let ground = (
        circumspect_scene::parry::shape::SharedShape::cuboid(5.0, 5.0, 0.5),
        circumspect_scene::rapier3d::prelude::Pose::from_translation(Vec3::new(0.0, 0.0, -0.5)),
    );
    for (i, a) in scene.objects.iter().enumerate() {
        if let Some(c) = contact_dist(a, &ground, 0.0) {
            assert!(
                c.dist > -0.005,
                "object {i} sinks {} into the ground",
                -c.dist
            );
        }
        if let Some(occ) = &scene.occluder {
            if let Some(c) = contact_dist(a, &occ.world_shape(), 0.0) {
                assert!(
                    c.dist > -0.005,
                    "object {i} inside the occluder by {}",
                    -c.dist
                );
            }
            let p = a.position_world;
            let inside =
                (0..3).all(|k| (p[k] - occ.position_world[k]).abs() < occ.half_extents_m[k]);
            assert!(!inside, "object {i} centre inside the occluder");
        }
        for (j, b) in scene.objects.iter().enumerate().skip(i + 1) {
            if let Some(c) = contact_dist(a, &b.world_shape(), 0.0) {
                assert!(
                    c.dist > -0.005,
                    "objects {i} and {j} interpenetrate by {}",
                    -c.dist
                );
            }
        }
    }
    // rests_on pairs are real contacts with the top above the base; stacks at most two high.
    for &(top, base) in &scene.rests_on {
        let t = &scene.objects[top];
        let b = &scene.objects[base];
        let c = contact_dist(t, &b.world_shape(), 0.004)
            .unwrap_or_else(|| panic!("rests_on ({top}, {base}) not in contact"));
        assert!(c.dist < 0.004);
        assert!(
            t.position_world[2] > b.position_world[2],
            "top {top} below base {base}"
        );
        assert!(b.shape.has_flat_top(), "base {base} is a {:?}", b.shape);
        assert_eq!(scene.below(base), None, "three high at {base}");
    }
    assert!(scene.max_stack_height() <= 2);
}

/// Re-simulate a settled scene in a fresh rapier world: nothing should move.
fn max_drift_m(scene: &Scene) -> f32 {
    let mut world = PhysicsWorld {
        gravity: Vec3::new(0.0, 0.0, -9.81),
        ..PhysicsWorld::default()
    };
    world
        .colliders
        .insert(ColliderBuilder::cuboid(5.0, 5.0, 0.5).translation(Vec3::new(0.0, 0.0, -0.5)));
    if let Some(occ) = &scene.occluder {
        let [hx, hy, hz] = occ.half_extents_m;
        world.colliders.insert(
            ColliderBuilder::cuboid(hx, hy, hz).translation(Vec3::from_array(occ.position_world)),
        );
    }
    let handles: Vec<_> = scene
        .objects
        .iter()
        .map(|o| {
            let (shape, pose) = o.world_shape();
            let body = RigidBodyBuilder::dynamic()
                .pose(o.pose())
                .angular_damping(4.0)
                .linear_damping(0.5);
            let local = o.pose().inverse() * pose;
            world
                .insert(
                    body,
                    ColliderBuilder::new(shape)
                        .position(local)
                        .friction(0.8)
                        .density(500.0),
                )
                .0
        })
        .collect();
    for _ in 0..30 {
        world.step();
    }
    scene
        .objects
        .iter()
        .zip(&handles)
        .map(|(o, h)| {
            (world.bodies[*h].translation() - Vec3::from_array(o.position_world)).length()
        })
        .fold(0.0, f32::max)
}

#[test]
fn thousands_of_scenes_of_both_setups_are_physically_valid() {
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig::for_setup(setup);
        let indices: Vec<u64> = (0..1500).collect();
        let scenes = generate_scenes(&config, 11, &indices).unwrap();
        let mut stacked = 0;
        let mut max_count = 0;
        for (k, scene) in scenes.iter().enumerate() {
            let scene = scene
                .as_ref()
                .unwrap_or_else(|e| panic!("{setup:?} scene {k}: {e}"));
            assert_valid(&config, scene);
            assert_eq!(scene.occluder.is_some(), setup == Setup::Occluder);
            stacked += usize::from(!scene.rests_on.is_empty());
            max_count = max_count.max(scene.objects.len());
            if k < 100 {
                let drift = max_drift_m(scene);
                assert!(
                    drift < 0.01,
                    "{setup:?} scene {k} is not at rest: drifts {drift} m"
                );
            }
        }
        assert_eq!(max_count, config.max_objects);
        // With stack_prob 0.35 a good share of scenes holds a stack; the checks above ran on them.
        assert!(
            stacked > 300,
            "{setup:?}: only {stacked} of 1500 scenes have a stack"
        );
    }
}

#[test]
fn scene_is_a_pure_function_of_config_seed_and_index() {
    let config = SceneConfig::for_setup(Setup::Occluder);
    let indices: Vec<u64> = (100..140).collect();
    let one_by_one: Vec<Scene> = indices
        .iter()
        .map(|&i| generate_scene(&config, 5, i).unwrap())
        .collect();
    let batched: Vec<Scene> = generate_scenes(&config, 5, &indices)
        .unwrap()
        .into_iter()
        .map(Result::unwrap)
        .collect();
    assert_eq!(one_by_one, batched);
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let reversed: Vec<u64> = indices.iter().rev().copied().collect();
        let mut in_pool: Vec<Scene> = pool
            .install(|| generate_scenes(&config, 5, &reversed))
            .unwrap()
            .into_iter()
            .map(Result::unwrap)
            .collect();
        in_pool.reverse();
        // Bit for bit: compare the serialised form too (f32 bits).
        assert_eq!(
            serde_json::to_string(&in_pool).unwrap(),
            serde_json::to_string(&one_by_one).unwrap()
        );
    }
    assert_ne!(
        generate_scene(&config, 5, 100).unwrap(),
        generate_scene(&config, 6, 100).unwrap()
    );
    assert_ne!(
        generate_scene(&config, 5, 100).unwrap(),
        generate_scene(&config, 5, 101).unwrap()
    );
}

#[test]
fn cli_scene_json_is_byte_identical_across_runs_and_complete() {
    let run = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_circumspect"))
            .args([
                "scene", "--setup", "occluder", "--seed", "3", "--index", "7",
            ])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let a = run(&[]);
    let b = run(&[]);
    assert_eq!(a, b);
    let doc: serde_json::Value = serde_json::from_slice(&a).unwrap();
    let config = SceneConfig::for_setup(Setup::Occluder);
    let scene = generate_scene(&config, 3, 7).unwrap();
    assert_eq!(
        doc["objects"].as_array().unwrap().len(),
        scene.objects.len()
    );
    for key in [
        "id",
        "shape",
        "colour",
        "size",
        "position_world",
        "rotation",
    ] {
        assert!(
            doc["objects"][0].get(key).is_some(),
            "objects[0].{key} missing"
        );
    }
    assert!(doc["rests_on"].is_array());
    assert!(doc["occluder"]["half_extents_m"].is_array());
    let views = doc["views"].as_array().unwrap();
    assert_eq!(views.len(), 36);
    assert_eq!(views[0]["world_from_camera"].as_array().unwrap().len(), 4);
    assert_eq!(
        views[0]["K"][0][0].as_f64().unwrap() as f32,
        CameraRig::from_config(&config).intrinsics.fx
    );
    for key in ["position_camera_base", "uv", "in_frame"] {
        assert!(
            views[5]["objects"][0].get(key).is_some(),
            "views[5].objects[0].{key} missing"
        );
    }
    // Thread count of the process changes nothing.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_circumspect"))
        .args([
            "scene", "--setup", "occluder", "--seed", "3", "--index", "7",
        ])
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert_eq!(out.stdout, a);
}

#[test]
fn cli_rejects_bad_flags_and_configs_naming_the_problem() {
    let cases: &[(&[&str], &str)] = &[
        (&["--setup", "spiral"], "--setup"),
        (&["--min-objects", "5", "--max-objects", "4"], "min_objects"),
        (&["--max-objects", "60"], "max_objects"),
        (&["--n-views", "0"], "n_views"),
        (&["--area-radius-m", "NaN"], "area_radius_m"),
        (&["--object-size-m", "-0.1"], "object_size_m"),
        (&["--shapes", "cube,donut"], "donut"),
        (&["--resolution", "12x"], "--resolution"),
        (&["--no-such-flag"], "--no-such-flag"),
    ];
    for (args, needle) in cases {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_circumspect"))
            .arg("scene")
            .args(*args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(needle),
            "{args:?}: stderr does not name `{needle}`: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn invalid_config_is_rejected_before_any_work() {
    let config = SceneConfig {
        min_objects: 7,
        max_objects: 3,
        ..SceneConfig::default()
    };
    match generate_scene(&config, 0, 0) {
        Err(SceneError::InvalidConfig { field, .. }) => assert_eq!(field, "min_objects"),
        other => panic!("{other:?}"),
    }
    assert!(generate_scenes(&config, 0, &[0, 1]).is_err());
}

fn one_object_scene(position_world: [f32; 3]) -> Scene {
    Scene {
        seed: 0,
        index: 0,
        setup: Setup::Plain,
        objects: vec![SceneObject {
            id: 0,
            shape: Shape::Cube,
            colour: Colour::Red,
            size_m: 0.16,
            position_world,
            rotation: [0.0, 0.0, 0.0, 1.0],
        }],
        rests_on: vec![],
        occluder: None,
        attempts: 1,
    }
}

#[test]
fn labels_hand_computed_in_camera_base_frame_and_screen() {
    let rig = CameraRig::from_config(&SceneConfig {
        n_views: 4,
        ..SceneConfig::default()
    });
    // View 0 at (1.6, 0, 1): base origin (1.6, 0, 0), +y towards -x, +x towards +y.
    let labels = ViewLabels::compute(&one_object_scene([0.2, 0.3, 0.08]), &rig, 0).unwrap();
    let p = labels.objects[0].position_camera_base;
    assert!(
        (p[0] - 0.3).abs() < 1e-5 && (p[1] - 1.4).abs() < 1e-5 && (p[2] - 0.08).abs() < 1e-5,
        "{p:?}"
    );
    // View 1 at (0, 1.6, 1): +y towards -y, +x = y × z = (-1, 0, 0)... (0,-1,0)×(0,0,1) = (-1,0,0).
    let labels = ViewLabels::compute(&one_object_scene([0.2, 0.3, 0.08]), &rig, 1).unwrap();
    let p = labels.objects[0].position_camera_base;
    assert!(
        (p[0] + 0.2).abs() < 1e-5 && (p[1] - 1.3).abs() < 1e-5,
        "{p:?}"
    );
    // The scene centre projects to the principal point of every view.
    let labels = ViewLabels::compute(&one_object_scene([0.0, 0.0, 0.0]), &rig, 2).unwrap();
    let o = &labels.objects[0];
    assert!((o.uv[0] - 64.0).abs() < 1e-3 && (o.uv[1] - 64.0).abs() < 1e-3 && o.in_frame);
    // Far to the side: out of frame.
    let labels = ViewLabels::compute(&one_object_scene([0.0, 3.0, 0.0]), &rig, 0).unwrap();
    assert!(!labels.objects[0].in_frame);
    assert!(matches!(
        ViewLabels::compute(&one_object_scene([0.0; 3]), &rig, 4),
        Err(SceneError::ViewOutOfRange { .. })
    ));
}

#[test]
fn question_answers_follow_the_stacking_relation() {
    let config = SceneConfig {
        stack_prob: 1.0,
        min_objects: 4,
        max_objects: 4,
        shapes: vec![Shape::Cube, Shape::Sphere],
        ..SceneConfig::default()
    };
    let mut checked = 0;
    for index in 0..40 {
        let scene = generate_scene(&config, 1, index).unwrap();
        assert_valid(&config, &scene);
        for &(top, base) in &scene.rests_on {
            assert_eq!(scene.on_top_of(base), Some(top));
            assert_eq!(scene.below_shape(top), Some(scene.objects[base].shape));
            assert_eq!(scene.below_shape(base), None);
            checked += 1;
        }
        for o in &scene.objects {
            assert!(scene.exists(o.shape, o.colour));
        }
        assert_eq!(scene.count(), 4);
    }
    assert!(checked > 20, "only {checked} stacks");
}
