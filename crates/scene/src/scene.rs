//! `Scene`: the settled ground truth of one generated scene, and the generator itself.

use rapier3d::glamx::{Mat4, Quat, Vec3};
use rapier3d::parry::shape::SharedShape;
use rapier3d::prelude::Pose;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::catalog::{Colour, Shape, ShapeDims};
use crate::error::SceneError;
use crate::rng::SceneRng;
use crate::scene_config::{SceneConfig, Setup};
use crate::settle::{
    contact_between, ground_shape, object_shape, settle, Spawn, CONTACT_GAP_M, MAX_PENETRATION_M,
    VERTICAL_NORMAL_Z,
};

/// Attempts before a scene is declared unsatisfiable.
const MAX_ATTEMPTS: u32 = 64;
/// Placement tries per object within one attempt.
const PLACEMENT_TRIES: u32 = 200;
/// Gap between spawned objects' footprints, metres.
const SPAWN_GAP_M: f32 = 0.012;
/// Height above its support at which an object is spawned, metres.
const DROP_HEIGHT_M: f32 = 0.002;
/// Random-stream purpose of placement.
const PURPOSE_PLACEMENT: u64 = 0;

/// One object of a settled scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// Index in the scene (0-based); its instance-mask value is `id + 1`.
    pub id: usize,
    /// Shape.
    pub shape: Shape,
    /// Colour.
    pub colour: Colour,
    /// Characteristic size, metres.
    #[serde(rename = "size")]
    pub size_m: f32,
    /// Object-frame origin in the world, metres.
    pub position_world: [f32; 3],
    /// `world_from_object` rotation as a unit quaternion `[x, y, z, w]` (`rotation` in the
    /// scene JSON and the Python dicts).
    #[serde(rename = "rotation")]
    pub rotation_world_from_object: [f32; 4],
}

impl SceneObject {
    /// The shape's dimensions.
    #[must_use]
    pub fn dims(&self) -> ShapeDims {
        self.shape.dims(self.size_m)
    }

    /// `world_from_object` as a rigid pose.
    #[must_use]
    pub fn pose(&self) -> Pose {
        Pose::from_parts(
            Vec3::from_array(self.position_world),
            Quat::from_array(self.rotation_world_from_object),
        )
    }

    /// `world_from_object` as a 4×4 matrix.
    #[must_use]
    pub fn world_from_object(&self) -> Mat4 {
        Mat4::from_rotation_translation(
            Quat::from_array(self.rotation_world_from_object),
            Vec3::from_array(self.position_world),
        )
    }

    /// The parry shape of the object and its world pose: the geometry the settling used.
    #[must_use]
    pub fn world_shape(&self) -> (SharedShape, Pose) {
        let (shape, object_from_shape) = object_shape(&self.dims());
        (shape, self.pose() * object_from_shape)
    }
}

/// The grey box at the centre of `occluder` scenes. Not an object: never asked about.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Occluder {
    /// Centre of the box in the world, metres.
    pub position_world: [f32; 3],
    /// Half extents along world x, y, z, metres.
    pub half_extents_m: [f32; 3],
}

impl Occluder {
    /// The parry shape of the box and its world pose.
    #[must_use]
    pub fn world_shape(&self) -> (SharedShape, Pose) {
        let [hx, hy, hz] = self.half_extents_m;
        (
            SharedShape::cuboid(hx, hy, hz),
            Pose::from_translation(Vec3::from_array(self.position_world)),
        )
    }
}

/// A settled scene: the ground truth every label is computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Generator seed.
    pub seed: u64,
    /// Scene index within the generator.
    pub index: u64,
    /// Setup.
    pub setup: Setup,
    /// Objects in id order.
    pub objects: Vec<SceneObject>,
    /// `(top, base)` id pairs: `top` rests on `base`. Sorted.
    pub rests_on: Vec<(usize, usize)>,
    /// The occluder, in `occluder` scenes.
    pub occluder: Option<Occluder>,
    /// Placement attempts it took (1 = the first arrangement was valid).
    pub attempts: u32,
}

impl Scene {
    /// The id of the object resting on `base`, if any.
    #[must_use]
    pub fn on_top_of(&self, base: usize) -> Option<usize> {
        self.rests_on
            .iter()
            .find(|(_, b)| *b == base)
            .map(|(t, _)| *t)
    }

    /// The id of the object that `top` rests on, if any.
    #[must_use]
    pub fn below(&self, top: usize) -> Option<usize> {
        self.rests_on
            .iter()
            .find(|(t, _)| *t == top)
            .map(|(_, b)| *b)
    }

    /// The id of the object with this (shape, colour), if present.
    #[must_use]
    pub fn find(&self, shape: Shape, colour: Colour) -> Option<usize> {
        self.objects
            .iter()
            .find(|o| o.shape == shape && o.colour == colour)
            .map(|o| o.id)
    }
}

struct Placed {
    shape: Shape,
    colour: Colour,
    size_m: f32,
    spawn: Spawn,
    on_ground: bool,
    has_top: bool,
}

fn place(config: &SceneConfig, rng: &mut SceneRng) -> Option<Vec<Placed>> {
    let n = rng.range_inclusive(config.min_objects, config.max_objects);
    let mut pairs: Vec<(Shape, Colour)> = config
        .shapes
        .iter()
        .flat_map(|&s| config.colours.iter().map(move |&c| (s, c)))
        .collect();
    rng.shuffle(&mut pairs);
    let footprint = config.max_footprint_m();
    let min_spacing = 2.0 * footprint + SPAWN_GAP_M;
    let (r_min, r_max) = match config.setup {
        Setup::Plain => (0.0, config.area_radius_m - footprint),
        Setup::Occluder => (
            config.occluder_clearance_m() + footprint,
            config.area_radius_m - footprint,
        ),
    };
    let mut placed: Vec<Placed> = Vec::with_capacity(n);
    for &(shape, colour) in pairs.iter().take(n) {
        let size_m = if config.size_jitter > 0.0 {
            config.object_size_m * rng.uniform(1.0 - config.size_jitter, 1.0 + config.size_jitter)
        } else {
            config.object_size_m
        };
        let dims = shape.dims(size_m);
        let yaw_rad = rng.uniform(0.0, std::f32::consts::TAU);
        let rotation = Quat::from_rotation_z(yaw_rad);
        let bases: Vec<usize> = placed
            .iter()
            .enumerate()
            .filter(|(_, p)| p.on_ground && !p.has_top && p.shape.has_flat_top())
            .map(|(i, _)| i)
            .collect();
        let stack = !bases.is_empty() && rng.chance(config.stack_prob);
        if stack {
            let base_i = bases[rng.below(bases.len() as u64) as usize];
            let base = &placed[base_i].spawn;
            let top_z = base.position_world.z + base.dims.half_height_m();
            let position_world = Vec3::new(
                base.position_world.x,
                base.position_world.y,
                top_z + dims.half_height_m() + DROP_HEIGHT_M,
            );
            placed[base_i].has_top = true;
            placed.push(Placed {
                shape,
                colour,
                size_m,
                spawn: Spawn {
                    dims,
                    position_world,
                    rotation,
                },
                on_ground: false,
                has_top: false,
            });
            continue;
        }
        let mut found = None;
        for _ in 0..PLACEMENT_TRIES {
            // Uniform over the annulus r_min..r_max.
            let r = (rng.uniform(r_min * r_min, r_max * r_max)).sqrt();
            let angle = rng.uniform(0.0, std::f32::consts::TAU);
            let (x, y) = (r * angle.cos(), r * angle.sin());
            let clear = placed.iter().filter(|p| p.on_ground).all(|p| {
                let d = (p.spawn.position_world.x - x).hypot(p.spawn.position_world.y - y);
                d >= min_spacing
            });
            if clear {
                found = Some((x, y));
                break;
            }
        }
        let (x, y) = found?;
        placed.push(Placed {
            shape,
            colour,
            size_m,
            spawn: Spawn {
                dims,
                position_world: Vec3::new(x, y, dims.half_height_m() + DROP_HEIGHT_M),
                rotation,
            },
            on_ground: true,
            has_top: false,
        });
    }
    Some(placed)
}

/// Checks a settled arrangement; returns the sorted `rests_on` pairs if it is valid.
fn check_settled(
    config: &SceneConfig,
    objects: &[SceneObject],
    occluder: Option<&Occluder>,
) -> Option<Vec<(usize, usize)>> {
    let ceiling_m = 4.0 * config.object_size_m * (1.0 + config.size_jitter);
    for o in objects {
        let p = Vec3::from_array(o.position_world);
        if !p.is_finite() || p.x.hypot(p.y) > config.area_radius_m || p.z <= 0.0 || p.z > ceiling_m
        {
            return None;
        }
    }
    let shapes: Vec<(SharedShape, Pose)> = objects.iter().map(SceneObject::world_shape).collect();
    let ground = ground_shape();
    let occluder_shape = occluder.map(Occluder::world_shape);
    let mut rests_on = Vec::new();
    for (i, a) in shapes.iter().enumerate() {
        if let Some(c) = contact_between(a, &ground, 0.0) {
            if c.dist < -MAX_PENETRATION_M {
                return None;
            }
        }
        if let Some(occ) = &occluder_shape {
            if let Some(c) = contact_between(a, occ, CONTACT_GAP_M) {
                // Inside the occluder, or stacked with it: both make the labels meaningless.
                if c.dist < -MAX_PENETRATION_M || c.normal1.z.abs() > VERTICAL_NORMAL_Z {
                    return None;
                }
            }
        }
        for (j, b) in shapes.iter().enumerate().skip(i + 1) {
            let Some(c) = contact_between(a, b, CONTACT_GAP_M) else {
                continue;
            };
            if c.dist < -MAX_PENETRATION_M {
                return None;
            }
            // normal1 points from a towards b.
            if c.normal1.z < -VERTICAL_NORMAL_Z {
                rests_on.push((i, j));
            } else if c.normal1.z > VERTICAL_NORMAL_Z {
                rests_on.push((j, i));
            }
        }
    }
    rests_on.sort_unstable();
    // Unambiguous stacks at most two high: each object rests on at most one, carries at most
    // one, and nothing rests on an object that itself rests on another.
    for &(top, base) in &rests_on {
        let tops_of_base = rests_on.iter().filter(|(_, b)| *b == base).count();
        let bases_of_top = rests_on.iter().filter(|(t, _)| *t == top).count();
        let base_is_top = rests_on.iter().any(|(t, _)| *t == base);
        if tops_of_base > 1 || bases_of_top > 1 || base_is_top {
            return None;
        }
    }
    Some(rests_on)
}

/// Generate scene `index` of generator `seed`: a pure function of `(config, seed, index)`.
///
/// # Errors
/// `InvalidConfig` for a bad config (checked before any work); `Unsatisfiable` when no
/// valid arrangement is found within the attempt budget.
pub fn generate_scene(config: &SceneConfig, seed: u64, index: u64) -> Result<Scene, SceneError> {
    config.validate()?;
    let mut rng = SceneRng::new(seed, index, PURPOSE_PLACEMENT);
    let occluder = (config.setup == Setup::Occluder).then(|| Occluder {
        position_world: [0.0, 0.0, 0.5 * config.occluder_size_m[2]],
        half_extents_m: config.occluder_size_m.map(|v| 0.5 * v),
    });
    for attempt in 1..=MAX_ATTEMPTS {
        let Some(placed) = place(config, &mut rng) else {
            continue;
        };
        let spawns: Vec<Spawn> = placed.iter().map(|p| p.spawn).collect();
        let settled = settle(
            &spawns,
            occluder.map(|o| (Vec3::from_array(o.position_world), config.occluder_size_m)),
        );
        if !settled.all_asleep {
            continue;
        }
        let objects: Vec<SceneObject> = placed
            .iter()
            .zip(&settled.poses)
            .enumerate()
            .map(|(id, (p, (position, rotation)))| SceneObject {
                id,
                shape: p.shape,
                colour: p.colour,
                size_m: p.size_m,
                position_world: position.to_array(),
                rotation_world_from_object: rotation.normalize().to_array(),
            })
            .collect();
        if let Some(rests_on) = check_settled(config, &objects, occluder.as_ref()) {
            return Ok(Scene {
                seed,
                index,
                setup: config.setup,
                objects,
                rests_on,
                occluder,
                attempts: attempt,
            });
        }
    }
    Err(SceneError::Unsatisfiable {
        seed,
        index,
        attempts: MAX_ATTEMPTS,
    })
}

/// Generate many scenes in parallel over scenes (rayon); element `k` is scene `indices[k]`,
/// bit-identical to `generate_scene(config, seed, indices[k])`.
///
/// # Errors
/// `InvalidConfig` before any work; otherwise per-scene results.
pub fn generate_scenes(
    config: &SceneConfig,
    seed: u64,
    indices: &[u64],
) -> Result<Vec<Result<Scene, SceneError>>, SceneError> {
    config.validate()?;
    Ok(indices
        .par_iter()
        .map(|&index| generate_scene(config, seed, index))
        .collect())
}

impl Scene {
    /// Number of objects (the `count` stream).
    #[must_use]
    pub fn count(&self) -> usize {
        self.objects.len()
    }

    /// Whether the pair is present (the `exists` stream).
    #[must_use]
    pub fn exists(&self, shape: Shape, colour: Colour) -> bool {
        self.find(shape, colour).is_some()
    }

    /// The shape of the object that `top` rests on (the `below_shape` stream).
    #[must_use]
    pub fn below_shape(&self, top: usize) -> Option<Shape> {
        self.below(top).map(|b| self.objects[b].shape)
    }

    /// Number of objects in the tallest stack (1 = nothing stacked).
    #[must_use]
    pub fn max_stack_height(&self) -> usize {
        self.objects
            .iter()
            .map(|o| {
                let mut height = 1;
                let mut id = o.id;
                while let Some(b) = self.below(id) {
                    height += 1;
                    id = b;
                    if height > self.objects.len() {
                        break;
                    }
                }
                height
            })
            .max()
            .unwrap_or(0)
    }
}
