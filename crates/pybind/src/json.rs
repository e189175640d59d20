//! Rust values to plain Python objects through JSON (dicts, lists, floats, strings).

use pyo3::prelude::*;
use serde::Serialize;

use crate::errors::{error, Kind};

/// `json.loads(serde_json::to_string(value))`.
pub fn to_py<'py>(py: Python<'py>, value: &impl Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| error(Kind::Input, format!("cannot serialise: {e}")))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// `serde_json::Value` of a Python object, through `json.dumps`; `name` names it in errors.
pub fn from_py(obj: &Bound<'_, PyAny>, name: &str, kind: Kind) -> PyResult<serde_json::Value> {
    let py = obj.py();
    let text: String = py
        .import("json")?
        .call_method1("dumps", (obj,))
        .map_err(|e| error(kind, format!("`{name}`: {e}")))?
        .extract()?;
    serde_json::from_str(&text).map_err(|e| error(kind, format!("`{name}`: {e}")))
}
