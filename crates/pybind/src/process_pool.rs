//! Rayon work that also runs in a forked child.
//!
//! A child forked after its parent used rayon (a PyTorch `DataLoader` worker, `multiprocessing`
//! with the fork start method) inherits rayon's global pool as memory, but none of its worker
//! threads: work sent there is queued for threads that do not exist, and the call never
//! returns. [`in_process_pool`] runs a closure as it is in the process that loaded the module,
//! whose global pool is its own, and in any other process inside a pool of that process's own,
//! started on its first use there. It changes nothing of what the closure computes; it does not
//! make the parent's `Renderer`s or `BatchEnv`s usable in the child (see `fork_safe`).

use std::sync::{Arc, Mutex, OnceLock, PoisonError};

use pyo3::PyResult;
use rayon::ThreadPool;

/// The process that loaded the module (whose rayon global pool has its threads).
static LOADED_IN: OnceLock<u32> = OnceLock::new();
/// A forked process's own pool, with the process it was started in.
static CHILD_POOL: Mutex<Option<(u32, Arc<ThreadPool>)>> = Mutex::new(None);

/// Note this process as the one that loaded the module (at import).
pub fn mark_loading_process() {
    LOADED_IN.get_or_init(std::process::id);
}

/// Run `f`, and the rayon work inside it, on a pool whose threads live in this process.
///
/// # Errors
/// `RuntimeError` when a forked process cannot start the threads of its pool.
pub fn in_process_pool<R: Send>(f: impl FnOnce() -> R + Send) -> PyResult<R> {
    let pid = std::process::id();
    if LOADED_IN.get().is_none_or(|&loader| loader == pid) {
        return Ok(f());
    }
    let pool = {
        let mut slot = CHILD_POOL.lock().unwrap_or_else(PoisonError::into_inner);
        match slot.as_ref() {
            Some((owner, pool)) if *owner == pid => Arc::clone(pool),
            _ => {
                let pool = rayon::ThreadPoolBuilder::new().build().map_err(|e| {
                    pyo3::exceptions::PyRuntimeError::new_err(format!(
                        "cannot start worker threads in this forked process: {e}"
                    ))
                })?;
                let pool = Arc::new(pool);
                // A pool inherited from the process this one was forked from has no threads
                // here either: forget it rather than signal threads that do not exist.
                std::mem::forget(slot.replace((pid, Arc::clone(&pool))));
                pool
            }
        }
    };
    Ok(pool.install(f))
}
