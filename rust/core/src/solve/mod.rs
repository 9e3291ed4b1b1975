//! Solvers: certified value iteration, partial policy iteration, robust policy evaluation.
//!
//! Every solver stops on the same certificate. The robust operators are monotone and
//! shift-equivariant (`T(v + c) = T v + gamma c`), so with `m <= T v - v <= M` elementwise,
//! `T v + gamma m / (1 - gamma) <= v* <= T v + gamma M / (1 - gamma)` (MacQueen's bounds). The
//! solvers return the midpoint of that bracket, which is within
//! `gamma (M - m) / (2 (1 - gamma))` of the fixed point in the sup norm; that number, plus a
//! rounding floor of `4 eps max|v| / (1 - gamma)`, is [`Solution::residual`]. A solver whose
//! bracket has shrunk to the floor stops (with `converged = false` when `tol` lies below it).
mod horizon;
mod improve;
pub(crate) mod linear;
pub(crate) mod pi;
mod vi;

use crate::bellman::Sweep;
use crate::error::{Error, Result};
use crate::exec::Exec;
use crate::model::{Model, Weights};
use crate::policy::{first_maximisers, Policy};

pub use horizon::{finite_horizon, FiniteHorizon};
pub use pi::evaluate_policy;

/// Which algorithm [`solve`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Synchronous (Jacobi) value iteration, parallel over states.
    ValueIteration,
    /// Partial policy iteration (Ho, Petrik & Wiesemann 2021): greedy improvement, then robust
    /// evaluation of the fixed policy by policy iteration for nature, with linear solves.
    PolicyIteration,
}

/// Options of [`solve`] and [`evaluate`].
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Certified sup-norm accuracy of the returned value.
    pub tol: f64,
    /// Iteration cap (sweeps for VI, improvements for PI); `None` picks a default.
    pub max_iter: Option<usize>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            tol: 1e-8,
            max_iter: None,
        }
    }
}

impl Options {
    fn validate(&self) -> Result<()> {
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return Err(Error::invalid(
                "tol",
                format!("expected a finite number > 0, got {}", self.tol),
            ));
        }
        if self.max_iter == Some(0) {
            return Err(Error::invalid("max_iter", "expected at least 1"));
        }
        Ok(())
    }
}

/// The result of [`solve`].
#[derive(Clone, Debug)]
pub struct Solution {
    /// Robust value, within `residual` of the fixed point (sup norm) when `converged`.
    pub v: Vec<f64>,
    /// Greedy action of the returned `v` in every state (s-rectangular models: the most
    /// likely action of `randomized`).
    pub policy: Vec<u32>,
    /// s-rectangular models: the optimal randomised policy of the returned `v`, `(S, A)`.
    pub randomized: Option<Vec<f64>>,
    /// Robust q-values at the returned `v`, `(S, A)` row-major (s-rectangular models: under
    /// nature's answer to `randomized`, so that `sum_a pi(a|s) q(s, a) = (T v)(s)`).
    pub q: Vec<f64>,
    pub iterations: usize,
    /// Certified bound on `||v - v*||_inf`.
    pub residual: f64,
    pub converged: bool,
}

/// The result of [`evaluate`].
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub v: Vec<f64>,
    pub iterations: usize,
    pub residual: f64,
    pub converged: bool,
}

/// The certificate of one application `tv = T v`.
pub(crate) struct Certificate {
    /// Bound on `||mid - v*||_inf`, including the rounding floor.
    pub bound: f64,
    /// Add to `tv` to get the bracket's midpoint `mid`.
    pub shift: f64,
    /// The bracket is no wider than rounding noise: more iterations cannot tighten it.
    pub at_floor: bool,
}

/// MacQueen bracket from `tv - v`, widened by the rounding floor
/// `4 eps max(|v|, |tv|) / (1 - gamma)`: a sweep computes `T v` only to a few ulps of the
/// values, and the bracket amplifies that by `1 / (1 - gamma)`. Without the floor a tolerance
/// below float64 resolution would be "certified" (or never reached).
pub(crate) fn certificate(gamma: f64, v: &[f64], tv: &[f64]) -> Certificate {
    let (lo, hi, scale) = v.iter().zip(tv).fold(
        (f64::INFINITY, f64::NEG_INFINITY, 0.0f64),
        |(lo, hi, sc), (a, b)| {
            let d = b - a;
            (lo.min(d), hi.max(d), sc.max(a.abs()).max(b.abs()))
        },
    );
    let k = gamma / (1.0 - gamma);
    let floor = 4.0 * f64::EPSILON * scale / (1.0 - gamma);
    let spread = k * 0.5 * (hi - lo);
    Certificate {
        bound: spread + floor,
        shift: k * 0.5 * (hi + lo),
        at_floor: spread <= floor,
    }
}

/// Robust optimal value and policy for the reward `w_r * r + w_d * d`.
pub fn solve(
    model: &Model<'_>,
    w: Weights,
    method: Method,
    opts: Options,
    exec: &Exec<'_>,
) -> Result<Solution> {
    opts.validate()?;
    model.check_discounted()?;
    model.check_weights(w)?;
    let (v, iterations, residual, converged) = match method {
        Method::ValueIteration => vi::value_iteration(model, w, opts, exec)?,
        Method::PolicyIteration => pi::policy_iteration(model, w, opts, exec)?,
    };
    let sweep = Sweep::new(*model, w, &v, exec)?;
    let (policy, randomized, q) = if model.is_s_rectangular() {
        let (pi, q, _) = sweep.s_greedy(exec);
        (first_maximisers(&pi, model.n_actions), Some(pi), q)
    } else {
        let q = sweep.q_values(exec);
        (first_maximisers(&q, model.n_actions), None, q)
    };
    Ok(Solution {
        v,
        policy,
        randomized,
        q,
        iterations,
        residual,
        converged,
    })
}

/// The robust value of `policy`: nature picks its worst case for the reward `w` alone.
pub fn evaluate(
    model: &Model<'_>,
    w: Weights,
    policy: &Policy<'_>,
    opts: Options,
    exec: &Exec<'_>,
) -> Result<Evaluation> {
    let zeros = vec![0.0; model.n_states];
    evaluate_from(model, w, policy, &zeros, opts, exec)
}

/// [`evaluate`] warm-started from the guess `start` (for example the previous value of a
/// slowly changing policy): same certificate, usually far fewer linear solves.
pub fn evaluate_from(
    model: &Model<'_>,
    w: Weights,
    policy: &Policy<'_>,
    start: &[f64],
    opts: Options,
    exec: &Exec<'_>,
) -> Result<Evaluation> {
    opts.validate()?;
    model.check_discounted()?;
    model.check_weights(w)?;
    policy.validate(model.n_states, model.n_actions)?;
    if start.len() != model.n_states {
        return Err(Error::invalid(
            "start",
            format!("expected {} values (one per state)", model.n_states),
        ));
    }
    if let Some(s) = start.iter().position(|x| !x.is_finite()) {
        return Err(Error::invalid("start", format!("entry {s} is not finite")));
    }
    let max_iter = opts.max_iter.unwrap_or(pi::DEFAULT_MAX_ITER);
    pi::evaluate_policy(model, w, policy, start, opts.tol, max_iter, exec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn certificate_is_macqueens_bracket_plus_the_rounding_floor() {
        // gamma 0.5: k = 1; T v - v = (1, 3): bracket [tv + 1, tv + 3], midpoint shift 2,
        // half-width 1; scale max(|v|, |tv|) = 4
        let c = certificate(0.5, &[0.0, 1.0], &[1.0, 4.0]);
        let floor = 4.0 * f64::EPSILON * 4.0 / 0.5;
        assert_eq!(c.shift, 2.0);
        assert_eq!(c.bound, 1.0 + floor);
        assert!(!c.at_floor);
        // gamma 0.9: k = 9; differences (-1, 0.5): shift 9 * -0.25, half-width 9 * 0.75
        let c = certificate(0.9, &[2.0, -3.0], &[1.0, -2.5]);
        let floor = 4.0 * f64::EPSILON * 3.0 / (1.0 - 0.9);
        assert!((c.shift + 2.25).abs() < 1e-12, "{}", c.shift);
        assert!((c.bound - (6.75 + floor)).abs() < 1e-12, "{}", c.bound);
        // a constant difference is a point bracket: only the floor is left, and it is reached
        let c = certificate(0.9, &[1.0, 2.0], &[1.5, 2.5]);
        assert!((c.shift - 4.5).abs() < 1e-12);
        assert_eq!(c.bound, 4.0 * f64::EPSILON * 2.5 / (1.0 - 0.9));
        assert!(c.at_floor);
        // gamma 0: T v is v* itself, whatever v
        let c = certificate(0.0, &[5.0, -5.0], &[1.0, 2.0]);
        assert_eq!((c.shift, c.bound), (0.0, 4.0 * f64::EPSILON * 5.0));
    }

    #[test]
    fn options_are_checked_by_name() {
        let bad = |tol, max_iter| Options { tol, max_iter }.validate().unwrap_err();
        for tol in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                bad(tol, None),
                Error::InvalidArgument { arg: "tol", .. }
            ));
        }
        assert!(matches!(
            bad(1e-8, Some(0)),
            Error::InvalidArgument {
                arg: "max_iter",
                ..
            }
        ));
        assert!(Options {
            tol: 1e-300,
            max_iter: Some(1)
        }
        .validate()
        .is_ok());
    }
}
