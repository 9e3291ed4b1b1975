//! Synchronous (Jacobi) robust value iteration with the certified MacQueen stop.
use super::{certificate, Options};
use crate::bellman::Sweep;
use crate::error::Result;
use crate::exec::Exec;
use crate::model::{Model, Weights};

pub(crate) const DEFAULT_MAX_ITER: usize = 100_000;

/// Returns `(v, iterations, residual, converged)`.
pub(crate) fn value_iteration(
    model: &Model<'_>,
    w: Weights,
    opts: Options,
    exec: &Exec<'_>,
) -> Result<(Vec<f64>, usize, f64, bool)> {
    let max_iter = opts.max_iter.unwrap_or(DEFAULT_MAX_ITER);
    let mut v = vec![0.0; model.n_states];
    for it in 1..=max_iter {
        exec.check()?;
        let (tv, _) = Sweep::new(*model, w, &v, exec)?.optimality(exec);
        let c = certificate(model.gamma, &v, &tv);
        v = tv;
        if c.bound <= opts.tol || c.at_floor || it == max_iter {
            // The bracket's midpoint is the better estimate whether or not we converged.
            v.iter_mut().for_each(|x| *x += c.shift);
            return Ok((v, it, c.bound, c.bound <= opts.tol));
        }
    }
    unreachable!("max_iter >= 1 was validated")
}
