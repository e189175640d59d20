//! Unsigned integer arguments from Python, with errors that name the argument.
//!
//! pyo3 turns a negative or oversized `int` for a `u64`/`usize` parameter into a bare
//! `OverflowError` ("can't convert negative int to unsigned") that does not say which of a
//! call's several integers was wrong. The `from_py_with` extractors here raise
//! `InvalidInputError` naming the argument and the value instead. A value of the wrong type
//! still raises pyo3's `TypeError`, with a note naming the argument. Range checks beyond
//! "fits the type" (`num_envs` ≥ 1, ...) stay with the Rust crates that own them.

use crate::errors::{error, Kind};
use pyo3::exceptions::PyOverflowError;
use pyo3::prelude::*;

/// `obj` as a `u64`, or `InvalidInputError` naming `name` when it is negative or too large.
fn unsigned(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
    obj.extract::<u64>().map_err(|e| {
        if e.is_instance_of::<PyOverflowError>(obj.py()) {
            let shown = obj
                .repr()
                .map_or_else(|_| "?".to_owned(), |r| r.to_string());
            error(
                Kind::Input,
                format!("invalid argument `{name}`: must be an integer in 0..2**64, got {shown}"),
            )
        } else {
            e
        }
    })
}

/// Every element of the sequence `obj` as a `u64`; the error names the element's position.
fn unsigned_list(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<u64>> {
    // pyo3 refuses to read a `str` as a sequence of ints; keep that TypeError.
    let items: Vec<Bound<'_, PyAny>> = obj.extract()?;
    items
        .iter()
        .enumerate()
        .map(|(k, item)| unsigned(item, &format!("{name}[{k}]")))
        .collect()
}

fn to_usize(value: u64, name: &str) -> PyResult<usize> {
    usize::try_from(value).map_err(|_| {
        error(
            Kind::Input,
            format!("invalid argument `{name}`: {value} does not fit this platform's usize"),
        )
    })
}

/// One `from_py_with` extractor per argument name, so that the error can say which it was.
macro_rules! extractors {
    ($($fn_name:ident: $ty:ty = $name:literal via $how:ident;)*) => {
        $(
            #[doc = concat!("The `", $name, "` argument (see the module doc).")]
            pub fn $fn_name(obj: &Bound<'_, PyAny>) -> PyResult<$ty> {
                extractors!(@$how obj, $name)
            }
        )*
    };
    (@u64 $obj:ident, $name:literal) => { unsigned($obj, $name) };
    (@usize $obj:ident, $name:literal) => { to_usize(unsigned($obj, $name)?, $name) };
    (@opt_u64 $obj:ident, $name:literal) => {
        if $obj.is_none() { Ok(None) } else { unsigned($obj, $name).map(Some) }
    };
    (@u64_list $obj:ident, $name:literal) => { unsigned_list($obj, $name) };
    (@opt_usize_list $obj:ident, $name:literal) => {
        if $obj.is_none() {
            Ok(None)
        } else {
            unsigned_list($obj, $name)?
                .into_iter()
                .enumerate()
                .map(|(k, v)| to_usize(v, &format!("{}[{k}]", $name)))
                .collect::<PyResult<Vec<usize>>>()
                .map(Some)
        }
    };
}

extractors! {
    num_envs: usize = "num_envs" via usize;
    steps: usize = "steps" via usize;
    view_cache: usize = "view_cache" via usize;
    seed: u64 = "seed" via u64;
    optional_seed: Option<u64> = "seed" via opt_u64;
    index: u64 = "index" via u64;
    indices: Vec<u64> = "indices" via u64_list;
    optional_views: Option<Vec<usize>> = "views" via opt_usize_list;
}
