//! `ForkSafe<T>`: a value that owns a graphics device, dropped only in the process that
//! made it.
//!
//! A forked child (a PyTorch `DataLoader` worker, `multiprocessing` with the fork start
//! method) gets a copy of every Python object of its parent, `Renderer`s and `BatchEnv`s
//! included, but none of the driver's threads. Dropping such a copy waits for the device's
//! queue to go idle, a wait that no thread of the child will ever end, and the process hangs
//! holding the GIL. In any process but the one that made it, `ForkSafe` leaks its value
//! instead: the parent still owns the device, and the child's copy of its memory goes with
//! the child. It does not make the copy usable in the child: make a new `Renderer` there.

use std::ops::{Deref, DerefMut};

/// `T`, dropped in the process that made it and leaked in a forked child.
pub struct ForkSafe<T> {
    value: Option<T>,
    pid: u32,
}

impl<T> ForkSafe<T> {
    /// Wrap `value`, made by this process.
    pub fn new(value: T) -> Self {
        Self {
            value: Some(value),
            pid: std::process::id(),
        }
    }
}

impl<T> Deref for ForkSafe<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.value
            .as_ref()
            .expect("a ForkSafe holds its value until it is dropped")
    }
}

impl<T> DerefMut for ForkSafe<T> {
    fn deref_mut(&mut self) -> &mut T {
        self.value
            .as_mut()
            .expect("a ForkSafe holds its value until it is dropped")
    }
}

impl<T> Drop for ForkSafe<T> {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            std::mem::forget(self.value.take());
        }
    }
}
