//! The value of L-infinity (interval) rows, one row per lane, from the LP dual.
//!
//! For `lo <= p <= up` and `sum p = 1` the dual of `min p . z` is
//! `max_lambda lambda + sum_j min(lo_j (z_j - lambda), up_j (z_j - lambda))`: concave and
//! piecewise linear in `lambda` with its breakpoints at the `z_j`, rising before the first
//! (slope `1 - sum lo >= 0`) and falling after the last (`1 - sum up <= 0`), so its maximum is
//! its largest value at a breakpoint. On a short row that is `n^2` independent terms with no
//! order and no branch, where the greedy from the lower bounds (the minimiser's algorithm,
//! [`super::Interval`]) picks entries in increasing `z` one dependent step at a time.
use crate::kernels::{simd_fn, Lanes, DUAL_LANES};

/// The longest row [`interval_values`] takes.
pub const INTERVAL_LANE_ROW: usize = 16;

simd_fn!(
    /// The interval set's value `min { p . z : lo <= p <= up, sum p = 1 }` of `DUAL_LANES`
    /// rows, with `lo_j = max(pbar_j - psi, 0)` and `up_j = live_j * min(pbar_j + psi, 1)`:
    /// lane `l` is the row with entries `pbar[j][l]`, `z[j][l]` and budget `psi[l]`. Entries
    /// with `live = 0` (padding, to the longest row) add nothing; `live = 1` otherwise. A row's
    /// value does not depend on the other lanes or on its padding, bit for bit (a zero is
    /// returned as `+0`).
    pub fn interval_values(psi: Lanes, pbar: &[Lanes], z: &[Lanes], live: &[Lanes]) -> Lanes
        => avx2 values
);

#[inline(always)]
fn values(psi: Lanes, pbar: &[Lanes], z: &[Lanes], live: &[Lanes]) -> Lanes {
    let n = pbar.len();
    assert!(
        (1..=INTERVAL_LANE_ROW).contains(&n) && z.len() == n && live.len() == n,
        "rows of equal length, 1 to {INTERVAL_LANE_ROW} entries"
    );
    let mut lo = [[0.0; DUAL_LANES]; INTERVAL_LANE_ROW];
    let mut up = [[0.0; DUAL_LANES]; INTERVAL_LANE_ROW];
    for j in 0..n {
        for l in 0..DUAL_LANES {
            // Comparisons, not `max`/`min`: finite operands, and they vectorise.
            let (below, above) = (pbar[j][l] - psi[l], pbar[j][l] + psi[l]);
            lo[j][l] = if below > 0.0 { below } else { 0.0 };
            up[j][l] = live[j][l] * if above < 1.0 { above } else { 1.0 };
        }
    }
    let mut best = [f64::NEG_INFINITY; DUAL_LANES];
    for zk in &z[..n] {
        let mut g = *zk;
        for j in 0..n {
            for l in 0..DUAL_LANES {
                let d = z[j][l] - zk[l];
                let (a, b) = (lo[j][l] * d, up[j][l] * d);
                g[l] += if a < b { a } else { b };
            }
        }
        for l in 0..DUAL_LANES {
            if g[l] > best[l] {
                best[l] = g[l];
            }
        }
    }
    // Padding adds signed zeros, which can only change the sign of a zero result.
    best.map(|x| x + 0.0)
}
