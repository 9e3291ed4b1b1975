//! Restarted GMRES over the parallel CSR product, right-preconditioned by a Gauss-Seidel
//! sweep when given; its inner products are the deterministic reductions of
//! [`crate::kernels`], so the iterates do not depend on the thread count.
use super::gauss_seidel::GaussSeidel;
use crate::csr::Csr;
use crate::error::Result;
use crate::exec::Exec;
use crate::kernels::{axpy_dot, det_dot};
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Vector operations shorter than this stay on one thread (splitting costs more).
const MIN_LEN: usize = 4096;
/// Longest run of GMRES products between two polls for an interrupt.
const SLICE: Duration = Duration::from_millis(50);

/// GMRES's vectors, reused: fresh ones of a large system cost a page fault every 4 KiB.
#[derive(Debug, Default)]
pub(super) struct Workspace {
    /// The Krylov basis (a cycle uses as many of its vectors as it takes steps, plus one).
    basis: Vec<Vec<f64>>,
    r: Vec<f64>,
    w: Vec<f64>,
    t: Vec<f64>,
    step: Vec<f64>,
}

/// `v` resized to `n` zeros (its allocation kept).
fn zeros(v: &mut Vec<f64>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

/// `v` of length `n`, its entries left as they are (the caller overwrites them all).
fn sized(v: &mut Vec<f64>, n: usize) {
    if v.len() != n {
        zeros(v, n);
    }
}

/// `y = x - gamma K x`.
fn apply(k: &Csr, gamma: f64, x: &[f64], y: &mut [f64]) {
    k.matvec(x, y);
    y.par_iter_mut()
        .with_min_len(MIN_LEN)
        .zip(x)
        .for_each(|(yi, &xi)| *yi = xi - gamma * *yi);
}

fn norm(x: &[f64]) -> f64 {
    det_dot(x, x).sqrt()
}

/// One GMRES(m) cycle (modified Gram-Schmidt, Givens rotations) from `x`, updated in place,
/// right-preconditioned by `precond` when given, at most `length` products long.
#[allow(clippy::too_many_arguments)]
pub(super) fn gmres_cycle(
    k: &Csr,
    gamma: f64,
    b: &[f64],
    x: &mut [f64],
    atol: f64,
    length: usize,
    precond: Option<&GaussSeidel>,
    work: &mut Workspace,
    exec: &Exec<'_>,
) -> Result<Cycle> {
    let n = b.len();
    let Workspace {
        basis,
        r,
        w,
        t,
        step,
    } = work;
    sized(r, n);
    // The residual in one round trip to the pool (see the products' slices below).
    let beta = exec.run(|| {
        apply(k, gamma, x, r);
        r.par_iter_mut()
            .with_min_len(MIN_LEN)
            .zip(b)
            .for_each(|(ri, &bi)| *ri = bi - *ri);
        norm(r)
    });
    if beta <= atol || !beta.is_finite() {
        return Ok(Cycle {
            converged: true,
            used: 1,
            start: beta,
            end: beta,
            steps: 0,
        });
    }
    sized(w, n);
    sized(t, if precond.is_some() { n } else { 0 });
    if basis.len() < length + 1 {
        basis.resize_with(length + 1, Vec::new);
    }
    let mut h = vec![vec![0.0; length]; length + 1];
    let (mut cs, mut sn) = (vec![0.0; length], vec![0.0; length]);
    let mut g = vec![0.0; length + 1];
    g[0] = beta;
    let mut used = 0;
    let mut converged = false;
    // `||w||` of the last step, by which the next step first normalises it into its direction.
    let mut last_norm = 0.0;
    let mut j = 0;
    while j < length && !converged {
        // Between slices of products the caller's thread polls for an interrupt (a cycle on
        // a large system is long); within a slice the products run in the pool in one go, as
        // each `exec.run` from the caller's thread is a round trip (two wake-ups).
        exec.check()?;
        let slice = Instant::now();
        exec.run(|| {
            while j < length {
                // This step's direction, normalised here rather than in a pass of its own.
                if j == 0 {
                    scaled(&mut basis[0], r, beta);
                } else {
                    scaled(&mut basis[j], w, last_norm);
                }
                let active = &basis[..=j];
                match precond {
                    Some(m) => {
                        m.apply(&active[j], t);
                        apply(k, gamma, t, w);
                    }
                    None => apply(k, gamma, &active[j], w),
                }
                // Modified Gram-Schmidt, each update fused with the next inner product (the
                // squared norm after the last), with the rounding of the unfused loop.
                let mut hij = det_dot(w, &active[0]);
                for (i, vi) in active.iter().enumerate() {
                    h[i][j] = hij;
                    hij = axpy_dot(w, hij, vi, active.get(i + 1).map(|v| v.as_slice()));
                }
                let hnext = hij.sqrt();
                h[j + 1][j] = hnext;
                last_norm = hnext;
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
                j += 1;
                if g[j].abs() <= atol || hnext == 0.0 {
                    converged = true;
                    return;
                }
                if slice.elapsed() >= SLICE {
                    return;
                }
            }
        });
    }
    // Back-substitution for the least-squares coefficients, then x += M^{-1} V y.
    let mut y = vec![0.0; used];
    for i in (0..used).rev() {
        let s: f64 = (i + 1..used).map(|l| h[i][l] * y[l]).sum();
        y[i] = (g[i] - s) / h[i][i];
    }
    zeros(step, n);
    exec.run(|| update(&basis[..used], &y, precond, step, w, x));
    Ok(Cycle {
        converged,
        used: used + 1,
        start: beta,
        end: g[used].abs(),
        steps: used,
    })
}

/// `out = v / s`, elementwise (its allocation kept).
fn scaled(out: &mut Vec<f64>, v: &[f64], s: f64) {
    sized(out, v.len());
    out.par_iter_mut()
        .with_min_len(MIN_LEN)
        .zip(v)
        .for_each(|(o, x)| *o = x / s);
}

/// `x += M^{-1} V y` (`M = I` without a preconditioner); `w` is scratch, `step` starts at zero.
fn update(
    basis: &[Vec<f64>],
    y: &[f64],
    precond: Option<&GaussSeidel>,
    step: &mut Vec<f64>,
    w: &mut Vec<f64>,
    x: &mut [f64],
) {
    step.par_iter_mut()
        .with_min_len(MIN_LEN)
        .enumerate()
        .for_each(|(idx, si)| {
            for (l, yl) in y.iter().enumerate() {
                *si += yl * basis[l][idx];
            }
        });
    if let Some(m) = precond {
        m.apply(step, w);
        std::mem::swap(step, w);
    }
    x.par_iter_mut()
        .with_min_len(MIN_LEN)
        .zip(step.par_iter())
        .for_each(|(xi, si)| *xi += si);
}

/// What one GMRES cycle did.
pub(super) struct Cycle {
    pub(super) converged: bool,
    /// Products, the residual's included.
    pub(super) used: usize,
    /// Residual norms at the start and the end of the cycle.
    start: f64,
    end: f64,
    /// Krylov steps taken.
    steps: usize,
}

impl Cycle {
    /// The average factor by which one product shrank the residual.
    pub(super) fn rate(&self) -> f64 {
        (self.end / self.start).powf(1.0 / self.steps.max(1) as f64)
    }
}
