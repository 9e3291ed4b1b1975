//! Partial policy iteration (Ho, Petrik & Wiesemann, JMLR 2021) and robust policy evaluation.
//!
//! For a fixed policy, robust evaluation is itself an MDP in which nature minimises; we solve it
//! by policy iteration for nature: take the worst-case kernel `K` against the current value,
//! solve `(I - gamma K) u = r_K` exactly (faer LU) or by GMRES, repeat. GMRES solves the kernels
//! nature is about to replace to a fraction of the current bound, and a kernel that repeats
//! the last one or changes few of its rows (nature has settled) to a fraction of `tol`
//! (inexact policy iteration); the MacQueen certificate of `T_pi` decides the stop, so the
//! answer's bound is the same either way. The outer loop improves the policy greedily and
//! evaluates it to an accuracy that tightens with the optimality certificate, as partial
//! policy iteration prescribes.
use super::improve;
use super::linear::LinearSolver;
use super::{certificate, Evaluation, Options};
use crate::bellman::Sweep;
use crate::csr::Csr;
use crate::error::Result;
use crate::exec::Exec;
use crate::model::{Model, RowView, Weights};
use crate::policy::Policy;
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

/// Nature's kernels before the last are solved only to this fraction of the current bound:
/// an exact value of a kernel that nature is about to replace buys nothing (inexact policy
/// iteration): a few more nature iterations, fewer products in all.
const NATURE_RELATIVE: f64 = 0.01;
/// A robust evaluation's final solve, as a fraction of `tol`: GMRES stops at
/// `||T_K u - u||_2 <= (1 - gamma) * factor * tol`, so the certificate's half-width from the
/// solve is at most `gamma * factor * tol` and a quarter leaves room for nature's last change.
const CERTIFY_FACTOR: f64 = 0.25;
/// A kernel of nature that differs from the last one in at most this fraction of rows is
/// solved to finish, as a repeated one is: nature's policy iteration has all but settled, and
/// the certificate that follows usually holds without another kernel, which saves a nature
/// iteration. Should nature move again, the certificate fails and the iteration goes on; the
/// bound is the same either way.
const SETTLED_FRACTION: f64 = 0.01;
/// Policy iteration's evaluations solve to this fraction of their tolerance: the outer loop
/// gains from accurate evaluations (looser ones cost it iterations, tighter ones products).
const PI_SOLVE_FACTOR: f64 = 0.01;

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
    let accuracy = (tol, CERTIFY_FACTOR);
    evaluate_policy_with(model, w, policy, u0, accuracy, max_iter, &mut solver, exec)
}

/// [`evaluate_policy`] with the caller's [`LinearSolver`] (which remembers across calls how
/// the model's systems are best solved). `(tol, factor)`: the certified accuracy, and the
/// accuracy of the final linear solve as a fraction of it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn evaluate_policy_with(
    model: &Model<'_>,
    w: Weights,
    policy: &Policy<'_>,
    u0: &[f64],
    (tol, factor): (f64, f64),
    max_iter: usize,
    solver: &mut LinearSolver,
    exec: &Exec<'_>,
) -> Result<Evaluation> {
    let gamma = model.gamma;
    let mut u = u0.to_vec();
    let mut previous: Option<Csr> = None;
    let mut stall = Stall::default();
    // Whether `u` solves `previous` to the final accuracy (not only to NATURE_RELATIVE).
    let mut solved_to_finish = false;
    // A nominal model's kernel does not depend on `u`: after one solve it can only repeat, so
    // the certificate needs `T_pi u` alone, not the kernel built again.
    let fixed_kernel = model.is_nominal() && !model.is_s_rectangular();
    let done = |it, tu: Vec<f64>, u: &[f64]| {
        let c = certificate(gamma, u, &tu);
        let v = tu.iter().map(|x| x + c.shift).collect();
        let ev = Evaluation {
            v,
            iterations: it,
            residual: c.bound,
            converged: c.bound <= tol,
        };
        (ev, c.at_floor)
    };
    for it in 1..=max_iter {
        exec.check()?;
        let sweep = Sweep::new(*model, w, &u, exec)?;
        // After a final solve the certificate most likely holds: try it with `T_pi u` alone
        // before assembling nature's next kernel.
        if solved_to_finish || (fixed_kernel && previous.is_some()) {
            let (ev, at_floor) = done(it, sweep.evaluation(policy, exec), &u);
            if fixed_kernel || ev.converged || at_floor {
                return Ok(ev);
            }
        }
        let (k, tu) = sweep.policy_kernel(policy, exec);
        let c = certificate(gamma, &u, &tu);
        let bound = c.bound;
        // Nature's policy iteration has terminated when its kernel repeats after a final
        // solve (`u` is then that kernel's value to the final accuracy) or when rounding keeps
        // the bracket from shrinking: more iterations cannot tighten it. Without these checks,
        // huge rewards whose rounding noise exceeds the floor ran to `max_iter` (found by
        // fuzzing).
        let changed = previous
            .as_ref()
            .map(|p| rows_changed(p, &k, settled_limit(&k)));
        let repeated = changed == Some(0);
        if bound <= tol
            || c.at_floor
            || (repeated && solved_to_finish)
            || stall.stuck(bound)
            || it == max_iter
        {
            return Ok(done(it, tu, &u).0);
        }
        // r_K = T_pi u - gamma K u: the expected reward under the worst-case kernel.
        let mut r_k = vec![0.0; u.len()];
        exec.run(|| {
            k.matvec(&u, &mut r_k);
            r_k.par_iter_mut()
                .zip(&tu)
                .for_each(|(x, t)| *x = t - gamma * *x);
        });
        let finish = factor * tol.min(bound);
        // A kernel seen twice, or changed in few rows only, is most likely nature's answer:
        // solve it to finish. A dense LU is exact whatever it is asked, so its solve is a final
        // one (and the next certificate is tried on `T_pi u` alone).
        let settled = changed.is_some_and(|c| c <= settled_limit(&k));
        let solve_tol = if settled || fixed_kernel || solver.prefers_dense(&k) {
            finish
        } else {
            finish.max(NATURE_RELATIVE * bound)
        };
        solved_to_finish = solve_tol <= finish;
        u = solver.solve(&k, gamma, &r_k, tu, solve_tol, None, exec)?;
        previous = Some(k);
    }
    unreachable!("max_iter >= 1 was validated")
}

/// Rows at most in which a kernel may differ from the last one to count as settled.
fn settled_limit(k: &Csr) -> usize {
    (SETTLED_FRACTION * k.n_rows as f64) as usize
}

/// The number of rows in which `a` and `b` differ (entries or their order), counted up to
/// `limit + 1`: the count stops once it exceeds `limit`.
fn rows_changed(a: &Csr, b: &Csr, limit: usize) -> usize {
    if a.n_rows != b.n_rows {
        return limit + 1;
    }
    fn row(m: &Csr, i: usize) -> (&[u32], &[f64]) {
        let (lo, hi) = (m.indptr[i] as usize, m.indptr[i + 1] as usize);
        (&m.indices[lo..hi], &m.data[lo..hi])
    }
    let mut changed = 0;
    for i in 0..a.n_rows {
        if row(a, i) != row(b, i) {
            changed += 1;
            if changed > limit {
                break;
            }
        }
    }
    changed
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
    // The certified error of `v` as the value of `policy`.
    let mut last_residual = 0.0;
    // Whether the Gauss-Seidel greedy step still passes on long chains of improvements.
    let mut chains = improve::supports(model, w);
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
        let mut improved: Vec<u32> = exec.run(|| {
            q.par_chunks_exact(a_n)
                .enumerate()
                .map(|(s, row)| {
                    let best = crate::policy::first_maximisers(row, a_n)[0];
                    match &policy {
                        Some(p) if row[p[s] as usize] >= row[best as usize] => p[s],
                        _ => best,
                    }
                })
                .collect()
        });
        // Plateaus, where every action is as good as the others, are steered towards their
        // exits, and the evaluation's Gauss-Seidel sweep meets their states in that order.
        solver.ties = steer_plateaus(model, &q, &mut improved).unwrap_or_default();
        // Chains of improvements, each paying only once the next one has been made, pass on
        // in one Gauss-Seidel sweep instead of one state per iteration. The sweep starts from
        // the lower end of the last evaluation's bracket, which keeps its gains real. The
        // sweep runs on one thread, and on a model that mixes fast (its evaluations need no
        // preconditioner) or once its chains are short, plain steps do as well: it is left
        // out there.
        if let (Some(_), true, true) = (&policy, chains, solver.mixes_slowly()) {
            let mut low: Vec<f64> = v.iter().map(|x| x - last_residual).collect();
            let order = upwind_order(&low, solver.last_order());
            let pass =
                improve::gauss_seidel_improvement(model, w, &order, &mut improved, &mut low, exec)?;
            chains = pass.longest_chain >= LONG_CHAIN;
        }
        let eval_tol = (0.1 * bound).max(0.5 * opts.tol);
        let eval = evaluate_policy_with(
            model,
            w,
            &Policy::Deterministic(&improved),
            &tv,
            (eval_tol, PI_SOLVE_FACTOR),
            DEFAULT_MAX_ITER,
            &mut solver,
            exec,
        )?;
        v = eval.v;
        last_residual = eval.residual;
        policy = Some(improved);
    }
    unreachable!("max_iter >= 1 was validated")
}

/// Chains of improvements this long keep the Gauss-Seidel greedy step on: slow-mixing grids
/// find long chains, which the pass carries across in one iteration; on fast-mixing models
/// the chains are short, and a pass costs as much as an evaluation and saves no iteration.
const LONG_CHAIN: u32 = 8;

/// The states by decreasing value: the last Gauss-Seidel order of the evaluation, which is
/// that of its start (close to `v`'s), or `v`'s own where there is none.
fn upwind_order(v: &[f64], last: &[u32]) -> Vec<u32> {
    if last.len() == v.len() {
        return last.to_vec();
    }
    let mut order: Vec<u32> = (0..v.len() as u32).collect();
    order.sort_unstable_by(|&a, &b| v[b as usize].total_cmp(&v[a as usize]).then(a.cmp(&b)));
    order
}

/// A state's actions all count as tied (the state lies on a plateau) when their values are
/// within this fraction of the best one (plus this much in absolute terms): rounding, not the
/// model, separates them.
const PLATEAU_TIE: f64 = 1e-12;

/// Steers the states on plateaus towards higher ground, in place: returns each state's
/// number of steps to its plateau's exit (1 at an exit, 0 off plateaus and where no exit is
/// reachable), or `None` where no state was steered.
///
/// A state is on a plateau when all its actions tie, as at `v = 0` where `Q = r`, or in a
/// region that the current policy never leaves. The greedy step's choice there is arbitrary
/// (against `v`, every action is as good), but it decides how far the next evaluation carries
/// the values. The first maximiser everywhere walks a navigation grid into a wall, and policy
/// iteration then wins one cell or a few per iteration. Steered, the first evaluation
/// already has every state's path to the goal, and the solve takes fewer iterations.
///
/// The steering is a breadth-first search over the actions' most likely successors, from
/// the exits (states with an action whose most likely successor has a larger value) across
/// states of the same value.
fn steer_plateaus(model: &Model<'_>, q: &[f64], policy: &mut [u32]) -> Option<Vec<u32>> {
    let (n, a_n) = (model.n_states, model.n_actions);
    let level: Vec<f64> = q.chunks_exact(a_n).map(max).collect();
    let width = |s: usize| PLATEAU_TIE * (1.0 + level[s].abs());
    let on_plateau: Vec<bool> = q
        .chunks_exact(a_n)
        .enumerate()
        .map(|(s, row)| a_n > 1 && level[s] - min(row) <= width(s))
        .collect();
    if !on_plateau.contains(&true) {
        return None;
    }
    let successor: Vec<u32> = (0..n * a_n)
        .map(|row| match on_plateau[row / a_n] {
            true => likely_successor(model, row),
            false => 0,
        })
        .collect();
    // Same plateau: `t`, on a plateau too, at the level of `s`.
    let across =
        |s: usize, t: usize| t != s && on_plateau[t] && (level[t] - level[s]).abs() <= width(s);
    let mut dist = vec![0u32; n];
    let mut queue = std::collections::VecDeque::new();
    for s in (0..n).filter(|&s| on_plateau[s]) {
        let higher = (0..a_n)
            .map(|a| (a, successor[s * a_n + a] as usize))
            .filter(|&(_, t)| level[t] > level[s] + width(s))
            .fold(None, |best: Option<(usize, usize)>, (a, t)| match best {
                Some((_, b)) if level[b] >= level[t] => best,
                _ => Some((a, t)),
            });
        if let Some((a, _)) = higher {
            policy[s] = a as u32;
            dist[s] = 1;
            queue.push_back(s);
        }
    }
    if queue.is_empty() {
        return None;
    }
    // The plateau's edges reversed: for every state, the (state, action) pairs led to it.
    let mut heads = vec![0usize; n + 1];
    let edges = || {
        (0..n * a_n).filter_map(|row| {
            let (s, t) = (row / a_n, successor[row] as usize);
            (on_plateau[s] && across(s, t)).then_some((s, row % a_n, t))
        })
    };
    edges().for_each(|(_, _, t)| heads[t + 1] += 1);
    for t in 0..n {
        heads[t + 1] += heads[t];
    }
    let mut fill = heads.clone();
    let mut into = vec![(0u32, 0u32); heads[n]];
    for (s, a, t) in edges() {
        into[fill[t]] = (s as u32, a as u32);
        fill[t] += 1;
    }
    while let Some(t) = queue.pop_front() {
        for &(s, a) in &into[heads[t]..heads[t + 1]] {
            let s = s as usize;
            if dist[s] == 0 {
                dist[s] = dist[t] + 1;
                policy[s] = a;
                queue.push_back(s);
            }
        }
    }
    Some(dist)
}

fn max(x: &[f64]) -> f64 {
    x.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
}

fn min(x: &[f64]) -> f64 {
    x.iter().cloned().fold(f64::INFINITY, f64::min)
}

/// The successor of `row` of largest probability (the first of them).
fn likely_successor(model: &Model<'_>, row: usize) -> u32 {
    let first_max = |p: &[f64]| (0..p.len()).fold(0, |b, i| if p[i] > p[b] { i } else { b });
    match model.row_view(row) {
        RowView::Sparse { cols, vals, .. } => cols[first_max(vals)],
        RowView::Dense(p) => first_max(p) as u32,
    }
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
            (eval_tol, PI_SOLVE_FACTOR),
            DEFAULT_MAX_ITER,
            &mut solver,
            exec,
        )?;
        v = eval.v;
    }
    unreachable!("max_iter >= 1 was validated")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Budget, Kernel, Reward, Support};

    /// Conveyors of `belt` states each (`n` in all) towards their absorbing ends (forward 0.8,
    /// back 0.2), reward -1 a step: the value rises along a belt, so nature's worst case
    /// (budget 0.1, nominal support) shifts mass backwards. Returns the rows
    /// `(indptr, indices, data)` and the reward.
    fn conveyor(n: usize, belt: usize) -> (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>) {
        let mut indptr = vec![0u64];
        let (mut indices, mut data) = (Vec::new(), Vec::new());
        for s in 0..n as u32 {
            let row: Vec<(u32, f64)> = match s as usize % belt {
                0 => vec![(s, 0.2), (s + 1, 0.8)],
                i if i == belt - 1 => vec![(s, 1.0)],
                _ => vec![(s - 1, 0.2), (s + 1, 0.8)],
            };
            for (c, p) in row {
                indices.push(c);
                data.push(p);
            }
            indptr.push(indices.len() as u64);
        }
        let r = (0..n)
            .map(|s| if s % belt == belt - 1 { 0.0 } else { -1.0 })
            .collect();
        (indptr, indices, data, r)
    }

    /// A guess of the right order along each belt at a tenth of the scale (a bound in the
    /// hundreds on a long belt).
    fn guess(n: usize, belt: usize) -> Vec<f64> {
        (0..n)
            .map(|s| -0.1 * (belt - 1 - s % belt) as f64)
            .collect()
    }

    /// The robust evaluation of the conveyors' one policy from `u0`.
    fn evaluate_conveyor(n: usize, belt: usize, tol: f64, u0: &[f64]) -> (Evaluation, Vec<f64>) {
        let (indptr, indices, data, r) = conveyor(n, belt);
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let model = Model::new(
            n,
            1,
            kernel,
            Reward::StateAction(&r),
            None,
            Budget::Uniform(0.1),
            0.99,
            Support::Nominal,
        )
        .unwrap();
        let policy = vec![0u32; n];
        let ev = evaluate_policy(
            &model,
            Weights::reward(),
            &Policy::Deterministic(&policy),
            u0,
            tol,
            DEFAULT_MAX_ITER,
            &Exec::default(),
        )
        .unwrap();
        (ev, r)
    }

    /// Nature's answer on the conveyor (0.05 of the forward mass goes backwards, state 0's
    /// backward move stays): the sup-norm residual of its Bellman equation at `v`.
    fn conveyor_residual(belt: usize, gamma: f64, r: &[f64], v: &[f64]) -> f64 {
        let worst = |s: usize| -> Vec<(usize, f64)> {
            match s % belt {
                0 => vec![(s, 0.25), (s + 1, 0.75)],
                i if i == belt - 1 => vec![(s, 1.0)],
                _ => vec![(s - 1, 0.25), (s + 1, 0.75)],
            }
        };
        (0..v.len())
            .map(|s| {
                let next: f64 = worst(s).iter().map(|&(c, p)| p * v[c]).sum();
                (r[s] + gamma * next - v[s]).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn rows_changed_counts_differing_rows_up_to_one_past_the_limit() {
        let csr =
            |rows: &[&[(u32, f64)]]| Csr::from_rows(4, rows.iter().map(|r| r.to_vec()).collect());
        let a = csr(&[&[(0, 1.0)], &[(1, 0.5), (2, 0.5)], &[(3, 1.0)], &[(0, 1.0)]]);
        // Row 0 moved mass, row 1 changed its support's length, row 3 its state.
        let b = csr(&[&[(0, 0.9), (1, 0.1)], &[(1, 1.0)], &[(3, 1.0)], &[(1, 1.0)]]);
        assert_eq!(rows_changed(&a, &a, 0), 0);
        assert_eq!(rows_changed(&a, &b, 4), 3);
        assert_eq!(rows_changed(&a, &b, 3), 3);
        assert_eq!(rows_changed(&a, &b, 1), 2);
        assert_eq!(rows_changed(&a, &b, 0), 1);
    }

    /// 30 belts of 100 states, a guess with dips in three of them: nature's first kernel is
    /// wrong in the three rows before the dips, and the second one (right everywhere) differs
    /// from it in those rows only. That settled kernel is solved to finish, and the
    /// certificate holds on the next `T_pi u`: three iterations, where solving it roughly
    /// would take a fourth to see it repeat.
    #[test]
    fn a_kernel_changed_in_few_rows_is_solved_to_finish() {
        let (n, belt, gamma, tol) = (3000, 100, 0.99, 1e-9);
        let mut u0 = guess(n, belt);
        for dip in [550, 1550, 2550] {
            u0[dip] -= 10.0;
        }
        let (ev, r) = evaluate_conveyor(n, belt, tol, &u0);
        assert!(ev.converged && ev.residual <= tol, "bound {}", ev.residual);
        let residual = conveyor_residual(belt, gamma, &r, &ev.v);
        assert!(residual <= (1.0 + gamma) * tol, "residual {residual}");
        assert_eq!(ev.iterations, 3);
    }

    /// A corridor of `n` states towards an absorbing goal at its right end (reward 0; -1 a
    /// step elsewhere): action 0 moves left, action 1 right, each with probability 0.9 (the
    /// move fails otherwise; the left end is a wall). Returns the model's arrays.
    fn corridor(n: usize) -> (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>) {
        let mut indptr = vec![0u64];
        let (mut indices, mut data, mut r) = (Vec::new(), Vec::new(), Vec::new());
        for s in 0..n as u32 {
            for a in 0..2 {
                let row: Vec<(u32, f64)> = match (s as usize == n - 1, a, s) {
                    (true, _, _) => vec![(s, 1.0)],
                    (false, 0, 0) => vec![(0, 1.0)],
                    (false, 0, _) => vec![(s - 1, 0.9), (s, 0.1)],
                    _ => vec![(s, 0.1), (s + 1, 0.9)],
                };
                for (c, p) in row {
                    indices.push(c);
                    data.push(p);
                }
                indptr.push(indices.len() as u64);
                r.push(if s as usize == n - 1 { 0.0 } else { -1.0 });
            }
        }
        (indptr, indices, data, r)
    }

    fn corridor_model<'a>(
        (indptr, indices, data, r): &'a (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>),
        budget: f64,
    ) -> Model<'a> {
        let kernel = Kernel::Sparse {
            indptr,
            indices,
            data,
        };
        let n = indptr.len() / 2;
        let (reward, gamma) = (Reward::StateAction(r), 0.99);
        let budget = Budget::Uniform(budget);
        Model::new(n, 2, kernel, reward, None, budget, gamma, Support::Simplex).unwrap()
    }

    /// At `v = 0` every state's actions tie (`Q = r`): the plateau of the corridor's states
    /// is steered to the right, each state's rank its distance to the goal, and the goal (a
    /// plateau of its own, with nothing higher) keeps its action.
    #[test]
    fn plateaus_are_steered_to_their_exits() {
        let n = 50;
        let arrays = corridor(n);
        let model = corridor_model(&arrays, 0.0);
        let q = &arrays.3; // Q at v = 0
        let mut policy = crate::policy::first_maximisers(q, 2);
        assert!(policy.iter().all(|&a| a == 0), "the first maximiser: left");
        let dist = steer_plateaus(&model, q, &mut policy).expect("steered");
        for s in 0..n - 1 {
            assert_eq!((policy[s], dist[s]), (1, (n - 1 - s) as u32), "state {s}");
        }
        assert_eq!((policy[n - 1], dist[n - 1]), (0, 0));
        // Off plateaus nothing changes: values that tell the actions apart.
        let mut q2 = q.clone();
        for s in 0..n {
            q2[2 * s + 1] += 1e-9 * (s % 2) as f64 - 1e-9 * ((s + 1) % 2) as f64;
        }
        let mut greedy = crate::policy::first_maximisers(&q2, 2);
        let before = greedy.clone();
        let steered = steer_plateaus(&model, &q2, &mut greedy);
        assert_eq!(greedy, before);
        assert!(steered.is_none_or(|d| d[..n - 1].iter().all(|&x| x == 0)));
    }

    /// Policy iteration from `v = 0` on the corridor: the first maximiser (left) would win one
    /// state per iteration; steered, the first policy is the optimal one. The value against
    /// the corridor's recursion `V(d) = (-1 + 0.9 gamma V(d - 1)) / (1 - 0.1 gamma)`.
    #[test]
    fn policy_iteration_from_a_plateau_takes_few_iterations() {
        let (n, tol) = (300, 1e-9);
        let arrays = corridor(n);
        for budget in [0.0, 0.1] {
            let model = corridor_model(&arrays, budget);
            let opts = Options {
                tol,
                max_iter: None,
            };
            let (v, it, bound, converged) =
                policy_iteration(&model, Weights::reward(), opts, &Exec::default()).unwrap();
            assert!(converged && bound <= tol);
            assert!(it <= 4, "budget {budget}: {it} iterations");
            if budget == 0.0 {
                let g = model.gamma;
                let mut want = 0.0;
                for s in (0..n - 1).rev() {
                    want = (-1.0 + 0.9 * g * want) / (1.0 - 0.1 * g);
                    assert!(
                        (v[s] - want).abs() <= tol,
                        "state {s}: {} against {want}",
                        v[s]
                    );
                }
            }
        }
    }

    /// The kernel repeats after a rough GMRES solve: only a solve to the final accuracy may
    /// end the evaluation.
    #[test]
    fn a_kernel_repeated_after_a_rough_solve_is_solved_to_finish() {
        let (n, gamma, tol) = (3000, 0.99, 1e-9); // above the dense LU's size: GMRES
        let (ev, r) = evaluate_conveyor(n, n, tol, &guess(n, n));
        assert!(ev.converged && ev.residual <= tol, "bound {}", ev.residual);
        // Nature's answer, written out, and the value solves its system to `tol`.
        let residual = conveyor_residual(n, gamma, &r, &ev.v);
        assert!(residual <= (1.0 + gamma) * tol, "residual {residual}");
    }
}
