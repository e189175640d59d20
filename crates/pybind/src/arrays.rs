//! numpy in and out: checked conversion of inputs, zero-copy hand-over of outputs.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{
    Element, IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors::{error, Kind};

/// Move `data` into a numpy array of `shape` without copying.
pub fn to_numpy<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let array = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| error(Kind::Input, format!("internal shape error: {e}")))?;
    Ok(array.into_pyarray(py))
}

/// A C-contiguous numpy view of `obj` as `dtype` (copying only when needed), after
/// checking that its dtype kind is one of `kinds` (numpy kind letters: `f` float, `i`
/// signed, `u` unsigned, `b` bool).
pub fn as_array<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    kinds: &str,
    dtype: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    as_array_or(obj, name, kinds, dtype, Kind::Input)
}

/// As [`as_array`], raising exceptions of `kind`.
pub fn as_array_or<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    kinds: &str,
    dtype: &str,
    kind_of_error: Kind,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let array = np
        .call_method1("asarray", (obj,))
        .map_err(|e| error(kind_of_error, format!("`{name}` is not array-like: {e}")))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if !kinds.contains(kind.as_str()) || kind.is_empty() {
        let got: String = array.getattr("dtype")?.str()?.extract()?;
        return Err(error(
            kind_of_error,
            format!(
                "`{name}` has dtype {got}; expected {}",
                describe_kinds(kinds)
            ),
        ));
    }
    let contiguous = np
        .call_method1("ascontiguousarray", (array, dtype))?
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|e| error(kind_of_error, format!("`{name}`: {e}")))?;
    Ok(contiguous.readonly())
}

fn describe_kinds(kinds: &str) -> String {
    kinds
        .chars()
        .map(|k| match k {
            'f' => "float",
            'i' => "signed integer",
            'u' => "unsigned integer",
            'b' => "bool",
            _ => "?",
        })
        .collect::<Vec<_>>()
        .join(" or ")
}

/// Shape of a readonly array.
pub fn shape_of<T: Element>(array: &PyReadonlyArrayDyn<'_, T>) -> Vec<usize> {
    array.shape().to_vec()
}

/// The contiguous data of a readonly array.
pub fn slice_of<'a, T: Element>(
    array: &'a PyReadonlyArrayDyn<'_, T>,
    name: &str,
) -> PyResult<&'a [T]> {
    array
        .as_slice()
        .map_err(|e| error(Kind::Input, format!("`{name}` is not contiguous: {e}")))
}
