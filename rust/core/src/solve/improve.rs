//! Gauss-Seidel policy improvement: the greedy step of policy iteration done state by state,
//! each state's new value read by the states after it.
//!
//! The plain greedy step improves every state against the last evaluation's values. Where an
//! improvement pays only once the state it leads to has improved too, policy iteration wins
//! one state of such a chain per iteration (on a navigation grid, one row of cells near the
//! goal per iteration). A sweep in decreasing order of value passes each improvement on at
//! once.
//!
//! The sweep starts from the lower end of the evaluation's bracket, `w0 = v - residual`, which
//! satisfies `w0 <= T_pi w0` (MacQueen: the lower end `T_pi u + gamma m / (1 - gamma)` of the
//! bracket does). Each state's value is then set to its best q-value against the current `w`,
//! never lowered: `w` only grows, and at the end `w <= T_pi' w` for the new policy `pi'`, so
//! `w` is a lower bound of `v_pi'` and every gain the sweep reports is real. A sweep from the
//! midpoint instead (`w0 = v`) found gains where the evaluation's error alone put them, and
//! policy iteration wandered for a thousand iterations.
//!
//! Supported: sparse rows, the L1 set (both supports), rewards on `(s, a)`, no shaping; other
//! models keep the plain greedy step.
use crate::error::Result;
use crate::exec::Exec;
use crate::model::{Ambiguity, Kernel, Model, RowView, Support, Weights};
use crate::oracle::{moved_mass, take_from_top};

/// Whether [`gauss_seidel_improvement`] handles `model` under the weights `w`.
pub(crate) fn supports(model: &Model<'_>, w: Weights) -> bool {
    matches!(model.kernel, Kernel::Sparse { .. })
        && matches!(model.ambiguity, Ambiguity::L1)
        && !model.is_s_rectangular()
        && !model.depends_on_next_state(w)
        && model.weighted_shaping(w).is_none()
}

/// What a pass did.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Improvement {
    /// The most changes on one path of reads: a state's chain is that of the successors its
    /// chosen action reads (the longest), plus one where its own action changed. Plain
    /// policy iteration needs up to this many iterations for what the pass did in one.
    pub longest_chain: u32,
}

/// Improves `policy` state by state in `order`, from `w` (a lower end of the current
/// policy's value: `w <= T_pi w`), in place. On return `w <= T_pi' w` for the improved
/// policy. Ties, and gains at rounding level, keep the current action. Runs on the caller's
/// thread, which polls `exec` for an interrupt every [`CHECK_EVERY`] states.
pub(crate) fn gauss_seidel_improvement(
    model: &Model<'_>,
    weights: Weights,
    order: &[u32],
    policy: &mut [u32],
    w: &mut [f64],
    exec: &Exec<'_>,
) -> Result<Improvement> {
    let a_n = model.n_actions;
    // Simplex support: nature's destination off a row's pattern is the lowest state. Its value
    // is frozen at the start: `w` only grows, so the frozen value stays below every state's
    // current one, and the q-values read against it are lower bounds (which is all the
    // argument needs).
    let lowest = match model.support {
        Support::Simplex => Some(lowest_state(w)),
        Support::Nominal => None,
    };
    let lowest = lowest.map(|s| (s, w[s as usize]));
    let mut keys = Vec::new();
    let mut chain = vec![0u32; w.len()];
    let mut longest_chain = 0;
    for (i, &s) in order.iter().enumerate() {
        if i % CHECK_EVERY == 0 {
            exec.check()?;
        }
        prefetch_state(model, order, i);
        let s = s as usize;
        let current = policy[s] as usize;
        let q = |a: usize, w: &[f64], keys: &mut Vec<(f64, u32)>| {
            row_value(model, weights, s * a_n + a, w, lowest, keys)
        };
        let current_q = q(current, w, &mut keys);
        let (mut best, mut best_q) = (current, current_q + ROUNDING * (1.0 + current_q.abs()));
        for a in (0..a_n).filter(|&a| a != current) {
            let x = q(a, w, &mut keys);
            if x > best_q {
                (best, best_q) = (a, x);
            }
        }
        let chosen_q = if best == current { current_q } else { best_q };
        let switched = best != current;
        policy[s] = best as u32;
        chain[s] = chain_through(model, s * a_n + best, &chain) + switched as u32;
        longest_chain = longest_chain.max(chain[s]);
        // Never lowered: rounding must not undo the monotonicity the bound rests on.
        w[s] = w[s].max(chosen_q);
    }
    Ok(Improvement { longest_chain })
}

/// The longest chain among the successors that `row` reads.
fn chain_through(model: &Model<'_>, row: usize, chain: &[u32]) -> u32 {
    let RowView::Sparse { cols, .. } = model.row_view(row) else {
        unreachable!("supports() admits sparse kernels only")
    };
    cols.iter().map(|&c| chain[c as usize]).max().unwrap_or(0)
}

/// States between two interrupt checks (a fraction of a large grid's sweep: Ctrl-C answers
/// within milliseconds, and the check costs nothing measurable).
const CHECK_EVERY: usize = 1 << 16;

/// Gains below this fraction of a q-value are rounding: they do not switch an action.
const ROUNDING: f64 = 1e-12;

/// Positions ahead in the order at which a state's rows are asked for (its row offsets
/// twice as far ahead): the states come in order of value, so each is a jump in memory.
const AHEAD: usize = 8;

/// Asks the cache for the rows of the state `AHEAD` positions on, and for the row offsets of
/// the one `2 * AHEAD` on.
#[inline]
fn prefetch_state(model: &Model<'_>, order: &[u32], i: usize) {
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (model, order, i);
    #[cfg(target_arch = "x86_64")]
    if let Kernel::Sparse {
        indptr,
        indices,
        data,
    } = model.kernel
    {
        use crate::kernels::prefetch_read;
        let a_n = model.n_actions;
        if let Some(&t) = order.get(i + 2 * AHEAD) {
            prefetch_read(indptr.as_ptr().wrapping_add(t as usize * a_n));
        }
        if let Some(&t) = order.get(i + AHEAD) {
            let t = t as usize;
            let (lo, hi) = (indptr[t * a_n] as usize, indptr[(t + 1) * a_n] as usize);
            // One hint per cache line of 64 bytes: 16 indices, 8 values.
            for k in (lo..hi).step_by(8) {
                prefetch_read(data.as_ptr().wrapping_add(k));
                if (k - lo) % 16 == 0 {
                    prefetch_read(indices.as_ptr().wrapping_add(k));
                }
            }
        }
    }
}

/// The first state of smallest value.
fn lowest_state(w: &[f64]) -> u32 {
    (0..w.len()).fold(0, |b, i| if w[i] < w[b] { i } else { b }) as u32
}

/// The robust q-value of `row` against `w`: `r'_sa + gamma min_p p . w` over the row's L1 ball
/// (the oracle's greedy: `eps = min(psi / 2, 1 - pbar_dest)` onto the lowest state, taken from
/// the highest). `lowest`: the simplex support's off-pattern destination and its frozen value.
fn row_value(
    model: &Model<'_>,
    weights: Weights,
    row: usize,
    w: &[f64],
    lowest: Option<(u32, f64)>,
    keys: &mut Vec<(f64, u32)>,
) -> f64 {
    let RowView::Sparse { cols, vals, .. } = model.row_view(row) else {
        unreachable!("supports() admits sparse kernels only")
    };
    // The value nature sees at position k; the frozen lowest state keeps its frozen value.
    let at = |k: usize| match lowest {
        Some((s, x)) if s == cols[k] => x,
        _ => w[cols[k] as usize],
    };
    let psi = model.psi(row);
    let n = cols.len();
    let value = if psi == 0.0 {
        (0..n).map(|k| vals[k] * at(k)).sum()
    } else if n <= SHORT {
        // Each value is read once: the rows' states lie anywhere in memory.
        let mut x = [0.0; SHORT];
        (0..n).for_each(|k| x[k] = at(k));
        let nominal: f64 = (0..n).map(|k| vals[k] * x[k]).sum();
        let at = |k: usize| x[k];
        let first = (0..n).fold(0, |b, k| if x[k] < x[b] { k } else { b });
        // The greedy walk usually stops after one or two states: scans, not a sort. The last
        // of equal values comes first, as in the sweep's `(value, state)` order.
        let mut taken = [false; SHORT];
        let top_down = std::iter::from_fn(move || {
            let top = (0..n)
                .filter(|&k| !taken[k])
                .fold(None, |b: Option<usize>, k| match b {
                    Some(b) if x[b] > x[k] => Some(b),
                    _ => Some(k),
                })?;
            taken[top] = true;
            Some(top)
        });
        l1_row_value(cols, vals, &at, lowest, psi, nominal, first, top_down)
    } else {
        let nominal: f64 = (0..n).map(|k| vals[k] * at(k)).sum();
        keys.clear();
        keys.extend((0..n).map(|k| (at(k), k as u32)));
        keys.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let top_down = keys.iter().rev().map(|&(_, k)| k as usize);
        l1_row_value(
            cols,
            vals,
            &at,
            lowest,
            psi,
            nominal,
            keys[0].1 as usize,
            top_down,
        )
    };
    model.reward_sa(weights, row) + model.gamma * value
}

/// Rows up to this long are ordered by scans on the stack, longer ones sorted: the walk
/// seldom takes more than two states, so a full sort of a short row is wasted work.
const SHORT: usize = 32;

/// The L1 worst-case value of a row worth `nominal` under `pbar`, by the oracle's greedy
/// move: `eps = min(psi / 2, 1 - pbar_dest)` onto the destination (the row's lowest position
/// `first`, or the frozen lowest state off the pattern), taken from the positions of
/// `top_down` (decreasing value).
#[allow(clippy::too_many_arguments)]
fn l1_row_value(
    cols: &[u32],
    vals: &[f64],
    at: &impl Fn(usize) -> f64,
    lowest: Option<(u32, f64)>,
    psi: f64,
    nominal: f64,
    first: usize,
    top_down: impl Iterator<Item = usize>,
) -> f64 {
    let (dest, dest_mass, dest_value) = match lowest {
        Some((s, x)) if cols.binary_search(&s).is_err() => (usize::MAX, 0.0, x),
        _ => (first, vals[first], at(first)),
    };
    let eps = moved_mass(psi, dest_mass);
    let mut value = nominal + eps * dest_value;
    take_from_top(eps, dest, top_down.map(|k| (k, vals[k])), |k, amount| {
        value -= amount * at(k)
    });
    value
}

/// `T_pi w` at state `s` under a deterministic policy, by [`row_value`] (for tests).
#[cfg(test)]
fn policy_value(model: &Model<'_>, w: &[f64], policy: &[u32], s: usize) -> f64 {
    let lowest = match model.support {
        Support::Simplex => Some(lowest_state(w)).map(|l| (l, w[l as usize])),
        Support::Nominal => None,
    };
    let row = s * model.n_actions + policy[s] as usize;
    row_value(model, Weights::reward(), row, w, lowest, &mut Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bellman::Sweep;
    use crate::model::{Budget, Reward};
    use crate::policy::Policy;
    use crate::solve::evaluate_policy;

    /// A random sparse model: `S` states, `A` actions, `k` successors per row (some rows with
    /// a zero entry), rewards in [-1, 1].
    fn random_model(
        seed: u64,
        s_n: usize,
        a_n: usize,
        k: usize,
    ) -> (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>) {
        let mut u = crate::testing::uniform(seed + 1);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for _ in 0..s_n * a_n {
            let mut cols: Vec<u32> = (0..k).map(|_| (u() * s_n as f64) as u32).collect();
            cols.sort_unstable();
            cols.dedup();
            let mut p: Vec<f64> = cols.iter().map(|_| u()).collect();
            if p.len() > 1 && u() < 0.2 {
                p[0] = 0.0;
            }
            let total: f64 = p.iter().sum();
            p.iter_mut().for_each(|x| *x /= total);
            indices.extend(&cols);
            data.extend(&p);
            indptr.push(indices.len() as u64);
        }
        let r = (0..s_n * a_n).map(|_| 2.0 * u() - 1.0).collect();
        (indptr, indices, data, r)
    }

    fn model<'a>(
        parts: &'a (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>),
        s_n: usize,
        a_n: usize,
        psi: f64,
        support: Support,
    ) -> Model<'a> {
        let (indptr, indices, data, r) = parts;
        let kernel = Kernel::Sparse {
            indptr,
            indices,
            data,
        };
        Model::new(
            s_n,
            a_n,
            kernel,
            Reward::StateAction(r),
            None,
            Budget::Uniform(psi),
            0.95,
            support,
        )
        .unwrap()
    }

    #[test]
    fn row_values_are_the_sweeps_q_values() {
        // At a fixed w (no state frozen below its value), the sweep's robust q-values, which
        // the oracle's LP cross-checks cover, are what the state-by-state rows compute.
        let exec = Exec::default();
        for seed in 0..20 {
            // Rows of about 4, 14 and 45 successors: the scans and the sort both.
            let (s_n, k) = [(30, 4), (30, 14), (80, 60)][seed as usize % 3];
            let parts = random_model(seed, s_n, 3, k);
            for (psi, support) in [
                (0.0, Support::Nominal),
                (0.3, Support::Nominal),
                (0.3, Support::Simplex),
                (2.0, Support::Simplex),
            ] {
                let m = model(&parts, s_n, 3, psi, support);
                let mut u = crate::testing::uniform(seed + 100);
                let w: Vec<f64> = (0..s_n).map(|_| u() * 10.0).collect();
                let q = Sweep::new(m, Weights::reward(), &w, &exec)
                    .unwrap()
                    .q_values(&exec);
                for s in 0..s_n {
                    for a in 0..3u32 {
                        let policy = vec![a; s_n];
                        let x = policy_value(&m, &w, &policy, s);
                        let y = q[s * 3 + a as usize];
                        assert!(
                            (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                            "seed {seed} psi {psi} {support:?}: {x} vs {y}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_chain_passes_in_upwind_order_and_is_measured() {
        // A corridor: states 0..n-1, the last one the goal (reward 0, absorbing); elsewhere
        // action 0 stays and action 1 steps right, both at reward -1. From "always stay",
        // only the goal's neighbour improves against the old values: each further state's
        // step pays once its right neighbour steps. In upwind order (right to left) the pass
        // makes the whole chain; left to right, one link.
        let n = 12;
        let (mut indptr, mut indices, mut r) = (vec![0u64], Vec::new(), Vec::new());
        for s in 0..n as u32 {
            let goal = s == n as u32 - 1;
            for next in [s, (s + 1).min(n as u32 - 1)] {
                indices.push(next);
                indptr.push(indices.len() as u64);
                r.push(if goal { 0.0 } else { -1.0 });
            }
        }
        let data = vec![1.0; indices.len()];
        let parts = (indptr, indices, data, r);
        let exec = Exec::default();
        for (psi, support) in [(0.0, Support::Nominal), (0.5, Support::Nominal)] {
            let m = model(&parts, n, 2, psi, support);
            let stay = -1.0 / (1.0 - m.gamma);
            let start: Vec<f64> = (0..n)
                .map(|s| if s == n - 1 { 0.0 } else { stay })
                .collect();
            let upwind: Vec<u32> = (0..n as u32).rev().collect();
            let downwind: Vec<u32> = (0..n as u32).collect();
            for (order, changed, chain) in [(&upwind, n - 1, n as u32 - 1), (&downwind, 1, 1)] {
                let (mut policy, mut w) = (vec![0u32; n], start.clone());
                let pass = gauss_seidel_improvement(
                    &m,
                    Weights::reward(),
                    order,
                    &mut policy,
                    &mut w,
                    &exec,
                )
                .unwrap();
                assert_eq!(pass.longest_chain, chain, "psi {psi}");
                let steps = policy.iter().filter(|&&a| a == 1).count();
                assert_eq!(steps, changed, "psi {psi}");
            }
        }
    }

    #[test]
    fn the_improved_values_are_lower_bounds_of_the_improved_policy() {
        // The claim the module rests on: from the lower end of a bracket (MacQueen's, of a
        // random guess u for the policy pi), the sweep's values lie below the improved
        // policy's value (an independent robust evaluation, to 1e-11), and none went down.
        let exec = Exec::default();
        let mut gains = 0;
        for seed in 0..30 {
            let parts = random_model(seed, 40, 3, 3);
            let cases = [
                (0.0, Support::Nominal),
                (0.2, Support::Nominal),
                (0.2, Support::Simplex),
                (2.0, Support::Nominal),
            ];
            for (psi, support) in cases {
                let m = model(&parts, 40, 3, psi, support);
                let pi: Vec<u32> = (0..40).map(|s| (s % 3) as u32).collect();
                let mut u = crate::testing::uniform(seed + 7);
                let guess: Vec<f64> = (0..40).map(|_| 20.0 * u() - 10.0).collect();
                let policy = Policy::Deterministic(&pi);
                let sweep = Sweep::new(m, Weights::reward(), &guess, &exec).unwrap();
                let t_guess = sweep.evaluation(&policy, &exec);
                let low = t_guess
                    .iter()
                    .zip(&guess)
                    .map(|(t, g)| t - g)
                    .fold(f64::INFINITY, f64::min);
                let k = m.gamma / (1.0 - m.gamma);
                let mut w: Vec<f64> = t_guess.iter().map(|t| t + k * low).collect();
                let w0 = w.clone();
                let mut order: Vec<u32> = (0..40).collect();
                order.sort_by(|&a, &b| w[b as usize].total_cmp(&w[a as usize]));
                let mut improved = pi.clone();
                gauss_seidel_improvement(
                    &m,
                    Weights::reward(),
                    &order,
                    &mut improved,
                    &mut w,
                    &exec,
                )
                .unwrap();
                let improved_policy = Policy::Deterministic(&improved);
                let zeros = vec![0.0; 40];
                let exact = evaluate_policy(
                    &m,
                    Weights::reward(),
                    &improved_policy,
                    &zeros,
                    1e-11,
                    10_000,
                    &exec,
                )
                .unwrap();
                for s in 0..40 {
                    assert!(w[s] >= w0[s], "seed {seed}: state {s} lowered");
                    assert!(
                        w[s] <= exact.v[s] + 2e-11,
                        "seed {seed} psi {psi} {support:?} state {s}: {} > {}",
                        w[s],
                        exact.v[s]
                    );
                    gains += (w[s] > w0[s] + 1e-6) as usize;
                }
            }
        }
        assert!(gains > 1000, "the sweep gained in {gains} states only");
    }
}
