//! `DepthNoise`: a seeded model of a structured-light / stereo depth sensor's errors.

use crate::error::RenderError;

/// Sensor noise applied to a rendered depth image on the CPU, off unless asked for.
///
/// For each valid pixel (depth > 0): with probability `edge_dropout_prob` it is dropped
/// (set to 0) when a 4-neighbour's depth differs by more than `edge_jump_m` or is
/// invalid (depth discontinuities, where real sensors lose their match); otherwise it gets
/// Gaussian axial noise of standard deviation `sigma_a_m + sigma_b_per_m * z²` and is
/// rounded to a multiple of `quantisation_m` (0 = no rounding). Every random draw is a
/// pure function of `(seed, pixel index)`, so the result is deterministic and the same
/// whatever the order of evaluation.
///
/// # Example
/// ```
/// use circumspect_render::DepthNoise;
/// let mut depth = vec![1.0_f32; 16];
/// DepthNoise::default().apply(&mut depth, 4, 4, 7).unwrap();
/// assert!(depth.iter().all(|z| (z - 1.0).abs() < 0.05));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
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
    /// Roughly a Kinect-class sensor: σ = 1.2 mm + 1.9 mm·z², 1 mm steps.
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

/// SplitMix64 finaliser: a 64-bit mix with full avalanche.
fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in (0, 1) from the top 24 bits.
fn unit(bits: u64) -> f32 {
    ((bits >> 40) as f32 + 0.5) / (1u64 << 24) as f32
}

impl DepthNoise {
    fn validate(&self) -> Result<(), RenderError> {
        let fields = [
            ("sigma_a_m", self.sigma_a_m),
            ("sigma_b_per_m", self.sigma_b_per_m),
            ("edge_jump_m", self.edge_jump_m),
            ("quantisation_m", self.quantisation_m),
        ];
        for (field, value) in fields {
            if !value.is_finite() || value < 0.0 {
                return Err(RenderError::InvalidNoise {
                    field,
                    value,
                    reason: "must be finite and >= 0",
                });
            }
        }
        if !(0.0..=1.0).contains(&self.edge_dropout_prob) {
            return Err(RenderError::InvalidNoise {
                field: "edge_dropout_prob",
                value: self.edge_dropout_prob,
                reason: "must be in [0, 1]",
            });
        }
        Ok(())
    }

    /// Apply the noise in place to a `width × height` row-major depth image.
    ///
    /// # Errors
    /// `ShapeMismatch` when `depth.len() != width * height`; `InvalidNoise` for a
    /// negative, non-finite or out-of-range parameter.
    pub fn apply(
        &self,
        depth: &mut [f32],
        width: usize,
        height: usize,
        seed: u64,
    ) -> Result<(), RenderError> {
        self.validate()?;
        if width.checked_mul(height) != Some(depth.len()) {
            return Err(RenderError::ShapeMismatch {
                what: "depth noise",
                len: depth.len(),
                width,
                height,
            });
        }
        let key = mix64(seed ^ 0xD3E7_4A11_5EED_0001);
        let at_edge: Vec<bool> = (0..depth.len())
            .map(|i| {
                let z = depth[i];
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
                    let zj = depth[j];
                    zj <= 0.0 || (zj - z).abs() > self.edge_jump_m
                })
            })
            .collect();
        for (i, z) in depth.iter_mut().enumerate() {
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
            let sigma = self.sigma_a_m + self.sigma_b_per_m * *z * *z;
            let mut noisy = *z + sigma * gaussian;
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
    fn deterministic_per_seed_and_statistics_match_sigma() {
        let (w, h) = (64, 64);
        let base = vec![2.0_f32; w * h];
        let noise = DepthNoise {
            quantisation_m: 0.0,
            ..DepthNoise::default()
        };
        let mut a = base.clone();
        let mut b = base.clone();
        let mut c = base.clone();
        noise.apply(&mut a, w, h, 1).unwrap();
        noise.apply(&mut b, w, h, 1).unwrap();
        noise.apply(&mut c, w, h, 2).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let sigma = 0.0012 + 0.0019 * 4.0;
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        let var = a.iter().map(|z| (z - mean).powi(2)).sum::<f32>() / a.len() as f32;
        assert!(
            (mean - 2.0).abs() < 3.0 * sigma / 64.0 + 1e-4,
            "mean {mean}"
        );
        assert!(
            (var.sqrt() / sigma - 1.0).abs() < 0.05,
            "std {} vs {sigma}",
            var.sqrt()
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
                assert_eq!(*z, 0.0, "pixel {i}");
            } else {
                assert!(*z > 0.5, "pixel {i}");
            }
        }
    }

    #[test]
    fn rejects_bad_shapes_and_parameters() {
        let mut depth = vec![1.0; 10];
        assert!(matches!(
            DepthNoise::default().apply(&mut depth, 4, 4, 0),
            Err(RenderError::ShapeMismatch { .. })
        ));
        let bad = DepthNoise {
            sigma_a_m: f32::NAN,
            ..DepthNoise::default()
        };
        assert!(matches!(
            bad.apply(&mut depth, 5, 2, 0),
            Err(RenderError::InvalidNoise {
                field: "sigma_a_m",
                ..
            })
        ));
    }
}
