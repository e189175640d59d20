//! Python bindings of circumspect: the `circumspect._core` extension module.
//!
//! Converts arguments (numpy in, with checked dtypes and shapes), releases the GIL around
//! the heavy work in the Rust crates, and hands results back to numpy without copies. It
//! holds no logic of its own beyond that conversion and the mapping of every Rust error
//! onto the `circumspect.errors` hierarchy; the Python package re-exports it.

// The doc comments of the pyo3 items are the Python docstrings: no Markdown backticks forced.
#![allow(clippy::doc_markdown)]
// pyo3 extracts every argument into an owned value (`Vec`, `PathBuf`); a borrow cannot be asked for.
#![allow(clippy::needless_pass_by_value)]

use circumspect_scene::{Colour, Shape};
use pyo3::prelude::*;

mod args;
mod arrays;
mod errors;
mod fork_safe;
mod json;
mod load_order;
mod math;
mod process_pool;
mod py_batch_env;
mod py_dataset;
mod py_render;
mod py_scene;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    circumspect_render::set_before_gl_init(load_order::before_gl_init);
    process_pool::mark_loading_process();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("SHAPES", Shape::ALL.map(Shape::name).to_vec())?;
    m.add("COLOURS", Colour::ALL.map(Colour::name).to_vec())?;
    m.add("NUM_SHAPES", Shape::ALL.len())?;
    m.add("NUM_COLOURS", Colour::ALL.len())?;
    m.add(
        "DEFAULT_VIEW_CACHE",
        circumspect_episode::DEFAULT_VIEW_CACHE,
    )?;
    m.add_class::<py_scene::PySceneConfig>()?;
    m.add_class::<py_scene::PyScene>()?;
    m.add_class::<py_render::PyRenderer>()?;
    m.add_class::<py_batch_env::PyBatchEnv>()?;
    m.add_class::<py_dataset::PyDataset>()?;
    m.add_function(wrap_pyfunction!(py_scene::generate_scene, m)?)?;
    m.add_function(wrap_pyfunction!(py_scene::generate_scenes_batch, m)?)?;
    m.add_function(wrap_pyfunction!(math::linear_sum_assignment, m)?)?;
    m.add_function(wrap_pyfunction!(math::rewards, m)?)?;
    m.add_function(wrap_pyfunction!(math::mc_returns, m)?)?;
    m.add_function(wrap_pyfunction!(math::success_rate, m)?)?;
    m.add_function(wrap_pyfunction!(math::success_rate_batch, m)?)?;
    Ok(())
}
