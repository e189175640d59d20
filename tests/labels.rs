//! The labels of the seven question streams against answers computed here from the
//! geometry alone: the ring's camera-base frame and the pinhole projection written out,
//! parry contact and distance queries on the settled shapes, and the renderer's instance
//! mask. Nothing here calls the labels' own maths; `ViewLabels`, the `Scene` answers and
//! `StepLabels` (what the learner gets) are only ever the side under test.

use std::sync::OnceLock;

use circumspect_episode::{Queries, StepLabels};
use circumspect_render::{Frames, RenderRequest, MASK_GROUND, MAX_OBJECTS};
use circumspect_scene::parry::query;
use circumspect_scene::parry::shape::SharedShape;
use circumspect_scene::rapier3d::prelude::Pose;
use circumspect_scene::{
    generate_scene, CameraRig, Colour, Scene, SceneConfig, SceneObject, Setup, Shape, Vec3,
    ViewLabels,
};

/// Scenes per setup; every one is seen from every view of its rig.
const SCENES_PER_SETUP: u64 = 20;
/// Generator seed of the scenes (any; not the seed of another test, for variety).
const SEED: u64 = 29;

/// Metres: positions are f32 coordinates of at most ~2 m through a handful of products
/// with unit vectors, so both routes round within ~10 ulps at 2 m (2.4e-6 m); 1e-5 m
/// leaves room and is still far below anything a wrong frame would give (centimetres).
const POSITION_TOL_M: f32 = 1e-5;
/// Pixels: the projection divides those coordinates by a depth of ~1.9 m and scales by
/// the focal length (~154 px), so rounding moves uv by ~1e-4 px; 1e-3 px leaves room.
const UV_TOL_PX: f32 = 1e-3;
/// Touching, for the stacking relation: the relation's own definition (4 mm, the scene
/// crate's contact gap), a constant of the definition, not a fit to the data.
const TOUCH_M: f32 = 0.004;
/// A contact normal more vertical than 45° (|z| > 0.7, the relation's definition) makes
/// the upper object rest on the lower one.
const VERTICAL_NORMAL_Z: f32 = 0.7;

/// One scene with its rig and a render of every view.
struct Seen {
    config: SceneConfig,
    scene: Scene,
    rig: CameraRig,
    frames: Frames,
}

/// The scenes of both setups, rendered once for the whole module.
fn seen() -> &'static [Seen] {
    static SEEN: OnceLock<Vec<Seen>> = OnceLock::new();
    SEEN.get_or_init(|| {
        let mut out = Vec::new();
        for setup in [Setup::Plain, Setup::Occluder] {
            let config = SceneConfig::for_setup(setup);
            let rig = CameraRig::from_config(&config);
            for index in 0..SCENES_PER_SETUP {
                let scene = generate_scene(&config, SEED, index).unwrap();
                let requests: Vec<RenderRequest> = rig
                    .views
                    .iter()
                    .map(|v| RenderRequest {
                        scene: &scene,
                        world_from_camera: v.world_from_camera,
                    })
                    .collect();
                let frames = crate::render::render(&rig.intrinsics, &requests);
                out.push(Seen {
                    config: config.clone(),
                    scene,
                    rig: rig.clone(),
                    frames,
                });
            }
        }
        out
    })
}

impl Seen {
    fn mask(&self, view: usize) -> &[u8] {
        self.frames.view(view).unwrap().mask
    }

    fn n_views(&self) -> usize {
        self.rig.views.len()
    }

    /// The step labels of `view` with stream `ask` asking about object `id` (and
    /// `exists` about `exists`); the other streams ask about other objects, so that an
    /// answer taken from the wrong query shows.
    fn step_labels(&self, view: usize, ask: Ask, id: usize, exists: (Shape, Colour)) -> StepLabels {
        let n = self.scene.objects.len();
        let (a, b) = ((id + 1) % n, (id + 2) % n);
        let (locate, screen, on_top, below_shape) = match ask {
            Ask::Locate => (id, a, b, a),
            Ask::Screen => (a, id, a, b),
            Ask::OnTop => (a, b, id, a),
            Ask::BelowShape => (a, b, a, id),
        };
        let queries = Queries {
            exists,
            locate,
            on_top,
            below_shape,
            screen,
        };
        let mut labels = StepLabels::with_capacity(1, self.config.max_objects);
        labels
            .push(&self.scene, &self.rig, view, &queries, self.mask(view))
            .unwrap();
        labels
    }
}

/// The stream whose query names the object under test.
#[derive(Debug, Clone, Copy)]
enum Ask {
    Locate,
    Screen,
    OnTop,
    BelowShape,
}

fn shape_class(shape: Shape) -> i64 {
    Shape::ALL.iter().position(|&s| s == shape).unwrap() as i64
}

fn colour_class(colour: Colour) -> i64 {
    Colour::ALL.iter().position(|&c| c == colour).unwrap() as i64
}

fn pair_class(o: &SceneObject) -> [i64; 2] {
    [shape_class(o.shape), colour_class(o.colour)]
}

/// Mask pixels of object `id` (mask value `id + 1`), counted here.
fn pixels_of(mask: &[u8], id: usize) -> u32 {
    let mut n = 0;
    for &m in mask {
        if usize::from(m) == id + 1 {
            n += 1;
        }
    }
    n
}

/// The camera-base position of a world point seen from ring view `view`, from the rig's
/// definition: eye at azimuth θ = 2πk/n on the ring of radius R looking at the origin, so
/// the base frame has origin (R cos θ, R sin θ, 0), +y = (−cos θ, −sin θ, 0) (towards the
/// scene centre), +z up and +x = y × z = (−sin θ, cos θ, 0).
fn ring_camera_base(config: &SceneConfig, view: usize, p: [f32; 3]) -> [f32; 3] {
    assert!(config.elevations_deg.is_empty(), "one ring only");
    let theta = std::f32::consts::TAU * view as f32 / config.n_views as f32;
    let (s, c) = theta.sin_cos();
    let r = config.ring_radius_m;
    [-p[0] * s + p[1] * c, r - p[0] * c - p[1] * s, p[2]]
}

/// Pinhole projection of a world point: the view's pose inverted as a general 4×4
/// matrix, and K from the vertical field of view (square pixels, principal point at the
/// image centre). `None` behind the camera; also returns the camera-frame depth.
fn project(
    config: &SceneConfig,
    rig: &CameraRig,
    view: usize,
    p: [f32; 3],
) -> Option<([f32; 2], f32)> {
    let camera_from_world = rig.views[view].world_from_camera.inverse();
    let q = camera_from_world.transform_point3(Vec3::from_array(p));
    if q.z <= 0.0 {
        return None;
    }
    let [w, h] = config.resolution;
    let f = 0.5 * h as f32 / (0.5 * config.fov_y_deg.to_radians()).tan();
    Some((
        [
            f * q.x / q.z + 0.5 * w as f32,
            f * q.y / q.z + 0.5 * h as f32,
        ],
        q.z,
    ))
}

fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn count_and_exists_are_the_objects_the_renderer_shows_over_the_ring() {
    let mut absent_asked = 0;
    for s in seen() {
        // Every object of a settled scene is seen from some ring view (the scenes keep
        // objects apart and the occluder small), and nothing else carries an object label.
        let mut labels_seen = [false; 256];
        for v in 0..s.n_views() {
            for &m in s.mask(v) {
                labels_seen[usize::from(m)] = true;
            }
        }
        let seen_ids: Vec<usize> = (1..=MAX_OBJECTS)
            .filter(|&m| labels_seen[m])
            .map(|m| m - 1)
            .collect();
        let count = seen_ids.len();
        assert_eq!(
            seen_ids,
            (0..count).collect::<Vec<_>>(),
            "scene {}: object labels in the masks",
            s.scene.index
        );
        assert_eq!(s.scene.count(), count, "scene {}: count", s.scene.index);
        for v in 0..s.n_views() {
            assert_eq!(
                ViewLabels::compute(&s.scene, &s.rig, v).unwrap().count(),
                count
            );
        }
        // exists: a (shape, colour) is present iff an object the renderer shows has it.
        for &shape in &s.config.shapes {
            for &colour in &s.config.colours {
                let expected = seen_ids.iter().any(|&id| {
                    let o = &s.scene.objects[id];
                    o.shape == shape && o.colour == colour
                });
                absent_asked += usize::from(!expected);
                assert_eq!(
                    s.scene.exists(shape, colour),
                    expected,
                    "scene {}: Scene::exists({shape:?}, {colour:?})",
                    s.scene.index
                );
                let view = (shape_class(shape) + colour_class(colour)) as usize % s.n_views();
                let labels = s.step_labels(view, Ask::Locate, 0, (shape, colour));
                assert_eq!(
                    labels.count,
                    vec![count as i64],
                    "scene {}: count",
                    s.scene.index
                );
                assert_eq!(
                    labels.exists_query,
                    vec![shape_class(shape), colour_class(colour)]
                );
                assert_eq!(
                    labels.exists_answer,
                    vec![expected],
                    "scene {}: exists({shape:?}, {colour:?})",
                    s.scene.index
                );
            }
        }
    }
    assert!(absent_asked > 0);
}

#[test]
fn locate_and_enumerate_are_positions_in_the_ring_camera_base_frame() {
    let mut checked = 0;
    for s in seen() {
        let m = s.config.max_objects;
        let n = s.scene.objects.len();
        for v in 0..s.n_views() {
            let view_labels = ViewLabels::compute(&s.scene, &s.rig, v).unwrap();
            assert_eq!(view_labels.objects.len(), n);
            for (id, o) in s.scene.objects.iter().enumerate() {
                let expected = ring_camera_base(&s.config, v, o.position_world);
                let label = &view_labels.objects[id];
                assert_eq!(
                    (label.id, label.shape, label.colour),
                    (id, o.shape, o.colour)
                );
                assert!(
                    close(&label.position_camera_base, &expected, POSITION_TOL_M),
                    "scene {} view {v} object {id}: {:?}, expected {expected:?}",
                    s.scene.index,
                    label.position_camera_base
                );
                let step = s.step_labels(v, Ask::Locate, id, (o.shape, o.colour));
                assert_eq!(step.locate_query, pair_class(o).to_vec());
                assert!(
                    close(&step.locate_answer, &expected, POSITION_TOL_M),
                    "scene {} view {v}: locate({id}) = {:?}, expected {expected:?}",
                    s.scene.index,
                    step.locate_answer
                );
                checked += 1;
            }
            // enumerate: every object in id order, in the same frame, then empty slots.
            let step = s.step_labels(v, Ask::Locate, 0, (Shape::Cube, Colour::Red));
            for slot in 0..m {
                let (shape, colour, position) = (
                    step.object_shape[slot],
                    step.object_colour[slot],
                    &step.object_position[3 * slot..3 * slot + 3],
                );
                if let Some(o) = s.scene.objects.get(slot) {
                    assert_eq!([shape, colour], pair_class(o), "slot {slot}");
                    let expected = ring_camera_base(&s.config, v, o.position_world);
                    assert!(
                        close(position, &expected, POSITION_TOL_M),
                        "scene {} view {v}: enumerate slot {slot} at {position:?}, expected {expected:?}",
                        s.scene.index
                    );
                } else {
                    assert_eq!([shape, colour], [-1, -1], "slot {slot}");
                    assert_eq!(position, [0.0; 3], "slot {slot}");
                    assert!(!step.object_in_frame[slot]);
                    assert_eq!(step.object_visible_pixels[slot], 0);
                }
            }
        }
    }
    assert!(checked > 2_000, "only {checked} positions checked");
}

#[test]
fn screen_is_the_pinhole_projection_and_the_mask_shows_the_object_there() {
    let (mut in_frame, mut on_object, mut hidden_there) = (0, 0, 0);
    for s in seen() {
        let [w, h] = s.config.resolution;
        let (w, h) = (w as f32, h as f32);
        for v in 0..s.n_views() {
            let view_labels = ViewLabels::compute(&s.scene, &s.rig, v).unwrap();
            let frame = s.frames.view(v).unwrap();
            for (id, o) in s.scene.objects.iter().enumerate() {
                let label = &view_labels.objects[id];
                let step = s.step_labels(v, Ask::Screen, id, (o.shape, o.colour));
                assert_eq!(step.screen_query, pair_class(o).to_vec());
                let Some((uv, depth)) = project(&s.config, &s.rig, v, o.position_world) else {
                    assert!(label.uv.iter().all(|x| x.is_nan()) && !label.in_frame);
                    continue;
                };
                let at = format!("scene {} view {v} object {id}", s.scene.index);
                assert!(
                    close(&label.uv, &uv, UV_TOL_PX),
                    "{at}: uv {:?}, expected {uv:?}",
                    label.uv
                );
                assert!(
                    close(&step.screen_uv, &uv, UV_TOL_PX),
                    "{at}: screen uv {:?}, expected {uv:?}",
                    step.screen_uv
                );
                assert!(close(&step.object_uv[2 * id..2 * id + 2], &uv, UV_TOL_PX));
                // Inside the image, unless rounding could put it on either side of an edge.
                let margin = [uv[0], w - uv[0], uv[1], h - uv[1]]
                    .into_iter()
                    .fold(f32::INFINITY, f32::min);
                if margin.abs() > UV_TOL_PX {
                    assert_eq!(label.in_frame, margin > 0.0, "{at}: in_frame at {uv:?}");
                    assert_eq!(step.object_in_frame[id], margin > 0.0, "{at}");
                }
                if margin <= 1.0 {
                    continue;
                }
                // The object's origin lies inside the (convex) object, so the pixel that
                // holds its projection shows the object or something nearer in front of it.
                in_frame += 1;
                let i = uv[1] as usize * frame.width as usize + uv[0] as usize;
                let m = frame.mask[i];
                if usize::from(m) == id + 1 {
                    on_object += 1;
                } else {
                    let nearer = m != 0 && m != MASK_GROUND && frame.depth_m[i] < depth;
                    assert!(
                        nearer,
                        "{at}: the pixel at the screen answer {uv:?} shows label {m} at depth {} behind the object's centre ({depth})",
                        frame.depth_m[i]
                    );
                    hidden_there += 1;
                }
            }
        }
    }
    eprintln!("screen: {in_frame} in frame, {on_object} on the object, {hidden_there} hidden");
    // Most projected centres show their object; some are hidden (occluder, other objects).
    assert!(on_object > 2_000 && on_object * 10 > in_frame * 8 && hidden_there > 0);
}

#[test]
fn visibility_labels_are_the_instance_mask() {
    let (mut visible, mut invisible) = (0, 0);
    for s in seen() {
        for v in 0..s.n_views() {
            let mask = s.mask(v);
            for (id, o) in s.scene.objects.iter().enumerate() {
                let pixels = pixels_of(mask, id);
                let step = s.step_labels(v, Ask::Screen, id, (o.shape, o.colour));
                let at = format!("scene {} view {v} object {id}", s.scene.index);
                assert_eq!(
                    step.object_visible_pixels[id], pixels,
                    "{at}: visible pixels"
                );
                assert_eq!(
                    step.screen_visible,
                    vec![pixels > 0],
                    "{at}: screen visible"
                );
                visible += usize::from(pixels > 0);
                invisible += usize::from(pixels == 0);
            }
        }
    }
    // Both answers occur (the occluder and the image border hide objects from some views).
    assert!(
        visible > 1_000 && invisible > 10,
        "{visible} visible, {invisible} not"
    );
}

fn contact(a: &(SharedShape, Pose), b: &(SharedShape, Pose)) -> Option<query::Contact> {
    query::contact(&a.1, a.0.as_ref(), &b.1, b.0.as_ref(), TOUCH_M).unwrap()
}

/// `(top, base)` pairs from parry contacts of the settled shapes: touching within
/// `TOUCH_M` with a contact normal within 45° of vertical, the upper one on the lower.
fn resting_pairs(scene: &Scene) -> Vec<(usize, usize)> {
    let shapes: Vec<(SharedShape, Pose)> =
        scene.objects.iter().map(SceneObject::world_shape).collect();
    let mut pairs = Vec::new();
    for (i, a) in shapes.iter().enumerate() {
        for (j, b) in shapes.iter().enumerate() {
            if i == j {
                continue;
            }
            // normal1 is the outward normal of `a` at the contact: pointing down, `a` sits
            // on `b`.
            if let Some(c) = contact(a, b) {
                if c.normal1.z < -VERTICAL_NORMAL_Z {
                    pairs.push((i, j));
                }
            }
        }
    }
    pairs
}

#[test]
fn on_top_and_below_shape_are_the_parry_contacts_of_the_settled_shapes() {
    let ground = (
        SharedShape::cuboid(5.0, 5.0, 0.5),
        Pose::from_translation(Vec3::new(0.0, 0.0, -0.5)),
    );
    let mut stacks = 0;
    for s in seen() {
        let pairs = resting_pairs(&s.scene);
        stacks += pairs.len();
        let shapes: Vec<(SharedShape, Pose)> = s
            .scene
            .objects
            .iter()
            .map(SceneObject::world_shape)
            .collect();
        for (id, o) in s.scene.objects.iter().enumerate() {
            let at = format!("{:?} scene {} object {id}", s.config.setup, s.scene.index);
            let top = pairs.iter().find(|&&(_, b)| b == id).map(|&(t, _)| t);
            let base = pairs.iter().find(|&&(t, _)| t == id).map(|&(_, b)| b);
            // What holds an object up is the ground or the object it rests on: one that
            // does not touch the ground rests on another, above that one's centre.
            let height = query::distance(
                &shapes[id].1,
                shapes[id].0.as_ref(),
                &ground.1,
                ground.0.as_ref(),
            )
            .unwrap()
            .distance;
            if height > TOUCH_M {
                let b = base.unwrap_or_else(|| panic!("{at} floats {height} m up, on nothing"));
                assert!(
                    o.position_world[2] > s.scene.objects[b].position_world[2],
                    "{at}"
                );
            }
            assert_eq!(s.scene.on_top_of(id), top, "{at}: on_top");
            assert_eq!(
                s.scene.below_shape(id),
                base.map(|b| s.scene.objects[b].shape),
                "{at}: below_shape"
            );
            let view = id % s.n_views();
            let step = s.step_labels(view, Ask::OnTop, id, (o.shape, o.colour));
            assert_eq!(step.on_top_query, pair_class(o).to_vec());
            assert_eq!(
                step.on_top_answer,
                top.map_or(vec![-1, -1], |t| pair_class(&s.scene.objects[t]).to_vec()),
                "{at}: on_top answer"
            );
            let step = s.step_labels(view, Ask::BelowShape, id, (o.shape, o.colour));
            assert_eq!(step.below_shape_query, pair_class(o).to_vec());
            assert_eq!(
                step.below_shape_answer,
                vec![base.map_or(-1, |b| shape_class(s.scene.objects[b].shape))],
                "{at}: below_shape answer"
            );
        }
    }
    assert!(stacks >= 5, "only {stacks} stacks in the sample");
}
