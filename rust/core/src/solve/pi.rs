//! Partial policy iteration (Ho, Petrik & Wiesemann, JMLR 2021) and robust policy evaluation.
//!
//! For a fixed policy, robust evaluation is itself an MDP in which nature minimises; we solve it
//! by policy iteration for nature: take the worst-case kernel `K` against the current value,
//! solve `(I - gamma K) u = r_K` exactly (faer LU) or to a tight tolerance (GMRES), repeat.
//! Nature's values decrease monotonically and the MacQueen certificate of `T_pi` decides the
//! stop. The outer loop improves the policy greedily and evaluates it to an accuracy that
//! tightens with the optimality certificate, as partial policy iteration prescribes.
use super::linear::LinearSolver;
use super::{certificate, Evaluation, Options};
use crate::bellman::{Policy, Sweep};
use crate::error::Result;
use crate::exec::Exec;
use crate::model::{Model, Weights};
use rayon::prelude::*;

pub(crate) const DEFAULT_MAX_ITER: usize = 10_000;
/// Iterations without a smaller bound after which a loop is taken to be at rounding level.
const STALL_LIMIT: usize = 8;

/// Counts iterations since the certified bound last shrank.
#[derive(Default)]
struct Stall {
    best: Option<f64>,
    since: usize,
}

impl Stall {
    fn stuck(&mut self, bound: f64) -> bool {
        match self.best {
            Some(b) if bound >= b => self.since += 1,
            _ => {
                self.best = Some(bound);
                self.since = 0;
            }
        }
        self.since >= STALL_LIMIT
    }
}

/// Robust value of `policy`, starting from `u0`, to certified sup-norm accuracy `tol`.
pub fn evaluate_policy(
    model: &Model<'_>,
    w: Weights,
    policy: &Policy<'_>,
    u0: &[f64],
    tol: f64,
    max_iter: usize,
    exec: &Exec<'_>,
) -> Result<Evaluation> {
    let mut solver = LinearSolver::default();
    evaluate_policy_with(model, w, policy, u0, tol, max_iter, &mut solver, exec)
}

/// [`evaluate_policy`] with the caller's [`LinearSolver`] (which remembers across calls how
/// the model's systems are best solved).
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate_policy_with(
    model: &Model<'_>,
    w: Weights,
    policy: &Policy<'_>,
    u0: &[f64],
    tol: f64,
    max_iter: usize,
    solver: &mut LinearSolver,
    exec: &Exec<'_>,
) -> Result<Evaluation> {
    let gamma = model.gamma;
    let mut u = u0.to_vec();
    let mut previous: Option<crate::bellman::Csr> = None;
    let mut stall = Stall::default();
    // A nominal model's kernel does not depend on `u`: after one solve it can only repeat, so
    // the certificate needs `T_pi u` alone, not the kernel built again (on the 316 x 316
    // grid that assembly was about a tenth of a policy-iteration step).
    let fixed_kernel = model.is_nominal() && !model.is_s_rectangular();
    for it in 1..=max_iter {
        exec.check()?;
        let sweep = Sweep::new(*model, w, &u, exec)?;
        if fixed_kernel && previous.is_some() {
            let tu = sweep.evaluation(policy, exec);
            let c = certificate(gamma, &u, &tu);
            let v = tu.iter().map(|x| x + c.shift).collect();
            return Ok(Evaluation {
                v,
                iterations: it,
                residual: c.bound,
                converged: c.bound <= tol,
            });
        }
        let (k, tu) = sweep.policy_kernel(policy, exec);
        let c = certificate(gamma, &u, &tu);
        let bound = c.bound;
        // Nature's policy iteration has terminated when its kernel repeats (`u` is then that
        // kernel's exact value) or when rounding keeps the bracket from shrinking: more
        // iterations cannot tighten it. Without these checks, huge rewards whose rounding noise
        // exceeds the floor ran to `max_iter` (found by fuzzing).
        let repeated = previous.as_ref() == Some(&k);
        if bound <= tol || c.at_floor || repeated || stall.stuck(bound) || it == max_iter {
            let v = tu.iter().map(|x| x + c.shift).collect();
            return Ok(Evaluation {
                v,
                iterations: it,
                residual: bound,
                converged: bound <= tol,
            });
        }
        // r_K = T_pi u - gamma K u: the expected reward under the worst-case kernel.
        let mut r_k = vec![0.0; u.len()];
        exec.run(|| {
            k.matvec(&u, &mut r_k);
            r_k.par_iter_mut()
                .zip(&tu)
                .for_each(|(x, t)| *x = t - gamma * *x);
        });
        u = solver.solve(&k, gamma, &r_k, tu, 0.01 * tol.min(bound), None, exec)?;
        previous = Some(k);
    }
    unreachable!("max_iter >= 1 was validated")
}

/// Returns `(v, iterations, residual, converged)`.
pub(crate) fn policy_iteration(
    model: &Model<'_>,
    w: Weights,
    opts: Options,
    exec: &Exec<'_>,
) -> Result<(Vec<f64>, usize, f64, bool)> {
    if model.is_s_rectangular() {
        return s_policy_iteration(model, w, opts, exec);
    }
    let max_iter = opts.max_iter.unwrap_or(DEFAULT_MAX_ITER);
    let a_n = model.n_actions;
    let mut v = vec![0.0; model.n_states];
    let mut policy: Option<Vec<u32>> = None;
    let mut solver = LinearSolver::default();
    for it in 1..=max_iter {
        exec.check()?;
        let sweep = Sweep::new(*model, w, &v, exec)?;
        let q = sweep.q_values(exec);
        let tv: Vec<f64> = q
            .chunks_exact(a_n)
            .map(|row| row.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
            .collect();
        let c = certificate(model.gamma, &v, &tv);
        let bound = c.bound;
        if bound <= opts.tol || c.at_floor || it == max_iter {
            let v = tv.iter().map(|x| x + c.shift).collect();
            return Ok((v, it, bound, bound <= opts.tol));
        }
        // Greedy improvement that keeps the current action on ties (no cycling between
        // equally good actions).
        let improved: Vec<u32> = exec.run(|| {
            q.par_chunks_exact(a_n)
                .enumerate()
                .map(|(s, row)| {
                    let best = super::greedy(row, a_n)[0];
                    match &policy {
                        Some(p) if row[p[s] as usize] >= row[best as usize] => p[s],
                        _ => best,
                    }
                })
                .collect()
        });
        let eval_tol = (0.1 * bound).max(0.5 * opts.tol);
        let eval = evaluate_policy_with(
            model,
            w,
            &Policy::Deterministic(&improved),
            &tv,
            eval_tol,
            DEFAULT_MAX_ITER,
            &mut solver,
            exec,
        )?;
        v = eval.v;
        policy = Some(improved);
    }
    unreachable!("max_iter >= 1 was validated")
}

/// Partial policy iteration for s-rectangular models: the improvement is the optimal
/// randomised policy of the s-rectangular update, evaluated robustly like any policy.
fn s_policy_iteration(
    model: &Model<'_>,
    w: Weights,
    opts: Options,
    exec: &Exec<'_>,
) -> Result<(Vec<f64>, usize, f64, bool)> {
    let max_iter = opts.max_iter.unwrap_or(DEFAULT_MAX_ITER);
    let mut v = vec![0.0; model.n_states];
    let mut solver = LinearSolver::default();
    for it in 1..=max_iter {
        exec.check()?;
        let (tv, pi) = Sweep::new(*model, w, &v, exec)?.s_optimality(exec);
        let c = certificate(model.gamma, &v, &tv);
        let bound = c.bound;
        if bound <= opts.tol || c.at_floor || it == max_iter {
            let v = tv.iter().map(|x| x + c.shift).collect();
            return Ok((v, it, bound, bound <= opts.tol));
        }
        let eval_tol = (0.1 * bound).max(0.5 * opts.tol);
        let eval = evaluate_policy_with(
            model,
            w,
            &Policy::Randomized(&pi),
            &tv,
            eval_tol,
            DEFAULT_MAX_ITER,
            &mut solver,
            exec,
        )?;
        v = eval.v;
    }
    unreachable!("max_iter >= 1 was validated")
}
