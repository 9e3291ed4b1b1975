//! Synchronous (Jacobi) robust value iteration with the certified MacQueen stop.
use super::{certificate, Options};
use crate::bellman::Sweep;
use crate::error::Result;
use crate::exec::Exec;
use crate::memory::state_vector;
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
    // Two vectors for the whole run, on huge pages: each sweep reads `v` at random columns.
    let mut v = state_vector(model.n_states);
    let mut tv = state_vector(model.n_states);
    for it in 1..=max_iter {
        exec.check()?;
        Sweep::new(*model, w, &v, exec)?.optimal_values_into(&mut tv, exec);
        let c = certificate(model.gamma, &v, &tv);
        std::mem::swap(&mut v, &mut tv);
        if c.bound <= opts.tol || c.at_floor || it == max_iter {
            // The bracket's midpoint is the better estimate whether or not we converged.
            v.iter_mut().for_each(|x| *x += c.shift);
            return Ok((v, it, c.bound, c.bound <= opts.tol));
        }
    }
    unreachable!("max_iter >= 1 was validated")
}
