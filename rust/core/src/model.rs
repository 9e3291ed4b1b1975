//! Borrowed, validated views of a robust constrained MDP.
//!
//! Nothing here copies the caller's arrays: a [`Model`] borrows them, checks them once in
//! [`Model::new`], and every kernel reads them in place.
//!
//! Layout: the nominal kernel `pbar` is an `(S*A) x S` matrix whose row `s*A + a` is
//! `pbar[s, a, :]`, stored dense (row-major) or as CSR with sorted, unique column indices.
//! A reward is either per state-action (`S*A` entries) or per transition, in the kernel's own
//! layout (`S*A*S` dense entries, or one entry per stored CSR entry; transitions outside the
//! pattern then earn 0).
use crate::error::{Error, Result};
use crate::validate::{check_finite, check_l1_weights, check_len, check_row};

/// The nominal transition kernel.
#[derive(Clone, Copy, Debug)]
pub enum Kernel<'a> {
    /// Row-major `(S*A) x S`.
    Dense(&'a [f64]),
    /// CSR `(S*A) x S`, column indices sorted and unique within each row.
    Sparse {
        indptr: &'a [u64],
        indices: &'a [u32],
        data: &'a [f64],
    },
}

/// A reward (or constraint reward) array.
#[derive(Clone, Copy, Debug)]
pub enum Reward<'a> {
    /// `(S, A)`, row-major.
    StateAction(&'a [f64]),
    /// Per transition, in the kernel's layout.
    Transition(&'a [f64]),
}

/// The L1 budget `psi` (s,a-rectangular sets) or `kappa` (s-rectangular sets).
#[derive(Clone, Copy, Debug)]
pub enum Budget<'a> {
    Uniform(f64),
    /// `(S, A)`, row-major.
    PerStateAction(&'a [f64]),
    /// `(S,)`: one budget per state (shared by its actions when the sets are s-rectangular).
    PerState(&'a [f64]),
}

/// How the budgets couple the rows of a state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rectangular {
    /// One set per row `(s, a)`: nature answers each action on its own.
    StateAction,
    /// One budget per state shared by its actions, `sum_a ||p_a - pbar_a|| <= kappa_s` (see
    /// [`crate::srect`]); optimal policies are randomised. L1, weighted L1 and L-infinity.
    State,
}

/// The s,a-rectangular set around each nominal row (its budget is the model's [`Budget`]).
#[derive(Clone, Copy, Debug)]
pub enum Ambiguity<'a> {
    /// `||p - pbar||_1 <= psi`: the paper's set.
    L1,
    /// `sum_j w_j |p_j - pbar_j| <= psi`, weights `> 0` in the kernel's layout (`S*A*S` dense
    /// entries, or one per stored CSR entry), or for a dense kernel `S` weights, one per next
    /// state, shared by every row (see [`Model::dense_weights`]). A sparse kernel in simplex
    /// support takes one per stored entry followed by `S` more, one per next state, for the
    /// states off each row's pattern.
    WeightedL1(&'a [f64]),
    /// `|p_j - pbar_j| <= psi` for every `j`.
    Linf,
    /// `lower_j <= p_j <= upper_j` for every `j` (the interval-MDP convention), bounds in the
    /// kernel's layout like [`Ambiguity::WeightedL1`]'s weights, `0 <= lower <= pbar <= upper
    /// <= 1`. The bounds alone define the set: the budget is not read, and the model is robust
    /// whatever it is (see [`Model::is_nominal`]).
    Bounds { lower: &'a [f64], upper: &'a [f64] },
    /// `KL(p || pbar) <= psi`; nature keeps `pbar`'s support whatever [`Support`] says.
    Kl,
    /// The penalised KL nature (the KL setting of Kitamura et al., ICLR 2025): the budget is
    /// a temperature `tau >= 0` and nature minimises `p . v + tau KL(p || pbar)`, so a row's
    /// value is `r + gamma (-tau log sum_j pbar_j exp(-v_j / tau))`, the penalised minimum
    /// (see [`crate::ambiguity::KlPenalty`]). `tau = 0` is the plain minimum over `pbar`'s
    /// support; no `tau` gives the nominal model (it is robust whatever the budget, see
    /// [`Model::is_nominal`]). Nature keeps `pbar`'s support whatever [`Support`] says.
    KlPenalty,
    /// `||p - pbar||_2 <= psi` (see [`crate::ambiguity::L2`]). A sparse kernel needs
    /// [`Support::Nominal`] (in the simplex, ties among the states off the pattern would share
    /// the mass, so every state would be a candidate of every row).
    L2,
    /// Burg entropy `sum_j pbar_j log(pbar_j / p_j) <= psi`, i.e. `KL(pbar || p)` (see
    /// [`crate::ambiguity::Burg`]); nature keeps `pbar`'s support whatever [`Support`] says.
    Burg,
}

/// Where nature may move probability mass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Support {
    /// Anywhere in the simplex: the paper's set.
    Simplex,
    /// Only to states in the nominal support: nonzero entries (dense) or stored entries (sparse).
    Nominal,
}

/// One row `s*A + a` of the nominal kernel.
#[derive(Clone, Copy, Debug)]
pub enum RowView<'a> {
    /// All `S` probabilities.
    Dense(&'a [f64]),
    /// The stored entries; `lo` is the row's offset in the CSR arrays (per-transition rewards
    /// are indexed by it).
    Sparse {
        cols: &'a [u32],
        vals: &'a [f64],
        lo: usize,
    },
}

/// A validated robust constrained MDP.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    pub n_states: usize,
    pub n_actions: usize,
    pub kernel: Kernel<'a>,
    pub r: Reward<'a>,
    pub d: Option<Reward<'a>>,
    pub budget: Budget<'a>,
    pub gamma: f64,
    pub support: Support,
    pub ambiguity: Ambiguity<'a>,
    pub rectangular: Rectangular,
    /// Potential-based shaping of `r`, if any (see [`Shaping`]).
    pub shaping_r: Option<Shaping<'a>>,
    /// The same for `d` (the paper's Lyapunov stability cost `d_s = -(V(s') - V(s))` is the
    /// shaping of a zero `d` with `next = 1`).
    pub shaping_d: Option<Shaping<'a>>,
}

/// Which reward a [`Shaping`] applies to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Reward,
    Constraint,
}

/// Shaping of the reward `r` by a potential `phi` (paper, eq. "shape_reward"):
/// `r(s, a, s') + phi(s) - next * phi(s')`. `next = 1` is the paper's Lyapunov form
/// `f = -(V(s') - V(s))`; `next = gamma` is the discounted potential form of Ng et al. (1999),
/// which leaves optimal policies unchanged. Either way `z = r' + gamma v` orders next states
/// like `gamma v - next * phi`, so a sweep still sorts once.
#[derive(Clone, Copy, Debug)]
pub struct Shaping<'a> {
    pub phi: &'a [f64],
    pub next: f64,
}

/// Which reward a computation uses: `w_r * r + w_d * d` (the Lagrangian `r + lam * d`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    pub w_r: f64,
    pub w_d: f64,
}

impl Weights {
    pub fn lagrangian(lam: f64) -> Self {
        Weights { w_r: 1.0, w_d: lam }
    }
    pub fn reward() -> Self {
        Weights { w_r: 1.0, w_d: 0.0 }
    }
    pub fn constraint() -> Self {
        Weights { w_r: 0.0, w_d: 1.0 }
    }
}

impl<'a> Model<'a> {
    /// Validates and builds a model. Errors name the offending argument (and row).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n_states: usize,
        n_actions: usize,
        kernel: Kernel<'a>,
        r: Reward<'a>,
        d: Option<Reward<'a>>,
        budget: Budget<'a>,
        gamma: f64,
        support: Support,
    ) -> Result<Self> {
        if n_states == 0 {
            return Err(Error::invalid("P", "expected at least one state"));
        }
        if n_actions == 0 {
            return Err(Error::invalid("P", "expected at least one action"));
        }
        if n_states > u32::MAX as usize {
            return Err(Error::invalid("P", "at most 2^32 - 1 states are supported"));
        }
        let rows = n_states
            .checked_mul(n_actions)
            .ok_or_else(|| Error::invalid("P", "S * A overflows"))?;
        // gamma = 1 is valid for finite-horizon problems; the infinite-horizon solvers check
        // gamma < 1 themselves (`Model::check_discounted`).
        if !(0.0..=1.0).contains(&gamma) {
            return Err(Error::invalid(
                "gamma",
                format!("expected 0 <= gamma <= 1, got {gamma}"),
            ));
        }
        let model = Model {
            n_states,
            n_actions,
            kernel,
            r,
            d,
            budget,
            gamma,
            support,
            ambiguity: Ambiguity::L1,
            rectangular: Rectangular::StateAction,
            shaping_r: None,
            shaping_d: None,
        };
        model.check_kernel(rows)?;
        model.check_reward("r", &r)?;
        if let Some(d) = &d {
            model.check_reward("d", d)?;
        }
        match budget {
            Budget::Uniform(psi) => {
                if !(psi.is_finite() && psi >= 0.0) {
                    return Err(Error::invalid(
                        "budget",
                        format!("expected a finite number >= 0, got {psi}"),
                    ));
                }
            }
            Budget::PerStateAction(psi) => {
                check_len("budget", psi.len(), rows, "one per state-action pair")?;
                check_finite("budget", psi)?;
                if let Some(j) = psi.iter().position(|&x| x < 0.0) {
                    return Err(Error::invalid(
                        "budget",
                        format!(
                            "entry (s={}, a={}) is negative",
                            j / n_actions,
                            j % n_actions
                        ),
                    ));
                }
            }
            Budget::PerState(psi) => {
                check_len("budget", psi.len(), n_states, "one per state")?;
                check_finite("budget", psi)?;
                if let Some(s) = psi.iter().position(|&x| x < 0.0) {
                    return Err(Error::invalid("budget", format!("entry {s} is negative")));
                }
            }
        }
        Ok(model)
    }

    fn check_kernel(&self, rows: usize) -> Result<()> {
        let s = self.n_states;
        let row_err = |row: usize, msg: String| {
            Error::invalid(
                "P",
                format!(
                    "row (s={}, a={}): {msg}",
                    row / self.n_actions,
                    row % self.n_actions
                ),
            )
        };
        match self.kernel {
            Kernel::Dense(p) => {
                let cells = rows
                    .checked_mul(s)
                    .ok_or_else(|| Error::invalid("P", "S * A * S overflows"))?;
                check_len("P", p.len(), cells, "S * A * S")?;
                for (row, pr) in p.chunks_exact(s).enumerate() {
                    check_row(pr).map_err(|m| row_err(row, m))?;
                }
            }
            Kernel::Sparse {
                indptr,
                indices,
                data,
            } => {
                check_len("P", indptr.len(), rows + 1, "CSR indptr, S * A + 1")?;
                if indptr[0] != 0 {
                    return Err(Error::invalid("P", "CSR indptr must start at 0"));
                }
                if indptr.windows(2).any(|w| w[1] < w[0]) {
                    return Err(Error::invalid("P", "CSR indptr must be non-decreasing"));
                }
                let nnz = indptr[rows] as usize;
                check_len("P", indices.len(), nnz, "CSR indices, indptr[-1]")?;
                check_len("P", data.len(), nnz, "CSR data, indptr[-1]")?;
                for row in 0..rows {
                    let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                    let cols = &indices[lo..hi];
                    if let Some(&c) = cols.iter().find(|&&c| c as usize >= s) {
                        return Err(row_err(row, format!("column index {c} >= S = {s}")));
                    }
                    if cols.windows(2).any(|w| w[1] <= w[0]) {
                        return Err(row_err(
                            row,
                            "column indices must be sorted and unique (canonical CSR)".into(),
                        ));
                    }
                    check_row(&data[lo..hi]).map_err(|m| row_err(row, m))?;
                }
            }
        }
        Ok(())
    }

    fn check_reward(&self, arg: &'static str, rw: &Reward<'_>) -> Result<()> {
        match *rw {
            Reward::StateAction(x) => {
                check_len(arg, x.len(), self.n_rows(), "S * A")?;
                check_finite(arg, x)
            }
            Reward::Transition(x) => {
                let want = match self.kernel {
                    Kernel::Dense(p) => p.len(),
                    Kernel::Sparse { data, .. } => data.len(),
                };
                check_len(arg, x.len(), want, "one per transition, in P's layout")?;
                check_finite(arg, x)
            }
        }
    }

    /// The kernel's stored probabilities (`S*A*S` dense entries, or the CSR data).
    fn kernel_data(&self) -> &'a [f64] {
        match self.kernel {
            Kernel::Dense(p) => p,
            Kernel::Sparse { data, .. } => data,
        }
    }

    /// The same model with another ambiguity set (validated here, once).
    pub fn with_ambiguity(self, ambiguity: Ambiguity<'a>) -> Result<Self> {
        if let Ambiguity::Bounds { lower, upper } = ambiguity {
            check_bounds(self.kernel_data(), lower, upper)?;
            if matches!(self.kernel, Kernel::Sparse { .. }) && self.support == Support::Simplex {
                return Err(Error::invalid(
                    "support",
                    "bounds on a sparse P are given on P's stored entries only, so nature moves mass within them: pass support='nominal' (store explicit zeros to widen the pattern)",
                ));
            }
        }
        if matches!(ambiguity, Ambiguity::L2)
            && matches!(self.kernel, Kernel::Sparse { .. })
            && self.support == Support::Simplex
        {
            return Err(Error::invalid(
                "support",
                "the L2 set on a sparse P moves mass within P's stored entries: pass support='nominal' (store explicit zeros to widen the pattern; in the simplex every state would be a candidate of every row)",
            ));
        }
        if let Ambiguity::WeightedL1(w) = ambiguity {
            let nnz = self.kernel_data().len();
            let sparse = matches!(self.kernel, Kernel::Sparse { .. });
            if sparse && self.support == Support::Simplex && w.len() == nnz {
                return Err(Error::invalid(
                    "support",
                    "weighted L1 on a sparse P in simplex support needs a weight for every next state, off P's pattern too: pass one weight per next state, shape (S,), or support='nominal'",
                ));
            }
            // Dense kernels also take one weight per next state, shared by every row; sparse
            // ones in simplex support take those after the stored entries' (for the states
            // off each row's pattern).
            let want = match self.kernel {
                Kernel::Dense(_) if w.len() == self.n_states => self.n_states,
                Kernel::Sparse { .. } if self.support == Support::Simplex => nnz + self.n_states,
                _ => nnz,
            };
            check_l1_weights(w, want)?;
        }
        Ok(Model { ambiguity, ..self })
    }

    /// The same model with s-rectangular (or s,a-rectangular) sets. s-rectangular sets take
    /// one budget per state (uniform or [`Budget::PerState`]) and the L1, weighted-L1 or
    /// L-infinity norm, the KL divergence or the L2 distance (summed over the state's
    /// actions); call after [`Model::with_ambiguity`].
    pub fn with_rectangular(self, rectangular: Rectangular) -> Result<Self> {
        if rectangular == Rectangular::State {
            if matches!(self.ambiguity, Ambiguity::Bounds { .. }) {
                return Err(Error::invalid(
                    "bounds",
                    "explicit bounds define s,a-rectangular sets; s-rectangular sets (rectangular='s') take a budget, not bounds",
                ));
            }
            if matches!(self.ambiguity, Ambiguity::Burg) {
                return Err(Error::invalid(
                    "rectangular",
                    "s-rectangular sets (rectangular='s') are implemented for ambiguity 'l1', 'l1w', 'linf', 'kl' and 'l2', not 'burg' (s,a-rectangular only)",
                ));
            }
            if matches!(self.ambiguity, Ambiguity::KlPenalty) {
                return Err(Error::invalid(
                    "rectangular",
                    "s-rectangular sets (rectangular='s') are implemented for ambiguity 'l1', 'l1w', 'linf', 'kl' and 'l2', not 'kl_penalty' (a penalty, not a budget to share)",
                ));
            }
            if let Budget::PerStateAction(_) = self.budget {
                return Err(Error::invalid(
                    "budget",
                    "s-rectangular sets take one budget per state: a float or shape (S,), not (S, A)",
                ));
            }
        }
        Ok(Model {
            rectangular,
            ..self
        })
    }

    /// True when the sets are s-rectangular and some budget is positive.
    pub fn is_s_rectangular(&self) -> bool {
        self.rectangular == Rectangular::State && !self.is_nominal()
    }

    /// The budget `kappa_s` shared by the actions of state `s` (s-rectangular sets).
    #[inline]
    pub fn kappa(&self, s: usize) -> f64 {
        match self.budget {
            Budget::Uniform(k) => k,
            Budget::PerState(k) => k[s],
            Budget::PerStateAction(psi) => psi[s * self.n_actions],
        }
    }

    /// The same model with `r` or `d` shaped by the potential `phi` (see [`Shaping`]).
    pub fn with_shaping(self, target: Target, phi: &'a [f64], next: f64) -> Result<Self> {
        check_len("potential", phi.len(), self.n_states, "one per state")?;
        check_finite("potential", phi)?;
        if !next.is_finite() {
            return Err(Error::invalid(
                "shaping",
                "the next-state coefficient must be finite",
            ));
        }
        if next != 0.0 && self.gamma == 0.0 {
            return Err(Error::invalid(
                "gamma",
                "shaping with a next-state term needs gamma > 0 (the sweep folds it into gamma v)",
            ));
        }
        let sh = Some(Shaping { phi, next });
        match target {
            Target::Reward => Ok(Model {
                shaping_r: sh,
                ..self
            }),
            Target::Constraint if self.d.is_none() => Err(Error::invalid(
                "d",
                "shaping the constraint reward needs a model with d (zeros are fine)",
            )),
            Target::Constraint => Ok(Model {
                shaping_d: sh,
                ..self
            }),
        }
    }

    /// The per-state offset `w_r phi_r(s) + w_d phi_d(s)` and next-state potential
    /// `w_r next_r phi_r + w_d next_d phi_d` of the weighted shaping (None without shaping).
    pub(crate) fn weighted_shaping(&self, w: Weights) -> Option<(Vec<f64>, Vec<f64>)> {
        let parts: Vec<(f64, Shaping<'_>)> = [(w.w_r, self.shaping_r), (w.w_d, self.shaping_d)]
            .into_iter()
            .filter_map(|(wt, sh)| sh.filter(|_| wt != 0.0).map(|sh| (wt, sh)))
            .collect();
        if parts.is_empty() {
            return None;
        }
        let n = self.n_states;
        let (mut offset, mut next) = (vec![0.0; n], vec![0.0; n]);
        for (wt, sh) in parts {
            for s in 0..n {
                offset[s] += wt * sh.phi[s];
                next[s] += wt * sh.next * sh.phi[s];
            }
        }
        Some((offset, next))
    }

    /// Infinite-horizon computations need `gamma < 1`.
    pub fn check_discounted(&self) -> Result<()> {
        if self.gamma < 1.0 {
            return Ok(());
        }
        Err(Error::invalid(
            "gamma",
            "gamma = 1 needs a finite horizon (solve with horizon=T); infinite-horizon solves need gamma < 1",
        ))
    }

    /// The reward `w_r * r + w_d * d` (with `r`'s shaping) of the transition `row -> next`,
    /// `row = s*A + a`; per-transition entries off a sparse pattern earn 0.
    pub fn reward_at(&self, w: Weights, row: usize, next: u32) -> f64 {
        let trans = |rw: &Reward<'_>| match *rw {
            Reward::StateAction(x) => x[row],
            Reward::Transition(x) => match self.kernel {
                Kernel::Dense(_) => x[row * self.n_states + next as usize],
                Kernel::Sparse {
                    indptr, indices, ..
                } => {
                    let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                    match indices[lo..hi].binary_search(&next) {
                        Ok(k) => x[lo + k],
                        Err(_) => 0.0,
                    }
                }
            },
        };
        let s = row / self.n_actions;
        let shaped = |sh: Option<Shaping<'_>>| {
            sh.map_or(0.0, |sh| sh.phi[s] - sh.next * sh.phi[next as usize])
        };
        let mut total = 0.0;
        if w.w_r != 0.0 {
            total += w.w_r * (trans(&self.r) + shaped(self.shaping_r));
        }
        if let (Some(d), true) = (&self.d, w.w_d != 0.0) {
            total += w.w_d * (trans(d) + shaped(self.shaping_d));
        }
        total
    }

    pub fn n_rows(&self) -> usize {
        self.n_states * self.n_actions
    }

    /// Row `row = s*A + a` of the nominal kernel.
    #[inline]
    pub fn row_view(&self, row: usize) -> RowView<'a> {
        match self.kernel {
            Kernel::Dense(p) => {
                let n = self.n_states;
                RowView::Dense(&p[row * n..(row + 1) * n])
            }
            Kernel::Sparse {
                indptr,
                indices,
                data,
            } => {
                let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                RowView::Sparse {
                    cols: &indices[lo..hi],
                    vals: &data[lo..hi],
                    lo,
                }
            }
        }
    }

    /// The budget of row `s*A + a`.
    #[inline]
    pub fn psi(&self, row: usize) -> f64 {
        match self.budget {
            Budget::Uniform(psi) => psi,
            Budget::PerStateAction(psi) => psi[row],
            Budget::PerState(psi) => psi[row / self.n_actions],
        }
    }

    /// True when every budget is zero (and the set is read from the budget, not from explicit
    /// bounds, nor a temperature: the penalised KL nature at `tau = 0` is the plain minimum):
    /// the model is a nominal MDP and no sort is needed.
    pub fn is_nominal(&self) -> bool {
        if matches!(
            self.ambiguity,
            Ambiguity::Bounds { .. } | Ambiguity::KlPenalty
        ) {
            return false;
        }
        match self.budget {
            Budget::Uniform(psi) => psi == 0.0,
            Budget::PerStateAction(psi) | Budget::PerState(psi) => psi.iter().all(|&x| x == 0.0),
        }
    }

    /// Does the weighted reward depend on the next state (then each row sorts on its own)?
    pub fn depends_on_next_state(&self, w: Weights) -> bool {
        let trans = |rw: &Reward<'_>| matches!(rw, Reward::Transition(_));
        (w.w_r != 0.0 && trans(&self.r)) || (w.w_d != 0.0 && self.d.as_ref().is_some_and(trans))
    }

    /// The state-action part of the weighted reward of `row`.
    #[inline]
    pub fn reward_sa(&self, w: Weights, row: usize) -> f64 {
        let part = |rw: &Reward<'_>, wt: f64| match rw {
            Reward::StateAction(x) if wt != 0.0 => wt * x[row],
            _ => 0.0,
        };
        part(&self.r, w.w_r) + self.d.as_ref().map_or(0.0, |d| part(d, w.w_d))
    }

    /// The per-transition part of the weighted reward at storage position `pos` of the kernel.
    #[inline]
    pub fn reward_trans(&self, w: Weights, pos: usize) -> f64 {
        let part = |rw: &Reward<'_>, wt: f64| match rw {
            Reward::Transition(x) if wt != 0.0 => wt * x[pos],
            _ => 0.0,
        };
        part(&self.r, w.w_r) + self.d.as_ref().map_or(0.0, |d| part(d, w.w_d))
    }

    /// The weighted-L1 weights `w` of dense row `row`: its `S` entries of the kernel's layout,
    /// or all of `w` when it holds one weight per next state.
    #[inline]
    pub fn dense_weights<'w>(&self, w: &'w [f64], row: usize) -> &'w [f64] {
        let n = self.n_states;
        if w.len() == n {
            w
        } else {
            &w[row * n..(row + 1) * n]
        }
    }

    /// Checks that `w` only uses rewards the model has.
    pub fn check_weights(&self, w: Weights) -> Result<()> {
        if !w.w_r.is_finite() || !w.w_d.is_finite() {
            return Err(Error::invalid("lam", "expected a finite number"));
        }
        if w.w_d != 0.0 && self.d.is_none() {
            return Err(Error::invalid(
                "d",
                "the model has no constraint reward d, so lam must be 0 and reward 'd' is unavailable",
            ));
        }
        Ok(())
    }
}

/// `0 <= lower <= pbar <= upper <= 1` entrywise, all finite, in the kernel's layout.
fn check_bounds(pbar: &[f64], lower: &[f64], upper: &[f64]) -> Result<()> {
    let what = "one per transition, in P's layout";
    check_len("bounds", lower.len(), pbar.len(), what)?;
    check_len("bounds", upper.len(), pbar.len(), what)?;
    check_finite("bounds", lower)?;
    check_finite("bounds", upper)?;
    for (j, ((&lo, &hi), &p)) in lower.iter().zip(upper).zip(pbar).enumerate() {
        if !(0.0 <= lo && lo <= p && p <= hi && hi <= 1.0) {
            return Err(Error::invalid(
                "bounds",
                format!("entry {j}: expected 0 <= lower <= P <= upper <= 1, got lower {lo}, P {p}, upper {hi}"),
            ));
        }
    }
    Ok(())
}
