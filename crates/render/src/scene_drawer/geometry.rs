//! The CPU geometry of a batch: each object's and the occluder's placement as an instance,
//! the projection and frustum of the intrinsics, the test that a view clips none of a
//! scene's meshes, and the ground disk cut to a view's frustum. Everything here is a pure
//! function of scenes, poses and intrinsics; it does not group views into passes or touch
//! the device.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};
use circumspect_scene::{Colour, Intrinsics, Mat4, Occluder, Quat, Scene, SceneObject, Vec3};

use super::{ALL_VIEWS, FAR_M, KINDS, KIND_OCCLUDER, LIGHT_TOWARDS_WORLD, NEAR_M};
use crate::frames::MASK_OCCLUDER;
use crate::mesh::Vertex;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(super) struct InstanceRaw {
    /// The first three rows of `world_from_object`.
    world_rows: [[f32; 4]; 3],
    /// Direction towards the light, object frame.
    light_obj: [f32; 3],
    /// Albedo r | g << 8 | b << 16 | mask << 24.
    colour: u32,
    /// The view of the pass this instance is drawn in, or `ALL_VIEWS`.
    only_view: u32,
}

pub(super) fn packed_colour(rgb: [u8; 3], mask: u8) -> u32 {
    u32::from(rgb[0]) | u32::from(rgb[1]) << 8 | u32::from(rgb[2]) << 16 | u32::from(mask) << 24
}

/// The projection of K: camera-frame point → clip coordinates, with `w` = camera z and the
/// pixel grid of K exactly (pixel `(i, j)` covers `[i, i+1) × [j, j+1)` in K's image
/// coordinates).
pub(super) fn clip_from_camera(k: &Intrinsics) -> Mat4 {
    let (w, h) = (k.width as f32, k.height as f32);
    let a = FAR_M / (FAR_M - NEAR_M);
    let b = -FAR_M * NEAR_M / (FAR_M - NEAR_M);
    Mat4::from_cols_array_2d(&[
        [2.0 * k.fx / w, 0.0, 2.0 * k.cx / w - 1.0, 0.0],
        [0.0, -2.0 * k.fy / h, 1.0 - 2.0 * k.cy / h, 0.0],
        [0.0, 0.0, a, b],
        [0.0, 0.0, 1.0, 0.0],
    ])
    .transpose()
}

/// The instance of a mesh placed by `world_from_mesh`.
pub(super) fn instance(
    world_from_mesh: Mat4,
    light_obj: Vec3,
    colour: u32,
    only_view: u32,
) -> InstanceRaw {
    let t = world_from_mesh.transpose();
    InstanceRaw {
        world_rows: [
            t.x_axis.to_array(),
            t.y_axis.to_array(),
            t.z_axis.to_array(),
        ],
        light_obj: light_obj.to_array(),
        colour,
        only_view,
    }
}

/// `world_from_mesh` of each object and the occluder of `scene`, with its kind and the
/// radius of a sphere about its origin that holds it.
pub(super) fn placements(scene: &Scene, unit_radius: &[f32; KINDS]) -> Vec<(usize, Mat4, f32)> {
    let mut out: Vec<(usize, Mat4, f32)> = scene
        .objects
        .iter()
        .map(|o| {
            let kind = o.shape.index();
            (
                kind,
                object_world_from_mesh(o).1,
                unit_radius[kind] * o.size_m,
            )
        })
        .collect();
    if let Some(occ) = &scene.occluder {
        let (scale, world_from_mesh) = occluder_world_from_mesh(occ);
        out.push((KIND_OCCLUDER, world_from_mesh, 0.5 * scale.length()));
    }
    out
}

/// An object's rotation and its unit mesh's placement in the world.
fn object_world_from_mesh(o: &SceneObject) -> (Quat, Mat4) {
    let rotation = Quat::from_array(o.rotation).normalize();
    let world_from_mesh = Mat4::from_scale_rotation_translation(
        Vec3::splat(o.size_m),
        rotation,
        Vec3::from_array(o.position_world),
    );
    (rotation, world_from_mesh)
}

/// The occluder's full extents and its unit cube's placement in the world.
fn occluder_world_from_mesh(occ: &Occluder) -> (Vec3, Mat4) {
    let scale = Vec3::from_array(occ.half_extents_m) * 2.0;
    let world_from_mesh = Mat4::from_scale_rotation_translation(
        scale,
        Quat::IDENTITY,
        Vec3::from_array(occ.position_world),
    );
    (scale, world_from_mesh)
}

/// Append the instances of `scene` (objects and occluder, drawn in every view of a pass)
/// to `out`, kind by kind, and return each kind's range.
pub(super) fn push_scene_instances(
    scene: &Scene,
    out: &mut Vec<InstanceRaw>,
) -> [Range<u32>; KINDS] {
    let light_world = Vec3::from_array(LIGHT_TOWARDS_WORLD).normalize();
    std::array::from_fn(|kind| {
        let start = out.len() as u32;
        if kind == KIND_OCCLUDER {
            if let Some(occ) = &scene.occluder {
                out.push(instance(
                    occluder_world_from_mesh(occ).1,
                    light_world,
                    packed_colour(Colour::OCCLUDER_RGB, MASK_OCCLUDER),
                    ALL_VIEWS,
                ));
            }
        } else {
            for o in scene.objects.iter().filter(|o| o.shape.index() == kind) {
                let (rotation, world_from_mesh) = object_world_from_mesh(o);
                out.push(instance(
                    world_from_mesh,
                    rotation.inverse() * light_world,
                    packed_colour(o.colour.rgb(), (o.id + 1) as u8),
                    ALL_VIEWS,
                ));
            }
        }
        start..out.len() as u32
    })
}

/// The frustum of K as planes `(n, d)` in the camera frame, inside where `n·p + d >= 0`,
/// `inset_px` inside the image border and in front of twice the near plane.
pub(super) fn frustum_planes(k: &Intrinsics, inset_px: f32) -> [(Vec3, f32); 5] {
    let (w, h) = (k.width as f32, k.height as f32);
    let e = inset_px;
    [
        (Vec3::new(0.0, 0.0, 1.0), -2.0 * NEAR_M),
        (Vec3::new(k.fx, 0.0, k.cx - e), 0.0),
        (Vec3::new(-k.fx, 0.0, w - e - k.cx), 0.0),
        (Vec3::new(0.0, k.fy, k.cy - e), 0.0),
        (Vec3::new(0.0, -k.fy, h - e - k.cy), 0.0),
    ]
}

/// Whether every object and the occluder lie inside the view's clip volume, so that the
/// rasteriser clips none of their triangles. Multiview passes hold only such views: a
/// software rasteriser (Mesa 22's llvmpipe) loses the layer of the vertices that clipping
/// makes, which would put those pieces on another view's layer.
pub(super) fn nothing_clipped(
    camera_from_world: Mat4,
    planes: &[(Vec3, f32); 5],
    placed: &[(usize, Mat4, f32)],
) -> bool {
    placed.iter().all(|&(_, world_from_mesh, radius)| {
        let centre = camera_from_world.transform_point3(world_from_mesh.w_axis.truncate());
        centre.z + radius < 0.5 * FAR_M
            && planes
                .iter()
                .all(|&(n, d)| (n.dot(centre) + d) / n.length() > radius * 1.01 + 1e-4)
    })
}

/// The ground disk's part inside the view's frustum (cut `GROUND_INSET_PX` inside the
/// image border and in front of the near plane, so the rasteriser clips none of it), as
/// a triangle fan appended to `out` in the world frame.
pub(super) fn push_ground(
    camera_from_world: Mat4,
    planes: &[(Vec3, f32); 5],
    ground_ring: &[Vec3],
    out: &mut Vec<Vertex>,
) -> Range<u32> {
    let start = out.len() as u32;
    let world_from_camera = camera_from_world.inverse();
    let mut polygon: Vec<Vec3> = ground_ring
        .iter()
        .map(|&p| camera_from_world.transform_point3(p))
        .collect();
    for &(n, d) in planes {
        let mut cut = Vec::with_capacity(polygon.len() + 1);
        for (i, &a) in polygon.iter().enumerate() {
            let b = polygon[(i + 1) % polygon.len()];
            let (da, db) = (n.dot(a) + d, n.dot(b) + d);
            if da >= 0.0 {
                cut.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                cut.push(a + (b - a) * (da / (da - db)));
            }
        }
        polygon = cut;
        if polygon.len() < 3 {
            return start..start;
        }
    }
    let world: Vec<[f32; 3]> = polygon
        .iter()
        .map(|&p| {
            let mut p = world_from_camera.transform_point3(p);
            p.z = 0.0;
            p.to_array()
        })
        .collect();
    let vertex = |position: [f32; 3]| Vertex {
        position,
        normal: [0.0, 0.0, 1.0],
    };
    for i in 1..world.len() - 1 {
        out.extend([vertex(world[0]), vertex(world[i]), vertex(world[i + 1])]);
    }
    start..out.len() as u32
}
