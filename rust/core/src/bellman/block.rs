//! The operators of a sweep on a block of states `[lo, hi)` (every action's row), given the
//! whole `v`: the shards' part of a sweep (see [`crate::block`]). Each state is computed by
//! the same calls as in the whole-model operator, and parallel tasks start where the
//! whole-model sweep's tasks start (multiples of its states per task), so the blocks of a
//! model put together give the whole sweep's bits.
use super::assembly::{assemble, merge_duplicates, merge_run};
use super::srows::policy_row;
use super::{Scratch, SharedOrder, Sweep};
use crate::block::Block;
use crate::csr::Csr;
use crate::exec::Exec;
use crate::policy::Policy;
use rayon::prelude::*;

/// The block's parallel tasks: `(first state, number of states)`, cut where the whole-model
/// sweep cuts its tasks of `chunk` states.
fn tasks(block: Block, chunk: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut s = block.lo;
    while s < block.hi {
        let end = ((s / chunk + 1) * chunk).min(block.hi);
        out.push((s, end - s));
        s = end;
    }
    out
}

/// Splits `x` into the tasks' parts of `per_state` entries a state.
fn parts<'x, T>(x: &'x mut [T], tasks: &[(usize, usize)], per_state: usize) -> Vec<&'x mut [T]> {
    let mut rest = x;
    tasks
        .iter()
        .map(|&(_, n)| {
            let (part, tail) = std::mem::take(&mut rest).split_at_mut(n * per_state);
            rest = tail;
            part
        })
        .collect()
}

impl Sweep<'_, '_> {
    /// [`Sweep::optimality`] on the block: `(T v)(s)` and the greedy action of its states and,
    /// s-rectangular models, their optimal randomised policy `(hi - lo, A)` (the greedy
    /// action then its most likely action).
    pub fn block_optimality(
        &self,
        block: Block,
        exec: &Exec<'_>,
    ) -> (Vec<f64>, Vec<u32>, Option<Vec<f64>>) {
        let a_n = self.model.n_actions;
        let n = block.len();
        if self.model.is_s_rectangular() {
            let (mut tv, mut pi) = (vec![0.0; n], vec![0.0; n * a_n]);
            exec.run(|| {
                tv.par_iter_mut()
                    .zip(pi.par_chunks_mut(a_n))
                    .enumerate()
                    .for_each_init(Scratch::default, |scr, (i, (u, row))| {
                        *u = self.state_optimal(block.lo + i, scr);
                        row.copy_from_slice(&scr.state.pi[..a_n]);
                    })
            });
            let policy = crate::policy::first_maximisers(&pi, a_n);
            return (tv, policy, Some(pi));
        }
        let (mut tv, mut policy) = (vec![0.0; n], vec![0u32; n]);
        let tasks = tasks(block, self.states_per_task());
        let work: Vec<_> = tasks
            .iter()
            .zip(parts(&mut tv, &tasks, 1))
            .zip(parts(&mut policy, &tasks, 1))
            .map(|((&(s0, _), tv), policy)| (s0, tv, policy))
            .collect();
        exec.run(|| {
            work.into_par_iter()
                .for_each_init(Scratch::default, |scr, (s0, tv, policy)| {
                    self.best_actions(s0, tv, Some(policy), scr)
                })
        });
        (tv, policy, None)
    }

    /// [`Sweep::q_values`] on the block, `(hi - lo, A)` row-major. s-rectangular models: the
    /// q-values under nature's answer to the optimal randomised policy, with that policy.
    pub fn block_q_values(&self, block: Block, exec: &Exec<'_>) -> (Vec<f64>, Option<Vec<f64>>) {
        if self.model.is_s_rectangular() {
            let (pi, q, _) = self.block_s_greedy(block, exec);
            return (q, Some(pi));
        }
        let a_n = self.model.n_actions;
        let mut q = vec![0.0; block.len() * a_n];
        let tasks = tasks(block, self.states_per_task());
        let work: Vec<_> = tasks
            .iter()
            .zip(parts(&mut q, &tasks, a_n))
            .map(|(&(s0, _), q)| (s0, q))
            .collect();
        exec.run(|| {
            work.into_par_iter().for_each_init(
                || (Scratch::default(), SharedOrder::default()),
                |(scr, order), (s0, q)| self.states_q_values(s0, q, scr, order),
            )
        });
        (q, None)
    }

    /// [`Sweep::evaluation`] on the block: `(T_pi v)(s)` for its states (`policy` over all `S`).
    pub fn block_evaluation(&self, policy: &Policy<'_>, block: Block, exec: &Exec<'_>) -> Vec<f64> {
        let a_n = self.model.n_actions;
        let s_rect = self.model.is_s_rectangular();
        exec.run(|| {
            (block.lo..block.hi)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    if s_rect {
                        return self.state_allocation(s, &policy_row(policy, s, a_n), scr);
                    }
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

    /// [`Sweep::worst_case_kernel`] on the block: its rows `(hi - lo) * A` of nature's kernel,
    /// columns over all `S`. s-rectangular models: nature's answer to the optimal randomised
    /// policy, or to `policy` when given.
    pub fn block_worst_case_kernel(
        &self,
        block: Block,
        policy: Option<&Policy<'_>>,
        exec: &Exec<'_>,
    ) -> Csr {
        let (a_n, n) = (self.model.n_actions, self.model.n_states);
        if self.model.is_s_rectangular() {
            return match policy {
                Some(policy) => self.block_s_policy_rows(policy, block, exec).0,
                None => self.block_s_greedy(block, exec).2,
            };
        }
        let first = block.lo * a_n;
        let fill = |i: usize, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            let row = first + i;
            self.push_row_kernel(row, self.model.psi(row), 1.0, scr, out)
        };
        assemble(block.len() * a_n, n, exec, fill).0
    }

    /// [`Sweep::policy_kernel`] on the block: the block's rows `hi - lo` of the policy's
    /// worst-case kernel (columns over all `S`) and `T_pi v` there.
    pub fn block_policy_kernel(
        &self,
        policy: &Policy<'_>,
        block: Block,
        exec: &Exec<'_>,
    ) -> (Csr, Vec<f64>) {
        let (a_n, n) = (self.model.n_actions, self.model.n_states);
        let s_rect = self.model.is_s_rectangular();
        let fill = |i: usize, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            let s = block.lo + i;
            if s_rect {
                let pi = policy_row(policy, s, a_n);
                self.state_allocation(s, &pi, scr);
                let (start, mut q) = (out.len(), Vec::new());
                self.allocated_rows(s, |a| pi[a], scr, out, &mut q);
                merge_duplicates(out, start);
                return pi.iter().zip(&q).map(|(w, x)| w * x).sum();
            }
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
        assemble(block.len(), n, exec, fill)
    }

    /// [`Sweep::s_greedy`] on the block: the optimal randomised policy, the q-values under
    /// nature's answer and that answer's rows.
    fn block_s_greedy(&self, block: Block, exec: &Exec<'_>) -> (Vec<f64>, Vec<f64>, Csr) {
        let a_n = self.model.n_actions;
        let parts: Vec<(Vec<f64>, super::srows::Answer)> = exec.run(|| {
            (block.lo..block.hi)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    self.state_optimal(s, scr);
                    let pi = scr.state.pi[..a_n].to_vec();
                    let answer = self.answered(s, &pi, scr);
                    (pi, answer)
                })
                .collect()
        });
        let (pi, answers): (Vec<Vec<f64>>, Vec<_>) = parts.into_iter().unzip();
        let (kernel, q) = self.collect(answers);
        (pi.concat(), q, kernel)
    }

    /// [`Sweep::s_policy_rows`] on the block.
    fn block_s_policy_rows(
        &self,
        policy: &Policy<'_>,
        block: Block,
        exec: &Exec<'_>,
    ) -> (Csr, Vec<f64>) {
        let a_n = self.model.n_actions;
        let answers: Vec<_> = exec.run(|| {
            (block.lo..block.hi)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    self.answered(s, &policy_row(policy, s, a_n), scr)
                })
                .collect()
        });
        self.collect(answers)
    }
}

#[cfg(test)]
mod tests {
    use super::tasks;
    use crate::bellman::Sweep;
    use crate::block::Block;
    use crate::exec::Exec;
    use crate::model::{Ambiguity, Budget, Kernel, Model, Rectangular, Reward, Support, Weights};
    use crate::policy::Policy;

    fn xorshift(mut x: u64) -> impl FnMut() -> u64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    /// A block's arrays in the whole model's layout: its CSR rows, the others empty; `r`
    /// and the budget zero outside it.
    fn padded(
        indptr: &[u64],
        r: &[f64],
        psi: &[f64],
        a_n: usize,
        block: Block,
    ) -> (Vec<u64>, usize, Vec<f64>, Vec<f64>) {
        let rows = block.rows(a_n);
        let (first, last) = (indptr[rows.start], indptr[rows.end]);
        let ip = indptr
            .iter()
            .map(|&x| x.clamp(first, last) - first)
            .collect();
        let keep = |x: &[f64]| {
            x.iter()
                .enumerate()
                .map(|(i, &v)| if rows.contains(&i) { v } else { 0.0 })
                .collect()
        };
        (ip, first as usize, keep(r), keep(psi))
    }

    /// Blocks of a sparse model, put together, give the whole model's operators bit for bit:
    /// optimality values and actions, q-values, `T_pi v` and nature's kernel, for uneven
    /// blocks (some starting inside a parallel task), L1 in both supports, KL and L-infinity
    /// (rows side by side) and s-rectangular L1; rows of 1 to 20 entries, tied values.
    #[test]
    fn blocks_put_together_are_the_whole_sweep() {
        let (n, a_n, gamma) = (700usize, 3usize, 0.9);
        let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for row in 0..n * a_n {
            let mut cols: Vec<u32> = (0..1 + row % 20)
                .map(|_| (next() % n as u64) as u32)
                .collect();
            cols.sort_unstable();
            cols.dedup();
            let w: Vec<f64> = cols.iter().map(|_| 1.0 + (next() % 5) as f64).collect();
            let total: f64 = w.iter().sum();
            indices.extend(&cols);
            data.extend(w.iter().map(|w| w / total));
            indptr.push(indices.len() as u64);
        }
        let r: Vec<f64> = (0..n * a_n).map(|_| (next() % 9) as f64 / 4.0).collect();
        let psi: Vec<f64> = (0..n * a_n)
            .map(|_| [0.0, 0.1, 0.5, 2.5][(next() % 4) as usize])
            .collect();
        let v: Vec<f64> = (0..n).map(|_| (next() % 40) as f64 / 3.0).collect();
        let pi: Vec<f64> = (0..n * a_n).map(|i| [0.2, 0.3, 0.5][i % 3]).collect();
        let exec = Exec::default();
        let blocks = [(0, 5), (5, 6), (6, 333), (333, 699), (699, 700)];
        let cases = [
            (Ambiguity::L1, Support::Simplex, Rectangular::StateAction),
            (Ambiguity::L1, Support::Nominal, Rectangular::StateAction),
            (Ambiguity::Kl, Support::Simplex, Rectangular::StateAction),
            (Ambiguity::Linf, Support::Nominal, Rectangular::StateAction),
            (Ambiguity::L1, Support::Simplex, Rectangular::State),
        ];
        for (amb, support, rect) in cases {
            fn budget(b: &[f64], rect: Rectangular) -> Budget<'_> {
                match rect {
                    Rectangular::State => Budget::Uniform(0.4),
                    Rectangular::StateAction => Budget::PerStateAction(b),
                }
            }
            let kernel = Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            };
            let whole = Model::new(
                n,
                a_n,
                kernel,
                Reward::StateAction(&r),
                None,
                budget(&psi, rect),
                gamma,
                support,
            )
            .and_then(|m| m.with_ambiguity(amb))
            .and_then(|m| m.with_rectangular(rect))
            .unwrap();
            let sweep = Sweep::new(whole, Weights::reward(), &v, &exec).unwrap();
            let (tv, act) = sweep.optimality(&exec);
            let q = sweep.q_values(&exec);
            let policy = Policy::Randomized(&pi);
            let tpi = sweep.evaluation(&policy, &exec);
            let k = sweep.worst_case_kernel(&exec);
            let (pk, _) = sweep.policy_kernel(&policy, &exec);
            let (mut tv_b, mut act_b, mut q_b, mut tpi_b) = (vec![], vec![], vec![], vec![]);
            let (mut k_rows, mut pk_rows) = (vec![], vec![]);
            for &(lo, hi) in &blocks {
                let block = Block { lo, hi };
                let (ip, first, rb, psib) = padded(&indptr, &r, &psi, a_n, block);
                let last = first + ip[n * a_n] as usize;
                let kernel = Kernel::Sparse {
                    indptr: &ip,
                    indices: &indices[first..last],
                    data: &data[first..last],
                };
                let m = Model::block(
                    n,
                    a_n,
                    kernel,
                    Reward::StateAction(&rb),
                    None,
                    budget(&psib, rect),
                    gamma,
                    support,
                    block,
                )
                .and_then(|m| m.with_ambiguity(amb))
                .and_then(|m| m.with_rectangular(rect))
                .unwrap();
                let sw = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
                let (t, a, _) = sw.block_optimality(block, &exec);
                tv_b.extend(t);
                act_b.extend(a);
                q_b.extend(sw.block_q_values(block, &exec).0);
                tpi_b.extend(sw.block_evaluation(&policy, block, &exec));
                let kb = sw.block_worst_case_kernel(block, None, &exec);
                let pkb = sw.block_policy_kernel(&policy, block, &exec).0;
                for (csr, out) in [(kb, &mut k_rows), (pkb, &mut pk_rows)] {
                    for i in 0..csr.n_rows {
                        let (a, b) = (csr.indptr[i] as usize, csr.indptr[i + 1] as usize);
                        out.push((
                            csr.indices[a..b].to_vec(),
                            csr.data[a..b]
                                .iter()
                                .map(|x| x.to_bits())
                                .collect::<Vec<_>>(),
                        ));
                    }
                }
            }
            let bits = |x: &[f64]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let what = format!("{amb:?} {support:?} {rect:?}");
            assert_eq!(bits(&tv_b), bits(&tv), "T v, {what}");
            assert_eq!(act_b, act, "actions, {what}");
            assert_eq!(bits(&q_b), bits(&q), "q, {what}");
            assert_eq!(bits(&tpi_b), bits(&tpi), "T_pi v, {what}");
            for (csr, rows, name) in [(&k, &k_rows, "kernel"), (&pk, &pk_rows, "policy kernel")] {
                assert_eq!(csr.n_rows, rows.len(), "{name}, {what}");
                for (i, (cols, vals)) in rows.iter().enumerate() {
                    let (a, b) = (csr.indptr[i] as usize, csr.indptr[i + 1] as usize);
                    assert_eq!(&csr.indices[a..b], &cols[..], "{name} row {i}, {what}");
                    assert_eq!(&bits(&csr.data[a..b]), vals, "{name} row {i}, {what}");
                }
            }
        }
    }

    /// A block's rows are checked as a whole model's, and the rows outside it must be empty.
    #[test]
    fn a_block_checks_its_rows_and_its_range() {
        let indptr = [0u64, 0, 0, 1, 2, 2, 2];
        let (indices, data) = ([0u32, 2], [1.0, 1.0]);
        let r = [0.0; 6];
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let make = |kernel, lo, hi| {
            Model::block(
                3,
                2,
                kernel,
                Reward::StateAction(&r),
                None,
                Budget::Uniform(0.1),
                0.9,
                Support::Simplex,
                Block { lo, hi },
            )
        };
        assert!(make(kernel, 1, 2).is_ok());
        let err = make(kernel, 0, 2).unwrap_err().to_string();
        assert!(err.contains("row (s=0, a=0)"), "{err}");
        let err = make(kernel, 1, 3).unwrap_err().to_string();
        assert!(err.contains("row (s=2, a=0)"), "{err}");
        let err = make(kernel, 2, 3).unwrap_err().to_string();
        assert!(
            err.contains("stores the rows of states [2, 3) only"),
            "{err}"
        );
        let err = make(kernel, 2, 2).unwrap_err().to_string();
        assert!(err.contains("block"), "{err}");
        let far = [0u32, 3];
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &far,
            data: &data,
        };
        let err = make(kernel, 1, 2).unwrap_err().to_string();
        assert!(
            err.contains("row (s=1, a=1): column index 3 >= S = 3"),
            "{err}"
        );
    }

    #[test]
    fn tasks_start_where_the_whole_sweeps_tasks_start() {
        assert_eq!(
            tasks(Block { lo: 3, hi: 11 }, 4),
            vec![(3, 1), (4, 4), (8, 3)]
        );
        assert_eq!(tasks(Block { lo: 0, hi: 2 }, 4), vec![(0, 2)]);
        assert_eq!(tasks(Block { lo: 5, hi: 6 }, 1), vec![(5, 1)]);
    }
}
