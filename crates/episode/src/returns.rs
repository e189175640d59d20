//! Per-step rewards and Monte-Carlo returns from the summed stream losses of each env.
//!
//! As defined in docs/spec.md: the uncertainty `δ_i` is the sum over output streams of an env's loss after
//! frame `i` (`i = 0..T−1`). The action taken after frame `i` earns `r_i = δ_i − δ_{i+1}`
//! (the reduction of uncertainty it bought), and the Q-head is regressed on the undiscounted
//! or discounted Monte-Carlo return `G_i = Σ_{t=0}^{T−2−i} γ^t r_{i+t}`, `i = 0..T−2`.
//!
//! Inputs are `[batch, steps]` row-major f32; sums run in f64 and are rounded once to f32.
//! This module does not compute the losses themselves, and does no bootstrapping: episodes
//! run exactly `T` frames, so every return is a complete roll-out.

use crate::EpisodeError;

/// Rewards `r[b, i] = δ[b, i] − δ[b, i+1]` for `i = 0..steps−1`, as `[batch, steps − 1]`
/// row-major, from `deltas` laid out `[batch, steps]` row-major.
///
/// # Errors
/// [`EpisodeError::Shape`] if `deltas.len() != batch · steps`;
/// [`EpisodeError::InvalidArgument`] if `steps < 2`;
/// [`EpisodeError::NonFinite`] for the first NaN or infinite δ (env, step).
///
/// # Example
/// ```
/// let r = circumspect_episode::rewards(&[4.0, 3.0, 1.0, 1.0], 1, 4)?;
/// assert_eq!(r, [1.0, 2.0, 0.0]);
/// # Ok::<(), circumspect_episode::EpisodeError>(())
/// ```
pub fn rewards(deltas: &[f32], batch: usize, steps: usize) -> Result<Vec<f32>, EpisodeError> {
    check_deltas(deltas, batch, steps)?;
    let mut out = Vec::with_capacity(batch * (steps - 1));
    for env_deltas in deltas.chunks_exact(steps) {
        out.extend(
            env_deltas
                .windows(2)
                .map(|w| (f64::from(w[0]) - f64::from(w[1])) as f32),
        );
    }
    Ok(out)
}

/// Monte-Carlo returns `G[b, i] = Σ_{t=0}^{steps−2−i} γ^t · r[b, i+t]` for
/// `i = 0..steps−1`, as `[batch, steps − 1]` row-major, from `deltas` laid out
/// `[batch, steps]` row-major. Computed backwards, `G_i = r_i + γ·G_{i+1}`, in f64.
///
/// With `gamma = 1` the sum telescopes to `G_i = δ_i − δ_{steps−1}`.
///
/// # Errors
/// As [`rewards`], plus [`EpisodeError::InvalidArgument`] if `gamma` is NaN or outside
/// `[0, 1]`.
///
/// # Example
/// ```
/// // r = [1, 2, 0]; G = [1 + 0.5·2 + 0.25·0, 2 + 0.5·0, 0].
/// let g = circumspect_episode::mc_returns(&[4.0, 3.0, 1.0, 1.0], 1, 4, 0.5)?;
/// assert_eq!(g, [2.0, 2.0, 0.0]);
/// # Ok::<(), circumspect_episode::EpisodeError>(())
/// ```
pub fn mc_returns(
    deltas: &[f32],
    batch: usize,
    steps: usize,
    gamma: f64,
) -> Result<Vec<f32>, EpisodeError> {
    if !(0.0..=1.0).contains(&gamma) {
        return Err(EpisodeError::InvalidArgument {
            name: "gamma",
            reason: format!("discount must lie in [0, 1], got {gamma}"),
        });
    }
    check_deltas(deltas, batch, steps)?;
    let horizon = steps - 1;
    let mut out = vec![0.0_f32; batch * horizon];
    for (env_deltas, env_returns) in deltas
        .chunks_exact(steps)
        .zip(out.chunks_exact_mut(horizon))
    {
        let mut g = 0.0_f64;
        for i in (0..horizon).rev() {
            let r = f64::from(env_deltas[i]) - f64::from(env_deltas[i + 1]);
            g = r + gamma * g;
            env_returns[i] = g as f32;
        }
    }
    Ok(out)
}

/// Validate the `[batch, steps]` delta buffer: length, `steps >= 2`, all finite.
fn check_deltas(deltas: &[f32], batch: usize, steps: usize) -> Result<(), EpisodeError> {
    if steps < 2 {
        return Err(EpisodeError::InvalidArgument {
            name: "steps",
            reason: format!("need at least 2 frames per episode to form a reward, got {steps}"),
        });
    }
    if batch.checked_mul(steps) != Some(deltas.len()) {
        return Err(EpisodeError::Shape {
            what: "deltas",
            expected: format!("[batch {batch}, steps {steps}] row-major"),
            got: format!("{} elements", deltas.len()),
        });
    }
    if let Some(bad) = deltas.iter().position(|d| !d.is_finite()) {
        return Err(EpisodeError::NonFinite {
            what: "deltas",
            env: bad / steps,
            index: bad % steps,
            value: f64::from(deltas[bad]),
        });
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // hand-computed values are exact binary fractions
mod tests {
    use super::*;

    #[test]
    fn hand_computed_single_env() {
        // δ = [4, 3, 1, 1]: r = [4−3, 3−1, 1−1] = [1, 2, 0].
        let deltas = [4.0, 3.0, 1.0, 1.0];
        assert_eq!(rewards(&deltas, 1, 4).unwrap(), [1.0, 2.0, 0.0]);
        // γ = 0.5: G_2 = 0; G_1 = 2 + 0.5·0 = 2; G_0 = 1 + 0.5·2 + 0.25·0 = 2.
        assert_eq!(mc_returns(&deltas, 1, 4, 0.5).unwrap(), [2.0, 2.0, 0.0]);
        // γ = 0: G_i = r_i.
        assert_eq!(mc_returns(&deltas, 1, 4, 0.0).unwrap(), [1.0, 2.0, 0.0]);
        // γ = 1: G = [3, 2, 0] = δ_i − δ_3.
        assert_eq!(mc_returns(&deltas, 1, 4, 1.0).unwrap(), [3.0, 2.0, 0.0]);
    }

    #[test]
    fn hand_computed_two_envs_with_loss_increase() {
        // Env 0: δ = [2, 2.5, 1] → r = [−0.5, 1.5].
        // Env 1: δ = [1, 0, 0]   → r = [1, 0].
        let deltas = [2.0, 2.5, 1.0, 1.0, 0.0, 0.0];
        assert_eq!(rewards(&deltas, 2, 3).unwrap(), [-0.5, 1.5, 1.0, 0.0]);
        // γ = 0.5: env 0 G = [−0.5 + 0.5·1.5, 1.5] = [0.25, 1.5]; env 1 G = [1, 0].
        assert_eq!(
            mc_returns(&deltas, 2, 3, 0.5).unwrap(),
            [0.25, 1.5, 1.0, 0.0]
        );
    }

    #[test]
    fn two_frames_give_one_reward() {
        assert_eq!(rewards(&[5.0, 2.0], 1, 2).unwrap(), [3.0]);
        assert_eq!(mc_returns(&[5.0, 2.0], 1, 2, 0.9).unwrap(), [3.0]);
    }

    #[test]
    fn undiscounted_returns_telescope() {
        let (batch, steps) = (5, 14);
        let mut state = 12_345_u32;
        let deltas: Vec<f32> = (0..batch * steps)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 8) as f32 / (1 << 24) as f32 * 3.0
            })
            .collect();
        let g = mc_returns(&deltas, batch, steps, 1.0).unwrap();
        for b in 0..batch {
            let env = &deltas[b * steps..(b + 1) * steps];
            for i in 0..steps - 1 {
                let expected = env[i] - env[steps - 1];
                let got = g[b * (steps - 1) + i];
                assert!(
                    (got - expected).abs() <= 1e-6,
                    "env {b} step {i}: {got} vs {expected}"
                );
            }
        }
    }

    #[test]
    fn discounted_returns_match_the_direct_sum() {
        let deltas = [3.0_f32, 1.0, 2.0, 0.5, 0.25];
        let gamma = 0.9_f64;
        let r = rewards(&deltas, 1, 5).unwrap();
        let g = mc_returns(&deltas, 1, 5, gamma).unwrap();
        for i in 0..4 {
            let direct: f64 = (0..4 - i)
                .map(|t| gamma.powi(t as i32) * f64::from(r[i + t]))
                .sum();
            assert!((f64::from(g[i]) - direct).abs() < 1e-6);
        }
    }

    #[test]
    fn empty_batch_is_fine() {
        assert!(rewards(&[], 0, 14).unwrap().is_empty());
        assert!(mc_returns(&[], 0, 14, 0.99).unwrap().is_empty());
    }

    #[test]
    fn invalid_inputs_are_errors() {
        assert!(matches!(
            rewards(&[1.0, 2.0, 3.0], 2, 2),
            Err(EpisodeError::Shape { what: "deltas", .. })
        ));
        assert!(matches!(
            rewards(&[1.0], 1, 1),
            Err(EpisodeError::InvalidArgument { name: "steps", .. })
        ));
        assert!(matches!(
            mc_returns(&[1.0, f32::NAN, 0.0, 0.0], 2, 2, 0.5),
            Err(EpisodeError::NonFinite {
                what: "deltas",
                env: 0,
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            rewards(&[1.0, 0.0, 0.0, f32::INFINITY], 2, 2),
            Err(EpisodeError::NonFinite {
                env: 1,
                index: 1,
                ..
            })
        ));
        for gamma in [-0.1, 1.01, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                mc_returns(&[1.0, 0.0], 1, 2, gamma),
                Err(EpisodeError::InvalidArgument { name: "gamma", .. })
            ));
        }
    }
}
