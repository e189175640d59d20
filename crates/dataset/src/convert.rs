//! circumspect's types as the Foxglove messages of a shard: the scene as primitives, the
//! camera intrinsics as a calibration, a view's camera pose as a transform between coordinate
//! frames, and images as `RawImage`s.
//!
//! Pure functions, no I/O and no MCAP: `ShardWriter` encodes and writes what these build.
//! Nothing converts back: the reader takes scenes from the ground truth JSON, not `/scene`,
//! and decodes images with the pixel encodings of `format`.

use circumspect_scene::{Colour, Intrinsics, Mat4, Quat, Scene, ShapeDims, Vec3};

use crate::format::{COORDINATE_FRAME_CAMERA, COORDINATE_FRAME_WORLD};
use crate::foxglove::{
    CameraCalibration, Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms,
    Pose, Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};

fn vector(v: Vec3) -> Vector3 {
    Vector3 {
        x: f64::from(v.x),
        y: f64::from(v.y),
        z: f64::from(v.z),
    }
}

fn quaternion(q: Quat) -> Quaternion {
    Quaternion {
        x: f64::from(q.x),
        y: f64::from(q.y),
        z: f64::from(q.z),
        w: f64::from(q.w),
    }
}

fn color(colour: Colour) -> Color {
    let [r, g, b] = colour.rgb();
    Color {
        r: f64::from(r) / 255.0,
        g: f64::from(g) / 255.0,
        b: f64::from(b) / 255.0,
        a: 1.0,
    }
}

/// The pinhole calibration of `k` (no distortion, identity rectification), without a
/// timestamp: the writer stamps a copy per view.
pub(crate) fn calibration(k: &Intrinsics) -> CameraCalibration {
    CameraCalibration {
        timestamp: None,
        frame_id: COORDINATE_FRAME_CAMERA.into(),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![
            f64::from(k.fx),
            0.0,
            f64::from(k.cx),
            0.0,
            f64::from(k.fy),
            f64::from(k.cy),
            0.0,
            0.0,
            1.0,
        ],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            f64::from(k.fx),
            0.0,
            f64::from(k.cx),
            0.0,
            0.0,
            f64::from(k.fy),
            f64::from(k.cy),
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        ],
    }
}

/// A view's camera pose as the transform from the camera coordinate frame to the world's
/// (the pose of `camera` in `world`).
pub(crate) fn camera_pose(world_from_camera: &Mat4, stamp: Option<Timestamp>) -> FrameTransforms {
    let (_, rotation, translation) = world_from_camera.to_scale_rotation_translation();
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: stamp,
            parent_frame_id: COORDINATE_FRAME_WORLD.into(),
            child_frame_id: COORDINATE_FRAME_CAMERA.into(),
            translation: Some(vector(translation)),
            rotation: Some(quaternion(rotation)),
        }],
    }
}

/// An image of `width` x `height` pixels seen from the camera coordinate frame.
pub(crate) fn raw_image(
    stamp: Option<Timestamp>,
    (width, height): (u32, u32),
    encoding: &str,
    bytes_per_pixel: usize,
    data: Vec<u8>,
) -> RawImage {
    RawImage {
        timestamp: stamp,
        frame_id: COORDINATE_FRAME_CAMERA.into(),
        width,
        height,
        encoding: encoding.into(),
        step: bytes_per_pixel as u32 * width,
        data,
    }
}

/// The scene as Foxglove primitives in the world coordinate frame: cubes, spheres and
/// cylinders as themselves, cones as cylinders with `top_scale` 0, capsules as their bounding
/// cylinder (axis along x), pyramids as cones of the base's inscribed radius; the occluder as
/// a grey cube.
pub(crate) fn scene_update(scene: &Scene, t: u64) -> SceneUpdate {
    let mut entity = SceneEntity {
        timestamp: Some(Timestamp::from_nanos(t)),
        frame_id: COORDINATE_FRAME_WORLD.into(),
        id: format!("scene-{}", scene.index),
        frame_locked: false,
        ..SceneEntity::default()
    };
    for object in &scene.objects {
        let position = Vec3::from_array(object.position_world);
        let rotation = Quat::from_array(object.rotation_world_from_object);
        let pose = |extra: Quat| Pose {
            position: Some(vector(position)),
            orientation: Some(quaternion(rotation * extra)),
        };
        let c = Some(color(object.colour));
        let cylinder = |pose: Pose, d: f64, h: f64, top: f64| CylinderPrimitive {
            pose: Some(pose),
            size: Some(Vector3 { x: d, y: d, z: h }),
            bottom_scale: 1.0,
            top_scale: top,
            color: c,
        };
        match object.dims() {
            ShapeDims::Cube { half_side_m } => {
                let s = 2.0 * f64::from(half_side_m);
                entity.cubes.push(CubePrimitive {
                    pose: Some(pose(Quat::IDENTITY)),
                    size: Some(Vector3 { x: s, y: s, z: s }),
                    color: c,
                });
            }
            ShapeDims::Sphere { radius_m } => {
                let s = 2.0 * f64::from(radius_m);
                entity.spheres.push(SpherePrimitive {
                    pose: Some(pose(Quat::IDENTITY)),
                    size: Some(Vector3 { x: s, y: s, z: s }),
                    color: c,
                });
            }
            ShapeDims::Cylinder {
                radius_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_height_m),
                1.0,
            )),
            ShapeDims::Cone {
                radius_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_height_m),
                0.0,
            )),
            ShapeDims::Capsule {
                radius_m,
                half_segment_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2)),
                2.0 * f64::from(radius_m),
                2.0 * f64::from(half_segment_m + radius_m),
                1.0,
            )),
            ShapeDims::Pyramid {
                half_base_m,
                half_height_m,
            } => entity.cylinders.push(cylinder(
                pose(Quat::IDENTITY),
                2.0 * f64::from(half_base_m),
                2.0 * f64::from(half_height_m),
                0.0,
            )),
        }
    }
    if let Some(occluder) = &scene.occluder {
        let [hx, hy, hz] = occluder.half_extents_m.map(|h| 2.0 * f64::from(h));
        entity.cubes.push(CubePrimitive {
            pose: Some(Pose {
                position: Some(vector(Vec3::from_array(occluder.position_world))),
                orientation: Some(quaternion(Quat::IDENTITY)),
            }),
            size: Some(Vector3 {
                x: hx,
                y: hy,
                z: hz,
            }),
            color: Some(Color {
                r: 0.6,
                g: 0.6,
                b: 0.6,
                a: 1.0,
            }),
        });
    }
    SceneUpdate {
        entities: vec![entity],
    }
}
