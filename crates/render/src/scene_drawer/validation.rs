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
        let q = Quat::from_array(o.rotation);
        if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
            return Err(bad(
                k,
                format!("rotation {:?} is not a unit quaternion", o.rotation),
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
