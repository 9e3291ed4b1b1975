//! Inner problems of s,a-rectangular ambiguity sets: for one row,
//!
//! `min { p . z : p in simplex over the row's candidates, p in the set }`,
//!
//! returning the value and the minimiser. A row is given compactly: the candidate next states
//! (those nature may use) with their nominal probabilities `pbar`, their `z`, and `order`, the
//! candidate positions in increasing `(z, position)` order. Sort-based sets ([`InnerProblem::
//! uses_order`]) read `order`, so a sweep whose `z` orders like `v` sorts `v` once and hands every
//! row its restriction of that order; the others ignore it.
//!
//! Sets (see docs in each type): [`L1`], [`WeightedL1`] (Ho, Petrik & Wiesemann, ICML 2018,
//! "Fast Bellman updates for robust MDPs": a homotopy in the budget), [`Interval`] (L-infinity
//! or explicit bounds, greedy), [`Kl`] (Nilim & El Ghaoui 2005: exact one-dimensional dual),
//! [`KlPenalty`] (the penalised KL nature: the Gibbs tilt in closed form; its value is the
//! penalised minimum `p . z + tau KL(p || pbar)`, not `p . z`), [`L2`] (the projection path
//! `proj_simplex(pbar - t z)`, exact on its piecewise-quadratic distance), [`Burg`] (`KL(pbar ||
//! p) <= psi`: a one-dimensional dual by Newton steps).

mod burg;
mod interval;
mod interval_lanes;
mod kl;
mod kl_lanes;
mod kl_penalty;
mod kl_shared;
mod l1;
mod l2;
mod row;
mod row_passes;
mod weighted_l1;
mod weighted_l1_lanes;
mod weighted_l1_shared;
pub use crate::kernels::{Lanes, DUAL_LANES};
pub use burg::Burg;
pub(crate) use burg::{BurgRow, BurgTarget};
pub use interval::Interval;
pub use interval_lanes::{interval_values, INTERVAL_LANE_ROW};
pub use kl::Kl;
pub use kl_lanes::{kl_values, KL_LANE_ROW};
pub use kl_penalty::{KlPenalty, SharedTilt};
pub use kl_shared::SharedKl;
pub use l1::L1;
pub use l2::L2;
pub(crate) use l2::{L2Row, Point as L2Point};
pub use row::{worst_case, RowSet};
pub(crate) use weighted_l1::envelope_layers;
pub(crate) use weighted_l1::lower_envelope;
pub use weighted_l1::WeightedL1;
pub use weighted_l1_lanes::{weighted_l1_values, WIDE_LANES};
pub use weighted_l1_shared::SharedWeightedL1;

/// One set's inner problem on one row.
pub trait InnerProblem {
    /// True when the solution needs `order` (the sweep then supplies a shared or own sort).
    fn uses_order(&self) -> bool;
    /// Writes the minimiser into `p` (length of `pbar`) and returns `p . z`.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64;
}

#[cfg(test)]
mod tests;
