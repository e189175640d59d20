//! Integration tests of the scene crate: determinism, physical validity of settled scenes
//! (checked with independent parry queries and a fresh rapier world), configs, labels.

use circumspect_scene::parry::query;
use circumspect_scene::rapier3d::prelude::{ColliderBuilder, PhysicsWorld, RigidBodyBuilder};
use circumspect_scene::{
    generate_scene, generate_scenes, CameraRig, Colour, Quat, Scene, SceneConfig, SceneError,
    SceneObject, Setup, Shape, Vec3, ViewLabels,
};
use rayon::prelude::*;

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

/// Every check that a scene is physically settled (see the physics test below), on one scene.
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
        assert!((Quat::from_array(o.rotation_world_from_object).length() - 1.0).abs() < 1e-4);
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

/// Steps of the re-simulation: 5 s at the settling's 60 Hz, far longer than the 0.15 s
/// of stillness after which the settling lets a body sleep, so a scene that only looked
/// still for that long shows its creep here.
const RESIM_STEPS: usize = 300;
/// Time step of the re-simulation: the settling's.
const RESIM_DT_S: f32 = 1.0 / 60.0;

// Bounds on what rapier's settling achieves, each just above the value measured on
// 2026-12-16 over the whole sample of the test below (1,500 scenes of each setup, seed 11,
// every scene re-simulated for `RESIM_STEPS` steps), so that a change that settles worse
// fails the test instead of passing under a loose allowance.
/// Float gap: an object's distance to its support (its `rests_on` base, else the ground);
/// measured 1.159 mm.
const MAX_FLOAT_GAP_M: f32 = 0.0012;
/// Interpenetration of any two of objects, ground and occluder; measured 1.481 mm.
const MAX_PENETRATION_M: f32 = 0.0015;
/// Largest displacement of an object's origin at any step of the re-simulation, per shape
/// (cube, sphere, cylinder, cone, capsule, pyramid); measured 1.424, 17.26, 1.012, 0.627,
/// 103.2 and 0.381 mm. A capsule lying on the ground does not stay put in a fresh world:
/// from rest it starts rolling about its axis and keeps a steady ~0.5 rad/s (~2.6 cm/s)
/// against the damping (rapier's capsule-box contacts push it), so its drift grows with
/// `RESIM_STEPS`; balls creep too, far less.
const MAX_DRIFT_M: [f32; 6] = [0.0015, 0.018, 0.0011, 0.0007, 0.11, 0.0004];
/// Largest rotation of an object at any step of the re-simulation, per shape; measured
/// 15.87, 219.9, 6.68, 9.08, 2152 and 3.44 mrad (the capsule's is its roll).
const MAX_TURN_RAD: [f32; 6] = [0.017, 0.23, 0.007, 0.010, 2.2, 0.0036];

/// What a settled scene's state says about rest, read with parry queries and a fresh
/// rapier world.
#[derive(Debug, Clone, Copy, Default)]
struct RestStats {
    /// Largest distance of an object to its support, metres.
    float_gap_m: f32,
    /// Deepest overlap of two of objects, ground and occluder, metres.
    penetration_m: f32,
    /// Largest displacement of an object's origin over the re-simulation, metres, per
    /// shape (catalog order).
    drift_m: [f32; 6],
    /// Largest rotation of an object over the re-simulation, radians, per shape.
    turn_rad: [f32; 6],
}

impl RestStats {
    fn max(self, other: Self) -> Self {
        Self {
            float_gap_m: self.float_gap_m.max(other.float_gap_m),
            penetration_m: self.penetration_m.max(other.penetration_m),
            drift_m: std::array::from_fn(|k| self.drift_m[k].max(other.drift_m[k])),
            turn_rad: std::array::from_fn(|k| self.turn_rad[k].max(other.turn_rad[k])),
        }
    }
}

type PosedShape = (
    circumspect_scene::parry::shape::SharedShape,
    circumspect_scene::rapier3d::prelude::Pose,
);

fn overlap_m(a: &PosedShape, b: &PosedShape) -> f32 {
    query::contact(&a.1, a.0.as_ref(), &b.1, b.0.as_ref(), 0.0)
        .unwrap()
        .map_or(0.0, |c| (-c.dist).max(0.0))
}

/// Float gap and penetration of the settled poses, then a re-simulation in a fresh rapier
/// world (bodies never sleep) that should move nothing.
fn rest_stats(scene: &Scene) -> RestStats {
    let ground: PosedShape = (
        circumspect_scene::parry::shape::SharedShape::cuboid(5.0, 5.0, 0.5),
        circumspect_scene::rapier3d::prelude::Pose::from_translation(Vec3::new(0.0, 0.0, -0.5)),
    );
    let shapes: Vec<PosedShape> = scene.objects.iter().map(SceneObject::world_shape).collect();
    let occluder = scene
        .occluder
        .as_ref()
        .map(circumspect_scene::Occluder::world_shape);
    let mut stats = RestStats::default();
    for (i, a) in shapes.iter().enumerate() {
        let support = scene.below(i).map_or(&ground, |base| &shapes[base]);
        let gap = query::distance(&a.1, a.0.as_ref(), &support.1, support.0.as_ref())
            .unwrap()
            .distance;
        stats.float_gap_m = stats.float_gap_m.max(gap);
        let others = shapes
            .iter()
            .skip(i + 1)
            .chain(std::iter::once(&ground))
            .chain(&occluder);
        for b in others {
            stats.penetration_m = stats.penetration_m.max(overlap_m(a, b));
        }
    }

    let mut world = PhysicsWorld {
        gravity: Vec3::new(0.0, 0.0, -9.81),
        ..PhysicsWorld::default()
    };
    world.integration_parameters.dt = RESIM_DT_S;
    world.colliders.insert(
        ColliderBuilder::new(ground.0.clone())
            .position(ground.1)
            .friction(0.8),
    );
    if let Some(occ) = &occluder {
        world.colliders.insert(
            ColliderBuilder::new(occ.0.clone())
                .position(occ.1)
                .friction(0.8),
        );
    }
    let handles: Vec<_> = scene
        .objects
        .iter()
        .zip(&shapes)
        .map(|(o, (shape, pose))| {
            let body = RigidBodyBuilder::dynamic()
                .pose(o.pose())
                .angular_damping(4.0)
                .linear_damping(0.5)
                .can_sleep(false);
            let local = o.pose().inverse() * *pose;
            world
                .insert(
                    body,
                    ColliderBuilder::new(shape.clone())
                        .position(local)
                        .friction(0.8)
                        .restitution(0.0)
                        .density(500.0),
                )
                .0
        })
        .collect();
    for _ in 0..RESIM_STEPS {
        world.step();
        for (o, h) in scene.objects.iter().zip(&handles) {
            let body = &world.bodies[*h];
            let drift = (body.translation() - Vec3::from_array(o.position_world)).length();
            // Angle of the relative rotation from its vector part (exact near zero, where
            // the acos of a dot product loses it to rounding).
            let relative =
                *body.rotation() * Quat::from_array(o.rotation_world_from_object).inverse();
            let turn = 2.0 * relative.xyz().length().min(1.0).asin();
            let k = o.shape.index();
            stats.drift_m[k] = stats.drift_m[k].max(drift);
            stats.turn_rad[k] = stats.turn_rad[k].max(turn);
        }
    }
    stats
}

#[test]
fn thousands_of_scenes_of_both_setups_are_physically_valid() {
    let mut worst = RestStats::default();
    for setup in [Setup::Plain, Setup::Occluder] {
        let config = SceneConfig::for_setup(setup);
        let indices: Vec<u64> = (0..1500).collect();
        let scenes = generate_scenes(&config, 11, &indices).unwrap();
        let mut stacked = 0;
        let mut max_count = 0;
        let scenes: Vec<&Scene> = scenes
            .iter()
            .enumerate()
            .map(|(k, scene)| {
                scene
                    .as_ref()
                    .unwrap_or_else(|e| panic!("{setup:?} scene {k}: {e}"))
            })
            .collect();
        for scene in &scenes {
            assert_valid(&config, scene);
            assert_eq!(scene.occluder.is_some(), setup == Setup::Occluder);
            stacked += usize::from(!scene.rests_on.is_empty());
            max_count = max_count.max(scene.objects.len());
        }
        // Every scene of the sample is re-simulated (in parallel: one world per scene).
        let stats: Vec<RestStats> = scenes.par_iter().map(|s| rest_stats(s)).collect();
        for (k, s) in stats.iter().enumerate() {
            worst = worst.max(*s);
            let at = format!("{setup:?} scene {k}");
            assert!(
                s.float_gap_m <= MAX_FLOAT_GAP_M,
                "{at} floats {} m above its support",
                s.float_gap_m
            );
            assert!(
                s.penetration_m <= MAX_PENETRATION_M,
                "{at} interpenetrates by {} m",
                s.penetration_m
            );
            for shape in Shape::ALL {
                let k = shape.index();
                assert!(
                    s.drift_m[k] <= MAX_DRIFT_M[k],
                    "{at} is not at rest: a {shape:?} drifts {} m",
                    s.drift_m[k]
                );
                assert!(
                    s.turn_rad[k] <= MAX_TURN_RAD[k],
                    "{at} is not at rest: a {shape:?} turns {} rad",
                    s.turn_rad[k]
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
    eprintln!("worst over both samples: {worst:?}");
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
            rotation_world_from_object: [0.0, 0.0, 0.0, 1.0],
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
