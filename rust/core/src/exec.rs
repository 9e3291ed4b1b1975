//! Where parallel work runs, and how a long computation is asked to stop.
//!
//! The solvers' outer loops run on the calling thread; each sweep is handed to the pool. That
//! keeps the interrupt check (which a binding may use to poll for Ctrl-C) on the caller's
//! thread, never inside a worker.
use crate::error::{Error, Result};
/// The deterministic reductions that the solvers run in the pool (see [`crate::kernels`]).
pub use crate::kernels::{axpy_dot, det_dot};
use rayon::ThreadPool;

/// Execution context: an optional thread pool (rayon's global pool when `None`) and an
/// interrupt check called between sweeps.
#[derive(Default)]
pub struct Exec<'p> {
    pool: Option<&'p ThreadPool>,
    interrupted: Option<&'p (dyn Fn() -> bool + Sync)>,
}

impl<'p> Exec<'p> {
    pub fn new(
        pool: Option<&'p ThreadPool>,
        interrupted: Option<&'p (dyn Fn() -> bool + Sync)>,
    ) -> Self {
        Exec { pool, interrupted }
    }

    /// Runs `f` inside the pool.
    pub fn run<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match self.pool {
            Some(pool) => pool.install(f),
            None => f(),
        }
    }

    /// `Err(Interrupted)` when the interrupt check says so.
    pub fn check(&self) -> Result<()> {
        match self.interrupted {
            Some(f) if f() => Err(Error::Interrupted),
            _ => Ok(()),
        }
    }
}
