//! Physical settling with rapier, and the checks of a settled state.
//!
//! Builds one rapier world per scene (ground, optional occluder, one dynamic body per
//! object), steps it until every body sleeps, and reads back the poses. The checks of the
//! settled state use parry contact queries on the final poses only.

use rapier3d::glamx::{Quat, Vec3};
use rapier3d::parry::query;
use rapier3d::parry::shape::SharedShape;
use rapier3d::prelude::{
    ColliderBuilder, IntegrationParameters, PhysicsWorld, Pose, RigidBodyBuilder,
};

use crate::catalog::ShapeDims;

/// Time step of the settling simulation, seconds.
const DT_S: f32 = 1.0 / 60.0;
/// Step cap: a scene still moving after this many steps is rejected.
pub(crate) const MAX_STEPS: usize = 600;
/// Deepest tolerated interpenetration in a settled scene, metres.
pub const MAX_PENETRATION_M: f32 = 0.005;
/// Contacts closer than this count as touching, metres.
pub const CONTACT_GAP_M: f32 = 0.004;
/// A contact normal whose z component exceeds this in magnitude is a "rests on" contact.
pub const VERTICAL_NORMAL_Z: f32 = 0.7;

const FRICTION: f32 = 0.8;

/// A body to simulate: its shape and its spawn pose.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Spawn {
    pub dims: ShapeDims,
    pub position_world: Vec3,
    pub rotation: Quat,
}

/// Result of a settling run.
#[derive(Debug, Clone)]
pub(crate) struct Settled {
    pub poses: Vec<(Vec3, Quat)>,
    pub all_asleep: bool,
}

/// The parry shape of `dims` and the pose of that shape in the object frame (parry's round
/// shapes run along y; ours stand along z).
#[must_use]
pub fn object_shape(dims: &ShapeDims) -> (SharedShape, Pose) {
    let y_to_z = Pose::from_rotation(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2));
    match *dims {
        ShapeDims::Cube { half_side_m: h } => (SharedShape::cuboid(h, h, h), Pose::IDENTITY),
        ShapeDims::Sphere { radius_m } => (SharedShape::ball(radius_m), Pose::IDENTITY),
        ShapeDims::Cylinder {
            radius_m,
            half_height_m,
        } => (SharedShape::cylinder(half_height_m, radius_m), y_to_z),
        ShapeDims::Cone {
            radius_m,
            half_height_m,
        } => (SharedShape::cone(half_height_m, radius_m), y_to_z),
        ShapeDims::Capsule {
            radius_m,
            half_segment_m,
        } => (
            SharedShape::capsule_x(half_segment_m, radius_m),
            Pose::IDENTITY,
        ),
        ShapeDims::Pyramid {
            half_base_m: b,
            half_height_m: h,
        } => {
            let points = [
                Vec3::new(-b, -b, -h),
                Vec3::new(b, -b, -h),
                Vec3::new(b, b, -h),
                Vec3::new(-b, b, -h),
                Vec3::new(0.0, 0.0, h),
            ];
            // A square pyramid's hull always exists; fall back on its bounding box otherwise.
            let shape =
                SharedShape::convex_hull(&points).unwrap_or_else(|| SharedShape::cuboid(b, b, h));
            (shape, Pose::IDENTITY)
        }
    }
}

/// The ground as a thick fixed box whose top face is z = 0.
#[must_use]
pub fn ground_shape() -> (SharedShape, Pose) {
    (
        SharedShape::cuboid(5.0, 5.0, 0.5),
        Pose::from_translation(Vec3::new(0.0, 0.0, -0.5)),
    )
}

/// Simulate until every body sleeps (or the step cap).
pub(crate) fn settle(spawns: &[Spawn], occluder: Option<(Vec3, [f32; 3])>) -> Settled {
    let mut world = PhysicsWorld {
        gravity: Vec3::new(0.0, 0.0, -9.81),
        integration_parameters: IntegrationParameters {
            dt: DT_S,
            ..IntegrationParameters::default()
        },
        ..PhysicsWorld::default()
    };
    let (ground, ground_pose) = ground_shape();
    world.colliders.insert(
        ColliderBuilder::new(ground)
            .position(ground_pose)
            .friction(FRICTION),
    );
    if let Some((centre, size)) = occluder {
        world.colliders.insert(
            ColliderBuilder::cuboid(0.5 * size[0], 0.5 * size[1], 0.5 * size[2])
                .translation(centre)
                .friction(FRICTION),
        );
    }
    let mut handles = Vec::with_capacity(spawns.len());
    for spawn in spawns {
        let (shape, local_pose) = object_shape(&spawn.dims);
        let body = RigidBodyBuilder::dynamic()
            .pose(Pose::from_parts(spawn.position_world, spawn.rotation))
            .linear_damping(0.5)
            // Rapier has no rolling resistance: without this, balls never rest.
            .angular_damping(4.0);
        let collider = ColliderBuilder::new(shape)
            .position(local_pose)
            .friction(FRICTION)
            .restitution(0.0)
            .density(500.0);
        let (handle, _) = world.insert(body, collider);
        if let Some(body) = world.bodies.get_mut(handle) {
            let activation = body.activation_mut();
            activation.time_until_sleep = 0.15;
            activation.normalized_linear_threshold = 0.02;
        }
        handles.push(handle);
    }
    let mut all_asleep = false;
    for _ in 0..MAX_STEPS {
        world.step();
        all_asleep = handles.iter().all(|h| {
            world
                .bodies
                .get(*h)
                .is_some_and(rapier3d::prelude::RigidBody::is_sleeping)
        });
        if all_asleep {
            break;
        }
    }
    let poses = handles
        .iter()
        .map(|h| {
            world
                .bodies
                .get(*h)
                .map_or((Vec3::NAN, Quat::IDENTITY), |b| {
                    (b.translation(), *b.rotation())
                })
        })
        .collect();
    Settled { poses, all_asleep }
}

/// Signed distance between two posed shapes if within `prediction` (negative = overlap).
#[must_use]
pub fn contact_between(
    a: &(SharedShape, Pose),
    b: &(SharedShape, Pose),
    prediction: f32,
) -> Option<query::Contact> {
    query::contact(&a.1, a.0.as_ref(), &b.1, b.0.as_ref(), prediction)
        .ok()
        .flatten()
}
