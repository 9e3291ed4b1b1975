//! [`super::WeightedL1::value`] on several rows at once, one row per lane.
//!
//! On a row of ten entries the dual's passes are chains of dependent operations (a running
//! minimum, two running sums), so a single row waits on latency, not on arithmetic. Solving
//! `DUAL_LANES` rows side by side (a state's actions, in a sweep) gives the processor that many
//! independent chains, and the lane loops vectorise. Each lane performs exactly the scalar
//! solve's operations in the scalar solve's order (same sums, same tests, same number of
//! steps: a lane that has finished is frozen while the others go on), so every value is
//! bit-identical to [`super::WeightedL1::value`] on that row alone.
use super::f64x4::F4;
use super::DUAL_STEPS;

/// How many rows [`weighted_l1_values`] solves together.
pub const DUAL_LANES: usize = 4;

/// One `f64` per lane.
pub type Lanes = [f64; DUAL_LANES];

#[inline(always)]
fn each<T>(f: impl FnMut(usize) -> T) -> [T; DUAL_LANES] {
    std::array::from_fn(f)
}

/// [`super::WeightedL1::value`] of `DUAL_LANES` rows: lane `l` is the row with entries
/// `pbar[j][l]`, `z[j][l]`, `w[j][l]` (`j < pbar.len()`) and budget `psi[l]`. Rows of
/// different lengths are padded to the longest with copies of their first entry's `z` and
/// `w` and `pbar = 0`, which changes no sum, minimum or test of the solve. Unused lanes
/// may hold any finite row (a copy of another lane, for example). `None` where the scalar
/// solve returns `None`.
pub fn weighted_l1_values(
    psi: Lanes,
    pbar: &[Lanes],
    z: &[Lanes],
    w: &[Lanes],
) -> [Option<f64>; DUAL_LANES] {
    assert!(
        !pbar.is_empty() && z.len() == pbar.len() && w.len() == pbar.len(),
        "rows of equal, positive length"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(
            psi: Lanes,
            pbar: &[Lanes],
            z: &[Lanes],
            w: &[Lanes],
        ) -> [Option<f64>; DUAL_LANES] {
            // The kernels compiled for AVX2, called from code compiled for it.
            values_with(
                psi,
                pbar,
                z,
                w,
                |psi, pbar, z, w| first_passes_avx2(psi, pbar, z, w),
                |psi, nominal, lam, pbar, z, w| pieces_avx2(psi, nominal, lam, pbar, z, w),
            )
        }
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { avx2(psi, pbar, z, w) };
    }
    values_with(psi, pbar, z, w, first_passes, pieces)
}

/// The scalar solve's first passes on every lane: `(zmin, zmax, wmin, w_recv, mass, nominal,
/// slope0)`, with `w_recv` the weight of the cheapest minimiser of `z` and `slope0` the
/// dual's right derivative at 0.
#[inline(always)]
fn first_passes(psi: Lanes, pbar: &[Lanes], z: &[Lanes], w: &[Lanes]) -> [Lanes; 7] {
    let (mut zmin, mut zmax, mut wmin, mut w_recv) = (z[0], z[0], w[0], w[0]);
    let (mut mass, mut nominal) = ([0.0; DUAL_LANES], [0.0; DUAL_LANES]);
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        for l in 0..DUAL_LANES {
            mass[l] += pj[l];
            nominal[l] += pj[l] * zj[l];
            wmin[l] = wmin[l].min(wj[l]);
            zmax[l] = zmax[l].max(zj[l]);
            // `|` and `&`, not `||` and `&&`: the same test, without a branch.
            let better = (zj[l] < zmin[l]) | ((zj[l] == zmin[l]) & (wj[l] < w_recv[l]));
            zmin[l] = if better { zj[l] } else { zmin[l] };
            w_recv[l] = if better { wj[l] } else { w_recv[l] };
        }
    }
    let mut slope0 = each(|l| -psi[l]);
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        for l in 0..DUAL_LANES {
            // A 0/1 factor for the scalar select: the same sum, as `pj (wj + w_recv)` is
            // finite and not negative (0 times it is +0).
            let donates = f64::from(u8::from(zj[l] > zmin[l]));
            slope0[l] += donates * (pj[l] * (wj[l] + w_recv[l]));
        }
    }
    [zmin, zmax, wmin, w_recv, mass, nominal, slope0]
}

/// The dual's piece at `lam` on every lane, `(intercept, slope)`: the scalar solve's
/// `piece`, with the receiver's `z` and `w` carried instead of its index (the same values).
#[inline(always)]
fn pieces(
    psi: Lanes,
    nominal: Lanes,
    lam: Lanes,
    pbar: &[Lanes],
    z: &[Lanes],
    w: &[Lanes],
) -> (Lanes, Lanes) {
    let (mut c, mut z_r, mut w_r) = ([f64::INFINITY; DUAL_LANES], z[0], w[0]);
    for (zk, wk) in z.iter().zip(w) {
        for l in 0..DUAL_LANES {
            let t = zk[l] + lam[l] * wk[l];
            let better = t < c[l];
            c[l] = if better { t } else { c[l] };
            z_r[l] = if better { zk[l] } else { z_r[l] };
            w_r[l] = if better { wk[l] } else { w_r[l] };
        }
    }
    let (mut moved, mut slope) = ([0.0; DUAL_LANES], each(|l| -psi[l]));
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        for l in 0..DUAL_LANES {
            let gives = f64::from(u8::from(c[l] + lam[l] * wj[l] < zj[l]));
            moved[l] += gives * (pj[l] * (z_r[l] - zj[l]));
            slope[l] += gives * (pj[l] * (wj[l] + w_r[l]));
        }
    }
    (each(|l| nominal[l] + moved[l]), slope)
}

/// [`first_passes`] with AVX2 intrinsics (the same values: the receiver's test as masks, the
/// donors' terms selected by `and` as in [`pieces_avx2`]; `min` and `max` of the weights and
/// of `z` differ from `f64`'s only in the sign of a zero result, and `zmax` is read only
/// where it differs from `zmin`, `wmin` only where it is positive).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn first_passes_avx2(psi: Lanes, pbar: &[Lanes], z: &[Lanes], w: &[Lanes]) -> [Lanes; 7] {
    use std::arch::x86_64::*;
    // SAFETY: a `Lanes` is four f64, one unaligned vector.
    let load = |x: &Lanes| unsafe { _mm256_loadu_pd(x.as_ptr()) };
    let (mut zmin, mut zmax, mut wmin, mut w_recv) =
        (load(&z[0]), load(&z[0]), load(&w[0]), load(&w[0]));
    let (mut mass, mut nominal) = (_mm256_setzero_pd(), _mm256_setzero_pd());
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (load(pj), load(zj), load(wj));
        mass = _mm256_add_pd(mass, pj);
        nominal = _mm256_add_pd(nominal, _mm256_mul_pd(pj, zj));
        wmin = _mm256_min_pd(wj, wmin);
        zmax = _mm256_max_pd(zj, zmax);
        let lower = _mm256_cmp_pd::<_CMP_LT_OQ>(zj, zmin);
        let tie = _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_EQ_OQ>(zj, zmin),
            _mm256_cmp_pd::<_CMP_LT_OQ>(wj, w_recv),
        );
        let better = _mm256_or_pd(lower, tie);
        zmin = _mm256_blendv_pd(zmin, zj, better);
        w_recv = _mm256_blendv_pd(w_recv, wj, better);
    }
    let mut slope0 = _mm256_sub_pd(_mm256_setzero_pd(), load(&psi));
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (load(pj), load(zj), load(wj));
        let donates = _mm256_cmp_pd::<_CMP_GT_OQ>(zj, zmin);
        let term = _mm256_mul_pd(pj, _mm256_add_pd(wj, w_recv));
        slope0 = _mm256_add_pd(slope0, _mm256_and_pd(donates, term));
    }
    let mut out = [[0.0; DUAL_LANES]; 7];
    for (o, x) in out
        .iter_mut()
        .zip([zmin, zmax, wmin, w_recv, mass, nominal, slope0])
    {
        // SAFETY: `o` is four f64, one unaligned vector.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), x) };
    }
    out
}

/// [`pieces`] with AVX2 intrinsics: the donor test's mask selects each term (`and`) where the
/// portable code multiplies by a 0/1 factor. The sums are the same: a term is finite, so the
/// factor 0 makes it a zero, and adding a zero of either sign leaves a sum that is never
/// `-0` unchanged (both sums start at `+0` or at `-psi`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pieces_avx2(
    psi: Lanes,
    nominal: Lanes,
    lam: Lanes,
    pbar: &[Lanes],
    z: &[Lanes],
    w: &[Lanes],
) -> (Lanes, Lanes) {
    use std::arch::x86_64::*;
    // SAFETY: a `Lanes` is four f64, one unaligned vector.
    let load = |x: &Lanes| unsafe { _mm256_loadu_pd(x.as_ptr()) };
    let lam = load(&lam);
    let (mut c, mut z_r, mut w_r) = (_mm256_set1_pd(f64::INFINITY), load(&z[0]), load(&w[0]));
    for (zk, wk) in z.iter().zip(w) {
        let (zk, wk) = (load(zk), load(wk));
        let t = _mm256_add_pd(zk, _mm256_mul_pd(lam, wk));
        let better = _mm256_cmp_pd::<_CMP_LT_OQ>(t, c);
        c = _mm256_blendv_pd(c, t, better);
        z_r = _mm256_blendv_pd(z_r, zk, better);
        w_r = _mm256_blendv_pd(w_r, wk, better);
    }
    let (mut moved, mut slope) = (
        _mm256_setzero_pd(),
        _mm256_sub_pd(_mm256_setzero_pd(), load(&psi)),
    );
    for ((pj, zj), wj) in pbar.iter().zip(z).zip(w) {
        let (pj, zj, wj) = (load(pj), load(zj), load(wj));
        let gives = _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_add_pd(c, _mm256_mul_pd(lam, wj)), zj);
        let term_z = _mm256_mul_pd(pj, _mm256_sub_pd(z_r, zj));
        let term_w = _mm256_mul_pd(pj, _mm256_add_pd(wj, w_r));
        moved = _mm256_add_pd(moved, _mm256_and_pd(gives, term_z));
        slope = _mm256_add_pd(slope, _mm256_and_pd(gives, term_w));
    }
    let moved = _mm256_add_pd(load(&nominal), moved);
    let mut out = ([0.0; DUAL_LANES], [0.0; DUAL_LANES]);
    // SAFETY: each output is four f64, one unaligned vector.
    unsafe {
        _mm256_storeu_pd(out.0.as_mut_ptr(), moved);
        _mm256_storeu_pd(out.1.as_mut_ptr(), slope);
    }
    out
}

/// The solve on every lane, with `pieces` the dual's piece at each lane's `lam`.
#[inline(always)]
fn values_with(
    psi: Lanes,
    pbar: &[Lanes],
    z: &[Lanes],
    w: &[Lanes],
    first_passes: impl Fn(Lanes, &[Lanes], &[Lanes], &[Lanes]) -> [Lanes; 7],
    pieces: impl Fn(Lanes, Lanes, Lanes, &[Lanes], &[Lanes], &[Lanes]) -> (Lanes, Lanes),
) -> [Option<f64>; DUAL_LANES] {
    let [zmin, zmax, wmin, _, mass, nominal, slope0] = first_passes(psi, pbar, z, w).map(F4);
    // The scalar solve's state and tests on `F4` lanes: masks and selects, so that the step
    // between the passes is vector instructions (no conversions between masks and bools).
    let c = F4::splat;
    let hi = (zmax - zmin) / (c(2.0) * wmin);
    // The vertex where nothing is worth moving at lam = 0; an unbounded bracket defers.
    let mut found = slope0.le(c(0.0));
    let mut value = zmin * mass;
    let mut active = !found & hi.finite();
    let (mut a, mut ia, mut sa) = (c(0.0), value, slope0);
    let (mut b, mut ib, mut sb) = (hi, nominal, -F4(psi));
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
        let (i, slope) = pieces(psi, nominal.0, lam.0, pbar, z, w);
        let (i, slope) = (F4(i), F4(slope));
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
    each(|l| (found.0[l] != 0).then_some(value.0[l]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 kernels (what [`weighted_l1_values`] runs here) give the portable kernels'
    /// bits, on rows with ties in `z + lam w` (integer `z`, weights from a few levels),
    /// padding and budgets from 0 past the vertex.
    #[test]
    fn weighted_l1_values_in_avx2_equal_the_portable_solve() {
        let mut next = crate::testing::uniform(0x2545_f491_4f6c_dd1du64);
        let mut solved = 0;
        for case in 0..4000 {
            let n = 1 + case % 16;
            let (mut pbar, mut z, mut w) = (
                vec![[0.0; DUAL_LANES]; n],
                vec![[0.0; DUAL_LANES]; n],
                vec![[0.0; DUAL_LANES]; n],
            );
            for l in 0..DUAL_LANES {
                let len = 1 + (case + 3 * l) % n;
                let mass: Vec<f64> = (0..len).map(|_| next()).collect();
                let total: f64 = mass.iter().sum();
                for j in 0..n {
                    let k = if j < len { j } else { 0 };
                    pbar[j][l] = if j < len { mass[j] / total } else { 0.0 };
                    if j < len {
                        z[j][l] = if case % 2 == 0 {
                            (next() * 5.0).floor()
                        } else {
                            next()
                        };
                        w[j][l] = [0.5, 1.0, 2.0][(next() * 3.0) as usize % 3];
                    } else {
                        (z[j][l], w[j][l]) = (z[k][l], w[k][l]);
                    }
                }
            }
            let psi: Lanes = std::array::from_fn(|l| [0.0, 0.05, 0.4, 3.0][(case + l) % 4]);
            let fast = weighted_l1_values(psi, &pbar, &z, &w);
            let portable = values_with(psi, &pbar, &z, &w, first_passes, pieces);
            for l in 0..DUAL_LANES {
                assert_eq!(
                    fast[l].map(f64::to_bits),
                    portable[l].map(f64::to_bits),
                    "case {case} lane {l}"
                );
                solved += usize::from(fast[l].is_some());
            }
        }
        assert!(solved > 3000 * DUAL_LANES, "{solved} solved");
    }
}
