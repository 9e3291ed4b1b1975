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
mod dense;
mod gauss_seidel;
mod gmres;

use crate::csr::Csr;
use crate::error::Result;
use crate::exec::Exec;
use dense::dense_lu;
use gauss_seidel::{GaussSeidel, Split};
use gmres::{gmres_cycle, Workspace};

pub(crate) const DENSE_LU_MAX: usize = 2048;
/// Systems up to this size are always factorised densely (the LU is cheap there).
const DENSE_LU_ALWAYS: usize = 512;
/// Above [`DENSE_LU_ALWAYS`], a dense LU (`n^3 / 3` flops) is chosen only while it costs at most
/// this many products with `K`: a slowly mixing system needs up to a few hundred
/// preconditioned products, a fast one a few dozen, so on sparse rows GMRES is far cheaper
/// (`benches/RESULTS.md`, "Measurements behind the core's choices").
const DENSE_LU_PRODUCTS: f64 = 200.0;
const RESTART: usize = 30;
/// A probe whose residual shrinks by less than this per product switches the preconditioner
/// on (slowly mixing grids probe well above it, random sparse rows far below).
const SLOW_RATE: f64 = 0.7;
/// Length of the plain GMRES cycle that probes how fast the system converges.
const PROBE: usize = 10;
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

#[cfg(test)]
mod tests;
