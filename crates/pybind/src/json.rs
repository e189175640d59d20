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
    let json = py.import("json")?;
    let strict = pyo3::types::PyDict::new(py);
    strict.set_item("allow_nan", false)?;
    let text: String = match json.call_method("dumps", (obj,), Some(&strict)) {
        Ok(text) => text.extract()?,
        // With allow_nan=False, json.dumps refuses NaN and ±inf ("Out of range float values
        // are not JSON compliant"); anything else it refuses keeps its own message.
        Err(e) if e.to_string().contains("Out of range float values") => {
            let shown = obj
                .repr()
                .map_or_else(|_| "?".to_string(), |r| r.to_string());
            let what = if matches!(kind, Kind::Config) {
                "invalid config field "
            } else {
                ""
            };
            return Err(error(
                kind,
                format!("{what}`{name}`: must be a finite number, got {shown}"),
            ));
        }
        Err(e) => return Err(error(kind, format!("`{name}`: {e}"))),
    };
    serde_json::from_str(&text).map_err(|e| error(kind, format!("`{name}`: {e}")))
}
