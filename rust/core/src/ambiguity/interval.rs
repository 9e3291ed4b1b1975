//! Interval sets `lower <= p <= upper`: the L-infinity ball or explicit bounds.
use super::row_passes::floor;
use super::InnerProblem;
/// `lower <= p <= upper` entrywise: the L-infinity ball `|p_j - pbar_j| <= psi` (bounds
/// `pbar -+ psi` clipped to `[0, 1]`) or explicit bounds (the interval-MDP convention).
#[derive(Clone, Copy, Debug)]
pub enum Interval<'b> {
    Ball { psi: f64 },
    Bounds { lower: &'b [f64], upper: &'b [f64] },
}

impl Interval<'_> {
    #[inline]
    fn bounds(&self, pbar: &[f64], j: usize) -> (f64, f64) {
        match *self {
            Interval::Ball { psi } => ((pbar[j] - psi).max(0.0), (pbar[j] + psi).min(1.0)),
            Interval::Bounds { lower, upper } => (lower[j], upper[j]),
        }
    }
}

impl InnerProblem for Interval<'_> {
    fn uses_order(&self) -> bool {
        true
    }

    /// Every entry at its lower bound (the one pass over the row from memory; mass and value
    /// are then summed over `p` in cache), then the remaining mass to increasing `z`: the
    /// greedy touches only the entries it raises.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        let (mass, mut value) = match *self {
            Interval::Ball { psi } => floor(pbar, z, None, psi, p),
            Interval::Bounds { lower, .. } => floor(pbar, z, Some(lower), 0.0, p),
        };
        let mut rest = 1.0 - mass;
        for &j in order {
            if rest <= 0.0 {
                break;
            }
            let j = j as usize;
            let (lo, hi) = self.bounds(pbar, j);
            let add = (hi - lo).min(rest);
            p[j] += add;
            value += add * z[j];
            rest -= add;
        }
        value
    }
}
