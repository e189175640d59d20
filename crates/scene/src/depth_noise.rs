//! `DepthNoise`: a seeded model of a structured-light / stereo depth sensor's errors, the
//! `depth_noise` field of [`SceneConfig`](crate::SceneConfig).

use serde::{Deserialize, Serialize};

use crate::error::SceneError;
use crate::rng::SceneRng;

/// Random-stream purpose of depth noise (0 is placement, 1 the episode draws).
const PURPOSE_DEPTH_NOISE: u64 = 2;

/// Sensor noise applied on the CPU to a rendered depth image (metres, 0 = no hit).
///
/// For each valid pixel (finite depth `z > 0`): with probability `edge_dropout_prob` it is
/// dropped (set to 0) when a 4-neighbour's depth differs by more than `edge_jump_m` or is
/// invalid (depth discontinuities, where real sensors lose their match); otherwise it gets
/// Gaussian axial noise of standard deviation `σ(z) = sigma_a_m + sigma_b_per_m · z²`, is
/// rounded to a multiple of `quantisation_m` (0 = no rounding) and clamped at 0. So away
/// from discontinuities the error has mean 0 and variance `σ(z)²` (plus `quantisation_m²/12`
/// from the rounding when `σ(z)` is well above the step). Invalid pixels stay as they are.
///
/// Every random draw is a pure function of `(seed, pixel index)`, so the result is
/// deterministic and the same whatever the order of evaluation; `BatchEnv` and `dump` seed
/// view `v` of scene `index` of generator `seed` with [`DepthNoise::view_seed`], so the
/// noise does not depend on batching, workers or shards.
///
/// In JSON a missing parameter takes its default: `{"depth_noise": {}}` is the default
/// sensor, `{"depth_noise": {"quantisation_m": 0}}` the same without rounding.
///
/// # Example
/// ```
/// use circumspect_scene::DepthNoise;
/// let mut depth = vec![1.0_f32; 16];
/// DepthNoise::default().apply(&mut depth, 4, 4, 7).unwrap();
/// assert!(depth.iter().all(|z| (z - 1.0).abs() < 0.05));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoise {
    /// Constant part of the axial standard deviation, metres.
    pub sigma_a_m: f32,
    /// Quadratic part: σ grows by this times z² (z in metres), 1/metres.
    pub sigma_b_per_m: f32,
    /// A neighbour depth jump above this marks a discontinuity, metres.
    pub edge_jump_m: f32,
    /// Probability that a pixel at a discontinuity is dropped.
    pub edge_dropout_prob: f32,
    /// Depth quantisation step, metres (0 = none).
    pub quantisation_m: f32,
}

impl Default for DepthNoise {
    /// Roughly a Kinect-class sensor: σ = 1.2 mm + 1.9 mm·z², 1 mm steps, half the pixels
    /// at jumps of more than 5 cm dropped.
    fn default() -> Self {
        Self {
            sigma_a_m: 0.0012,
            sigma_b_per_m: 0.0019,
            edge_jump_m: 0.05,
            edge_dropout_prob: 0.5,
            quantisation_m: 0.001,
        }
    }
}

/// `SplitMix64` finaliser: a 64-bit mix with full avalanche.
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in the open interval (0, 1) from the top 23 bits: `(k + 0.5) / 2²³` is exact in
/// `f32`, so neither 0 (the logarithm) nor 1 (a dropout probability of 1) is ever drawn.
fn unit(bits: u64) -> f32 {
    ((bits >> 41) as f32 + 0.5) / (1u64 << 23) as f32
}

impl DepthNoise {
    /// The axial standard deviation at depth `z_m`: `sigma_a_m + sigma_b_per_m · z_m²`.
    #[must_use]
    pub fn sigma_m(&self, z_m: f32) -> f32 {
        self.sigma_a_m + self.sigma_b_per_m * z_m * z_m
    }

    /// The noise seed of view `view` of scene `index` of generator `seed`, the seed that
    /// `BatchEnv` and `dump` pass to [`DepthNoise::apply`] for that view.
    #[must_use]
    pub fn view_seed(seed: u64, index: u64, view: usize) -> u64 {
        let scene_key = SceneRng::new(seed, index, PURPOSE_DEPTH_NOISE).next_u64();
        mix64(scene_key ^ (view as u64).wrapping_mul(0xA24B_AED4_963E_E407))
    }

    /// Check the parameters.
    ///
    /// # Errors
    /// `InvalidConfig` for the field `depth_noise`, naming the parameter: a non-finite or
    /// negative value, or a dropout probability outside [0, 1].
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |reason: String| SceneError::InvalidConfig {
            field: "depth_noise",
            reason,
        };
        let parameters = [
            ("sigma_a_m", self.sigma_a_m),
            ("sigma_b_per_m", self.sigma_b_per_m),
            ("edge_jump_m", self.edge_jump_m),
            ("edge_dropout_prob", self.edge_dropout_prob),
            ("quantisation_m", self.quantisation_m),
        ];
        for (name, value) in parameters {
            if !value.is_finite() {
                return Err(bad(format!(
                    "`{name}` must be a finite number, got {value}"
                )));
            }
            if value < 0.0 {
                return Err(bad(format!("`{name}` must be >= 0, got {value}")));
            }
        }
        if self.edge_dropout_prob > 1.0 {
            return Err(bad(format!(
                "`edge_dropout_prob` must be in [0, 1], got {}",
                self.edge_dropout_prob
            )));
        }
        Ok(())
    }

    /// Apply the noise in place to a `width × height` row-major depth image.
    ///
    /// # Errors
    /// `DepthShape` when `depth_m.len() != width * height`; `InvalidConfig` (field
    /// `depth_noise`) for a negative, non-finite or out-of-range parameter.
    pub fn apply(
        &self,
        depth_m: &mut [f32],
        width: usize,
        height: usize,
        seed: u64,
    ) -> Result<(), SceneError> {
        self.validate()?;
        if width.checked_mul(height) != Some(depth_m.len()) {
            return Err(SceneError::DepthShape {
                len: depth_m.len(),
                width,
                height,
            });
        }
        let key = mix64(seed ^ 0xD3E7_4A11_5EED_0001);
        let at_edge: Vec<bool> = (0..depth_m.len())
            .map(|i| {
                let z = depth_m[i];
                if z <= 0.0 {
                    return false;
                }
                let (x, y) = (i % width, i / width);
                let neighbours = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < width).then(|| i + 1),
                    (y > 0).then(|| i - width),
                    (y + 1 < height).then(|| i + width),
                ];
                neighbours.into_iter().flatten().any(|j| {
                    let zj = depth_m[j];
                    zj <= 0.0 || (zj - z).abs() > self.edge_jump_m
                })
            })
            .collect();
        for (i, z) in depth_m.iter_mut().enumerate() {
            if *z <= 0.0 || !z.is_finite() {
                continue;
            }
            let r0 = mix64(key ^ (i as u64).wrapping_mul(3));
            let r1 = mix64(r0);
            let r2 = mix64(r1);
            if at_edge[i] && unit(r0) < self.edge_dropout_prob {
                *z = 0.0;
                continue;
            }
            // Box–Muller.
            let gaussian = (-2.0 * unit(r1).ln()).sqrt() * (std::f32::consts::TAU * unit(r2)).cos();
            let mut noisy = *z + self.sigma_m(*z) * gaussian;
            if self.quantisation_m > 0.0 {
                noisy = (noisy / self.quantisation_m).round() * self.quantisation_m;
            }
            *z = noisy.max(0.0);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_per_seed_and_unit_stays_inside_the_open_interval() {
        let (w, h) = (64, 64);
        let base = vec![2.0_f32; w * h];
        let noise = DepthNoise::default();
        let mut a = base.clone();
        let mut b = base.clone();
        let mut c = base.clone();
        noise.apply(&mut a, w, h, 1).unwrap();
        noise.apply(&mut b, w, h, 1).unwrap();
        noise.apply(&mut c, w, h, 2).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(unit(0) > 0.0 && unit(u64::MAX) < 1.0);
        assert_ne!(
            DepthNoise::view_seed(0, 3, 5),
            DepthNoise::view_seed(0, 3, 6)
        );
        assert_ne!(
            DepthNoise::view_seed(0, 3, 5),
            DepthNoise::view_seed(0, 4, 5)
        );
        assert_ne!(
            DepthNoise::view_seed(0, 3, 5),
            DepthNoise::view_seed(1, 3, 5)
        );
    }

    #[test]
    fn drops_only_at_discontinuities_and_keeps_holes() {
        let (w, h) = (8, 8);
        let mut depth: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 4 { 1.0 } else { 2.0 })
            .collect();
        depth[0] = 0.0;
        let noise = DepthNoise {
            edge_dropout_prob: 1.0,
            ..DepthNoise::default()
        };
        noise.apply(&mut depth, w, h, 3).unwrap();
        for (i, z) in depth.iter().enumerate() {
            let x = i % w;
            let near_hole = i == 1 || i == w;
            if x == 3 || x == 4 || i == 0 || near_hole {
                assert_eq!(z.to_bits(), 0, "pixel {i}");
            } else {
                assert!(*z > 0.5, "pixel {i}");
            }
        }
    }

    #[test]
    fn rejects_bad_shapes_and_parameters_naming_them() {
        let mut depth = vec![1.0; 10];
        assert!(matches!(
            DepthNoise::default().apply(&mut depth, 4, 4, 0),
            Err(SceneError::DepthShape { len: 10, .. })
        ));
        let cases = [
            (
                DepthNoise {
                    sigma_a_m: f32::NAN,
                    ..DepthNoise::default()
                },
                "`sigma_a_m` must be a finite number, got NaN",
            ),
            (
                DepthNoise {
                    quantisation_m: -0.001,
                    ..DepthNoise::default()
                },
                "`quantisation_m` must be >= 0, got -0.001",
            ),
            (
                DepthNoise {
                    edge_dropout_prob: 1.5,
                    ..DepthNoise::default()
                },
                "`edge_dropout_prob` must be in [0, 1], got 1.5",
            ),
        ];
        for (noise, message) in cases {
            match noise.apply(&mut depth, 5, 2, 0) {
                Err(SceneError::InvalidConfig {
                    field: "depth_noise",
                    reason,
                }) => assert_eq!(reason, message),
                other => panic!("{noise:?}: {other:?}"),
            }
        }
    }
}
