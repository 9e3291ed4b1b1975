//! The public operators of a sweep: the optimality update and greedy actions, q-values,
//! policy evaluation updates, nature's and the policy's kernels.
use super::assembly::assemble;
use super::assembly::cut;
use super::assembly::merge_run;
use super::assembly::ASSEMBLY_BLOCK;
use super::Scratch;
use super::SharedOrder;
use super::Sweep;
use super::DENSE_STATES_PER_TASK;
use super::PREFETCH_AHEAD;
use crate::ambiguity::interval_values;
use crate::ambiguity::kl_values;
use crate::ambiguity::weighted_l1_values;
use crate::ambiguity::Lanes;
use crate::ambiguity::DUAL_LANES;
use crate::ambiguity::WIDE_LANES;
use crate::csr::Csr;
use crate::exec::Exec;
use crate::model::Ambiguity;
use crate::model::Kernel;
use crate::model::RowView;
use crate::policy::Policy;
use rayon::prelude::*;

impl<'m, 'v> Sweep<'m, 'v> {
    /// `(T v)(s) = max_a q(s, a)` and the greedy action (the first maximiser).
    /// s-rectangular models: the optimal value and the most likely action of the optimal
    /// randomised policy ([`Sweep::s_optimality`] gives the policy).
    pub fn optimality(&self, exec: &Exec<'_>) -> (Vec<f64>, Vec<u32>) {
        let a_n = self.model.n_actions;
        if self.model.is_s_rectangular() {
            let (tv, pi) = self.s_optimality(exec);
            return (tv, crate::policy::first_maximisers(&pi, a_n));
        }
        let (mut tv, mut policy) = (
            vec![0.0; self.model.n_states],
            vec![0u32; self.model.n_states],
        );
        let chunk = self.states_per_task();
        exec.run(|| {
            tv.par_chunks_mut(chunk)
                .zip(policy.par_chunks_mut(chunk))
                .enumerate()
                .for_each_init(Scratch::default, |scr, (i, (tv, policy))| {
                    self.best_actions(i * chunk, tv, Some(policy), scr)
                })
        });
        (tv, policy)
    }

    /// States per parallel task of the optimality sweeps: on sparse rows, enough for the rows
    /// that [`Sweep::dual_rows`] takes side by side (eight weighted-L1 rows, four of the other
    /// sets), so that the lanes fill from consecutive states.
    pub(super) fn states_per_task(&self) -> usize {
        if matches!(self.model.kernel, Kernel::Dense(_)) {
            // A few states whatever the number of actions: dense rows are long.
            return DENSE_STATES_PER_TASK;
        }
        let lanes = match self.model.ambiguity {
            Ambiguity::Kl | Ambiguity::Linf => DUAL_LANES,
            _ => WIDE_LANES,
        };
        (lanes / self.model.n_actions).max(1)
    }

    /// The best robust q-value of each state from `s0` into `values` and, when given, its first
    /// maximiser into `policy` (whatever the sign of a zero). The states' rows are taken in
    /// order, several at a time side by side where [`Sweep::dual_rows`] takes them.
    pub(super) fn best_actions(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
    ) {
        let a_n = self.model.n_actions;
        if !self.side_by_side {
            // Where the block's first state's rows share their pattern, the others' most
            // likely do too (a model's actions reach the same neighbours or do not).
            if self.shares_short_rows() && self.shared_short_order(s0, &mut SharedOrder::default())
            {
                return self.best_actions_in_shared_order(s0, values, policy, scr);
            }
            // One row at a time (the side-by-side loop below would slow the nominal sweep).
            for (i, value) in values.iter_mut().enumerate() {
                let mut best = (f64::NEG_INFINITY, 0u32);
                for a in 0..a_n {
                    let q = self.row((s0 + i) * a_n + a, scr, false);
                    if q > best.0 {
                        best = (q, a as u32);
                    }
                }
                *value = best.0;
                if let Some(policy) = policy.as_deref_mut() {
                    policy[i] = best.1;
                }
            }
            return;
        }
        let kl = matches!(self.model.ambiguity, Ambiguity::Kl);
        let linf = matches!(self.model.ambiguity, Ambiguity::Linf);
        if !kl && !linf {
            // Weighted L1: two states' rows at once (see `WIDE_LANES`).
            self.in_groups::<WIDE_LANES>(s0, values, policy, scr, |first, k, scr| {
                self.dual_rows(first, k, &mut scr.wide, weighted_l1_values)
            });
        } else {
            let solve = |psi, pbar: &[Lanes], z: &[Lanes], w: &[Lanes]| {
                if kl {
                    kl_values(psi, pbar, z, None).map(Some)
                } else {
                    interval_values(psi, pbar, z, w).map(Some)
                }
            };
            self.in_groups::<DUAL_LANES>(s0, values, policy, scr, |first, k, scr| {
                self.dual_rows(first, k, &mut scr.lanes, solve)
            });
        }
    }

    /// [`Sweep::best_actions`] on `L` rows at a time, whose q-values `group(first, k, scr)`
    /// gives side by side where it can (`None`, or `None` in a lane, leaves the row to
    /// [`Sweep::row`]).
    pub(super) fn in_groups<const L: usize>(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
        mut group: impl FnMut(usize, usize, &mut Scratch) -> Option<[Option<f64>; L]>,
    ) {
        let a_n = self.model.n_actions;
        let rows = s0 * a_n..(s0 + values.len()) * a_n;
        let mut best = (f64::NEG_INFINITY, 0u32);
        // The state and action of the current row, counted (a division per row showed in the
        // nominal sweep's time).
        let (mut s, mut a) = (0, 0);
        for first in rows.clone().step_by(L) {
            let k = L.min(rows.end - first);
            let side_by_side = group(first, k, scr);
            for (i, row) in (first..first + k).enumerate() {
                let q = match side_by_side.and_then(|q| q[i]) {
                    Some(q) => q,
                    None => self.row(row, scr, false),
                };
                if a == 0 || q > best.0 {
                    best = (q, a as u32);
                }
                a += 1;
                if a == a_n {
                    values[s] = best.0;
                    if let Some(policy) = policy.as_deref_mut() {
                        policy[s] = best.1;
                    }
                    (s, a) = (s + 1, 0);
                }
            }
        }
    }

    /// The values of [`Sweep::optimality`] written into `out` (one per state), without the
    /// greedy policy: value iteration's sweep, which reuses its vectors.
    pub fn optimal_values_into(&self, out: &mut [f64], exec: &Exec<'_>) {
        assert_eq!(out.len(), self.model.n_states, "one value per state");
        if self.model.is_s_rectangular() {
            out.copy_from_slice(&self.s_optimality(exec).0);
            return;
        }
        let chunk = self.states_per_task();
        exec.run(|| {
            out.par_chunks_mut(chunk)
                .enumerate()
                .for_each_init(Scratch::default, |scr, (i, out)| {
                    self.best_actions(i * chunk, out, None, scr)
                })
        });
    }

    /// All robust q-values, `(S, A)` row-major. s-rectangular models: the q-values under
    /// nature's answer to the optimal randomised policy ([`Sweep::s_greedy`]).
    pub fn q_values(&self, exec: &Exec<'_>) -> Vec<f64> {
        if self.model.is_s_rectangular() {
            return self.s_greedy(exec).1;
        }
        let a_n = self.model.n_actions;
        let states = self.states_per_task();
        let mut q = vec![0.0; self.model.n_rows()];
        exec.run(|| {
            q.par_chunks_mut(states * a_n).enumerate().for_each_init(
                || (Scratch::default(), SharedOrder::default()),
                |(scr, order), (i, q)| self.states_q_values(i * states, q, scr, order),
            )
        });
        q
    }

    /// The q-values of the states from `s0` into `q` (`A` a state), each state's rows read and
    /// ordered once where they share their stored states, as in the optimality sweep.
    pub(super) fn states_q_values(
        &self,
        s0: usize,
        q: &mut [f64],
        scr: &mut Scratch,
        order: &mut SharedOrder,
    ) {
        let a_n = self.model.n_actions;
        let shared = self.shares_short_rows();
        for (i, q) in q.chunks_exact_mut(a_n).enumerate() {
            let s = s0 + i;
            let in_order = shared && self.shared_short_order(s, order);
            if in_order {
                self.prefetch_row(s * a_n + PREFETCH_AHEAD);
            }
            for (a, q) in q.iter_mut().enumerate() {
                let row = s * a_n + a;
                *q = if in_order {
                    self.row_in_shared_order(row, order)
                } else {
                    self.row(row, scr, false)
                };
            }
        }
    }

    /// `(T_pi v)(s) = sum_a pi(a|s) q(s, a)`: the robust policy-evaluation operator.
    pub fn evaluation(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> Vec<f64> {
        if self.model.is_s_rectangular() {
            return self.s_evaluation(policy, exec);
        }
        let a_n = self.model.n_actions;
        exec.run(|| {
            (0..self.model.n_states)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    let shared = self.shares_rows_of(policy, s, scr);
                    let mut total = 0.0;
                    policy.for_actions(s, a_n, |a, w| {
                        let row = s * a_n + a;
                        total += w * if shared {
                            self.row_in_shared_order(row, &scr.shared)
                        } else {
                            self.row(row, scr, false)
                        }
                    });
                    total
                })
                .collect()
        })
    }

    /// The worst-case kernel of every row `(s, a)`: an `(S*A) x S` CSR (sorted indices).
    /// s-rectangular models: nature's answer to the optimal randomised policy.
    pub fn worst_case_kernel(&self, exec: &Exec<'_>) -> Csr {
        if self.model.is_s_rectangular() {
            return self.s_greedy(exec).2;
        }
        let rows = self.model.n_rows();
        let fill = |row, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            self.push_row_kernel(row, self.model.psi(row), 1.0, scr, out)
        };
        assemble(rows, self.model.n_states, exec, fill).0
    }

    /// The worst-case kernel of `policy` (`S x S`, rows mixed over the policy's actions) and
    /// `T_pi v`.
    pub fn policy_kernel(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> (Csr, Vec<f64>) {
        if self.model.is_s_rectangular() {
            return self.s_policy_kernel(policy, exec);
        }
        if let Policy::Deterministic(actions) = *policy {
            if let Some(kernel) = self.nominal_policy_kernel(actions, exec) {
                return kernel;
            }
        }
        let a_n = self.model.n_actions;
        let fill = |s, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            if self.shares_rows_of(policy, s, scr) {
                return self.push_shared_kernel(s, policy, scr, out);
            }
            let start = out.len();
            let mut total = 0.0;
            policy.for_actions(s, a_n, |a, w| {
                let row = s * a_n + a;
                let psi = self.model.psi(row);
                let run = out.len();
                total += w * self.push_row_kernel(row, psi, w, scr, out);
                merge_run(out, start, run, &mut scr.merged);
            });
            total
        };
        assemble(self.model.n_states, self.model.n_states, exec, fill)
    }
}

impl Sweep<'_, '_> {
    /// A nominal sweep's kernel of a deterministic policy: P's sparse rows of the policy's
    /// actions, copied straight into their places, and their values (`None` where the sweep
    /// is robust or has per-transition rewards, or the rows are dense). The same entries and
    /// values, bit for bit, as `assemble` builds them, without its buffers (policy
    /// iteration builds one such kernel an iteration).
    pub(super) fn nominal_policy_kernel(
        &self,
        actions: &[u32],
        exec: &Exec<'_>,
    ) -> Option<(Csr, Vec<f64>)> {
        if self.robust || self.trans {
            return None;
        }
        let (n, a_n) = (self.model.n_states, self.model.n_actions);
        let row_of = |s: usize| s * a_n + actions[s] as usize;
        let cols_of = |row: usize| match self.model.row_view(row) {
            RowView::Sparse { cols, vals, .. } => Some((cols, vals)),
            RowView::Dense(_) => None,
        };
        let mut indptr = Vec::with_capacity(n + 1);
        indptr.push(0u64);
        for s in 0..n {
            let (cols, _) = cols_of(row_of(s))?;
            indptr.push(indptr[s] + cols.len() as u64);
        }
        let nnz = indptr[n] as usize;
        let (mut indices, mut data, mut values) = (vec![0u32; nnz], vec![0.0; nnz], vec![0.0; n]);
        // Disjoint parts of the outputs, a block of states each.
        let firsts: Vec<usize> = (0..n).step_by(ASSEMBLY_BLOCK).collect();
        let entries = |f: usize| (indptr[(f + ASSEMBLY_BLOCK).min(n)] - indptr[f]) as usize;
        let parts = firsts
            .iter()
            .copied()
            .zip(cut(&mut indices, firsts.iter().map(|&f| entries(f))))
            .zip(cut(&mut data, firsts.iter().map(|&f| entries(f))))
            .zip(values.chunks_mut(ASSEMBLY_BLOCK))
            .map(|(((first, i), d), v)| (first, i, d, v))
            .collect::<Vec<_>>();
        exec.run(|| {
            parts
                .into_par_iter()
                .for_each_init(Scratch::default, |scr, (first, i, d, v)| {
                    let mut at = 0;
                    for (o, value) in v.iter_mut().enumerate() {
                        let row = row_of(first + o);
                        let (cols, vals) = cols_of(row).expect("sparse rows, checked above");
                        i[at..at + cols.len()].copy_from_slice(cols);
                        d[at..at + cols.len()].copy_from_slice(vals);
                        at += cols.len();
                        // As the general assembly sums a state's actions (one here).
                        let mut total = 0.0;
                        total += self.row_at(row, self.model.psi(row), scr, true);
                        *value = total;
                    }
                })
        });
        let csr = Csr {
            n_rows: n,
            n_cols: n,
            indptr,
            indices,
            data,
        };
        Some((csr, values))
    }
}
