//! Finite-horizon robust dynamic programming: backward induction, `gamma` in `[0, 1]`.
//!
//! `v_T = terminal` (zero by default) and `v_t = T v_{t+1}` for `t = T-1, ..., 0`, with the robust
//! (RCMDP) Bellman optimality operator: nature picks its worst case at every stage against the
//! next stage's value. Exact after `T` sweeps (no certificate needed); the policy depends on time.
//! s-rectangular sets: `T` is the s-rectangular update, whose optimum at every stage is a
//! randomised policy (the one [`Sweep::s_optimality`] returns with the stage's value).
use crate::bellman::Sweep;
use crate::error::{zeroed, Error, Result};
use crate::exec::Exec;
use crate::model::{Model, Weights};
use crate::policy::first_maximisers;

/// The result of [`finite_horizon`].
#[derive(Clone, Debug)]
pub struct FiniteHorizon {
    /// `(T + 1, S)` row-major: `v[t]` is the optimal value with `T - t` stages to go.
    pub v: Vec<f64>,
    /// `(T, S)` row-major: the greedy (first maximising) action at stage `t`; s-rectangular
    /// sets: the most likely action of the stage's randomised policy.
    pub policy: Vec<u32>,
    /// s-rectangular sets (with a positive budget): `(T, S, A)` row-major, the optimal
    /// randomised policy of every stage; `None` otherwise.
    pub randomized: Option<Vec<f64>>,
}

/// Robust backward induction over `horizon` stages for the reward `w`.
pub fn finite_horizon(
    model: &Model<'_>,
    w: Weights,
    horizon: usize,
    terminal: Option<&[f64]>,
    exec: &Exec<'_>,
) -> Result<FiniteHorizon> {
    model.check_weights(w)?;
    let (n, a_n) = (model.n_states, model.n_actions);
    let last = match terminal {
        Some(t) if t.len() != n => {
            return Err(Error::invalid(
                "terminal",
                format!("expected {n} values (one per state), got {}", t.len()),
            ))
        }
        Some(t) => t.to_vec(),
        None => vec![0.0; n],
    };
    let cells = horizon.checked_add(1).and_then(|t| t.checked_mul(n));
    let mut v: Vec<f64> = zeroed(cells, "horizon")?;
    let mut policy: Vec<u32> = zeroed(horizon.checked_mul(n), "horizon")?;
    let s_rect = model.is_s_rectangular();
    let mut randomized: Option<Vec<f64>> = if s_rect {
        Some(zeroed(
            horizon.checked_mul(n).and_then(|x| x.checked_mul(a_n)),
            "horizon",
        )?)
    } else {
        None
    };
    v[horizon * n..].copy_from_slice(&last);
    for t in (0..horizon).rev() {
        exec.check()?;
        let (head, tail) = v.split_at_mut((t + 1) * n);
        let sweep = Sweep::new(*model, w, &tail[..n], exec)?;
        let (tv, pol) = match randomized.as_mut() {
            Some(stages) => {
                let (tv, pi) = sweep.s_optimality(exec);
                stages[t * n * a_n..(t + 1) * n * a_n].copy_from_slice(&pi);
                (tv, first_maximisers(&pi, a_n))
            }
            None => sweep.optimality(exec),
        };
        head[t * n..].copy_from_slice(&tv);
        policy[t * n..(t + 1) * n].copy_from_slice(&pol);
    }
    Ok(FiniteHorizon {
        v,
        policy,
        randomized,
    })
}
