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
//! is only switched on when a short plain probe converges too slowly to finish within one
//! restart cycle (or a later system of the same sequence needs a restart), so that fast
//! mixing models keep the parallel, unpreconditioned iteration. Right preconditioning keeps
//! the true residual in GMRES's least-squares problem, so the stopping rule and its bound are
//! unchanged.
use crate::csr::Csr;
use crate::error::Result;
use crate::exec::{axpy_dot, det_dot, Exec};
use crate::kernels::ordered_bits;
use faer::linalg::solvers::Solve;
use faer::Mat;
use rayon::prelude::*;
use std::time::{Duration, Instant};

pub(crate) const DENSE_LU_MAX: usize = 2048;
/// Systems up to this size are always factorised densely (a few milliseconds).
const DENSE_LU_ALWAYS: usize = 512;
/// Above [`DENSE_LU_ALWAYS`], a dense LU (`n^3 / 3` flops) is chosen only while it costs at most
/// this many products with `K`: a slowly mixing system needs up to a few hundred
/// preconditioned products, a fast one a few dozen, so on sparse rows GMRES is far cheaper
/// (`benches/RESULTS.md`, "Measurements behind the core's choices").
const DENSE_LU_PRODUCTS: f64 = 200.0;
const RESTART: usize = 30;
/// Vector operations shorter than this stay on one thread (splitting costs more).
const MIN_LEN: usize = 4096;
/// A probe whose residual shrinks by less than this per product switches the preconditioner
/// on (on the 316 x 316 grid the probe's rate is 0.92-0.97; on random sparse rows far below).
const SLOW_RATE: f64 = 0.7;
/// Length of the plain GMRES cycle that probes how fast the system converges.
const PROBE: usize = 10;
const MAX_MATVECS: usize = 20_000;
/// Longest run of GMRES products between two polls for an interrupt.
const SLICE: Duration = Duration::from_millis(50);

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
#[derive(Debug)]
pub(crate) struct LinearSolver {
    mode: Mode,
    /// Systems up to this size are factorised densely.
    dense_max: usize,
    /// Products used so far (tests count them).
    pub(crate) matvecs: usize,
    /// The last Gauss-Seidel order: the next one, of similar values, is mostly the same
    /// sequence, which an adaptive sort puts in order in far fewer steps.
    last_order: Vec<u32>,
    /// GMRES's vectors, kept from cycle to cycle and solve to solve.
    work: Workspace,
    /// The last Gauss-Seidel splitting's blocks, whose allocations the next one reuses.
    spare: Vec<Split>,
    /// Ranks that order states of equal priority in the Gauss-Seidel sweep, lower first (by
    /// state where empty): where a policy crosses a plateau of equal values, its distance to
    /// the plateau's exit is the upwind order.
    pub(crate) ties: Vec<u32>,
}

/// GMRES's vectors, reused: fresh ones of a large system cost a page fault every 4 KiB, a
/// large share of a policy iteration's faults on the big grids.
#[derive(Debug, Default)]
struct Workspace {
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

impl Default for LinearSolver {
    fn default() -> Self {
        LinearSolver {
            mode: Mode::Undecided,
            dense_max: DENSE_LU_MAX,
            matvecs: 0,
            last_order: Vec::new(),
            work: Workspace::default(),
            spare: Vec::new(),
            ties: Vec::new(),
        }
    }
}

impl LinearSolver {
    /// Whether the systems solved so far mixed slowly enough to need the preconditioner.
    pub(crate) fn mixes_slowly(&self) -> bool {
        self.mode == Mode::Preconditioned
    }

    /// The order of the last Gauss-Seidel sweep (decreasing priority), empty before one.
    pub(crate) fn last_order(&self) -> &[u32] {
        &self.last_order
    }

    /// Whether `solve` factorises `K` densely (an exact solve, whatever the tolerance).
    pub(crate) fn prefers_dense(&self, k: &Csr) -> bool {
        let n = k.n_rows;
        let lu_flops = (n as f64).powi(3) / 3.0;
        n <= self.dense_max.min(DENSE_LU_ALWAYS)
            || (n <= self.dense_max && lu_flops <= DENSE_LU_PRODUCTS * k.data.len() as f64)
    }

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
        if self.prefers_dense(k) {
            return Ok(dense_lu(k, gamma, b));
        }
        let atol = (1.0 - gamma) * tol;
        let mut x = x0;
        let mut precond = None;
        let mut matvecs = 0;
        while matvecs < MAX_MATVECS {
            exec.check()?;
            if self.mode == Mode::Preconditioned && precond.is_none() {
                let by = priority.unwrap_or(&x);
                let spare = std::mem::take(&mut self.spare);
                let (ties, last) = (&self.ties, &self.last_order);
                let gs = exec.run(|| GaussSeidel::new(k, gamma, by, ties, last, spare));
                self.last_order.clear();
                self.last_order.extend_from_slice(&gs.order);
                precond = Some(gs);
            }
            // Undecided: a short plain probe whose rate of convergence decides.
            let length = if self.mode == Mode::Undecided {
                PROBE
            } else {
                RESTART
            };
            let (work, gs) = (&mut self.work, precond.as_ref());
            let cycle = gmres_cycle(k, gamma, b, &mut x, atol, length, gs, work, exec)?;
            matvecs += cycle.used;
            if cycle.converged {
                break;
            }
            if self.mode == Mode::Undecided {
                self.mode = if cycle.rate() > SLOW_RATE {
                    Mode::Preconditioned
                } else {
                    Mode::Plain
                };
            } else if self.mode == Mode::Plain {
                // A later system of the sequence mixes more slowly.
                self.mode = Mode::Preconditioned;
            }
        }
        self.matvecs += matvecs;
        if let Some(gs) = precond {
            self.spare = gs.blocks;
        }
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

/// Positions per parallel block when the Gauss-Seidel splitting is built.
const SPLIT_BLOCK: usize = 4096;

/// One half of a block's split rows: entries `(state, gamma * K)`, each row's end.
#[derive(Debug, Default)]
struct Half {
    states: Vec<u32>,
    coef: Vec<f64>,
    ends: Vec<u32>,
}

impl Half {
    /// Room for `n` entries (written by index, then truncated), in `self`'s allocations.
    fn resized(&mut self, n: usize) {
        self.states.clear();
        self.states.resize(n, 0);
        self.coef.clear();
        self.coef.resize(n, 0.0);
        self.ends.clear();
    }

    fn truncate(&mut self, n: usize) {
        self.states.truncate(n);
        self.coef.truncate(n);
    }

    /// Row `o` of the block: `acc + sum gamma K(s, s') y(s')` over its entries, in order.
    #[inline]
    fn row_sum(&self, o: usize, mut acc: f64, y: &[f64]) -> f64 {
        let lo = if o == 0 { 0 } else { self.ends[o - 1] as usize };
        let hi = self.ends[o] as usize;
        for (&c, &g) in self.states[lo..hi].iter().zip(&self.coef[lo..hi]) {
            acc += g * y[c as usize];
        }
        acc
    }
}

/// The split rows of a block of [`SPLIT_BLOCK`] positions, towards earlier and later
/// positions, and their inverted diagonals. Kept per block (no join into one matrix: on the
/// 316 x 316 grid the join cost as much as the split).
#[derive(Debug, Default)]
struct Split {
    lower: Half,
    upper: Half,
    inv_diag: Vec<f64>,
}

/// The split rows of the states at positions `first..` (`states`, in order): entries towards
/// earlier positions into `lower`, the others into `upper`, the diagonal apart. Without
/// branches on the side: which side an entry of the upwind order falls on is a coin toss for
/// the branch predictor (on the 100 x 100 grid the split took a third less without them).
/// `part` is an earlier block whose allocations are reused.
fn split_block(
    k: &Csr,
    gamma: f64,
    pos: &[u32],
    first: usize,
    states: &[u32],
    mut part: Split,
) -> Split {
    let row = |s: u32| {
        (
            k.indptr[s as usize] as usize,
            k.indptr[s as usize + 1] as usize,
        )
    };
    let nnz: usize = states.iter().map(|&s| row(s).1 - row(s).0).sum();
    part.lower.resized(nnz);
    part.upper.resized(nnz);
    part.inv_diag.clear();
    part.inv_diag.reserve(states.len());
    let (mut nl, mut nu) = (0, 0);
    for (o, &s) in states.iter().enumerate() {
        let i = first + o;
        let (lo, hi) = row(s);
        let mut diag = 1.0;
        for (&c, &p) in k.indices[lo..hi].iter().zip(&k.data[lo..hi]) {
            let g = gamma * p;
            let on_diag = c == s;
            diag -= if on_diag { g } else { 0.0 };
            let earlier = (pos[c as usize] as usize) < i;
            // Written to both sides; only the side it belongs to keeps it.
            part.lower.states[nl] = c;
            part.lower.coef[nl] = g;
            part.upper.states[nu] = c;
            part.upper.coef[nu] = g;
            nl += (earlier & !on_diag) as usize;
            nu += (!earlier & !on_diag) as usize;
        }
        part.inv_diag.push(1.0 / diag);
        part.lower.ends.push(nl as u32);
        part.upper.ends.push(nu as u32);
    }
    part.lower.truncate(nl);
    part.upper.truncate(nu);
    part
}

/// One symmetric Gauss-Seidel sweep for `(I - gamma K) y = z` in a fixed order of the states
/// (forward, then backward): `M = (I - gamma (D + L)) (I - gamma D)^{-1} (I - gamma (D + U))`,
/// `L` the entries towards states earlier in the order, `U` towards later ones. The backward
/// half catches the slip against the flow, which saves GMRES more products than it costs.
struct GaussSeidel {
    order: Vec<u32>,
    blocks: Vec<Split>,
}

impl GaussSeidel {
    /// The order is `priority` descending, then `ties` ascending (none where empty), then by
    /// state index (a unique order). `spare`: an earlier splitting's blocks, whose allocations
    /// are reused.
    fn new(
        k: &Csr,
        gamma: f64,
        priority: &[f64],
        ties: &[u32],
        previous: &[u32],
        mut spare: Vec<Split>,
    ) -> Self {
        let n = k.n_rows;
        let tie = |i: u32| ties.get(i as usize).copied().unwrap_or(0);
        let key = |i: u32| (!ordered_bits(priority[i as usize]), tie(i), i);
        let keyed: Vec<(u64, u32, u32)> = if previous.len() == n {
            let mut keyed: Vec<_> = previous.par_iter().map(|&i| key(i)).collect();
            keyed.par_sort();
            keyed
        } else {
            let mut keyed: Vec<_> = (0..n as u32).into_par_iter().map(key).collect();
            keyed.par_sort_unstable();
            keyed
        };
        let order: Vec<u32> = keyed.into_iter().map(|(_, _, i)| i).collect();
        let mut pos = vec![0u32; n];
        for (i, &s) in order.iter().enumerate() {
            pos[s as usize] = i as u32;
        }
        spare.resize_with(n.div_ceil(SPLIT_BLOCK), Split::default);
        let blocks: Vec<Split> = order
            .par_chunks(SPLIT_BLOCK)
            .zip(spare)
            .enumerate()
            .map(|(blk, (states, part))| {
                split_block(k, gamma, &pos, blk * SPLIT_BLOCK, states, part)
            })
            .collect();
        GaussSeidel { order, blocks }
    }

    /// `y = M^{-1} z`: forward `(I - gamma (D + L)) y = z`, then backward.
    fn apply(&self, z: &[f64], y: &mut [f64]) {
        let mut i = 0;
        for part in &self.blocks {
            for (o, &inv) in part.inv_diag.iter().enumerate() {
                let s = self.order[i] as usize;
                y[s] = part.lower.row_sum(o, z[s], y) * inv;
                i += 1;
            }
        }
        // y <- (D - U)^{-1} D y, backwards.
        for part in self.blocks.iter().rev() {
            for (o, &inv) in part.inv_diag.iter().enumerate().rev() {
                i -= 1;
                let s = self.order[i] as usize;
                y[s] = part.upper.row_sum(o, y[s] / inv, y) * inv;
            }
        }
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
fn gmres_cycle(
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
        // Between slices of products the caller's thread polls for an interrupt (one cycle
        // on 10^7 states takes seconds); within a slice the products run in the pool in one
        // go, as each `exec.run` from the caller's thread is a round trip (two wake-ups).
        // One round trip a product cost RCPG's evaluations on 10^4 states about a tenth.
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
struct Cycle {
    converged: bool,
    /// Products, the residual's included.
    used: usize,
    /// Residual norms at the start and the end of the cycle.
    start: f64,
    end: f64,
    /// Krylov steps taken.
    steps: usize,
}

impl Cycle {
    /// The average factor by which one product shrank the residual.
    fn rate(&self) -> f64 {
        (self.end / self.start).powf(1.0 / self.steps.max(1) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A conveyor of `n` states towards the absorbing state `n - 1`: forward with 0.8, stay
    /// with 0.1, back with 0.1 (state 0 stays instead). Slowly mixing for gamma near 1.
    fn conveyor(n: usize) -> Csr {
        let rows = (0..n)
            .map(|s| match s {
                0 => vec![(0, 0.2), (1, 0.8)],
                s if s == n - 1 => vec![(s as u32, 1.0)],
                s => vec![(s as u32 - 1, 0.1), (s as u32, 0.1), (s as u32 + 1, 0.8)],
            })
            .collect();
        Csr::from_rows(n, rows)
    }

    /// The Thomas algorithm for the tridiagonal `(I - gamma K) x = b`: an independent direct
    /// solve.
    fn thomas(k: &Csr, gamma: f64, b: &[f64]) -> Vec<f64> {
        let n = b.len();
        let (mut lo, mut di, mut up) = (vec![0.0; n], vec![1.0; n], vec![0.0; n]);
        for i in 0..n {
            let (a, z) = (k.indptr[i] as usize, k.indptr[i + 1] as usize);
            for (&c, &p) in k.indices[a..z].iter().zip(&k.data[a..z]) {
                match c as usize {
                    j if j == i => di[i] -= gamma * p,
                    j if j + 1 == i => lo[i] = -gamma * p,
                    _ => up[i] = -gamma * p,
                }
            }
        }
        let (mut c, mut d) = (vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            let m = di[i] - if i > 0 { lo[i] * c[i - 1] } else { 0.0 };
            c[i] = up[i] / m;
            d[i] = (b[i] - if i > 0 { lo[i] * d[i - 1] } else { 0.0 }) / m;
        }
        let mut x = vec![0.0; n];
        for i in (0..n).rev() {
            x[i] = d[i] - if i + 1 < n { c[i] * x[i + 1] } else { 0.0 };
        }
        x
    }

    fn sup_gap(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// Rewards -1 except at the absorbing end; a guess of the right shape but off by a lot.
    fn problem(n: usize) -> (Vec<f64>, Vec<f64>) {
        let b: Vec<f64> = (0..n)
            .map(|s| if s == n - 1 { 0.0 } else { -1.0 })
            .collect();
        let guess: Vec<f64> = (0..n).map(|s| -((n - 1 - s) as f64).min(500.0)).collect();
        (b, guess)
    }

    /// A policy on an `m x m` grid that walks right, then down, to the absorbing corner, and
    /// slips to each of the three other moves with `0.1 / 3` (a wall keeps the state): the
    /// navigation domain's slowly mixing structure.
    fn walk(m: usize) -> Csr {
        let cell = |i: usize, j: usize| (i * m + j) as u32;
        let rows = (0..m * m)
            .map(|s| {
                let (i, j) = (s / m, s % m);
                if s == m * m - 1 {
                    return vec![(s as u32, 1.0)];
                }
                let moves = [
                    cell(i, (j + 1).min(m - 1)),
                    cell((i + 1).min(m - 1), j),
                    cell(i, j.saturating_sub(1)),
                    cell(i.saturating_sub(1), j),
                ];
                let intended = if j + 1 < m { 0 } else { 1 };
                let mut row: Vec<(u32, f64)> = moves
                    .iter()
                    .enumerate()
                    .map(|(b, &c)| (c, if b == intended { 0.9 } else { 0.1 / 3.0 }))
                    .collect();
                row.sort_by_key(|e| e.0);
                row.dedup_by(|later, kept| {
                    let same = later.0 == kept.0;
                    if same {
                        kept.1 += later.1;
                    }
                    same
                });
                row
            })
            .collect();
        Csr::from_rows(m * m, rows)
    }

    /// `||b - (I - gamma K) x||_inf / (1 - gamma)`: a bound on the error of `x`.
    fn error_bound(k: &Csr, gamma: f64, b: &[f64], x: &[f64]) -> f64 {
        let mut kx = vec![0.0; x.len()];
        k.matvec(x, &mut kx);
        let res = (0..x.len())
            .map(|i| (b[i] - x[i] + gamma * kx[i]).abs())
            .fold(0.0, f64::max);
        res / (1.0 - gamma)
    }

    #[test]
    fn slow_mixing_grid_is_preconditioned_and_needs_few_products() {
        // The pathology of issue 12 at a size the suite affords: the probe sees plain GMRES
        // converge slowly and switches the preconditioner on, which needs fewer products (on
        // the 316 x 316 navigation grid: about 50 against 430 for one evaluation).
        let (m, gamma, tol) = (80, 0.999, 1e-8);
        let k = walk(m);
        let n = m * m;
        let b: Vec<f64> = (0..n)
            .map(|s| if s == n - 1 { 0.0 } else { -1.0 })
            .collect();
        // A guess of the right shape (minus the distance to the corner), as policy iteration's.
        let guess: Vec<f64> = (0..n)
            .map(|s| -((2 * m - 2 - s / m - s % m) as f64))
            .collect();
        let exec = Exec::default();
        let mut adaptive = LinearSolver::default();
        let x = adaptive
            .solve(&k, gamma, &b, guess.clone(), tol, None, &exec)
            .unwrap();
        assert_eq!(adaptive.mode, Mode::Preconditioned);
        assert!(error_bound(&k, gamma, &b, &x) <= tol);
        let mut plain = LinearSolver {
            mode: Mode::Plain,
            ..LinearSolver::default()
        };
        let y = plain.solve(&k, gamma, &b, guess, tol, None, &exec).unwrap();
        assert!(error_bound(&k, gamma, &b, &y) <= tol);
        assert!(sup_gap(&x, &y) <= 2.0 * tol);
        assert!(
            3 * adaptive.matvecs < 2 * plain.matvecs,
            "preconditioned {} vs plain {} products",
            adaptive.matvecs,
            plain.matvecs
        );
    }

    /// The Gauss-Seidel order and splitting do not depend on the order an earlier solve
    /// leaves behind (keys are unique), and each position's two halves are, as sets, the row's
    /// entries towards earlier and towards later positions, the diagonal apart.
    #[test]
    fn gauss_seidel_split_is_the_same_from_any_previous_order() {
        let (k, gamma) = (walk(70), 0.97); // two blocks of positions
        let n = k.n_rows;
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let priority: Vec<f64> = (0..n)
            .map(|s| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                // Ties in one state of three (broken by the state index), the index order
                // (neighbours next to each other) in one of three, random values otherwise.
                match s % 3 {
                    0 => -1.0,
                    1 => -(s as f64),
                    _ => -((x >> 40) as f64),
                }
            })
            .collect();
        let fresh = GaussSeidel::new(&k, gamma, &priority, &[], &[], Vec::new());
        let reversed: Vec<u32> = (0..n as u32).rev().collect();
        let halves = |m: &GaussSeidel| {
            m.blocks
                .iter()
                .map(|b| {
                    let bits = |h: &Half| {
                        let c: Vec<u64> = h.coef.iter().map(|g| g.to_bits()).collect();
                        (h.states.clone(), c, h.ends.clone())
                    };
                    let d: Vec<u64> = b.inv_diag.iter().map(|g| g.to_bits()).collect();
                    (bits(&b.lower), bits(&b.upper), d)
                })
                .collect::<Vec<_>>()
        };
        for previous in [&reversed, &fresh.order] {
            let again = GaussSeidel::new(&k, gamma, &priority, &[], previous, Vec::new());
            assert_eq!(again.order, fresh.order);
            assert_eq!(halves(&again), halves(&fresh));
        }
        // Nor on the allocations it reuses: those of a splitting in another order, and too
        // many or too few blocks of them.
        let other: Vec<f64> = priority.iter().map(|p| -p).collect();
        for blocks in [3, 1] {
            let mut spare = GaussSeidel::new(&k, gamma, &other, &[], &[], Vec::new()).blocks;
            spare.resize_with(blocks, Split::default);
            let reused = GaussSeidel::new(&k, gamma, &priority, &[], &fresh.order, spare);
            assert_eq!(reused.order, fresh.order);
            assert_eq!(halves(&reused), halves(&fresh));
        }
        // The order: priority descending, ties by state.
        for w in fresh.order.windows(2) {
            let (a, b) = (w[0] as usize, w[1] as usize);
            assert!(priority[a] > priority[b] || (priority[a] == priority[b] && a < b));
        }
        // With ranks, equal priorities are ordered by rank, then by state, from any start.
        let ranks: Vec<u32> = (0..n as u32).map(|s| (s * 7) % 5).collect();
        let ranked = GaussSeidel::new(&k, gamma, &priority, &ranks, &[], Vec::new());
        let again = GaussSeidel::new(&k, gamma, &priority, &ranks, &fresh.order, Vec::new());
        assert_eq!(again.order, ranked.order);
        assert_ne!(ranked.order, fresh.order);
        for w in ranked.order.windows(2) {
            let (a, b) = (w[0] as usize, w[1] as usize);
            let key = |s: usize| (-priority[s], ranks[s], s);
            assert!(key(a) < key(b), "{:?} before {:?}", key(a), key(b));
        }
        let mut pos = vec![0; n];
        for (i, &s) in fresh.order.iter().enumerate() {
            pos[s as usize] = i;
        }
        for (i, &s) in fresh.order.iter().enumerate() {
            let (b, o) = (i / SPLIT_BLOCK, i % SPLIT_BLOCK);
            let part = &fresh.blocks[b];
            let side = |h: &Half| {
                let (lo, hi) = (
                    if o == 0 { 0 } else { h.ends[o - 1] as usize },
                    h.ends[o] as usize,
                );
                let mut e: Vec<u32> = h.states[lo..hi].to_vec();
                e.sort_unstable();
                e
            };
            let (lo, hi) = (
                k.indptr[s as usize] as usize,
                k.indptr[s as usize + 1] as usize,
            );
            let row = &k.indices[lo..hi];
            let want = |earlier: bool| -> Vec<u32> {
                let mut e: Vec<u32> = row
                    .iter()
                    .copied()
                    .filter(|&c| c != s && (pos[c as usize] < i) == earlier)
                    .collect();
                e.sort_unstable();
                e
            };
            assert_eq!(side(&part.lower), want(true), "position {i}");
            assert_eq!(side(&part.upper), want(false), "position {i}");
            let self_p: f64 = row
                .iter()
                .zip(&k.data[lo..hi])
                .filter(|e| *e.0 == s)
                .map(|e| *e.1)
                .sum();
            assert_eq!(part.inv_diag[o], 1.0 / (1.0 - gamma * self_p));
        }
    }

    #[test]
    fn both_modes_match_the_tridiagonal_direct_solve() {
        let (n, gamma, tol) = (3000, 0.999, 1e-9);
        let k = conveyor(n);
        let (b, guess) = problem(n);
        let exact = thomas(&k, gamma, &b);
        for mode in [Mode::Plain, Mode::Preconditioned] {
            let mut solver = LinearSolver {
                mode,
                ..LinearSolver::default()
            };
            let x = solver.solve(&k, gamma, &b, guess.clone(), tol, None, &Exec::default());
            let gap = sup_gap(&x.unwrap(), &exact);
            assert!(gap <= tol, "{mode:?}: gap {gap}");
        }
    }

    #[test]
    fn fast_mixing_system_stays_plain() {
        // Every row spreads over ten pseudo-random states: mixes in a few steps.
        let n = 3000;
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let rows = (0..n)
            .map(|_| {
                let mut cols: Vec<u32> = (0..10).map(|_| (next() % n) as u32).collect();
                cols.sort_unstable();
                cols.dedup();
                let p = 1.0 / cols.len() as f64;
                cols.into_iter().map(|c| (c, p)).collect()
            })
            .collect();
        let k = Csr::from_rows(n, rows);
        let b: Vec<f64> = (0..n).map(|s| (s % 7) as f64).collect();
        let gamma = 0.99;
        let mut solver = LinearSolver::default();
        let x = solver
            .solve(&k, gamma, &b, vec![0.0; n], 1e-9, None, &Exec::default())
            .unwrap();
        assert_eq!(solver.mode, Mode::Plain);
        assert!(error_bound(&k, gamma, &b, &x) <= 1e-9);
    }

    #[test]
    fn preconditioned_solve_does_not_depend_on_the_thread_count() {
        let gamma = 0.99;
        let k = walk(64);
        let b: Vec<f64> = (0..k.n_rows).map(|s| -((s % 5) as f64)).collect();
        let guess = b.clone();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let exec = Exec::new(Some(&pool), None);
            let mut solver = LinearSolver::default();
            let x = solver.solve(&k, gamma, &b, guess.clone(), 1e-10, None, &exec);
            (x.unwrap(), solver.mode)
        };
        let (one, mode) = run(1);
        assert_eq!(mode, Mode::Preconditioned);
        let two = run(2);
        assert_eq!(one, two.0);
        assert!(error_bound(&k, gamma, &b, &one) <= 1e-10);
    }

    #[test]
    fn small_systems_through_gmres_match_the_dense_lu() {
        // The sparse path forced on a small system, against the dense LU of the same system.
        let n = 300;
        let k = conveyor(n);
        let (b, guess) = problem(n);
        let mut solver = LinearSolver {
            dense_max: 0,
            ..LinearSolver::default()
        };
        let x = solver
            .solve(&k, 0.95, &b, guess, 1e-10, None, &Exec::default())
            .unwrap();
        assert!(solver.matvecs > 0);
        assert!(sup_gap(&x, &dense_lu(&k, 0.95, &b)) <= 1e-10);
    }
}
