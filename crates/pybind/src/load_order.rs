//! The load-order guard: the Python package's `circumspect._load_order.before_gl_driver`,
//! run by the renderer right before it initialises a GL driver.
//!
//! Mesa's GL driver puts its LLVM into the process's global symbol scope, which crashes
//! LLVM-bundling libraries (triton) loaded after it; the Python side loads them first. The
//! decision of what to load lives in Python, where the packages are; this module only
//! calls it. A failure of the guard is reported as an unraisable exception, never a panic.

use pyo3::prelude::*;

/// The hook given to `circumspect_render::set_before_gl_init`. It runs with the GIL
/// released by the caller (inside `py.detach`), so it attaches for the call.
pub fn before_gl_init() {
    Python::attach(|py| {
        let called = py
            .import("circumspect._load_order")
            .and_then(|module| module.call_method0("before_gl_driver"));
        if let Err(err) = called {
            err.write_unraisable(py, None);
        }
    });
}
