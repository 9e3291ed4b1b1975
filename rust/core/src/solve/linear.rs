//! Linear solves of policy evaluation: `(I - gamma K) x = b` for a stochastic `K`.
//!
//! Small systems (n <= [`DENSE_LU_MAX`]) are factorised exactly with faer's partial-pivoting
//! LU (sequential, so the result does not depend on the thread count). Larger ones use
//! restarted GMRES over the parallel CSR product, warm-started from the caller's guess and
//! stopped when `||b - A x||_2 <= (1 - gamma) * tol`, which bounds `||x - x*||_inf <= tol`
//! because `||A^{-1}||_inf <= 1 / (1 - gamma)`.
use crate::bellman::Csr;
use crate::error::Result;
use crate::exec::{det_dot, Exec};
use faer::linalg::solvers::Solve;
use faer::Mat;
use rayon::prelude::*;

pub(crate) const DENSE_LU_MAX: usize = 2048;
const RESTART: usize = 30;
const MAX_MATVECS: usize = 20_000;

/// Solves `(I - gamma K) x = b`, starting from `x0`, to sup-norm accuracy `tol`.
pub(crate) fn solve_evaluation(
    k: &Csr,
    gamma: f64,
    b: &[f64],
    x0: Vec<f64>,
    tol: f64,
    exec: &Exec<'_>,
) -> Result<Vec<f64>> {
    if k.n_rows <= DENSE_LU_MAX {
        return Ok(dense_lu(k, gamma, b));
    }
    // Each restart cycle runs in the pool; between cycles the caller's thread polls for an
    // interrupt.
    let atol = (1.0 - gamma) * tol;
    let mut x = x0;
    let mut matvecs = 0;
    while matvecs < MAX_MATVECS {
        exec.check()?;
        let (done, used) = exec.run(|| gmres_cycle(k, gamma, b, &mut x, atol));
        matvecs += used;
        if done {
            break;
        }
    }
    Ok(x)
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

/// One GMRES(m) cycle (modified Gram-Schmidt, Givens rotations) from `x`, updated in place.
/// Returns (converged, matrix-vector products used).
fn gmres_cycle(k: &Csr, gamma: f64, b: &[f64], x: &mut [f64], atol: f64) -> (bool, usize) {
    let n = b.len();
    let mut r = vec![0.0; n];
    apply(k, gamma, x, &mut r);
    r.par_iter_mut().zip(b).for_each(|(ri, &bi)| *ri = bi - *ri);
    let beta = norm(&r);
    if beta <= atol || !beta.is_finite() {
        return (true, 1);
    }
    let mut w = vec![0.0; n];
    let mut basis: Vec<Vec<f64>> = vec![r.iter().map(|x| x / beta).collect()];
    let mut h = vec![vec![0.0; RESTART]; RESTART + 1];
    let (mut cs, mut sn) = (vec![0.0; RESTART], vec![0.0; RESTART]);
    let mut g = vec![0.0; RESTART + 1];
    g[0] = beta;
    let mut used = 0;
    let mut converged = false;
    for j in 0..RESTART {
        apply(k, gamma, &basis[j], &mut w);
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
    // Back-substitution for the least-squares coefficients, then x += V y.
    let mut y = vec![0.0; used];
    for i in (0..used).rev() {
        let s: f64 = (i + 1..used).map(|l| h[i][l] * y[l]).sum();
        y[i] = (g[i] - s) / h[i][i];
    }
    x.par_iter_mut().enumerate().for_each(|(idx, xi)| {
        for (l, yl) in y.iter().enumerate() {
            *xi += yl * basis[l][idx];
        }
    });
    (converged, used + 1)
}
