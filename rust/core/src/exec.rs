//! Where parallel work runs, and how a long computation is asked to stop.
//!
//! The solvers' outer loops run on the calling thread; each sweep is handed to the pool. That
//! keeps the interrupt check (which a binding may use to poll for Ctrl-C) on the caller's
//! thread, never inside a worker.
use crate::error::{Error, Result};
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

/// A dot product whose rounding does not depend on the thread count: fixed blocks, summed in
/// order.
pub fn det_dot(a: &[f64], b: &[f64]) -> f64 {
    use rayon::prelude::*;
    const BLOCK: usize = 8192;
    let partial: Vec<f64> = a
        .par_chunks(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
        .collect();
    partial.into_iter().sum()
}
