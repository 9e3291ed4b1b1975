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

/// Block length of [`det_dot`] and [`axpy_dot`].
const BLOCK: usize = 8192;

/// A dot product whose rounding does not depend on the thread count: fixed blocks, summed in
/// order.
pub fn det_dot(a: &[f64], b: &[f64]) -> f64 {
    use rayon::prelude::*;
    let partial: Vec<f64> = a
        .par_chunks(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
        .collect();
    partial.into_iter().sum()
}

/// `w -= h v`, then `det_dot(w, next)` (`det_dot(w, w)` when `next` is `None`), bit for bit,
/// in one pass over each block: modified Gram-Schmidt's update and its next inner product read
/// `w` once instead of twice.
pub fn axpy_dot(w: &mut [f64], h: f64, v: &[f64], next: Option<&[f64]>) -> f64 {
    use rayon::prelude::*;
    let partial: Vec<f64> = w
        .par_chunks_mut(BLOCK)
        .zip(v.par_chunks(BLOCK))
        .enumerate()
        .map(|(blk, (wb, vb))| {
            for (wk, &vk) in wb.iter_mut().zip(vb) {
                *wk -= h * vk;
            }
            let wb = &*wb;
            match next {
                Some(nx) => {
                    let lo = blk * BLOCK;
                    let nb = &nx[lo..lo + wb.len()];
                    wb.iter().zip(nb).map(|(p, q)| p * q).sum::<f64>()
                }
                None => wb.iter().zip(wb).map(|(p, q)| p * q).sum::<f64>(),
            }
        })
        .collect();
    partial.into_iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axpy_dot_is_the_axpy_then_the_dot_bit_for_bit() {
        for n in [0, 1, 7, 8192, 8193, 30_000] {
            let f = |i: usize, a: f64| ((i as f64 * a).sin() * 1e3).exp2().fract() - 0.3;
            let (v, nx): (Vec<f64>, Vec<f64>) = (0..n).map(|i| (f(i, 1.3), f(i, 0.7))).unzip();
            let w0: Vec<f64> = (0..n).map(|i| f(i, 2.9)).collect();
            let h = 0.37;
            let mut w = w0.clone();
            let fused = axpy_dot(&mut w, h, &v, Some(&nx));
            let mut w2 = w0.clone();
            w2.iter_mut().zip(&v).for_each(|(a, b)| *a -= h * b);
            assert_eq!(w, w2);
            assert_eq!(fused.to_bits(), det_dot(&w2, &nx).to_bits());
            let mut w3 = w0.clone();
            let norm2 = axpy_dot(&mut w3, h, &v, None);
            assert_eq!(norm2.to_bits(), det_dot(&w2, &w2).to_bits());
        }
    }
}
