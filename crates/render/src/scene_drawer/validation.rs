//! Checks of render input before any GPU work: intrinsics the device can draw, scenes whose
//! geometry is finite and whose ids fit the instance mask, and invertible affine camera
//! poses. It reports the first problem as a `RenderError`; it does not repair input,
//! build geometry or touch the device.

use circumspect_scene::rapier3d::glamx::Vec4;
use circumspect_scene::{Intrinsics, Mat4, Quat, Scene};

use crate::error::RenderError;
use crate::frames::MAX_OBJECTS;

fn invalid_intrinsics(field: &'static str, value: f64, reason: impl Into<String>) -> RenderError {
    RenderError::InvalidIntrinsics {
        field,
        value,
        reason: reason.into(),
    }
}

pub(super) fn validate_intrinsics(k: &Intrinsics, max_dim: u32) -> Result<(), RenderError> {
    for (field, value) in [("width", k.width), ("height", k.height)] {
        if value == 0 || value > max_dim {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                format!("must be in 1..={max_dim} (the device's largest texture)"),
            ));
        }
    }
    for (field, value) in [("fx", k.fx), ("fy", k.fy)] {
        if !value.is_finite() || value <= 0.0 {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                "must be finite and > 0",
            ));
        }
    }
    for (field, value) in [("cx", k.cx), ("cy", k.cy)] {
        if !value.is_finite() {
            return Err(invalid_intrinsics(
                field,
                f64::from(value),
                "must be finite",
            ));
        }
    }
    Ok(())
}

pub(super) fn validate_scene(request: usize, scene: &Scene) -> Result<(), RenderError> {
    if scene.objects.len() > MAX_OBJECTS {
        return Err(RenderError::TooManyObjects {
            request,
            count: scene.objects.len(),
            max: MAX_OBJECTS,
        });
    }
    let bad = |object: usize, reason: String| RenderError::InvalidScene {
        request,
        object,
        reason,
    };
    for (k, o) in scene.objects.iter().enumerate() {
        if o.id != k {
            return Err(bad(
                k,
                format!(
                    "has id {} at position {k} (ids must be 0..n in order)",
                    o.id
                ),
            ));
        }
        if !o.size_m.is_finite() || o.size_m <= 0.0 {
            return Err(bad(
                k,
                format!("size {} m must be finite and > 0", o.size_m),
            ));
        }
        if !o.position_world.iter().all(|v| v.is_finite()) {
            return Err(bad(
                k,
                format!("position {:?} is not finite", o.position_world),
            ));
        }
        let q = Quat::from_array(o.rotation_world_from_object);
        if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
            return Err(bad(
                k,
                format!(
                    "rotation {:?} is not a unit quaternion",
                    o.rotation_world_from_object
                ),
            ));
        }
    }
    if let Some(occ) = &scene.occluder {
        if !occ.position_world.iter().all(|v| v.is_finite())
            || !occ.half_extents_m.iter().all(|v| v.is_finite() && *v > 0.0)
        {
            return Err(bad(
                usize::MAX,
                format!("occluder {occ:?} is not finite with positive extents"),
            ));
        }
    }
    Ok(())
}

/// `camera_from_world` of a request's pose, checked.
pub(super) fn camera_from_world(
    request: usize,
    world_from_camera: Mat4,
) -> Result<Mat4, RenderError> {
    if !world_from_camera.is_finite() {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is not finite",
        });
    }
    let bottom = world_from_camera.row(3);
    if bottom != Vec4::new(0.0, 0.0, 0.0, 1.0) {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is not affine (bottom row must be 0 0 0 1)",
        });
    }
    if world_from_camera.determinant().abs() < 1e-6 {
        return Err(RenderError::InvalidPose {
            request,
            reason: "is singular",
        });
    }
    Ok(world_from_camera.inverse())
}

#[cfg(test)]
mod tests {
    use circumspect_scene::{Occluder, Shape, Vec3};

    use super::super::testing::{object, scene};
    use super::*;

    const NO_ROTATION: [f32; 4] = [0.0, 0.0, 0.0, 1.0];

    /// One edit of a valid input.
    type Change<T> = fn(&mut T);

    fn good_intrinsics() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 64.0,
            cy: 48.0,
            width: 128,
            height: 96,
        }
    }

    /// The field an intrinsics check rejects, or `None` when it accepts.
    fn rejected_field(k: &Intrinsics, max_dim: u32) -> Option<&'static str> {
        match validate_intrinsics(k, max_dim) {
            Ok(()) => None,
            Err(RenderError::InvalidIntrinsics { field, .. }) => Some(field),
            Err(other) => panic!("unexpected error {other}"),
        }
    }

    /// The object a scene check rejects, or `None` when it accepts.
    fn rejected_object(request: usize, s: &Scene) -> Option<usize> {
        match validate_scene(request, s) {
            Ok(()) => None,
            Err(RenderError::InvalidScene {
                request: r, object, ..
            }) => {
                assert_eq!(r, request);
                Some(object)
            }
            Err(other) => panic!("unexpected error {other}"),
        }
    }

    fn pose_reason(world_from_camera: Mat4) -> Option<&'static str> {
        match camera_from_world(4, world_from_camera) {
            Ok(_) => None,
            Err(RenderError::InvalidPose { request, reason }) => {
                assert_eq!(request, 4);
                Some(reason)
            }
            Err(other) => panic!("unexpected error {other}"),
        }
    }

    #[test]
    fn intrinsics_are_rejected_by_the_field_at_fault() {
        let good = good_intrinsics();
        assert_eq!(
            rejected_field(&good, 128),
            None,
            "width at the device limit"
        );
        let cases: [(Change<Intrinsics>, Option<&str>); 9] = [
            (|k| k.width = 0, Some("width")),
            (|k| k.width = 129, Some("width")),
            (|k| k.height = 0, Some("height")),
            (|k| k.fx = 0.0, Some("fx")),
            (|k| k.fx = f32::INFINITY, Some("fx")),
            (|k| k.fy = f32::NAN, Some("fy")),
            (|k| k.cx = f32::NEG_INFINITY, Some("cx")),
            (|k| k.cy = f32::NAN, Some("cy")),
            // A principal point outside the image is still a camera.
            (|k| k.cx = -10.0, None),
        ];
        for (change, expected) in cases {
            let mut k = good;
            change(&mut k);
            assert_eq!(rejected_field(&k, 128), expected, "{k:?}");
        }
    }

    #[test]
    fn scenes_are_rejected_at_the_object_at_fault() {
        let objects = || {
            vec![
                object(0, Shape::Cube, 0.2, [0.0, 0.0, 0.1], NO_ROTATION),
                object(1, Shape::Sphere, 0.2, [0.5, 0.0, 0.1], NO_ROTATION),
            ]
        };
        let occluder = Occluder {
            position_world: [0.0, 0.0, 0.25],
            half_extents_m: [0.1, 0.1, 0.25],
        };
        assert_eq!(rejected_object(0, &scene(objects(), Some(occluder))), None);
        let cases: [(Change<Scene>, Option<usize>); 8] = [
            (|s| s.objects[1].id = 5, Some(1)),
            (|s| s.objects[0].size_m = 0.0, Some(0)),
            (|s| s.objects[1].position_world[2] = f32::NAN, Some(1)),
            (
                |s| s.objects[1].rotation_world_from_object = [0.0, 0.0, 0.0, 2.0],
                Some(1),
            ),
            (
                |s| s.objects[1].rotation_world_from_object = [0.0, 0.0, 0.0, 1.002],
                Some(1),
            ),
            // Within 1e-3 of unit length is a unit quaternion.
            (
                |s| s.objects[1].rotation_world_from_object = [0.0, 0.0, 0.0, 1.0005],
                None,
            ),
            (
                |s| s.occluder.as_mut().unwrap().half_extents_m[0] = -0.1,
                Some(usize::MAX),
            ),
            (
                |s| s.occluder.as_mut().unwrap().position_world[1] = f32::INFINITY,
                Some(usize::MAX),
            ),
        ];
        for (change, expected) in cases {
            let mut s = scene(objects(), Some(occluder));
            change(&mut s);
            assert_eq!(rejected_object(3, &s), expected, "{s:?}");
        }
    }

    #[test]
    fn a_scene_with_more_objects_than_the_mask_holds_is_rejected() {
        let many: Vec<_> = (0..=MAX_OBJECTS)
            .map(|id| object(id, Shape::Cube, 0.1, [0.0; 3], NO_ROTATION))
            .collect();
        let err = validate_scene(2, &scene(many, None)).unwrap_err();
        assert!(
            matches!(
                err,
                RenderError::TooManyObjects { request: 2, count, max }
                    if count == MAX_OBJECTS + 1 && max == MAX_OBJECTS
            ),
            "{err}"
        );
        let just_enough: Vec<_> = (0..MAX_OBJECTS)
            .map(|id| object(id, Shape::Cube, 0.1, [0.0; 3], NO_ROTATION))
            .collect();
        assert!(validate_scene(2, &scene(just_enough, None)).is_ok());
    }

    #[test]
    fn camera_from_world_inverts_a_pose_and_rejects_bad_ones() {
        // Camera at (1, 2, 3), its x axis along world y (a quarter turn about z).
        let world_from_camera = Mat4::from_rotation_translation(
            Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
            Vec3::new(1.0, 2.0, 3.0),
        );
        let camera_from_world = camera_from_world(0, world_from_camera).unwrap();
        for (world, camera) in [
            (Vec3::new(1.0, 2.0, 3.0), Vec3::ZERO),
            (Vec3::new(1.0, 3.0, 3.0), Vec3::X),
            (Vec3::new(0.0, 2.0, 3.0), Vec3::Y),
            (Vec3::new(1.0, 2.0, 4.0), Vec3::Z),
        ] {
            let got = camera_from_world.transform_point3(world);
            assert!((got - camera).abs().max_element() < 1e-6, "{world} → {got}");
        }
        let mut not_finite = Mat4::IDENTITY;
        not_finite.w_axis.x = f32::NAN;
        let mut projective = Mat4::IDENTITY;
        projective.z_axis.w = 1.0;
        let singular = Mat4::from_scale(Vec3::new(0.0, 1.0, 1.0));
        assert_eq!(pose_reason(not_finite), Some("is not finite"));
        assert_eq!(
            pose_reason(projective),
            Some("is not affine (bottom row must be 0 0 0 1)")
        );
        assert_eq!(pose_reason(singular), Some("is singular"));
        assert_eq!(pose_reason(Mat4::IDENTITY), None);
    }
}
