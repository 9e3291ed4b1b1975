//! The Bellman operators of s-rectangular models: each state's actions share one budget, so a
//! state is solved as a whole (see [`crate::srect`]): the responses of its rows, then the
//! optimal randomised policy or nature's allocation against a given one, then (for kernels)
//! each row's minimiser at its allocated budget from the set's own inner problem.
use super::assembly::{assemble, merge_duplicates};
use super::{Scratch, Sweep, SHORT_ROW};
use crate::csr::Csr;
use crate::exec::Exec;
use crate::kernels::ordered_bits;
use crate::model::{Ambiguity, RowView, Support};
use crate::policy::Policy;
use crate::srect::{allocate, optimal_policy, Knots, Norm};
use rayon::prelude::*;

/// Nature's answer in one state: each row's distribution (sorted by state) and q-value.
#[derive(Default)]
pub(super) struct Answer {
    rows: Vec<Vec<(u32, f64)>>,
    q: Vec<f64>,
}

/// Per-thread scratch of one state.
#[derive(Default)]
pub(super) struct StateScratch {
    knots: Vec<Knots>,
    /// The responses built so far in decreasing nominal value ([`Sweep::needed_dense_responses`]).
    ranked: Vec<Knots>,
    pub(super) pi: Vec<f64>,
    xi: Vec<f64>,
}

impl Sweep<'_, '_> {
    /// The responses `q_a(xi)` of the rows of state `s`, each built up to the state's budget.
    fn responses(&self, s: usize, scr: &mut Scratch) {
        let a_n = self.model.n_actions;
        scr.state.knots.resize_with(a_n, Knots::default);
        let mut knots = std::mem::take(&mut scr.state.knots);
        for (a, k) in knots.iter_mut().enumerate() {
            self.response(s, a, scr, k);
        }
        scr.state.knots = knots;
    }

    /// Dense rows in simplex support: the responses that can matter to the optimal level,
    /// the others left at their nominal value alone (one knot). An action whose nominal value
    /// is at or below a level that the actions above it reach with the state's whole budget
    /// between them is never given budget (more actions sharing `kappa` only raise the
    /// level), and its knots below the nominal value lie below the level, outside the
    /// segment [`optimal_policy`] reads; so the actions are taken by decreasing nominal
    /// value and their responses built until the next one is below the level of those
    /// built. Each nominal value is the `pbar . z + c` its response starts from (the same
    /// bits), so the value and the policy are the ones of all the responses.
    fn needed_dense_responses(&self, s: usize, scr: &mut Scratch) {
        let (a_n, kappa) = (self.model.n_actions, self.model.kappa(s));
        let nominal: Vec<f64> = (0..a_n)
            .map(|a| {
                let RowView::Dense(p) = self.model.row_view(s * a_n + a) else {
                    unreachable!("dense rows only");
                };
                super::dot(p, &self.gz) + self.state_reward(s, a)
            })
            .collect();
        let mut order: Vec<usize> = (0..a_n).collect();
        // Decreasing nominal value, ties by action (a stable sort).
        order.sort_by(|&a, &b| nominal[b].total_cmp(&nominal[a]));
        let st = &mut scr.state;
        st.knots.resize_with(a_n, Knots::default);
        st.ranked.resize_with(a_n, Knots::default);
        st.pi.resize(a_n, 0.0);
        let mut ranked = std::mem::take(&mut st.ranked);
        let mut pi = std::mem::take(&mut st.pi);
        let mut level = f64::NEG_INFINITY;
        let mut built = 0;
        for &a in &order {
            if below_level(nominal[a], level) {
                break;
            }
            self.response(s, a, scr, &mut ranked[built]);
            built += 1;
            level = optimal_policy(&ranked[..built], kappa, &mut pi[..built]);
        }
        let st = &mut scr.state;
        for (i, &a) in order.iter().enumerate() {
            if i < built {
                std::mem::swap(&mut st.knots[a], &mut ranked[i]);
            } else {
                st.knots[a].nominal_only(nominal[a]);
            }
        }
        (st.ranked, st.pi) = (ranked, pi);
    }

    /// Short sparse L1 rows in nominal support: as [`Sweep::needed_dense_responses`], with
    /// the level bounded below by the lowest value of each response built (an action alone
    /// with the whole budget; no level search per action, which would cost more than a
    /// short row's response), and each nominal value summed in the row's stored order (the
    /// built responses sum it in `v`'s order: the stubs' values may differ from theirs in the
    /// last bits, and lie below the level by more than that).
    fn needed_sparse_responses(&self, s: usize, scr: &mut Scratch) {
        let (a_n, g) = (self.model.n_actions, self.model.gamma);
        let nominal: Vec<f64> = (0..a_n)
            .map(|a| {
                let RowView::Sparse { cols, vals, .. } = self.model.row_view(s * a_n + a) else {
                    unreachable!("sparse rows only");
                };
                let pz: f64 = cols
                    .iter()
                    .zip(vals)
                    .map(|(&c, &p)| p * (0.0 + g * self.v[c as usize]))
                    .sum();
                pz + self.state_reward(s, a)
            })
            .collect();
        let mut order: Vec<usize> = (0..a_n).collect();
        order.sort_by(|&a, &b| nominal[b].total_cmp(&nominal[a]));
        let mut knots = std::mem::take(&mut scr.state.knots);
        knots.resize_with(a_n, Knots::default);
        let mut level = f64::NEG_INFINITY;
        for &a in &order {
            if below_level(nominal[a], level) {
                knots[a].nominal_only(nominal[a]);
            } else {
                self.response(s, a, scr, &mut knots[a]);
                level = level.max(knots[a].lowest());
            }
        }
        scr.state.knots = knots;
    }

    /// The reward of row `(s, a)` with the state's offset: the constant a response adds.
    fn state_reward(&self, s: usize, a: usize) -> f64 {
        let mut c = self.model.reward_sa(self.w, s * self.model.n_actions + a);
        if !self.offset.is_empty() {
            c += self.offset[s];
        }
        c
    }

    /// The response of row `(s, a)` up to the state's budget, into `knots`.
    fn response(&self, s: usize, a: usize, scr: &mut Scratch, knots: &mut Knots) {
        let a_n = self.model.n_actions;
        let kappa = self.model.kappa(s);
        let row = s * a_n + a;
        let c = self.state_reward(s, a);
        let cand = &mut scr.cand;
        let view = self.model.row_view(row);
        let in_place = !self.gz.is_empty() && self.model.support == Support::Simplex;
        let short_l1 = matches!(self.model.ambiguity, Ambiguity::L1)
            && self.model.support == Support::Nominal
            && !self.per_row_sort;
        match view {
            RowView::Sparse { cols, vals, .. } if short_l1 && cols.len() <= SHORT_ROW => {
                self.short_l1_response(cols, vals, kappa, knots);
            }
            RowView::Dense(p) if in_place => {
                let norm = match self.model.ambiguity {
                    Ambiguity::WeightedL1(w) => Norm::WeightedL1(self.model.dense_weights(w, row)),
                    Ambiguity::Linf => Norm::Linf,
                    _ => Norm::L1,
                };
                norm.response(p, &self.gz, &self.order, kappa, knots);
            }
            _ => {
                // L-infinity at budget `xi` takes at most `xi` from each of the `k` stored
                // entries and gives at most `xi` to each state, so at every `xi` of the
                // response it fills at most `k` states: off the pattern the cheapest `k` (a
                // reach of `1 / k`; `kappa`'s own `ceil(1 / kappa)` misses them at smaller
                // `xi`). L1 needs only the cheapest one.
                let reach = match (self.model.ambiguity, view) {
                    (Ambiguity::Linf, RowView::Sparse { cols, .. }) => 1.0 / cols.len() as f64,
                    (Ambiguity::Linf, _) => kappa,
                    _ => 1.0,
                };
                self.gather(view, row, reach, true, cand);
                if self.per_row_sort {
                    cand.sort_by_z();
                }
                let n = cand.states.len();
                if cand.iota.len() < n {
                    cand.iota = (0..n as u32).collect();
                }
                let norm = match self.model.ambiguity {
                    Ambiguity::WeightedL1(_) => Norm::WeightedL1(&cand.w),
                    Ambiguity::Linf => Norm::Linf,
                    _ => Norm::L1,
                };
                norm.response(&cand.pbar, &cand.z, &cand.iota[..n], kappa, knots);
            }
        }
        knots.shift(c);
    }

    /// Are the rows of state `s` dense, with responses built in place on the shared `z`?
    fn dense_in_place(&self, s: usize) -> bool {
        !self.gz.is_empty()
            && self.model.support == Support::Simplex
            && matches!(
                self.model.row_view(s * self.model.n_actions),
                RowView::Dense(_)
            )
    }

    /// The L1 response of a short sparse row in nominal support, from the stack: the entries
    /// in the shared order of `v` (by rank counts, as `sparse_order` takes them), the same
    /// `pbar` and `z` in the same order as the candidates [`Sweep::gather`] would collect,
    /// so the same knots bit for bit, without the candidates' vectors.
    fn short_l1_response(&self, cols: &[u32], vals: &[f64], kappa: f64, knots: &mut Knots) {
        const IOTA: [u32; SHORT_ROW] = {
            let mut iota = [0; SHORT_ROW];
            let mut k = 0;
            while k < SHORT_ROW {
                iota[k] = k as u32;
                k += 1;
            }
            iota
        };
        let (n, g) = (cols.len(), self.model.gamma);
        let (mut bits, mut zs) = ([0u64; SHORT_ROW], [0.0; SHORT_ROW]);
        for (k, &c) in cols.iter().enumerate() {
            let v = self.v[c as usize];
            (bits[k], zs[k]) = (ordered_bits(v), 0.0 + g * v);
        }
        let (mut pbar, mut z) = ([0.0; SHORT_ROW], [0.0; SHORT_ROW]);
        for k in 0..n {
            let b = bits[k];
            // Entries before k come first when not greater, those after it when smaller.
            let before = bits[..k].iter().map(|&x| (x <= b) as usize).sum::<usize>();
            let after = bits[k + 1..n]
                .iter()
                .map(|&x| (x < b) as usize)
                .sum::<usize>();
            (pbar[before + after], z[before + after]) = (vals[k], zs[k]);
        }
        Norm::L1.response(&pbar[..n], &z[..n], &IOTA[..n], kappa, knots);
    }

    /// `(T v)(s)` of state `s`; its optimal policy is left in `scr.state.pi`.
    pub(super) fn state_optimal(&self, s: usize, scr: &mut Scratch) -> f64 {
        if let Some(div) = self.smooth_divergence() {
            let (st, sm, cand) = (&mut scr.state, &mut scr.smooth, &mut scr.cand);
            return self.smooth_state_optimal(s, div, sm, cand, &mut st.pi);
        }
        let kappa = self.model.kappa(s);
        let lazy = kappa > 0.0 && (self.dense_in_place(s) || self.short_sparse_l1(s));
        if lazy && self.dense_in_place(s) {
            self.needed_dense_responses(s, scr);
        } else if lazy {
            self.needed_sparse_responses(s, scr);
        } else {
            self.responses(s, scr);
        }
        let st = &mut scr.state;
        st.pi.resize(self.model.n_actions, 0.0);
        let u = optimal_policy(&st.knots, kappa, &mut st.pi);
        if lazy && !u.is_finite() {
            // Rounding put the level at a stub's nominal value after all: every response.
            self.responses(s, scr);
            let st = &mut scr.state;
            return optimal_policy(&st.knots, kappa, &mut st.pi);
        }
        u
    }

    /// Are the rows of state `s` short sparse L1 rows in nominal support (the responses of
    /// [`Sweep::short_l1_response`])?
    fn short_sparse_l1(&self, s: usize) -> bool {
        let a_n = self.model.n_actions;
        matches!(self.model.ambiguity, Ambiguity::L1)
            && self.model.support == Support::Nominal
            && !self.per_row_sort
            && (s * a_n..(s + 1) * a_n).all(|row| {
                matches!(self.model.row_view(row), RowView::Sparse { cols, .. } if cols.len() <= SHORT_ROW)
            })
    }

    /// Nature's allocation against the policy's row `pi` in state `s` (into `scr.state.xi`);
    /// returns `(T_pi v)(s)`.
    pub(super) fn state_allocation(&self, s: usize, pi: &[f64], scr: &mut Scratch) -> f64 {
        if let Some(div) = self.smooth_divergence() {
            let (st, sm, cand) = (&mut scr.state, &mut scr.smooth, &mut scr.cand);
            return self.smooth_state_allocation(s, div, pi, sm, cand, &mut st.xi);
        }
        self.responses(s, scr);
        let st = &mut scr.state;
        st.xi.resize(self.model.n_actions, 0.0);
        // The L-infinity responses alone can carry rounding twins of an event (see [`allocate`]).
        let hull = matches!(self.model.ambiguity, Ambiguity::Linf);
        allocate(&st.knots, pi, self.model.kappa(s), hull, &mut st.xi)
    }

    /// Appends the rows of state `s` at the allocated budgets `scr.state.xi`, each scaled by
    /// `weight(a)` (rows of weight 0 skipped), to `out`; returns their q-values in `q` (0 for skipped rows).
    pub(super) fn allocated_rows(
        &self,
        s: usize,
        weight: impl Fn(usize) -> f64,
        scr: &mut Scratch,
        out: &mut Vec<(u32, f64)>,
        q: &mut Vec<f64>,
    ) {
        let a_n = self.model.n_actions;
        let xi = std::mem::take(&mut scr.state.xi);
        q.clear();
        for (a, &x) in xi.iter().enumerate().take(a_n) {
            let w = weight(a);
            if w == 0.0 {
                q.push(0.0);
            } else {
                q.push(self.push_row_kernel(s * a_n + a, x, w, scr, out));
            }
        }
        scr.state.xi = xi;
    }

    /// s-rectangular `T v`, with the optimal randomised policy `(S, A)`.
    pub fn s_optimality(&self, exec: &Exec<'_>) -> (Vec<f64>, Vec<f64>) {
        let (s_n, a_n) = (self.model.n_states, self.model.n_actions);
        // Each state writes its value and policy row in place (no vector per state).
        let (mut tv, mut pi) = (vec![0.0; s_n], vec![0.0; s_n * a_n]);
        exec.run(|| {
            tv.par_iter_mut()
                .zip(pi.par_chunks_mut(a_n))
                .enumerate()
                .for_each_init(Scratch::default, |scr, (s, (u, row))| {
                    *u = self.state_optimal(s, scr);
                    row.copy_from_slice(&scr.state.pi[..a_n]);
                })
        });
        (tv, pi)
    }

    /// Nature's answer to the policy row `pi` of state `s`: every row at its allocated budget
    /// (weight 1) and its q-value.
    pub(super) fn answered(&self, s: usize, pi: &[f64], scr: &mut Scratch) -> Answer {
        let a_n = self.model.n_actions;
        self.state_allocation(s, pi, scr);
        let xi = scr.state.xi.clone();
        let mut answer = Answer::default();
        for (a, &x) in xi.iter().enumerate().take(a_n) {
            let mut out = Vec::new();
            answer
                .q
                .push(self.push_row_kernel(s * a_n + a, x, 1.0, scr, &mut out));
            answer.rows.push(out);
        }
        answer
    }

    /// The optimal randomised policy of `v` `(S, A)` with nature's answer to it: the q-values
    /// of every row under that answer `(S, A)` and its kernel `(S*A) x S`.
    pub fn s_greedy(&self, exec: &Exec<'_>) -> (Vec<f64>, Vec<f64>, Csr) {
        let a_n = self.model.n_actions;
        let parts: Vec<(Vec<f64>, Answer)> = exec.run(|| {
            (0..self.model.n_states)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    self.state_optimal(s, scr);
                    let pi = scr.state.pi[..a_n].to_vec();
                    let answer = self.answered(s, &pi, scr);
                    (pi, answer)
                })
                .collect()
        });
        let (pi, answers): (Vec<Vec<f64>>, Vec<Answer>) = parts.into_iter().unzip();
        let (kernel, q) = self.collect(answers);
        (pi.concat(), q, kernel)
    }

    /// Nature's answer to `policy`, row by row: the `(S*A) x S` kernel (rows the policy does
    /// not play keep their nominal distribution) and every row's q-value under it.
    pub fn s_policy_rows(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> (Csr, Vec<f64>) {
        let a_n = self.model.n_actions;
        let answers: Vec<Answer> = exec.run(|| {
            (0..self.model.n_states)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    self.answered(s, &policy_row(policy, s, a_n), scr)
                })
                .collect()
        });
        self.collect(answers)
    }

    pub(super) fn collect(&self, answers: Vec<Answer>) -> (Csr, Vec<f64>) {
        let mut rows = Vec::with_capacity(self.model.n_rows());
        let mut q = Vec::with_capacity(self.model.n_rows());
        for answer in answers {
            rows.extend(answer.rows);
            q.extend(answer.q);
        }
        (Csr::from_rows(self.model.n_states, rows), q)
    }

    /// s-rectangular `T_pi v`.
    pub(super) fn s_evaluation(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> Vec<f64> {
        let a_n = self.model.n_actions;
        exec.run(|| {
            (0..self.model.n_states)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    let pi = policy_row(policy, s, a_n);
                    self.state_allocation(s, &pi, scr)
                })
                .collect()
        })
    }

    /// s-rectangular [`Sweep::policy_kernel`]: nature's `S x S` answer to `policy` and `T_pi v`.
    pub(super) fn s_policy_kernel(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> (Csr, Vec<f64>) {
        let a_n = self.model.n_actions;
        let fill = |s, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            let pi = policy_row(policy, s, a_n);
            self.state_allocation(s, &pi, scr);
            let (start, mut q) = (out.len(), Vec::new());
            self.allocated_rows(s, |a| pi[a], scr, out, &mut q);
            merge_duplicates(out, start);
            pi.iter().zip(&q).map(|(w, x)| w * x).sum()
        };
        assemble(self.model.n_states, self.model.n_states, exec, fill)
    }
}

/// Is a nominal value below `level` by more than rounding could move either (its action can
/// then get no budget, and its knots lie below the optimal level)? Values within the margin
/// have their responses built: they cost time, never exactness.
fn below_level(nominal: f64, level: f64) -> bool {
    nominal < level - 1e-9 * (1.0 + level.abs())
}

/// The policy's distribution over actions in state `s`.
pub(super) fn policy_row(policy: &Policy<'_>, s: usize, a_n: usize) -> Vec<f64> {
    let mut pi = vec![0.0; a_n];
    policy.for_actions(s, a_n, |a, w| pi[a] = w);
    pi
}
