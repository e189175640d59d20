//! `Mesh`: the tessellated triangle meshes of every catalog shape, the occluder and the
//! ground, at unit size.
//!
//! Object meshes are built for `size = 1` from [`Shape::dims`], which is linear in the
//! size, so an object of size `s` is its shape's mesh scaled uniformly by `s`. Curved
//! surfaces are tessellated with their polygon radius scaled up so that each polygonal
//! cross-section has the area of the true circle: the mesh straddles the exact surface
//! instead of lying inside it, which halves the silhouette error of an inscribed polygon.
//!
//! Triangle budgets (front and back faces, before culling): cube 12, pyramid 6,
//! cylinder 92, cone 46, sphere 224, capsule 256, occluder 12, ground 62.

use std::f32::consts::{PI, TAU};

use bytemuck::{Pod, Zeroable};
use circumspect_scene::{Shape, ShapeDims, Vec3};

/// Segments around the axis of cylinders and cones.
pub const CYLINDER_SEGMENTS: u32 = 24;
/// Segments around spheres and capsules.
pub const SPHERE_SEGMENTS: u32 = 16;
/// Latitude bands of a sphere (pole to pole); a capsule cap has half as many.
pub const SPHERE_BANDS: u32 = 8;
/// Segments of the ground disk.
pub const GROUND_SEGMENTS: u32 = 64;
/// Radius of the ground disk, metres.
pub const GROUND_RADIUS_M: f32 = 4.0;

/// One mesh vertex in its object frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct Vertex {
    /// Position, object frame.
    pub position: [f32; 3],
    /// Unit outward normal, object frame.
    pub normal: [f32; 3],
}

/// An indexed triangle list, counter-clockwise seen from outside.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertices.
    pub vertices: Vec<Vertex>,
    /// Triangle indices into `vertices`.
    pub indices: Vec<u16>,
}

/// Radius factor that gives a regular `n`-gon the area of its circumscribing circle.
fn equal_area_factor(n: u32) -> f32 {
    let n = n as f32;
    (TAU / (n * (TAU / n).sin())).sqrt()
}

impl Mesh {
    fn vertex(&mut self, position: Vec3, normal: Vec3) -> u16 {
        let index = self.vertices.len() as u16;
        self.vertices.push(Vertex {
            position: position.to_array(),
            normal: normal.normalize().to_array(),
        });
        index
    }

    fn triangle(&mut self, a: u16, b: u16, c: u16) {
        self.indices.extend_from_slice(&[a, b, c]);
    }

    /// A flat convex polygon (vertices counter-clockwise seen from outside), as a fan.
    fn flat_polygon(&mut self, corners: &[Vec3]) {
        let normal = (corners[1] - corners[0]).cross(corners[2] - corners[0]);
        let first = self.vertices.len() as u16;
        for &corner in corners {
            self.vertex(corner, normal);
        }
        for k in 1..corners.len() as u16 - 1 {
            self.triangle(first, first + k, first + k + 1);
        }
    }

    /// Triangles in the mesh.
    #[must_use]
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// The unit-size mesh of `shape` (its dimensions at `size = 1`).
    #[must_use]
    pub fn of_shape(shape: Shape) -> Mesh {
        match shape.dims(1.0) {
            ShapeDims::Cube { half_side_m } => Mesh::cuboid(Vec3::splat(half_side_m)),
            ShapeDims::Sphere { radius_m } => Mesh::sphere(radius_m),
            ShapeDims::Cylinder {
                radius_m,
                half_height_m,
            } => Mesh::cylinder(radius_m, half_height_m),
            ShapeDims::Cone {
                radius_m,
                half_height_m,
            } => Mesh::cone(radius_m, half_height_m),
            ShapeDims::Capsule {
                radius_m,
                half_segment_m,
            } => Mesh::capsule_x(radius_m, half_segment_m),
            ShapeDims::Pyramid {
                half_base_m,
                half_height_m,
            } => Mesh::pyramid(half_base_m, half_height_m),
        }
    }

    /// An axis-aligned box centred at the origin.
    #[must_use]
    pub fn cuboid(half_extents: Vec3) -> Mesh {
        let h = half_extents;
        let p = |x: f32, y: f32, z: f32| Vec3::new(x * h.x, y * h.y, z * h.z);
        let mut mesh = Mesh::default();
        mesh.flat_polygon(&[
            p(1., -1., -1.),
            p(1., 1., -1.),
            p(1., 1., 1.),
            p(1., -1., 1.),
        ]);
        mesh.flat_polygon(&[
            p(-1., 1., -1.),
            p(-1., -1., -1.),
            p(-1., -1., 1.),
            p(-1., 1., 1.),
        ]);
        mesh.flat_polygon(&[
            p(1., 1., -1.),
            p(-1., 1., -1.),
            p(-1., 1., 1.),
            p(1., 1., 1.),
        ]);
        mesh.flat_polygon(&[
            p(-1., -1., -1.),
            p(1., -1., -1.),
            p(1., -1., 1.),
            p(-1., -1., 1.),
        ]);
        mesh.flat_polygon(&[
            p(-1., -1., 1.),
            p(1., -1., 1.),
            p(1., 1., 1.),
            p(-1., 1., 1.),
        ]);
        mesh.flat_polygon(&[
            p(-1., 1., -1.),
            p(1., 1., -1.),
            p(1., -1., -1.),
            p(-1., -1., -1.),
        ]);
        mesh
    }

    /// A square pyramid: base at `z = -h`, apex at `z = +h`.
    #[must_use]
    pub fn pyramid(half_base: f32, half_height: f32) -> Mesh {
        let (b, h) = (half_base, half_height);
        let apex = Vec3::new(0.0, 0.0, h);
        let base = [
            Vec3::new(-b, -b, -h),
            Vec3::new(b, -b, -h),
            Vec3::new(b, b, -h),
            Vec3::new(-b, b, -h),
        ];
        let mut mesh = Mesh::default();
        for k in 0..4 {
            mesh.flat_polygon(&[base[k], base[(k + 1) % 4], apex]);
        }
        mesh.flat_polygon(&[base[3], base[2], base[1], base[0]]);
        mesh
    }

    /// A ring of `n` points of radius `r` around z at height `z`.
    fn ring(n: u32, r: f32, z: f32) -> Vec<Vec3> {
        (0..n)
            .map(|k| {
                let a = TAU * k as f32 / n as f32;
                Vec3::new(r * a.cos(), r * a.sin(), z)
            })
            .collect()
    }

    /// A cylinder along z, centred at the origin.
    #[must_use]
    pub fn cylinder(radius: f32, half_height: f32) -> Mesh {
        let n = CYLINDER_SEGMENTS;
        let r = radius * equal_area_factor(n);
        let bottom = Mesh::ring(n, r, -half_height);
        let top = Mesh::ring(n, r, half_height);
        let mut mesh = Mesh::default();
        let first = mesh.vertices.len() as u16;
        for k in 0..n as usize {
            let normal = bottom[k].with_z(0.0);
            mesh.vertex(bottom[k], normal);
            mesh.vertex(top[k], normal);
        }
        for k in 0..n as u16 {
            let next = (k + 1) % n as u16;
            let (b0, t0, b1, t1) = (
                first + 2 * k,
                first + 2 * k + 1,
                first + 2 * next,
                first + 2 * next + 1,
            );
            mesh.triangle(b0, b1, t1);
            mesh.triangle(b0, t1, t0);
        }
        mesh.flat_polygon(&top);
        let reversed: Vec<Vec3> = bottom.into_iter().rev().collect();
        mesh.flat_polygon(&reversed);
        mesh
    }

    /// A cone along z, apex up, centred at the middle of its height.
    #[must_use]
    pub fn cone(radius: f32, half_height: f32) -> Mesh {
        let n = CYLINDER_SEGMENTS;
        let r = radius * equal_area_factor(n);
        let base = Mesh::ring(n, r, -half_height);
        let apex = Vec3::new(0.0, 0.0, half_height);
        // Slant normal at azimuth a: (cos a, sin a, r / height) normalised.
        let slant = |a: f32| Vec3::new(a.cos(), a.sin(), r / (2.0 * half_height));
        let mut mesh = Mesh::default();
        for k in 0..n as usize {
            let a0 = TAU * k as f32 / n as f32;
            let a1 = TAU * (k + 1) as f32 / n as f32;
            let i0 = mesh.vertex(base[k], slant(a0));
            let i1 = mesh.vertex(base[(k + 1) % n as usize], slant(a1));
            let tip = mesh.vertex(apex, slant(0.5 * (a0 + a1)));
            mesh.triangle(i0, i1, tip);
        }
        let reversed: Vec<Vec3> = base.into_iter().rev().collect();
        mesh.flat_polygon(&reversed);
        mesh
    }

    /// Smooth latitude-longitude grid: rings of points `centre + r·(dir)` for polar angles
    /// `polar` (0 = +axis), around `axis`, stitched band by band; poles are single points.
    fn lat_long(mesh: &mut Mesh, rings: &[(Vec3, f32)], r: f32, axis: usize) {
        let n = SPHERE_SEGMENTS;
        let dir = |polar: f32, azimuth: f32| -> Vec3 {
            let (s, c) = polar.sin_cos();
            let (u, v) = (s * azimuth.cos(), s * azimuth.sin());
            // `axis` is the polar axis; (u, v) span the other two, right-handed.
            match axis {
                0 => Vec3::new(c, u, v),
                _ => Vec3::new(u, v, c),
            }
        };
        let mut previous: Option<Vec<u16>> = None;
        for &(centre, polar) in rings {
            let pole = polar.abs() < 1e-6 || (polar - PI).abs() < 1e-6;
            let ring: Vec<u16> = if pole {
                let d = dir(polar, 0.0);
                let i = mesh.vertex(centre + r * d, d);
                vec![i; n as usize]
            } else {
                (0..n)
                    .map(|k| {
                        let d = dir(polar, TAU * k as f32 / n as f32);
                        mesh.vertex(centre + r * d, d)
                    })
                    .collect()
            };
            if let Some(prev) = &previous {
                for k in 0..n as usize {
                    let next = (k + 1) % n as usize;
                    let (p0, p1, q0, q1) = (prev[k], prev[next], ring[k], ring[next]);
                    if p0 != p1 {
                        mesh.triangle(p0, q0, p1);
                    }
                    if q0 != q1 {
                        mesh.triangle(p1, q0, q1);
                    }
                }
            }
            previous = Some(ring);
        }
    }

    /// A UV sphere centred at the origin.
    #[must_use]
    pub fn sphere(radius: f32) -> Mesh {
        let r = radius * equal_area_factor(SPHERE_SEGMENTS);
        let rings: Vec<(Vec3, f32)> = (0..=SPHERE_BANDS)
            .map(|j| (Vec3::ZERO, PI * j as f32 / SPHERE_BANDS as f32))
            .collect();
        let mut mesh = Mesh::default();
        Mesh::lat_long(&mut mesh, &rings, r, 2);
        mesh
    }

    /// A capsule whose inner segment runs along x from `-half_segment` to `+half_segment`.
    #[must_use]
    pub fn capsule_x(radius: f32, half_segment: f32) -> Mesh {
        let r = radius * equal_area_factor(SPHERE_SEGMENTS);
        let half_bands = SPHERE_BANDS / 2;
        let plus = Vec3::new(half_segment, 0.0, 0.0);
        let mut rings: Vec<(Vec3, f32)> = (0..=half_bands)
            .map(|j| (plus, PI * j as f32 / SPHERE_BANDS as f32))
            .collect();
        rings.extend(
            (half_bands..=SPHERE_BANDS).map(|j| (-plus, PI * j as f32 / SPHERE_BANDS as f32)),
        );
        let mut mesh = Mesh::default();
        Mesh::lat_long(&mut mesh, &rings, r, 0);
        mesh
    }

    /// The ground: a horizontal disk at `z = 0`, facing up.
    #[must_use]
    pub fn ground() -> Mesh {
        let mut mesh = Mesh::default();
        mesh.flat_polygon(&Mesh::ring(GROUND_SEGMENTS, GROUND_RADIUS_M, 0.0));
        mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_meshes() -> Vec<(String, Mesh)> {
        let mut meshes: Vec<(String, Mesh)> = Shape::ALL
            .iter()
            .map(|s| (s.name().to_owned(), Mesh::of_shape(*s)))
            .collect();
        meshes.push(("ground".into(), Mesh::ground()));
        meshes
    }

    #[test]
    fn triangles_wind_counter_clockwise_from_outside() {
        for (name, mesh) in all_meshes() {
            for t in mesh.indices.chunks_exact(3) {
                let [a, b, c] = [t[0], t[1], t[2]]
                    .map(|i| Vec3::from_array(mesh.vertices[i as usize].position));
                let face = (b - a).cross(c - a);
                let centroid = (a + b + c) / 3.0;
                let outward = if name == "ground" { Vec3::Z } else { centroid };
                assert!(
                    face.dot(outward) > 0.0,
                    "{name}: inward triangle {a} {b} {c}"
                );
                let n = Vec3::from_array(mesh.vertices[t[0] as usize].normal);
                assert!(n.dot(face) > 0.0, "{name}: normal disagrees with winding");
            }
        }
    }

    #[test]
    fn budgets_are_as_documented_and_meshes_fit_their_shape() {
        let counts: Vec<usize> = all_meshes()
            .iter()
            .map(|(_, m)| m.triangle_count())
            .collect();
        assert_eq!(counts, vec![12, 224, 92, 46, 256, 6, 62]);
        for shape in Shape::ALL {
            let dims = shape.dims(1.0);
            let mesh = Mesh::of_shape(shape);
            let top = mesh
                .vertices
                .iter()
                .map(|v| v.position[2])
                .fold(f32::MIN, f32::max);
            let tolerance = 0.5 * (equal_area_factor(SPHERE_SEGMENTS) - 1.0) + 1e-6;
            assert!(
                (top - dims.half_height_m()).abs() <= tolerance,
                "{shape:?} top {top}"
            );
        }
    }
}
