//! Linear solves of policy evaluation: `(I - gamma K) x = b` for a stochastic `K`.
//!
//! Small systems (n <= [`DENSE_LU_MAX`]) are factorised exactly with faer's partial-pivoting
//! LU (sequential, so the result does not depend on the thread count). Larger ones use
//! restarted GMRES over the parallel CSR product, warm-started from the caller's guess and
//! stopped when `||b - A x||_2 <= (1 - gamma) * tol`, which bounds `||x - x*||_inf <= tol`
//! because `||A^{-1}||_inf <= 1 / (1 - gamma)`.
//!
//! On slowly mixing models (a grid whose value flows one cell per step towards a goal) plain
//! GMRES needs hundreds of products. There GMRES is right-preconditioned by one symmetric
//! Gauss-Seidel sweep in the "upwind" order of the guess (states of largest value first): a state's
//! successors of larger value, which under a good policy carry most of its mass, are then
//! already solved, so the sweep solves the dominant, nearly acyclic part of the chain exactly
//! and its backward half and GMRES mop up the slip that flows back (tens of products instead of
//! hundreds). The sweep is sequential (so it does not depend on the thread count either); it
//! is only switched on once plain GMRES has needed more than one restart cycle, so that fast
//! mixing models keep the parallel, unpreconditioned iteration. Right preconditioning keeps
//! the true residual in GMRES's least-squares problem, so the stopping rule and its bound are
//! unchanged.
use crate::bellman::Csr;
use crate::error::Result;
use crate::exec::{det_dot, Exec};
use faer::linalg::solvers::Solve;
use faer::Mat;
use rayon::prelude::*;

pub(crate) const DENSE_LU_MAX: usize = 2048;
const RESTART: usize = 30;
const MAX_MATVECS: usize = 20_000;

/// Solves `(I - gamma K) x = b`, starting from `x0`, to sup-norm accuracy `tol`; a fresh
/// [`LinearSolver`] with the upwind order of `x0` (see the module notes).
pub(crate) fn solve_evaluation(
    k: &Csr,
    gamma: f64,
    b: &[f64],
    x0: Vec<f64>,
    tol: f64,
    exec: &Exec<'_>,
) -> Result<Vec<f64>> {
    LinearSolver::default().solve(k, gamma, b, x0, tol, None, exec)
}

/// Whether the Gauss-Seidel preconditioner is on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Mode {
    /// Not decided yet: the first solve starts plain.
    #[default]
    Undecided,
    Plain,
    Preconditioned,
}

/// A sequence of related solves (the evaluations of one policy iteration): remembers whether
/// plain GMRES was fast enough, so that a slowly mixing model pays the plain attempt once.
#[derive(Debug, Default)]
pub(crate) struct LinearSolver {
    mode: Mode,
    /// Products used so far (for tests and benchmarks).
    pub(crate) matvecs: usize,
}

impl LinearSolver {
    /// Solves `(I - gamma K) x = b` from `x0` to sup-norm accuracy `tol`. The Gauss-Seidel
    /// order is that of `priority` descending (of `x0` when `None`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn solve(
        &mut self,
        k: &Csr,
        gamma: f64,
        b: &[f64],
        x0: Vec<f64>,
        tol: f64,
        priority: Option<&[f64]>,
        exec: &Exec<'_>,
    ) -> Result<Vec<f64>> {
        if k.n_rows <= DENSE_LU_MAX {
            return Ok(dense_lu(k, gamma, b));
        }
        // Each restart cycle runs in the pool; between cycles the caller's thread polls for an
        // interrupt.
        let atol = (1.0 - gamma) * tol;
        let mut x = x0;
        let mut precond = None;
        let mut cycles = 0;
        let mut matvecs = 0;
        while matvecs < MAX_MATVECS {
            exec.check()?;
            if (cycles >= 1 || self.mode == Mode::Preconditioned) && precond.is_none() {
                self.mode = Mode::Preconditioned;
                let by = priority.unwrap_or(&x);
                precond = Some(exec.run(|| GaussSeidel::new(k, gamma, by)));
            }
            let (done, used) =
                exec.run(|| gmres_cycle(k, gamma, b, &mut x, atol, precond.as_ref()));
            matvecs += used;
            cycles += 1;
            if done {
                break;
            }
        }
        if self.mode == Mode::Undecided {
            self.mode = Mode::Plain;
        }
        self.matvecs += matvecs;
        Ok(x)
    }
}

fn dense_lu(k: &Csr, gamma: f64, b: &[f64]) -> Vec<f64> {
    let n = k.n_rows;
    let mut a = Mat::<f64>::identity(n, n);
    for i in 0..n {
        let (lo, hi) = (k.indptr[i] as usize, k.indptr[i + 1] as usize);
        for (&c, &p) in k.indices[lo..hi].iter().zip(&k.data[lo..hi]) {
            a[(i, c as usize)] -= gamma * p;
        }
    }
    let lu = a.partial_piv_lu();
    let mut x = Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
    lu.solve_in_place(x.as_mut());
    (0..n).map(|i| x[(i, 0)]).collect()
}

/// One symmetric Gauss-Seidel sweep for `(I - gamma K) y = z` in a fixed order of the states
/// (forward, then backward): `M = (I - gamma (D + L)) (I - gamma D)^{-1} (I - gamma (D + U))`,
/// `L` the entries towards states earlier in the order, `U` towards later ones. The backward
/// half catches the slip against the flow; on the 316 x 316 grid it cut GMRES's products by
/// 2.5x against the forward sweep alone, at twice the cost per application.
struct GaussSeidel {
    order: Vec<u32>,
    /// `1 / (1 - gamma K(s, s))`, by position in `order`.
    inv_diag: Vec<f64>,
    /// Row `i` (the state `order[i]`): `(state, gamma * K)` towards earlier states.
    lower: Csr,
    /// The same towards later states (the backward sweep of the symmetric variant).
    upper: Csr,
}

impl GaussSeidel {
    /// The order is `priority` descending, ties by state index (a unique order).
    fn new(k: &Csr, gamma: f64, priority: &[f64]) -> Self {
        let n = k.n_rows;
        let mut keyed: Vec<(u64, u32)> = priority
            .par_iter()
            .enumerate()
            .map(|(i, &x)| (!ordered_bits(x), i as u32))
            .collect();
        keyed.par_sort_unstable();
        let order: Vec<u32> = keyed.into_iter().map(|(_, i)| i).collect();
        let mut pos = vec![0u32; n];
        for (i, &s) in order.iter().enumerate() {
            pos[s as usize] = i as u32;
        }
        let mut lower = Csr {
            n_rows: n,
            n_cols: n,
            indptr: Vec::with_capacity(n + 1),
            indices: Vec::new(),
            data: Vec::new(),
        };
        lower.indptr.push(0);
        let mut upper = lower.clone();
        let mut inv_diag = Vec::with_capacity(n);
        for (i, &s) in order.iter().enumerate() {
            let (lo, hi) = (
                k.indptr[s as usize] as usize,
                k.indptr[s as usize + 1] as usize,
            );
            let mut diag = 1.0;
            for (&c, &p) in k.indices[lo..hi].iter().zip(&k.data[lo..hi]) {
                if c == s {
                    diag -= gamma * p;
                } else if (pos[c as usize] as usize) < i {
                    lower.indices.push(c);
                    lower.data.push(gamma * p);
                } else {
                    upper.indices.push(c);
                    upper.data.push(gamma * p);
                }
            }
            inv_diag.push(1.0 / diag);
            lower.indptr.push(lower.indices.len() as u64);
            upper.indptr.push(upper.indices.len() as u64);
        }
        GaussSeidel {
            order,
            inv_diag,
            lower,
            upper,
        }
    }

    /// `y = M^{-1} z`: forward `(I - gamma (D + L)) y = z`, then backward.
    fn apply(&self, z: &[f64], y: &mut [f64]) {
        let l = &self.lower;
        for (i, &s) in self.order.iter().enumerate() {
            let (lo, hi) = (l.indptr[i] as usize, l.indptr[i + 1] as usize);
            let mut acc = z[s as usize];
            for (&c, &g) in l.indices[lo..hi].iter().zip(&l.data[lo..hi]) {
                acc += g * y[c as usize];
            }
            y[s as usize] = acc * self.inv_diag[i];
        }
        // y <- (D - U)^{-1} D y, backwards.
        let u = &self.upper;
        for (i, &s) in self.order.iter().enumerate().rev() {
            let (lo, hi) = (u.indptr[i] as usize, u.indptr[i + 1] as usize);
            let mut acc = y[s as usize] / self.inv_diag[i];
            for (&c, &g) in u.indices[lo..hi].iter().zip(&u.data[lo..hi]) {
                acc += g * y[c as usize];
            }
            y[s as usize] = acc * self.inv_diag[i];
        }
    }
}

/// Maps `x` to an integer with the order of `f64::total_cmp`.
fn ordered_bits(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}

/// `y = x - gamma K x`.
fn apply(k: &Csr, gamma: f64, x: &[f64], y: &mut [f64]) {
    k.matvec(x, y);
    y.par_iter_mut()
        .zip(x)
        .for_each(|(yi, &xi)| *yi = xi - gamma * *yi);
}

fn norm(x: &[f64]) -> f64 {
    det_dot(x, x).sqrt()
}

/// One GMRES(m) cycle (modified Gram-Schmidt, Givens rotations) from `x`, updated in place,
/// right-preconditioned by `precond` when given. Returns (converged, products used).
fn gmres_cycle(
    k: &Csr,
    gamma: f64,
    b: &[f64],
    x: &mut [f64],
    atol: f64,
    precond: Option<&GaussSeidel>,
) -> (bool, usize) {
    let n = b.len();
    let mut r = vec![0.0; n];
    apply(k, gamma, x, &mut r);
    r.par_iter_mut().zip(b).for_each(|(ri, &bi)| *ri = bi - *ri);
    let beta = norm(&r);
    if beta <= atol || !beta.is_finite() {
        return (true, 1);
    }
    let mut w = vec![0.0; n];
    let mut t = vec![0.0; if precond.is_some() { n } else { 0 }];
    let mut basis: Vec<Vec<f64>> = vec![r.iter().map(|x| x / beta).collect()];
    let mut h = vec![vec![0.0; RESTART]; RESTART + 1];
    let (mut cs, mut sn) = (vec![0.0; RESTART], vec![0.0; RESTART]);
    let mut g = vec![0.0; RESTART + 1];
    g[0] = beta;
    let mut used = 0;
    let mut converged = false;
    for j in 0..RESTART {
        match precond {
            Some(m) => {
                m.apply(&basis[j], &mut t);
                apply(k, gamma, &t, &mut w);
            }
            None => apply(k, gamma, &basis[j], &mut w),
        }
        for (i, vi) in basis.iter().enumerate() {
            let hij = det_dot(&w, vi);
            h[i][j] = hij;
            w.par_iter_mut()
                .zip(vi)
                .for_each(|(wk, &vk)| *wk -= hij * vk);
        }
        let hnext = norm(&w);
        h[j + 1][j] = hnext;
        for i in 0..j {
            let t = cs[i] * h[i][j] + sn[i] * h[i + 1][j];
            h[i + 1][j] = -sn[i] * h[i][j] + cs[i] * h[i + 1][j];
            h[i][j] = t;
        }
        let rho = h[j][j].hypot(h[j + 1][j]);
        cs[j] = h[j][j] / rho;
        sn[j] = h[j + 1][j] / rho;
        h[j][j] = rho;
        h[j + 1][j] = 0.0;
        g[j + 1] = -sn[j] * g[j];
        g[j] *= cs[j];
        used = j + 1;
        if g[j + 1].abs() <= atol || hnext == 0.0 {
            converged = true;
            break;
        }
        basis.push(w.iter().map(|x| x / hnext).collect());
    }
    // Back-substitution for the least-squares coefficients, then x += M^{-1} V y.
    let mut y = vec![0.0; used];
    for i in (0..used).rev() {
        let s: f64 = (i + 1..used).map(|l| h[i][l] * y[l]).sum();
        y[i] = (g[i] - s) / h[i][i];
    }
    let mut step = vec![0.0; n];
    step.par_iter_mut().enumerate().for_each(|(idx, si)| {
        for (l, yl) in y.iter().enumerate() {
            *si += yl * basis[l][idx];
        }
    });
    if let Some(m) = precond {
        m.apply(&step, &mut w);
        std::mem::swap(&mut step, &mut w);
    }
    x.par_iter_mut().zip(&step).for_each(|(xi, si)| *xi += si);
    (converged, used + 1)
}
