//! The success rate of object enumeration: `S = C / (P + G − C)` (docs/spec.md).
//!
//! `P` objects were predicted and `G` exist. Predictions are paired with ground truth by the
//! Hungarian method on Euclidean position distance (minimum total distance, as the
//! enumerating stream is trained), using [`crate::linear_sum_assignment`]. A pair is correct
//! when shape and colour agree and the position error is below the tolerance τ (default
//! [`DEFAULT_TOLERANCE_M`]). Unpaired predictions and unpaired objects, like wrong pairs,
//! count against `S`, so it is high only when precision and recall both are.
//!
//! Convention: with nothing predicted and nothing present (`P = G = 0`) the answer "no
//! objects" is exactly right, so `S = 1`.
//!
//! Class and distance are deliberately not mixed into the matching cost: matching is by
//! position only, then the class decides correctness.

use crate::EpisodeError;
use crate::{AssignmentSolver, Objective};

/// The default position tolerance τ (docs/spec.md) for a correct match, in metres.
pub const DEFAULT_TOLERANCE_M: f32 = 0.1;

/// One object, predicted or true: class indices and a world-frame position.
///
/// `shape` and `colour` are catalog indices (`circumspect_scene::Shape::index()`,
/// `Colour::index()`), so network outputs compare without conversion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectGuess {
    /// Shape class index.
    pub shape: usize,
    /// Colour class index.
    pub colour: usize,
    /// Centre position in the world frame, metres.
    pub position_m: [f32; 3],
}

/// Counts behind a success rate: `P` predictions, `G` true objects, `C` correct pairs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct MatchCounts {
    /// Number of predicted objects, `P`.
    pub predicted: usize,
    /// Number of ground-truth objects, `G`.
    pub truth: usize,
    /// Number of correct matched pairs, `C` (at most `min(P, G)`).
    pub correct: usize,
}

impl MatchCounts {
    /// `S = C / (P + G − C)`, and 1 when `P = G = 0`.
    #[must_use]
    pub fn success_rate(&self) -> f64 {
        let denominator = self.predicted + self.truth - self.correct;
        if denominator == 0 {
            1.0
        } else {
            self.correct as f64 / denominator as f64
        }
    }
}

/// Match `predictions` to `truth` and count the correct pairs; see the module docs.
///
/// # Errors
/// [`EpisodeError::InvalidArgument`] if `tolerance_m` is NaN or not positive (+inf is
/// allowed and ignores distance); [`EpisodeError::NonFinite`] for a NaN or infinite
/// coordinate (reported with `env` 0).
///
/// # Example
/// ```
/// use circumspect_episode::{match_counts, ObjectGuess, DEFAULT_TOLERANCE_M};
/// let cube = |x| ObjectGuess { shape: 0, colour: 1, position_m: [x, 0.0, 0.0] };
/// let counts = match_counts(&[cube(0.02), cube(0.5)], &[cube(0.0)], DEFAULT_TOLERANCE_M)?;
/// assert_eq!((counts.predicted, counts.truth, counts.correct), (2, 1, 1));
/// assert_eq!(counts.success_rate(), 0.5); // 1 / (2 + 1 − 1)
/// # Ok::<(), circumspect_episode::EpisodeError>(())
/// ```
pub fn match_counts(
    predictions: &[ObjectGuess],
    truth: &[ObjectGuess],
    tolerance_m: f32,
) -> Result<MatchCounts, EpisodeError> {
    check_tolerance(tolerance_m)?;
    Matcher::default().count(0, predictions, truth, tolerance_m)
}

/// The success rate `S` of one env's predictions; [`match_counts`] then
/// [`MatchCounts::success_rate`].
///
/// # Errors
/// As [`match_counts`].
pub fn success_rate(
    predictions: &[ObjectGuess],
    truth: &[ObjectGuess],
    tolerance_m: f32,
) -> Result<f64, EpisodeError> {
    match_counts(predictions, truth, tolerance_m).map(|c| c.success_rate())
}

/// Per-env [`MatchCounts`] for a batch: `predictions[b]` is scored against `truth[b]`.
/// Scratch buffers are reused across envs.
///
/// # Errors
/// [`EpisodeError::Shape`] if the two lists differ in length; otherwise as
/// [`match_counts`], with `env` naming the env.
pub fn match_counts_batch<P, G>(
    predictions: &[P],
    truth: &[G],
    tolerance_m: f32,
) -> Result<Vec<MatchCounts>, EpisodeError>
where
    P: AsRef<[ObjectGuess]>,
    G: AsRef<[ObjectGuess]>,
{
    check_tolerance(tolerance_m)?;
    if predictions.len() != truth.len() {
        return Err(EpisodeError::Shape {
            what: "truth",
            expected: format!("{} envs, one per prediction list", predictions.len()),
            got: format!("{} envs", truth.len()),
        });
    }
    let mut matcher = Matcher::default();
    predictions
        .iter()
        .zip(truth)
        .enumerate()
        .map(|(env, (p, g))| matcher.count(env, p.as_ref(), g.as_ref(), tolerance_m))
        .collect()
}

/// Per-env success rates for a batch; [`match_counts_batch`] then
/// [`MatchCounts::success_rate`]. Average them for the per-frame curve.
///
/// # Errors
/// As [`match_counts_batch`].
pub fn success_rate_batch<P, G>(
    predictions: &[P],
    truth: &[G],
    tolerance_m: f32,
) -> Result<Vec<f64>, EpisodeError>
where
    P: AsRef<[ObjectGuess]>,
    G: AsRef<[ObjectGuess]>,
{
    match_counts_batch(predictions, truth, tolerance_m)
        .map(|counts| counts.iter().map(MatchCounts::success_rate).collect())
}

fn check_tolerance(tolerance_m: f32) -> Result<(), EpisodeError> {
    if tolerance_m > 0.0 {
        Ok(())
    } else {
        Err(EpisodeError::InvalidArgument {
            name: "tolerance_m",
            reason: format!("position tolerance must be positive metres, got {tolerance_m}"),
        })
    }
}

/// Reusable buffers for scoring many envs.
#[derive(Default)]
struct Matcher {
    solver: AssignmentSolver,
    distances_m: Vec<f64>,
    pair_rows: Vec<usize>,
    pair_cols: Vec<usize>,
}

impl Matcher {
    fn count(
        &mut self,
        env: usize,
        predictions: &[ObjectGuess],
        truth: &[ObjectGuess],
        tolerance_m: f32,
    ) -> Result<MatchCounts, EpisodeError> {
        for (what, objects) in [
            ("prediction position_m", predictions),
            ("truth position_m", truth),
        ] {
            if let Some(index) = objects
                .iter()
                .position(|o| o.position_m.iter().any(|x| !x.is_finite()))
            {
                let value = objects[index]
                    .position_m
                    .iter()
                    .find(|x| !x.is_finite())
                    .map_or(f64::NAN, |&x| f64::from(x));
                return Err(EpisodeError::NonFinite {
                    what,
                    env,
                    index,
                    value,
                });
            }
        }
        let mut counts = MatchCounts {
            predicted: predictions.len(),
            truth: truth.len(),
            correct: 0,
        };
        let k = predictions.len().min(truth.len());
        if k == 0 {
            return Ok(counts);
        }
        self.distances_m.clear();
        for p in predictions {
            self.distances_m
                .extend(truth.iter().map(|g| distance_m(p.position_m, g.position_m)));
        }
        self.pair_rows.clear();
        self.pair_rows.resize(k, 0);
        self.pair_cols.clear();
        self.pair_cols.resize(k, 0);
        self.solver.solve_into(
            &self.distances_m,
            predictions.len(),
            truth.len(),
            Objective::Minimize,
            &mut self.pair_rows,
            &mut self.pair_cols,
        )?;
        let tolerance_m = f64::from(tolerance_m);
        counts.correct = self
            .pair_rows
            .iter()
            .zip(&self.pair_cols)
            .filter(|&(&pi, &gi)| {
                let (p, g) = (&predictions[pi], &truth[gi]);
                p.shape == g.shape
                    && p.colour == g.colour
                    && self.distances_m[pi * truth.len() + gi] < tolerance_m
            })
            .count();
        Ok(counts)
    }
}

/// Euclidean distance in f64 between two positions in metres.
fn distance_m(a: [f32; 3], b: [f32; 3]) -> f64 {
    a.iter()
        .zip(&b)
        .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // hand-computed rates are exact binary fractions
mod tests {
    use super::*;

    fn obj(shape: usize, colour: usize, x_m: f32, y_m: f32) -> ObjectGuess {
        ObjectGuess {
            shape,
            colour,
            position_m: [x_m, y_m, 0.0],
        }
    }

    #[test]
    fn two_truth_three_predictions_one_correct() {
        let truth = [obj(0, 0, 0.0, 0.0), obj(1, 2, 1.0, 0.0)];
        let predictions = [
            obj(0, 0, 0.03, 0.0), // matches truth 0: right class, 3 cm → correct
            obj(2, 2, 1.02, 0.0), // matches truth 1 by position, wrong shape → incorrect
            obj(0, 0, 3.0, 3.0),  // unmatched extra
        ];
        let counts = match_counts(&predictions, &truth, DEFAULT_TOLERANCE_M).unwrap();
        assert_eq!(
            counts,
            MatchCounts {
                predicted: 3,
                truth: 2,
                correct: 1
            }
        );
        // 1 / (3 + 2 − 1) = 0.25
        assert_eq!(counts.success_rate(), 0.25);
    }

    #[test]
    fn right_class_beyond_tolerance_is_incorrect() {
        let truth = [obj(3, 1, 0.0, 0.0)];
        // 0.15 m away: matched, but not within τ = 0.1 m → C = 0, S = 0 / (1 + 1) = 0.
        let far = [obj(3, 1, 0.15, 0.0)];
        assert_eq!(
            success_rate(&far, &truth, DEFAULT_TOLERANCE_M).unwrap(),
            0.0
        );
        // A looser τ accepts it: S = 1 / (1 + 1 − 1) = 1.
        assert_eq!(success_rate(&far, &truth, 0.2).unwrap(), 1.0);
        // Wrong colour at 1 cm is incorrect too.
        let wrong_colour = [obj(3, 0, 0.01, 0.0)];
        assert_eq!(
            success_rate(&wrong_colour, &truth, DEFAULT_TOLERANCE_M).unwrap(),
            0.0
        );
    }

    #[test]
    fn hungarian_beats_greedy_nearest_first() {
        // On the x axis (metres): truth t0 = 0.06, t1 = −0.03; predictions p0 = 0.05,
        // p1 = 0.14, all the same class.
        //   |p0−t0| = 0.01, |p0−t1| = 0.08, |p1−t0| = 0.08, |p1−t1| = 0.17.
        // Greedy takes the closest pair (p0, t0) first, leaving (p1, t1) at 0.17 > τ:
        // C = 1, S = 1/3. Hungarian minimises total distance: (p0, t1) + (p1, t0) = 0.16
        // < 0.01 + 0.17 = 0.18, both pairs within τ: C = 2, S = 2 / (2 + 2 − 2) = 1.
        let truth = [obj(0, 0, 0.06, 0.0), obj(0, 0, -0.03, 0.0)];
        let predictions = [obj(0, 0, 0.05, 0.0), obj(0, 0, 0.14, 0.0)];
        let counts = match_counts(&predictions, &truth, DEFAULT_TOLERANCE_M).unwrap();
        assert_eq!(counts.correct, 2);
        assert_eq!(counts.success_rate(), 1.0);
    }

    #[test]
    fn empty_sets() {
        let none: [ObjectGuess; 0] = [];
        let two = [obj(0, 0, 0.0, 0.0), obj(1, 1, 1.0, 1.0)];
        // Nothing present, nothing predicted: exactly right.
        assert_eq!(
            success_rate(&none, &none, DEFAULT_TOLERANCE_M).unwrap(),
            1.0
        );
        // Two missed objects: 0 / (0 + 2 − 0).
        assert_eq!(success_rate(&none, &two, DEFAULT_TOLERANCE_M).unwrap(), 0.0);
        // Two hallucinated objects: 0 / (2 + 0 − 0).
        assert_eq!(success_rate(&two, &none, DEFAULT_TOLERANCE_M).unwrap(), 0.0);
        // Perfect.
        assert_eq!(success_rate(&two, &two, DEFAULT_TOLERANCE_M).unwrap(), 1.0);
    }

    #[test]
    fn batch_scores_each_env() {
        let predictions = vec![
            vec![obj(0, 0, 0.0, 0.0)],
            vec![],
            vec![obj(1, 1, 0.0, 0.0), obj(1, 1, 2.0, 0.0)],
        ];
        let truth = vec![
            vec![obj(0, 0, 0.05, 0.0)],
            vec![],
            vec![obj(1, 1, 2.0, 0.05)],
        ];
        // Env 0: 1/(1+1−1) = 1. Env 1: P = G = 0 → 1. Env 2: second prediction matches,
        // C = 1: 1/(2+1−1) = 0.5.
        assert_eq!(
            success_rate_batch(&predictions, &truth, DEFAULT_TOLERANCE_M).unwrap(),
            [1.0, 1.0, 0.5]
        );
        assert!(matches!(
            success_rate_batch(&predictions, &truth[..2], DEFAULT_TOLERANCE_M),
            Err(EpisodeError::Shape { .. })
        ));
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let good = [obj(0, 0, 0.0, 0.0)];
        let bad = [obj(0, 0, 0.0, 0.0), obj(0, 0, f32::NAN, 0.0)];
        let err =
            match_counts_batch(&[&good[..], &good[..]], &[&good[..], &bad[..]], 0.1).unwrap_err();
        assert!(
            matches!(
                err,
                EpisodeError::NonFinite {
                    what: "truth position_m",
                    env: 1,
                    index: 1,
                    ..
                }
            ),
            "{err:?}"
        );
        for tolerance_m in [0.0, -0.1, f32::NAN] {
            assert!(matches!(
                success_rate(&good, &good, tolerance_m),
                Err(EpisodeError::InvalidArgument {
                    name: "tolerance_m",
                    ..
                })
            ));
        }
    }
}
