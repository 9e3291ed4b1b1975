//! [`super::WeightedL1::value`] on several rows at once, one row per lane.
//!
//! On a row of ten entries the dual's passes are chains of dependent operations (a running
//! minimum, two running sums), so a single row waits on latency, not on arithmetic. Solving
//! `DUAL_LANES` rows side by side (a state's actions) gives the processor that many
//! independent chains, and the lane loops vectorise. A sweep solves [`WIDE_LANES`] rows at
//! once: the steps between the passes (a division, tests, selects) are a chain too, and two
//! groups of four overlap theirs (`benches/RESULTS.md`). Each lane performs exactly the scalar
//! solve's operations in the scalar solve's order (same sums, same tests, same number of
//! steps: a lane that has finished is frozen while the others go on), so every value is
//! bit-identical to [`super::WeightedL1::value`] on that row alone.
use super::weighted_l1::DUAL_STEPS;
use crate::kernels::{simd_fn, DUAL_LANES, F, F4};

simd_fn!(
    /// [`super::WeightedL1::value`] of `L` rows, `L` a multiple of `DUAL_LANES` (a state's
    /// actions, or [`WIDE_LANES`] for a sweep's rows): lane `l` is the row with entries
    /// `pbar[j][l]`, `z[j][l]`, `w[j][l]` (`j < pbar.len()`) and budget `psi[l]`. Rows of
    /// different lengths are padded to the longest with copies of their first entry's `z` and
    /// `w` and `pbar = 0`, which changes no sum, minimum or test of the solve. Unused lanes may
    /// hold any finite row (a copy of another lane, for example). `None` where the scalar
    /// solve returns `None`.
    pub fn weighted_l1_values<const L: usize>(
        psi: [f64; L],
        pbar: &[[f64; L]],
        z: &[[f64; L]],
        w: &[[f64; L]],
    ) -> [Option<f64>; L]
        => avx2 checked_values
);

/// [`weighted_l1_values`]' checks, then [`values_in_lanes`].
#[inline(always)]
fn checked_values<const L: usize>(
    psi: [f64; L],
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> [Option<f64>; L] {
    // The passes take four lanes at a time (see `pieces`).
    const {
        assert!(
            L > 0 && L % DUAL_LANES == 0,
            "a multiple of DUAL_LANES lanes"
        )
    };
    assert!(
        !pbar.is_empty() && z.len() == pbar.len() && w.len() == pbar.len(),
        "rows of equal, positive length"
    );
    values_in_lanes(psi, pbar, z, w)
}

/// How many rows a sweep solves together by [`weighted_l1_values`]: two states' rows where a
/// state has four actions, so that one state's chain of dependent steps overlaps the
/// other's.
pub const WIDE_LANES: usize = 2 * DUAL_LANES;

/// The scalar solve's first passes on every lane: `(zmin, zmax, wmin, mass, nominal,
/// slope0)`, with `slope0` the dual's right derivative at 0 (the cheapest minimiser of `z`
/// receives). `min` and `max` differ from `f64`'s only in the sign of a zero result: `zmax`
/// is read only where it differs from `zmin`, `wmin` only where it is positive.
#[inline(always)]
fn first_passes<const L: usize>(
    psi: F<L>,
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> [F<L>; 6] {
    let mut out = [F::splat(0.0); 6];
    for h in 0..L / DUAL_LANES {
        let part = first_passes_of(h, quarter(psi, h), pbar, z, w);
        for (o, x) in out.iter_mut().zip(part) {
            o.0[h * DUAL_LANES..(h + 1) * DUAL_LANES].copy_from_slice(&x.0);
        }
    }
    out
}

/// Lanes `4h..4h + 4` of `x`.
#[inline(always)]
fn quarter<const L: usize>(x: F<L>, h: usize) -> F4 {
    F(std::array::from_fn(|l| x.0[h * DUAL_LANES + l]))
}

/// [`first_passes`] on lanes `4h..4h + 4`.
#[inline(always)]
fn first_passes_of<const L: usize>(
    h: usize,
    psi: F4,
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> [F4; 6] {
    let at = |x: &[f64; L]| -> F4 { F(std::array::from_fn(|l| x[h * DUAL_LANES + l])) };
    let (mut zmin, mut zmax, mut wmin, mut w_recv) = (at(&z[0]), at(&z[0]), at(&w[0]), at(&w[0]));
    let (mut mass, mut nominal) = (F::splat(0.0), F::splat(0.0));
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (at(pj), at(zj), at(wj));
        mass = mass + pj;
        nominal = nominal + pj * zj;
        wmin = wj.min(wmin);
        zmax = zj.max(zmax);
        let better = zj.lt(zmin) | (zj.eq(zmin) & wj.lt(w_recv));
        zmin = better.select(zj, zmin);
        w_recv = better.select(wj, w_recv);
    }
    let mut slope0 = -psi;
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (at(pj), at(zj), at(wj));
        // The scalar solve's select as a mask on the term: a term is finite, so where the
        // entry does not donate it becomes +0, which leaves the sum unchanged.
        slope0 = slope0 + zj.gt(zmin).keep(pj * (wj + w_recv));
    }
    [zmin, zmax, wmin, mass, nominal, slope0]
}

/// The dual's piece at `lam` on every lane, `(intercept, slope)`: the scalar solve's
/// `piece`, with the receiver's `z` and `w` carried instead of its index (the same values),
/// and the donor test's mask on each term (see [`first_passes`]; both sums start at `+0`
/// or at `-psi` and are never `-0`, so a `+0` term leaves them unchanged).
#[inline(always)]
fn pieces<const L: usize>(
    psi: F<L>,
    nominal: F<L>,
    lam: F<L>,
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> (F<L>, F<L>) {
    let (mut i, mut slope) = (F::splat(0.0), F::splat(0.0));
    // Four lanes at a time, each in its own loops: eight lanes in one loop need more vector
    // registers than AVX2 has, and the processor overlaps the loops anyway.
    for h in 0..L / DUAL_LANES {
        let q = |x| quarter(x, h);
        let (ih, sh) = pieces_of(h, q(psi), q(nominal), q(lam), pbar, z, w);
        i.0[h * DUAL_LANES..(h + 1) * DUAL_LANES].copy_from_slice(&ih.0);
        slope.0[h * DUAL_LANES..(h + 1) * DUAL_LANES].copy_from_slice(&sh.0);
    }
    (i, slope)
}

/// [`pieces`] on lanes `4h..4h + 4`.
#[inline(always)]
fn pieces_of<const L: usize>(
    h: usize,
    psi: F4,
    nominal: F4,
    lam: F4,
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> (F4, F4) {
    let at = |x: &[f64; L]| -> F4 { F(std::array::from_fn(|l| x[h * DUAL_LANES + l])) };
    let (mut c, mut z_r, mut w_r) = (F::splat(f64::INFINITY), at(&z[0]), at(&w[0]));
    for (zk, wk) in z.iter().zip(w) {
        let (zk, wk) = (at(zk), at(wk));
        let t = zk + lam * wk;
        let better = t.lt(c);
        c = better.select(t, c);
        z_r = better.select(zk, z_r);
        w_r = better.select(wk, w_r);
    }
    let (mut moved, mut slope) = (F::splat(0.0), -psi);
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (at(pj), at(zj), at(wj));
        let gives = (c + lam * wj).lt(zj);
        moved = moved + gives.keep(pj * (z_r - zj));
        slope = slope + gives.keep(pj * (wj + w_r));
    }
    (nominal + moved, slope)
}

/// The solve on every lane.
#[inline(always)]
fn values_in_lanes<const L: usize>(
    psi: [f64; L],
    pbar: &[[f64; L]],
    z: &[[f64; L]],
    w: &[[f64; L]],
) -> [Option<f64>; L] {
    let psi = F(psi);
    let [zmin, zmax, wmin, mass, nominal, slope0] = first_passes(psi, pbar, z, w);
    // The scalar solve's state and tests on `F` lanes: masks and selects, so that the step
    // between the passes is vector instructions (no conversions between masks and bools).
    let c = F::splat;
    let hi = (zmax - zmin) / (c(2.0) * wmin);
    // The vertex where nothing is worth moving at lam = 0; an unbounded bracket defers.
    let mut found = slope0.le(c(0.0));
    let mut value = zmin * mass;
    let mut active = !found & hi.finite();
    let (mut a, mut ia, mut sa) = (c(0.0), value, slope0);
    let (mut b, mut ib, mut sb) = (hi, nominal, -psi);
    let tol = c(64.0 * f64::EPSILON) * zmin.abs().max(zmax.abs());
    for _ in 0..DUAL_STEPS {
        if !active.any() {
            break;
        }
        // `clamp` as `f64::clamp` computes it: the lower end, then the upper.
        let x = (ib - ia) / (sa - sb);
        let x = x.lt(a).select(a, x);
        let lam = x.gt(b).select(b, x);
        let upper = ia + sa * lam;
        let (i, slope) = pieces(psi, nominal, lam, pbar, z, w);
        // The scalar solve's three outcomes (finished lanes keep their state): optimal,
        // stalled by rounding (defer), or a new tangent at one end of the bracket.
        let g = i + slope * lam;
        let stop = active & (g.ge(upper - tol) | slope.eq(c(0.0)));
        let inside = lam.gt(a) & lam.lt(b);
        let go_on = active & !stop & inside;
        let rises = go_on & slope.gt(c(0.0));
        let falls = go_on & !rises;
        value = stop.select(g, value);
        found = found | stop;
        (a, ia, sa) = (
            rises.select(lam, a),
            rises.select(i, ia),
            rises.select(slope, sa),
        );
        (b, ib, sb) = (
            falls.select(lam, b),
            falls.select(i, ib),
            falls.select(slope, sb),
        );
        active = go_on;
    }
    std::array::from_fn(|l| (found.0[l] != 0).then_some(value.0[l]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ambiguity::WeightedL1;

    /// The lanes' solve as compiled without AVX2 (what CPUs without it run) gives each row's
    /// scalar solve bit for bit, with four and with eight lanes, on rows with ties in
    /// `z + lam w` (integer `z`, weights from a few levels), padding and budgets from 0 past
    /// the vertex. (The AVX2 build is checked the same way in `tests/ambiguity.rs`.)
    fn portable_lanes_equal_the_scalar_solve<const L: usize>() {
        let mut next = crate::testing::uniform(0x2545_f491_4f6c_dd1du64);
        let mut solved = 0;
        for case in 0..2000 {
            let n = 1 + case % 16;
            let (mut pbar, mut z, mut w) =
                (vec![[0.0; L]; n], vec![[0.0; L]; n], vec![[0.0; L]; n]);
            let mut rows = Vec::new();
            for l in 0..L {
                let len = 1 + (case + 3 * l) % n;
                let mass: Vec<f64> = (0..len).map(|_| next()).collect();
                let total: f64 = mass.iter().sum();
                let p: Vec<f64> = mass.iter().map(|m| m / total).collect();
                let zl: Vec<f64> = (0..len)
                    .map(|_| {
                        if case % 2 == 0 {
                            (next() * 5.0).floor()
                        } else {
                            next()
                        }
                    })
                    .collect();
                let wl: Vec<f64> = (0..len)
                    .map(|_| [0.5, 1.0, 2.0][(next() * 3.0) as usize % 3])
                    .collect();
                for j in 0..n {
                    let k = if j < len { j } else { 0 };
                    (pbar[j][l], z[j][l], w[j][l]) =
                        (if j < len { p[j] } else { 0.0 }, zl[k], wl[k]);
                }
                rows.push((p, zl, wl));
            }
            let psi: [f64; L] = std::array::from_fn(|l| [0.0, 0.05, 0.4, 3.0][(case + l) % 4]);
            let lanes = values_in_lanes(psi, &pbar, &z, &w);
            for (l, (p, zl, wl)) in rows.iter().enumerate() {
                let own = WeightedL1 { psi: psi[l], w: wl }.value(p, zl);
                assert_eq!(
                    lanes[l].map(f64::to_bits),
                    own.map(f64::to_bits),
                    "case {case} lane {l}"
                );
                solved += usize::from(own.is_some());
            }
        }
        assert!(solved > 1500 * L, "{solved} solved");
    }

    #[test]
    fn portable_four_lanes_equal_the_scalar_solve() {
        portable_lanes_equal_the_scalar_solve::<DUAL_LANES>();
    }

    #[test]
    fn portable_eight_lanes_equal_the_scalar_solve() {
        portable_lanes_equal_the_scalar_solve::<WIDE_LANES>();
    }
}
