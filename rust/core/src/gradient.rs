//! Exact policy gradients of tabular softmax policies `pi(a|s) = exp(theta[s,a]) / sum_b ...`.
//!
//! For a fixed kernel `K` the policy-gradient theorem gives
//! `d rho / d theta[s, a] = x(s) pi(a|s) (q(s, a) - v(s))`, with `v`, `q` the values of the
//! objective reward under `K` and `x = (I - gamma K_pi^T)^{-1} p0` the discounted state
//! occupancy. This is the expectation of the paper's Monte-Carlo estimator (Theorem
//! "lagrange_gradient_rule") for episodes drawn from `K`. When `K` is nature's worst case for
//! the objective reward itself, Danskin's theorem makes it the gradient of the robust return
//! `rho_hat(pi, P, r')` (wherever the worst case is unique; otherwise a supergradient of the
//! concave-in-`p` minimum, the one the sampler's kernel realises).
use crate::bellman::Sweep;
use crate::csr::Csr;
use crate::error::{Error, Result};
use crate::exec::Exec;
use crate::model::{Ambiguity, Kernel, Model, RowView, Weights};
use crate::policy::Policy;
use crate::solve::{linear::solve_evaluation, pi::evaluate_policy, pi::DEFAULT_MAX_ITER};
use crate::validate::check_distribution;
use rayon::prelude::*;

/// Which kernel the gradient is taken on.
#[derive(Clone, Copy, Debug)]
pub enum Nature {
    /// The nominal kernel `pbar`.
    Nominal,
    /// Nature's worst case against the policy's robust value for these weights (paper,
    /// Algorithm 1: `argmin_{p in P_sa} p^T v_hat`).
    WorstCase(Weights),
}

/// The result of [`softmax_gradient`].
#[derive(Clone, Debug)]
pub struct Gradient {
    /// `(S, A)`: `d rho / d theta`.
    pub grad: Vec<f64>,
    /// Value of the objective reward under the kernel, `(S,)`.
    pub v: Vec<f64>,
    /// Its q-values, `(S, A)`.
    pub q: Vec<f64>,
    /// Discounted state occupancy from `p0` (sums to `1 / (1 - gamma)`).
    pub occupancy: Vec<f64>,
    /// The kernel used, `(S*A) x S`.
    pub kernel: Csr,
}

/// The nominal kernel as CSR (zeros of dense rows dropped).
pub fn nominal_kernel(model: &Model<'_>) -> Csr {
    match model.kernel {
        Kernel::Sparse {
            indptr,
            indices,
            data,
        } => Csr {
            n_rows: model.n_rows(),
            n_cols: model.n_states,
            indptr: indptr.to_vec(),
            indices: indices.to_vec(),
            data: data.to_vec(),
        },
        Kernel::Dense(_) => {
            let rows = (0..model.n_rows())
                .map(|row| match model.row_view(row) {
                    RowView::Dense(p) => p
                        .iter()
                        .enumerate()
                        .filter(|e| *e.1 != 0.0)
                        .map(|(j, &x)| (j as u32, x))
                        .collect(),
                    RowView::Sparse { .. } => unreachable!("a dense kernel has dense rows"),
                })
                .collect();
            Csr::from_rows(model.n_states, rows)
        }
    }
}

/// `KL(p || pbar)` of a kernel row `p` (its stored `cols`, `vals`) against row `row` of the
/// nominal kernel (normalised by its mass).
fn kl_to_nominal(model: &Model<'_>, row: usize, cols: &[u32], vals: &[f64]) -> f64 {
    let (pbar, mass): (Vec<f64>, f64) = match model.row_view(row) {
        RowView::Dense(p) => (
            cols.iter().map(|&c| p[c as usize]).collect(),
            p.iter().sum(),
        ),
        RowView::Sparse {
            cols: nc, vals: nv, ..
        } => (
            cols.iter()
                .map(|c| nc.binary_search(c).map_or(0.0, |k| nv[k]))
                .collect(),
            nv.iter().sum(),
        ),
    };
    vals.iter()
        .zip(&pbar)
        .filter(|e| *e.0 > 0.0)
        .map(|(&x, &q)| x * (x * mass / q).ln())
        .sum()
}

/// `K_pi(s, .) = sum_a pi(a|s) K(s*A + a, .)`, an `S x S` CSR.
fn mix(kernel: &Csr, pi: &[f64], n_actions: usize) -> Csr {
    let n = kernel.n_cols;
    let rows: Vec<Vec<(u32, f64)>> = (0..n)
        .into_par_iter()
        .map(|s| {
            let mut out: Vec<(u32, f64)> = Vec::new();
            for a in 0..n_actions {
                let w = pi[s * n_actions + a];
                if w == 0.0 {
                    continue;
                }
                let row = s * n_actions + a;
                let (lo, hi) = (kernel.indptr[row] as usize, kernel.indptr[row + 1] as usize);
                out.extend(
                    kernel.indices[lo..hi]
                        .iter()
                        .zip(&kernel.data[lo..hi])
                        .map(|(&c, &x)| (c, w * x)),
                );
            }
            out.sort_by_key(|e| e.0);
            out.dedup_by(|later, kept| {
                let same = later.0 == kept.0;
                if same {
                    kept.1 += later.1;
                }
                same
            });
            out
        })
        .collect();
    Csr::from_rows(n, rows)
}

/// The exact gradient of `rho(pi_theta, K, objective)` for the softmax policy with
/// probabilities `pi` (`(S, A)`), on the kernel `nature` picks. Linear solves (value and
/// occupancy) are faer LU up to 2048 states and GMRES above, to accuracy `tol`.
#[allow(clippy::too_many_arguments)]
pub fn softmax_gradient(
    model: &Model<'_>,
    objective: Weights,
    nature: Nature,
    pi: &[f64],
    p0: &[f64],
    tol: f64,
    exec: &Exec<'_>,
) -> Result<Gradient> {
    model.check_discounted()?;
    model.check_weights(objective)?;
    let (n, a_n) = (model.n_states, model.n_actions);
    let policy = Policy::Randomized(pi);
    policy.validate(n, a_n)?;
    if p0.len() != n {
        return Err(Error::invalid("p0", format!("expected {n} entries")));
    }
    check_distribution("p0", p0)?;
    if !(tol.is_finite() && tol > 0.0) {
        return Err(Error::invalid("tol", "expected a finite number > 0"));
    }
    // The kernel, and where the value solve below starts: nature's robust value of the policy
    // is that kernel's value to `tol` already, so GMRES starting there has little left to do
    // (from `r_pi` it repeated most of nature's last solve; direct solves ignore the start).
    let (kernel, start) = match nature {
        Nature::Nominal => (nominal_kernel(model), None),
        Nature::WorstCase(w) => {
            model.check_weights(w)?;
            let zeros = vec![0.0; n];
            let ev = evaluate_policy(model, w, &policy, &zeros, tol, DEFAULT_MAX_ITER, exec)?;
            let sweep = Sweep::new(*model, w, &ev.v, exec)?;
            let kernel = if model.is_s_rectangular() {
                // Nature's answer depends on the policy: the rows of its allocation.
                sweep.s_policy_rows(&policy, exec).0
            } else {
                sweep.worst_case_kernel(exec)
            };
            (kernel, Some(ev.v))
        }
    };
    let gamma = model.gamma;
    // A penalised KL nature pays `gamma tau KL(p || pbar)` in every row of its own kernel:
    // part of the row's value, so part of the reward the kernel's values are taken with.
    let penalised =
        matches!(nature, Nature::WorstCase(_)) && matches!(model.ambiguity, Ambiguity::KlPenalty);
    // Expected one-step reward of every row under the kernel.
    let rbar: Vec<f64> = exec.run(|| {
        (0..model.n_rows())
            .into_par_iter()
            .map(|row| {
                let (lo, hi) = (kernel.indptr[row] as usize, kernel.indptr[row + 1] as usize);
                let (cols, vals) = (&kernel.indices[lo..hi], &kernel.data[lo..hi]);
                let reward: f64 = cols
                    .iter()
                    .zip(vals)
                    .map(|(&c, &p)| p * model.reward_at(objective, row, c))
                    .sum();
                if penalised {
                    reward + gamma * model.psi(row) * kl_to_nominal(model, row, cols, vals)
                } else {
                    reward
                }
            })
            .collect()
    });
    let k_pi = exec.run(|| mix(&kernel, pi, a_n));
    let r_pi: Vec<f64> = (0..n)
        .map(|s| (0..a_n).map(|a| pi[s * a_n + a] * rbar[s * a_n + a]).sum())
        .collect();
    let start = start.unwrap_or_else(|| r_pi.clone());
    let v = solve_evaluation(&k_pi, gamma, &r_pi, start, tol, exec)?;
    let mut kv = vec![0.0; model.n_rows()];
    exec.run(|| kernel.matvec(&v, &mut kv));
    let q: Vec<f64> = rbar.iter().zip(&kv).map(|(r, x)| r + gamma * x).collect();
    // The transposed system is solved to l1 accuracy tol: its inverse has l1 norm
    // ||(I - gamma K_pi)^{-1}||_inf <= 1 / (1 - gamma), and ||.||_1 <= sqrt(n) ||.||_2.
    let k_t = k_pi.transpose();
    let occupancy = solve_evaluation(&k_t, gamma, p0, p0.to_vec(), tol / (n as f64).sqrt(), exec)?;
    let grad = (0..model.n_rows())
        .map(|row| {
            let s = row / a_n;
            occupancy[s] * pi[row] * (q[row] - v[s])
        })
        .collect();
    Ok(Gradient {
        grad,
        v,
        q,
        occupancy,
        kernel,
    })
}
