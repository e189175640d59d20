//! The camera rig: ring poses, intrinsics, and the camera and camera-base frames.
//!
//! Camera frame: OpenCV (x right, y down, z forward). Camera-base frame: origin at the
//! camera's ground projection, +y the horizontal viewing direction, +z up, +x = y × z.
//! Pixel `(i, j)` covers `[i, i+1) × [j, j+1)`; its centre is at `(i + 0.5, j + 0.5)`.

use rapier3d::glamx::{Mat3, Mat4, Vec2, Vec3, Vec4};
use serde::{Deserialize, Serialize};

use crate::depth_noise::DepthNoise;
use crate::scene_config::SceneConfig;

/// Pinhole intrinsics of a square-pixel camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels, x.
    pub fx: f32,
    /// Focal length in pixels, y.
    pub fy: f32,
    /// Principal point, x (pixels).
    pub cx: f32,
    /// Principal point, y (pixels).
    pub cy: f32,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Intrinsics {
    /// From a vertical field of view and a resolution; principal point at the image centre.
    #[must_use]
    pub fn from_fov(fov_y_rad: f32, width: u32, height: u32) -> Self {
        let fy = 0.5 * height as f32 / (0.5 * fov_y_rad).tan();
        Self {
            fx: fy,
            fy,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            width,
            height,
        }
    }

    /// The 3×3 matrix K, row-major.
    #[must_use]
    pub fn k_rows(&self) -> [[f32; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// Pixel coordinates of a camera-frame point (`None` behind the camera).
    #[must_use]
    pub fn project(&self, point_in_camera: Vec3) -> Option<Vec2> {
        if point_in_camera.z <= 1e-6 {
            return None;
        }
        Some(Vec2::new(
            self.fx * point_in_camera.x / point_in_camera.z + self.cx,
            self.fy * point_in_camera.y / point_in_camera.z + self.cy,
        ))
    }

    /// Whether pixel coordinates fall inside the image.
    #[must_use]
    pub fn contains(&self, uv: Vec2) -> bool {
        uv.x >= 0.0 && uv.y >= 0.0 && uv.x < self.width as f32 && uv.y < self.height as f32
    }

    /// Camera-frame direction (z = 1) through pixel coordinates `uv`.
    #[must_use]
    pub fn unproject(&self, uv: Vec2) -> Vec3 {
        Vec3::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy, 1.0)
    }
}

/// One camera pose of the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewPose {
    /// Maps camera-frame points to world points.
    pub world_from_camera: Mat4,
}

fn row_major(m: Mat4) -> [[f32; 4]; 4] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
        t.w_axis.to_array(),
    ]
}

impl ViewPose {
    /// A camera at `eye_world` looking at `target_world`, with world +z as up.
    ///
    /// The caller keeps the viewing direction away from vertical.
    #[must_use]
    pub fn look_at(eye_world: Vec3, target_world: Vec3) -> Self {
        let forward = (target_world - eye_world).normalize();
        let right = forward.cross(Vec3::Z).normalize();
        let down = forward.cross(right);
        Self {
            world_from_camera: Mat4::from_cols(
                right.extend(0.0),
                down.extend(0.0),
                forward.extend(0.0),
                eye_world.extend(1.0),
            ),
        }
    }

    /// From a row-major 4×4 `world_from_camera` matrix (as in JSON).
    #[must_use]
    pub fn from_rows(rows: [[f32; 4]; 4]) -> Self {
        Self {
            world_from_camera: Mat4::from_cols_array_2d(&rows).transpose(),
        }
    }

    /// Row-major `world_from_camera`, as written to JSON.
    #[must_use]
    pub fn world_from_camera_rows(&self) -> [[f32; 4]; 4] {
        row_major(self.world_from_camera)
    }

    /// The camera centre in the world.
    #[must_use]
    pub fn eye_world(&self) -> Vec3 {
        self.world_from_camera.w_axis.truncate()
    }

    /// Maps world points to camera-frame points (rigid inverse).
    #[must_use]
    pub fn camera_from_world(&self) -> Mat4 {
        let rotation = Mat3::from_mat4(self.world_from_camera).transpose();
        let t = -(rotation * self.eye_world());
        Mat4::from_cols(
            rotation.x_axis.extend(0.0),
            rotation.y_axis.extend(0.0),
            rotation.z_axis.extend(0.0),
            t.extend(1.0),
        )
    }

    /// Maps world points to the camera-base frame.
    #[must_use]
    pub fn camera_base_from_world(&self) -> Mat4 {
        let forward = self.world_from_camera.z_axis.truncate();
        let horizontal = Vec3::new(forward.x, forward.y, 0.0);
        let y = if horizontal.length_squared() > 1e-12 {
            horizontal.normalize()
        } else {
            // Looking straight down: fall back on the camera's "up" in the image.
            (-self.world_from_camera.y_axis.truncate())
                .with_z(0.0)
                .normalize()
        };
        let z = Vec3::Z;
        let x = y.cross(z);
        let origin = self.eye_world().with_z(0.0);
        let world_from_base = Mat4::from_cols(
            x.extend(0.0),
            y.extend(0.0),
            z.extend(0.0),
            origin.extend(1.0),
        );
        let rotation = Mat3::from_mat4(world_from_base).transpose();
        Mat4::from_cols(
            rotation.x_axis.extend(0.0),
            rotation.y_axis.extend(0.0),
            rotation.z_axis.extend(0.0),
            (-(rotation * origin)).extend(1.0),
        )
    }

    /// Row-major `world_from_camera_base`: the inverse of [`Self::camera_base_from_world`].
    #[must_use]
    pub fn world_from_camera_base_rows(&self) -> [[f32; 4]; 4] {
        row_major(self.camera_base_from_world().inverse())
    }

    /// World point → camera-frame point.
    #[must_use]
    pub fn to_camera(&self, point_world: Vec3) -> Vec3 {
        (self.camera_from_world() * Vec4::from((point_world, 1.0))).truncate()
    }
}

/// All camera poses of a config plus what every view shares: the intrinsics and the depth
/// sensor's noise.
///
/// View `v` lies on ring `v / n_views` at azimuth index `v % n_views`; azimuth index `k`
/// sits at angle `2πk / n_views` counter-clockwise from +x, seen from above.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRig {
    /// Poses, indexed by view.
    pub views: Vec<ViewPose>,
    /// Intrinsics shared by every view.
    pub intrinsics: Intrinsics,
    /// Views per ring.
    pub n_views: usize,
    /// Number of rings.
    pub n_rings: usize,
    /// The depth sensor's noise (`SceneConfig::depth_noise`), which sources of live frames
    /// add to the rendered depth; `None`: exact depth.
    pub depth_noise: Option<DepthNoise>,
}

impl CameraRig {
    /// The rig of a (validated) config.
    #[must_use]
    pub fn from_config(config: &SceneConfig) -> Self {
        let target = Vec3::ZERO;
        let distance = config.ring_radius_m.hypot(config.ring_height_m);
        let rings: Vec<(f32, f32)> = if config.elevations_deg.is_empty() {
            vec![(config.ring_radius_m, config.ring_height_m)]
        } else {
            config
                .elevations_deg
                .iter()
                .map(|e| {
                    let e_rad = e.to_radians();
                    (distance * e_rad.cos(), distance * e_rad.sin())
                })
                .collect()
        };
        let mut views = Vec::with_capacity(rings.len() * config.n_views);
        for &(radius, height) in &rings {
            for k in 0..config.n_views {
                let azimuth_rad = std::f32::consts::TAU * k as f32 / config.n_views as f32;
                let eye = Vec3::new(
                    radius * azimuth_rad.cos(),
                    radius * azimuth_rad.sin(),
                    height,
                );
                views.push(ViewPose::look_at(eye, target));
            }
        }
        let [width, height] = config.resolution;
        Self {
            views,
            intrinsics: Intrinsics::from_fov(config.fov_y_deg.to_radians(), width, height),
            n_views: config.n_views,
            n_rings: rings.len(),
            depth_noise: config.depth_noise,
        }
    }

    /// The view reached from `view` by moving `d_azimuth` steps along its ring (wrapping)
    /// and `d_ring` rings up or down (clamped to the rig).
    #[must_use]
    pub fn step(&self, view: usize, d_azimuth: i64, d_ring: i64) -> usize {
        let n = self.n_views as i64;
        let ring = (view / self.n_views) as i64;
        let k = (view % self.n_views) as i64;
        let new_k = (k + d_azimuth).rem_euclid(n);
        let new_ring = (ring + d_ring).clamp(0, self.n_rings as i64 - 1);
        (new_ring * n + new_k) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).length() < 1e-5
    }

    #[test]
    fn hand_computed_view_zero_of_default_ring() {
        let rig = CameraRig::from_config(&SceneConfig::default());
        let view = rig.views[0];
        // Eye at (1.6, 0, 1.0) looking at the origin.
        assert!(close(view.eye_world(), Vec3::new(1.6, 0.0, 1.0)));
        // The origin lies straight ahead at distance sqrt(1.6² + 1²).
        let origin_in_camera = view.to_camera(Vec3::ZERO);
        assert!(close(
            origin_in_camera,
            Vec3::new(0.0, 0.0, 1.6f32.hypot(1.0))
        ));
        // Looking along -x: world +y is to the camera's right... no: right = forward × up.
        // forward ≈ (-0.85, 0, -0.53); forward × z = (0, 0.85, 0)/|..| → right = -y? check:
        // (-a, 0, -b) × (0, 0, 1) = (0·1 − (−b)·0, (−b)·0 − (−a)·1, 0) = (0, a, 0) → +y.
        let right_world = view.world_from_camera.x_axis.truncate();
        assert!(close(right_world, Vec3::Y));
        // A point at world (0, 0.1, 0) is to the right of the image centre.
        let uv = rig
            .intrinsics
            .project(view.to_camera(Vec3::new(0.0, 0.1, 0.0)))
            .unwrap();
        assert!(uv.x > 64.0 && (uv.y - 64.0).abs() < 1e-3, "{uv:?}");
        // Camera-base frame: origin (1.6, 0, 0), +y = (-1, 0, 0), +x = y × z = (0, 1, 0).
        let base = view.camera_base_from_world();
        let p = (base * Vec4::new(0.0, 0.0, 0.0, 1.0)).truncate();
        assert!(close(p, Vec3::new(0.0, 1.6, 0.0)));
        let q = (base * Vec4::new(0.0, 0.5, 0.2, 1.0)).truncate();
        assert!(close(q, Vec3::new(0.5, 1.6, 0.2)));
    }

    #[test]
    fn views_are_counter_clockwise_and_evenly_spaced() {
        let rig = CameraRig::from_config(&SceneConfig {
            n_views: 4,
            ..SceneConfig::default()
        });
        assert!(close(rig.views[1].eye_world(), Vec3::new(0.0, 1.6, 1.0)));
        assert!(close(rig.views[2].eye_world(), Vec3::new(-1.6, 0.0, 1.0)));
        assert!(close(rig.views[3].eye_world(), Vec3::new(0.0, -1.6, 1.0)));
    }

    #[test]
    fn intrinsics_from_fov_hand_computed() {
        let k = Intrinsics::from_fov(90f32.to_radians(), 128, 64);
        assert!((k.fy - 32.0).abs() < 1e-4 && (k.fx - 32.0).abs() < 1e-4);
        assert_eq!((k.cx, k.cy), (64.0, 32.0));
        let uv = k.project(Vec3::new(1.0, -0.5, 2.0)).unwrap();
        assert!((uv.x - 80.0).abs() < 1e-4 && (uv.y - 24.0).abs() < 1e-4);
        assert!(k.project(Vec3::new(0.0, 0.0, -1.0)).is_none());
        let ray = k.unproject(uv);
        assert!(close(ray * 2.0, Vec3::new(1.0, -0.5, 2.0)));
    }

    #[test]
    fn camera_from_world_inverts_world_from_camera_and_rows_round_trip() {
        let rig = CameraRig::from_config(&SceneConfig {
            elevations_deg: vec![10.0, 45.0],
            ..SceneConfig::default()
        });
        assert_eq!(rig.views.len(), 72);
        for view in &rig.views {
            let m = view.camera_from_world() * view.world_from_camera;
            assert!(m.abs_diff_eq(Mat4::IDENTITY, 1e-5));
            assert_eq!(ViewPose::from_rows(view.world_from_camera_rows()), *view);
            let d = view.eye_world().length();
            assert!((d - 1.6f32.hypot(1.0)).abs() < 1e-4);
        }
        assert!(
            (rig.views[36].eye_world().z - 1.6f32.hypot(1.0) * 45f32.to_radians().sin()).abs()
                < 1e-4
        );
    }

    #[test]
    fn ring_steps_wrap_and_clamp() {
        let rig = CameraRig::from_config(&SceneConfig {
            elevations_deg: vec![10.0, 30.0],
            ..SceneConfig::default()
        });
        assert_eq!(rig.step(0, -1, 0), 35);
        assert_eq!(rig.step(35, 5, 0), 4);
        assert_eq!(rig.step(3, 0, 1), 39);
        assert_eq!(rig.step(39, 0, 1), 39);
        assert_eq!(rig.step(39, 0, -5), 3);
    }
}
