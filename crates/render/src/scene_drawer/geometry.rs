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
    /// The first three rows of `world_from_mesh` (the shader's `world_row0..2`, locations
    /// 2 to 4).
    world_from_mesh: [[f32; 4]; 3],
    /// Direction towards the light in the object's coordinate frame.
    light_obj: [f32; 3],
    /// Albedo r | g << 8 | b << 16 | mask << 24.
    colour: u32,
    /// The view of the pass this instance is drawn in, or `ALL_VIEWS`.
    only_view: u32,
}

pub(super) fn packed_colour(rgb: [u8; 3], mask: u8) -> u32 {
    u32::from(rgb[0]) | u32::from(rgb[1]) << 8 | u32::from(rgb[2]) << 16 | u32::from(mask) << 24
}

/// The projection of K: a point in the camera coordinate frame → clip coordinates, with
/// `w` = camera z and the pixel grid of K exactly (pixel `(i, j)` covers
/// `[i, i+1) × [j, j+1)` in K's image coordinates).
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
        world_from_mesh: [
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
    let rotation = Quat::from_array(o.rotation_world_from_object).normalize();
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

/// The frustum of K as planes `(n, d)` in the camera coordinate frame, inside where
/// `n·p + d >= 0`, `inset_px` inside the image border and in front of twice the near plane.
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
/// a triangle fan appended to `out` in the world coordinate frame.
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

#[cfg(test)]
#[allow(clippy::float_cmp)] // copied values (instance fields, ground z, normals) are exact
mod tests {
    use circumspect_scene::rapier3d::glamx::Vec4;
    use circumspect_scene::Shape;

    use super::super::testing::{object, scene};
    use super::*;

    const NO_ROTATION: [f32; 4] = [0.0, 0.0, 0.0, 1.0];
    /// A quarter turn about world z, `[x, y, z, w]`.
    const QUARTER_TURN_Z: [f32; 4] = [
        0.0,
        0.0,
        std::f32::consts::FRAC_1_SQRT_2,
        std::f32::consts::FRAC_1_SQRT_2,
    ];

    fn close(a: Vec3, b: Vec3, tolerance: f32) -> bool {
        (a - b).abs().max_element() <= tolerance
    }

    /// `width × height` pixels, focal lengths `f`, principal point at the image centre.
    fn intrinsics(f: f32, width: u32, height: u32) -> Intrinsics {
        Intrinsics {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            width,
            height,
        }
    }

    /// `camera_from_world` of a camera at `position` whose x, y and z axes point along
    /// `x`, `y` and `z` (world coordinates).
    fn camera_from_world(x: Vec3, y: Vec3, z: Vec3, position: Vec3) -> Mat4 {
        Mat4::from_cols(
            x.extend(0.0),
            y.extend(0.0),
            z.extend(0.0),
            position.extend(1.0),
        )
        .inverse()
    }

    /// The point in the camera coordinate frame seen at pixel `(u, v)` at depth `z`
    /// through `k`.
    fn seen_at(k: &Intrinsics, u: f32, v: f32, z: f32) -> Vec3 {
        Vec3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
    }

    fn inside(planes: &[(Vec3, f32); 5], p: Vec3) -> bool {
        planes.iter().all(|&(n, d)| n.dot(p) + d >= 0.0)
    }

    /// The distinct positions of `vertices` (within 1e-4 m).
    fn corners(vertices: &[Vertex]) -> Vec<Vec3> {
        let mut out: Vec<Vec3> = Vec::new();
        for v in vertices {
            let p = Vec3::from_array(v.position);
            if !out.iter().any(|&q| close(p, q, 1e-4)) {
                out.push(p);
            }
        }
        out
    }

    /// A square of side 20 m about the world origin on the ground, counter-clockwise seen
    /// from above.
    fn square_ring() -> Vec<Vec3> {
        [(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)]
            .map(|(x, y)| Vec3::new(x, y, 0.0))
            .to_vec()
    }

    #[test]
    fn packed_colour_puts_red_lowest_and_the_mask_highest() {
        assert_eq!(packed_colour([0x11, 0x22, 0x33], 0x44), 0x4433_2211);
        assert_eq!(packed_colour([255, 0, 0], 0), 0x0000_00ff);
        assert_eq!(packed_colour([0, 0, 0], 255), 0xff00_0000);
    }

    #[test]
    fn instance_holds_the_first_three_rows_of_world_from_mesh() {
        let world_from_mesh = Mat4::from_scale_rotation_translation(
            Vec3::new(2.0, 3.0, 4.0),
            Quat::IDENTITY,
            Vec3::new(5.0, 6.0, 7.0),
        );
        let raw = instance(world_from_mesh, Vec3::new(0.0, 0.6, 0.8), 0xdead_beef, 3);
        assert_eq!(
            raw.world_from_mesh,
            [
                [2.0, 0.0, 0.0, 5.0],
                [0.0, 3.0, 0.0, 6.0],
                [0.0, 0.0, 4.0, 7.0]
            ]
        );
        assert_eq!(raw.light_obj, [0.0, 0.6, 0.8]);
        assert_eq!(raw.colour, 0xdead_beef);
        assert_eq!(raw.only_view, 3);
    }

    #[test]
    fn an_object_mesh_is_scaled_then_rotated_then_moved() {
        let o = object(0, Shape::Cube, 0.5, [1.0, 2.0, 0.0], QUARTER_TURN_Z);
        let (rotation, world_from_mesh) = object_world_from_mesh(&o);
        // Mesh x: half a metre, turned onto world y, from (1, 2, 0).
        assert!(close(
            world_from_mesh.transform_point3(Vec3::X),
            Vec3::new(1.0, 2.5, 0.0),
            1e-6
        ));
        assert!(close(
            world_from_mesh.transform_point3(Vec3::Z),
            Vec3::new(1.0, 2.0, 0.5),
            1e-6
        ));
        assert!(close(rotation * Vec3::X, Vec3::Y, 1e-6));
    }

    #[test]
    fn the_occluder_cube_is_stretched_to_its_extents() {
        let occ = Occluder {
            position_world: [0.0, 1.0, 0.3],
            half_extents_m: [0.1, 0.2, 0.3],
        };
        let (scale, world_from_mesh) = occluder_world_from_mesh(&occ);
        assert!(close(scale, Vec3::new(0.2, 0.4, 0.6), 1e-6));
        assert!(close(
            world_from_mesh.transform_point3(Vec3::splat(0.5)),
            Vec3::new(0.1, 1.2, 0.6),
            1e-6
        ));
        assert!(close(
            world_from_mesh.transform_point3(Vec3::splat(-0.5)),
            Vec3::new(-0.1, 0.8, 0.0),
            1e-6
        ));
    }

    #[test]
    fn placements_bound_each_mesh_by_its_scaled_radius() {
        let s = scene(
            vec![
                object(0, Shape::Cube, 0.5, [1.0, 0.0, 0.25], NO_ROTATION),
                object(1, Shape::Sphere, 0.2, [0.0, 1.0, 0.1], NO_ROTATION),
            ],
            Some(Occluder {
                position_world: [0.0, 0.0, 0.6],
                half_extents_m: [0.15, 0.2, 0.6],
            }),
        );
        let unit_radius = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let placed = placements(&s, &unit_radius);
        let summary: Vec<(usize, Vec3, f32)> = placed
            .iter()
            .map(|&(kind, m, r)| (kind, m.w_axis.truncate(), r))
            .collect();
        assert_eq!(summary.len(), 3);
        // Cube (kind 0): 0.5 m × 1.0; sphere (kind 1): 0.2 m × 2.0; occluder: half the
        // diagonal of its 0.3 × 0.4 × 1.2 m box, sqrt(0.09 + 0.16 + 1.44) / 2 = 0.65.
        for (got, (kind, centre, radius)) in summary.iter().zip([
            (0, Vec3::new(1.0, 0.0, 0.25), 0.5),
            (1, Vec3::new(0.0, 1.0, 0.1), 0.4),
            (KIND_OCCLUDER, Vec3::new(0.0, 0.0, 0.6), 0.65),
        ]) {
            assert_eq!(got.0, kind);
            assert!(close(got.1, centre, 1e-6), "{got:?}");
            assert!((got.2 - radius).abs() < 1e-6, "{got:?}");
        }
    }

    #[test]
    fn scene_instances_are_grouped_by_kind_and_carry_their_mask() {
        let s = scene(
            vec![
                object(0, Shape::Sphere, 0.2, [0.0, 0.0, 0.1], QUARTER_TURN_Z),
                object(1, Shape::Cube, 0.2, [0.5, 0.0, 0.1], NO_ROTATION),
                object(2, Shape::Sphere, 0.2, [0.0, 0.5, 0.1], NO_ROTATION),
            ],
            Some(Occluder {
                position_world: [0.0, 0.0, 0.25],
                half_extents_m: [0.1, 0.1, 0.25],
            }),
        );
        // One instance already there: the ranges start after it.
        let mut out = vec![instance(Mat4::IDENTITY, Vec3::Z, 0, 0)];
        let ranges = push_scene_instances(&s, &mut out);
        // Cubes (kind 0): object 1; spheres (kind 1): objects 0 and 2; then four empty
        // kinds; the occluder last.
        assert_eq!(ranges, [1..2, 2..4, 4..4, 4..4, 4..4, 4..4, 4..5]);
        let masks: Vec<u32> = out[1..].iter().map(|i| i.colour >> 24).collect();
        assert_eq!(masks, [2, 1, 3, 254]);
        assert_eq!(out[4].colour, 0xfe60_6060, "the occluder is grey 96");
        for (raw, o) in out[1..4]
            .iter()
            .zip([&s.objects[1], &s.objects[0], &s.objects[2]])
        {
            let [r, g, b] = o.colour.rgb();
            assert_eq!(raw.colour & 0xff_ffff, u32::from_le_bytes([r, g, b, 0]));
        }
        assert!(out[1..].iter().all(|i| i.only_view == u32::MAX));
        // The light in each mesh's own coordinates: unturned for object 1 and the
        // occluder; turned a quarter back about z for object 0, (x, y) → (y, -x).
        let norm = (0.4f32 * 0.4 + 0.25 * 0.25 + 1.0).sqrt();
        let unturned = Vec3::new(0.4, 0.25, 1.0) / norm;
        let turned = Vec3::new(0.25, -0.4, 1.0) / norm;
        for (index, light) in [(1, unturned), (2, turned), (3, unturned), (4, unturned)] {
            assert!(
                close(Vec3::from_array(out[index].light_obj), light, 1e-6),
                "instance {index}: {:?}",
                out[index].light_obj
            );
        }
    }

    #[test]
    fn clip_from_camera_maps_the_pixel_grid_and_the_depth_range() {
        let k = Intrinsics {
            fx: 80.0,
            fy: 60.0,
            cx: 40.0,
            cy: 30.0,
            width: 100,
            height: 50,
        };
        let m = clip_from_camera(&k);
        // 2 fx / w, 2 cx / w - 1; -2 fy / h, 1 - 2 cy / h; w = camera z.
        assert!(
            (m.row(0) - Vec4::new(1.6, 0.0, -0.2, 0.0))
                .abs()
                .max_element()
                < 1e-6
        );
        assert!(
            (m.row(1) - Vec4::new(0.0, -2.4, -0.2, 0.0))
                .abs()
                .max_element()
                < 1e-6
        );
        assert_eq!(m.row(3), Vec4::new(0.0, 0.0, 1.0, 0.0));
        let ndc = |p: Vec3| {
            let c = m * p.extend(1.0);
            (c.truncate() / c.w, c.w)
        };
        // The top-left corner of pixel (0, 0) and the bottom-right one of the last pixel.
        let (top_left, w) = ndc(seen_at(&k, 0.0, 0.0, 2.0));
        assert!(close(
            top_left.truncate().extend(0.0),
            Vec3::new(-1.0, 1.0, 0.0),
            1e-6
        ));
        assert!((w - 2.0).abs() < 1e-6);
        let (bottom_right, _) = ndc(seen_at(&k, 100.0, 50.0, 3.0));
        assert!(close(
            bottom_right.truncate().extend(0.0),
            Vec3::new(1.0, -1.0, 0.0),
            1e-6
        ));
        // Depth 0 at the near plane, 1 at the far plane.
        assert!(ndc(Vec3::new(0.0, 0.0, 0.01)).0.z.abs() < 1e-5);
        assert!((ndc(Vec3::new(0.0, 0.0, 100.0)).0.z - 1.0).abs() < 1e-5);
    }

    #[test]
    fn frustum_planes_bound_the_inset_image_and_twice_the_near_plane() {
        let k = intrinsics(50.0, 100, 80);
        let planes = frustum_planes(&k, 0.25);
        for (u, v, z, expected) in [
            (50.0, 40.0, 2.0, true),
            (0.3, 40.0, 2.0, true),
            (0.2, 40.0, 2.0, false),
            (99.7, 40.0, 2.0, true),
            (99.8, 40.0, 2.0, false),
            (50.0, 0.3, 2.0, true),
            (50.0, 0.2, 2.0, false),
            (50.0, 79.7, 2.0, true),
            (50.0, 79.8, 2.0, false),
            (50.0, 40.0, 0.021, true),
            (50.0, 40.0, 0.019, false),
        ] {
            assert_eq!(
                inside(&planes, seen_at(&k, u, v, z)),
                expected,
                "pixel ({u}, {v}) at {z} m"
            );
        }
        assert!(
            !inside(&planes, Vec3::new(0.0, 0.0, -1.0)),
            "behind the camera"
        );
    }

    #[test]
    fn nothing_clipped_holds_only_when_every_mesh_is_well_inside() {
        // A 90° field of view; the camera 5 m behind the world origin, looking along +z.
        let k = intrinsics(50.0, 100, 100);
        let planes = frustum_planes(&k, 0.0);
        let camera_from_world = Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0));
        let at = |x: f32, y: f32, z: f32, radius: f32| {
            (0, Mat4::from_translation(Vec3::new(x, y, z)), radius)
        };
        let centred = at(0.0, 0.0, 0.0, 0.5);
        // 5 m deep and 2 m aside: 3/√2 ≈ 2.1 m from the side plane.
        assert!(nothing_clipped(
            camera_from_world,
            &planes,
            &[centred, at(2.0, 0.0, 0.0, 0.5)]
        ));
        for (name, placed) in [
            ("across the left border", at(-5.0, 0.0, 0.0, 0.5)),
            ("wholly left of the view", at(-20.0, 0.0, 0.0, 0.5)),
            ("across the bottom border", at(0.0, 5.0, 0.0, 0.5)),
            ("across the near plane", at(0.0, 0.0, -4.99, 0.5)),
            ("behind the camera", at(0.0, 0.0, -8.0, 0.5)),
            ("beyond half the far plane", at(0.0, 0.0, 44.8, 0.5)),
        ] {
            assert!(
                !nothing_clipped(camera_from_world, &planes, &[centred, placed]),
                "{name}"
            );
        }
        assert!(nothing_clipped(
            camera_from_world,
            &planes,
            &[at(0.0, 0.0, 44.0, 0.5)]
        ));
        // Centre 4 m aside at 5 m deep: 1/√2 ≈ 0.71 m from the left plane, so a 0.5 m
        // sphere stays inside and a 1 m one crosses it.
        assert!(nothing_clipped(
            camera_from_world,
            &planes,
            &[at(-4.0, 0.0, 0.0, 0.5)]
        ));
        assert!(!nothing_clipped(
            camera_from_world,
            &planes,
            &[at(-4.0, 0.0, 0.0, 1.0)]
        ));
    }

    #[test]
    fn ground_seen_from_above_is_cut_to_the_inset_image_footprint() {
        // 1 m above the origin looking straight down, 90° field of view: at 1 m the image
        // spans ±1 m, the 0.25 px inset ±(49.75 / 50) = ±0.995 m.
        let k = intrinsics(50.0, 100, 100);
        let camera_from_world =
            camera_from_world(Vec3::X, Vec3::NEG_Y, Vec3::NEG_Z, Vec3::new(0.0, 0.0, 1.0));
        let planes = frustum_planes(&k, 0.25);
        let mut out = vec![Vertex {
            position: [9.0; 3],
            normal: [0.0; 3],
        }];
        let range = push_ground(camera_from_world, &planes, &square_ring(), &mut out);
        assert_eq!(
            range,
            1..7,
            "a square: two triangles after the vertex already there"
        );
        let fan = &out[1..];
        let mut got = corners(fan);
        got.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        let expected = [
            (-0.995, -0.995),
            (-0.995, 0.995),
            (0.995, -0.995),
            (0.995, 0.995),
        ]
        .map(|(x, y)| Vec3::new(x, y, 0.0));
        assert_eq!(got.len(), 4, "{got:?}");
        for (g, e) in got.iter().zip(expected) {
            assert!(close(*g, e, 1e-5), "{got:?}");
        }
        assert!(fan
            .iter()
            .all(|v| v.position[2] == 0.0 && v.normal == [0.0, 0.0, 1.0]));
    }

    #[test]
    fn ground_up_to_the_horizon_keeps_its_visible_part_facing_up() {
        // 1 m high at y = -3, looking along +y: the bottom inset row sees the ground
        // 1 / 0.995 m ahead (y = -1.994975, x = ±1); the square's sides x = ±10 enter the
        // view 10 / 0.995 m ahead (y = 7.050251); its far corners (±10, 10) are in view.
        let k = intrinsics(50.0, 100, 100);
        let camera_from_world =
            camera_from_world(Vec3::X, Vec3::NEG_Z, Vec3::Y, Vec3::new(0.0, -3.0, 1.0));
        let planes = frustum_planes(&k, 0.25);
        let mut out = Vec::new();
        let range = push_ground(camera_from_world, &planes, &square_ring(), &mut out);
        assert_eq!(range, 0..12, "a hexagon: four triangles");
        let got = corners(&out);
        assert_eq!(got.len(), 6, "{got:?}");
        for expected in [
            (-1.0, -1.994_975),
            (1.0, -1.994_975),
            (10.0, 7.050_251),
            (10.0, 10.0),
            (-10.0, 10.0),
            (-10.0, 7.050_251),
        ] {
            let e = Vec3::new(expected.0, expected.1, 0.0);
            assert!(got.iter().any(|&g| close(g, e, 1e-4)), "{e} not in {got:?}");
        }
        for t in out.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|i| Vec3::from_array(t[i].position));
            assert!(a.z == 0.0 && b.z == 0.0 && c.z == 0.0, "on the ground");
            assert!((b - a).cross(c - a).z > 0.0, "counter-clockwise from above");
        }
    }

    #[test]
    fn ground_is_empty_for_a_camera_looking_up() {
        let k = intrinsics(50.0, 100, 100);
        let camera_from_world =
            camera_from_world(Vec3::X, Vec3::Y, Vec3::Z, Vec3::new(0.0, 0.0, 1.0));
        let mut out = Vec::new();
        let range = push_ground(
            camera_from_world,
            &frustum_planes(&k, 0.25),
            &square_ring(),
            &mut out,
        );
        assert_eq!(range, 0..0);
        assert!(out.is_empty());
    }
}
