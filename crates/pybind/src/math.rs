//! `linear_sum_assignment`, `rewards`, `mc_returns`, `success_rate(_batch)`.

use circumspect_episode::{
    linear_sum_assignment_batch_with, mc_returns as rust_mc_returns, rewards as rust_rewards,
    success_rate_batch as rust_success_rate_batch, CostScalar, ObjectGuess, Objective, Parallelism,
};
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use crate::arrays::{as_array, shape_of, slice_of, to_numpy};
use crate::errors::{error, IntoPyErr, Kind};
use crate::process_pool::in_process_pool;

/// Solve the linear sum assignment problem (minimum cost), like
/// `scipy.optimize.linear_sum_assignment`.
///
/// `costs` is a 2-D `[R, C]` matrix or a batch `[B, R, C]` of matrices: float32 is solved
/// as is, other float or int dtypes as float64 (non-contiguous input is copied). `+inf` forbids a pair; NaN or
/// `-inf` raise `InvalidInputError`; no complete assignment → `InfeasibleError`.
/// Returns `(row_ind, col_ind)` int64 arrays: `[k]` each for a matrix, `[B, k]` for a batch,
/// `k = min(R, C)`, rows ascending. Releases the GIL while solving.
#[pyfunction]
pub fn linear_sum_assignment<'py>(
    py: Python<'py>,
    costs: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    // float32 input is solved as float32 (no conversion); everything else as float64.
    let is_f32 = costs
        .getattr("dtype")
        .and_then(|d| d.str().map(|s| s.to_string()))
        .is_ok_and(|d| d == "float32");
    if is_f32 {
        solve_assignment::<f32>(py, costs, "float32")
    } else {
        solve_assignment::<f64>(py, costs, "float64")
    }
}

fn solve_assignment<'py, T: numpy::Element + CostScalar>(
    py: Python<'py>,
    costs: &Bound<'py, PyAny>,
    dtype: &str,
) -> PyResult<Bound<'py, PyTuple>> {
    let array = as_array::<T>(costs, "costs", "fiub", dtype)?;
    let shape = shape_of(&array);
    let (batch, rows, cols, single) = match shape.as_slice() {
        [r, c] => (1, *r, *c, true),
        [b, r, c] => (*b, *r, *c, false),
        other => {
            return Err(error(
                Kind::Input,
                format!("`costs` must be 2-D [R, C] or 3-D [B, R, C], got shape {other:?}"),
            ))
        }
    };
    let data = slice_of(&array, "costs")?;
    let solved = py
        .detach(|| {
            in_process_pool(|| {
                linear_sum_assignment_batch_with(
                    data,
                    batch,
                    rows,
                    cols,
                    Objective::Minimize,
                    Parallelism::Auto,
                )
            })
        })?
        .py()?;
    let k = solved.pairs_per_matrix();
    let (r, c) = solved.into_parts();
    let r: Vec<i64> = r.into_iter().map(|v| v as i64).collect();
    let c: Vec<i64> = c.into_iter().map(|v| v as i64).collect();
    let shape: Vec<usize> = if single { vec![k] } else { vec![batch, k] };
    PyTuple::new(py, [to_numpy(py, r, &shape)?, to_numpy(py, c, &shape)?])
}

fn deltas_of<'py>(
    deltas: &Bound<'py, PyAny>,
) -> PyResult<(numpy::PyReadonlyArrayDyn<'py, f32>, usize, usize)> {
    let array = as_array::<f32>(deltas, "deltas", "fiu", "float32")?;
    let shape = shape_of(&array);
    match shape.as_slice() {
        [b, t] => Ok((array, *b, *t)),
        other => Err(error(
            Kind::Input,
            format!("`deltas` must be 2-D [B, T] (each env's loss after each frame), got shape {other:?}"),
        )),
    }
}

/// Rewards `r_i = δ_i − δ_{i+1}` from `deltas` `[B, T]` → float32 `[B, T−1]`.
#[pyfunction]
pub fn rewards<'py>(
    py: Python<'py>,
    deltas: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (array, b, t) = deltas_of(deltas)?;
    let out = rust_rewards(slice_of(&array, "deltas")?, b, t).py()?;
    to_numpy(py, out, &[b, t.saturating_sub(1)])
}

/// Monte-Carlo returns `G_i = Σ_t γ^t r_{i+t}` from `deltas` `[B, T]` → float32 `[B, T−1]`.
///
/// `gamma` in `[0, 1]`; NaN/inf deltas raise `InvalidInputError` naming env and step.
#[pyfunction]
pub fn mc_returns<'py>(
    py: Python<'py>,
    deltas: &Bound<'py, PyAny>,
    gamma: f64,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (array, b, t) = deltas_of(deltas)?;
    if gamma.is_nan() {
        return Err(error(
            Kind::Input,
            "`gamma` is NaN; expected a discount in [0, 1]",
        ));
    }
    let out = rust_mc_returns(slice_of(&array, "deltas")?, b, t, gamma).py()?;
    to_numpy(py, out, &[b, t.saturating_sub(1)])
}

fn guesses(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<ObjectGuess>> {
    let array = as_array::<f64>(obj, name, "fiu", "float64")?;
    let shape = shape_of(&array);
    let n = match shape.as_slice() {
        [n, 5] => *n,
        [0] => 0,
        other => {
            return Err(error(
                Kind::Input,
                format!(
                    "`{name}` must be [N, 5] rows of (shape, colour, x, y, z), got shape {other:?}"
                ),
            ))
        }
    };
    let data = slice_of(&array, name)?;
    (0..n)
        .map(|i| {
            let row = &data[5 * i..5 * i + 5];
            let class = |v: f64, what: &str| -> PyResult<usize> {
                if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 256.0 {
                    Ok(v as usize)
                } else {
                    Err(error(
                        Kind::Input,
                        format!("`{name}` row {i}: {what} {v} is not a class index"),
                    ))
                }
            };
            Ok(ObjectGuess {
                shape: class(row[0], "shape")?,
                colour: class(row[1], "colour")?,
                position_m: [row[2] as f32, row[3] as f32, row[4] as f32],
            })
        })
        .collect()
}

/// Success rate `S = C / (P + G − C)` of predicted objects against ground truth.
///
/// `pred`, `truth`: `[N, 5]` arrays of (shape, colour, x, y, z). Predictions are matched to
/// truth by the Hungarian method on position distance; a match is correct when shape and
/// colour agree and the distance is below `tau` metres. Empty vs empty gives 1.0.
#[pyfunction]
#[pyo3(signature = (pred, truth, tau = 0.1))]
pub fn success_rate(pred: &Bound<'_, PyAny>, truth: &Bound<'_, PyAny>, tau: f32) -> PyResult<f64> {
    let p = guesses(pred, "pred")?;
    let g = guesses(truth, "truth")?;
    let rates = rust_success_rate_batch(&[p], &[g], tau).py()?;
    Ok(rates.first().copied().unwrap_or(1.0))
}

/// Success rate per env: `preds`, `truths` are equal-length sequences of `[N_b, 5]` arrays.
/// Returns float64 `[B]`. Releases the GIL while matching.
#[pyfunction]
#[pyo3(signature = (preds, truths, tau = 0.1))]
pub fn success_rate_batch<'py>(
    py: Python<'py>,
    preds: Vec<Bound<'py, PyAny>>,
    truths: Vec<Bound<'py, PyAny>>,
    tau: f32,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let p = preds
        .iter()
        .map(|o| guesses(o, "preds[b]"))
        .collect::<PyResult<Vec<_>>>()?;
    let g = truths
        .iter()
        .map(|o| guesses(o, "truths[b]"))
        .collect::<PyResult<Vec<_>>>()?;
    let rates = py
        .detach(|| in_process_pool(|| rust_success_rate_batch(&p, &g, tau)))?
        .py()?;
    let n = rates.len();
    to_numpy(py, rates, &[n])
}
