//! [`super::Kl`] on short rows, several at once, one row per lane.
//!
//! The row-by-row Halley solve ([`super::Kl`]) spends a row of ten entries mostly outside
//! arithmetic: a pass of exponentials over eight entries and a scalar tail of two, horizontal
//! sums, and scalar steps in between. Here `DUAL_LANES` rows (a state's actions, in a sweep)
//! take every pass together, entry by entry across the lanes, so the exponentials and sums
//! vectorise without tails or reductions. The steps between the passes (the Halley step with
//! its logarithm and divisions, the fifth-order step, the start and the tests) are written
//! on [`F4`] with masks and selects, so that they too are vector instructions, not four
//! scalar chains. The solve is the same algorithm (start from the fourth-order expansion of
//! `KL(q_t)`, safeguarded Halley, a fifth-order Taylor step at the end), its exponentials by
//! [`exp_nonpositive_fma`] and its sums with fused multiply-adds (the build for AVX2 and FMA
//! and the portable build give the same bits, tested); a finished lane is frozen while the
//! others go on, and its last tilt is recomputed unchanged at its frozen `t`, so a lane's
//! result never depends on the other lanes. Short rows solved alone take this solve too
//! (their row in every lane), so that a row's value is the same bits whichever way it is
//! computed.
use crate::kernels::{exp_nonpositive_fma, simd_fn, Lanes, DUAL_LANES, F, F4, M4};

/// The largest final step, relative to `min(t, 1 / range)`, that the lanes take by the
/// fifth-order step and a Taylor move of the tilt instead of a pass of exponentials: the
/// step's error is of order `FINE^5 / 6!` of it and the move's `FINE^6 / 6!`, both below
/// rounding. (The row-by-row solve stops at `1e-5` with a third-order move; the larger step
/// spares a group of four rows many a third pass.)
const FINE: f64 = 1e-3;

/// Rows up to this length take [`kl_values`] (longer ones the row-by-row solve).
pub const KL_LANE_ROW: usize = 16;

#[inline(always)]
fn each<T>(f: impl FnMut(usize) -> T) -> [T; DUAL_LANES] {
    std::array::from_fn(f)
}

simd_fn!(
    /// [`super::Kl`]'s value and minimiser for `DUAL_LANES` rows: lane `l` is the row with
    /// entries `pbar[j][l]`, `z[j][l]` (`j < pbar.len() <= KL_LANE_ROW`) and budget
    /// `psi[l] >= 0`. Rows shorter than the longest are padded with `pbar = 0` and any finite
    /// `z` (zeros of `pbar` stay zero). Writes each lane's minimiser into `p` when given.
    pub fn kl_values(psi: Lanes, pbar: &[Lanes], z: &[Lanes], p: Option<&mut [Lanes]>) -> Lanes
        => avx2_fma checked_solve
);

/// [`kl_values`]' checks, then [`solve`] on a tilt on the stack.
#[inline(always)]
fn checked_solve(psi: Lanes, pbar: &[Lanes], z: &[Lanes], p: Option<&mut [Lanes]>) -> Lanes {
    let n = pbar.len();
    assert!(
        (1..=KL_LANE_ROW).contains(&n) && z.len() == n && p.as_ref().is_none_or(|p| p.len() == n),
        "rows of equal length, 1 to {KL_LANE_ROW} entries"
    );
    let mut e = [[0.0; DUAL_LANES]; KL_LANE_ROW];
    let e = &mut e[..n];
    let value = solve(psi, pbar, z, e);
    if let Some(p) = p {
        p.copy_from_slice(e);
    }
    value
}

/// Over `pbar > 0`, per lane: `(min z, max z, sum pbar)`.
#[inline(always)]
fn support_range(pbar: &[Lanes], z: &[Lanes]) -> [Lanes; 3] {
    let c = F4::splat;
    let (mut lo, mut hi, mut mass) = (c(f64::INFINITY), c(f64::NEG_INFINITY), c(0.0));
    for (pj, zj) in pbar.iter().zip(z) {
        let (pj, zj) = (F(*pj), F(*zj));
        let inside = pj.gt(c(0.0));
        // `a < lo ? a : lo`: ties and the outside entries (+inf, -inf) keep the bound.
        lo = inside.select(zj, c(f64::INFINITY)).min(lo);
        hi = inside.select(zj, c(f64::NEG_INFINITY)).max(hi);
        mass = mass + inside.select(pj, c(0.0));
    }
    [lo.0, hi.0, mass.0]
}

/// For `y = z - zmin`, per lane: `[sum pbar y^k for k = 1..=4, pbar's mass on y = 0]`.
#[inline(always)]
fn moments(pbar: &[Lanes], z: &[Lanes], zmin: Lanes) -> [Lanes; 5] {
    let (c, zmin) = (F4::splat, F(zmin));
    let mut m = [c(0.0); 5];
    for (pj, zj) in pbar.iter().zip(z) {
        let (pj, y) = (F(*pj), F(*zj) - zmin);
        let py = pj * y;
        let py2 = py * y;
        m[0] = m[0] + py;
        m[1] = m[1] + py2;
        m[2] = m[2] + py2 * y;
        m[3] = m[3] + py2 * (y * y);
        m[4] = m[4] + y.eq(c(0.0)).select(pj, c(0.0));
    }
    m.map(|x| x.0)
}

/// The tilt `e = pbar exp(-t y)` at each lane's `t` into `e`; per lane `[sum e y^k, k = 0..=5]`.
#[inline(always)]
fn tilt(pbar: &[Lanes], z: &[Lanes], zmin: Lanes, t: Lanes, e: &mut [Lanes]) -> [Lanes; 6] {
    let mut s = [[0.0; DUAL_LANES]; 6];
    for ((pj, zj), ej) in pbar.iter().zip(z).zip(e.iter_mut()) {
        for l in 0..DUAL_LANES {
            let y = zj[l] - zmin[l];
            let el = pj[l] * exp_nonpositive_fma(-t[l] * y);
            ej[l] = el;
            let ey = el * y;
            let ey2 = ey * y;
            let y2 = y * y;
            s[0][l] += el;
            s[1][l] += ey;
            s[2][l] = ey.mul_add(y, s[2][l]);
            s[3][l] = ey.mul_add(y2, s[3][l]);
            s[4][l] = ey2.mul_add(y2, s[4][l]);
            s[5][l] = (ey * y2).mul_add(y2, s[5][l]);
        }
    }
    s
}

/// [`super::series_start`] on every lane, its steps as selects (a lane whose slope fails
/// keeps the quadratic's root, as the scalar function returns it): the same values, and the
/// lanes' divisions and square roots vectorise.
#[inline(always)]
fn series_starts(mass: Lanes, m: &[Lanes; 5], psi: Lanes) -> Lanes {
    let (c, mass, psi) = (F4::splat, F(mass), F(psi));
    let [a, b, cc, d] = [0, 1, 2, 3].map(|i| F(m[i]) / mass);
    let k2 = b - a * a;
    let k3 = cc - c(3.0) * a * b + c(2.0) * a * a * a;
    let k4 = (d - c(4.0) * a * cc + c(6.0) * a * a * b - c(3.0) * a * a * a * a) - c(3.0) * k2 * k2;
    let quadratic = F((c(2.0) * psi / k2).0.map(f64::sqrt));
    let mut t = quadratic;
    let mut failed = M4::splat(false);
    for _ in 0..4 {
        let slope = t * (k2 - t * (k3 - t * k4 / c(2.0)));
        let g = t * t * (k2 / c(2.0) - t * (k3 / c(3.0) - t * k4 / c(8.0))) - psi;
        failed = failed | slope.nan() | slope.le(c(0.0));
        t = failed.select(t, t - g / slope);
    }
    let near = t.gt(c(0.5) * quadratic) & t.lt(c(2.0) * quadratic);
    (!failed & near).select(t, quadratic).0
}

/// [`super::KlHalley`] on every lane, its branches as masks and selects ([`F4`]): a lane's
/// arithmetic and outcome are the scalar step's, and the four lanes' divisions, logarithms
/// and fifth-order steps are one chain of vector instructions instead of four scalar chains
/// one after another. Lanes that are not active keep their state.
struct HalleyLanes {
    t: F4,
    lo: F4,
    hi: F4,
    /// The sum of the tilt at the last `t`.
    mass: F4,
    /// The final fifth-order step, where `has_fine`.
    fine: F4,
    has_fine: M4,
    active: M4,
}

impl HalleyLanes {
    #[inline(always)]
    fn new(start: F4, range: F4, active: M4) -> Self {
        let usable = start.gt(F4::splat(0.0)) & start.finite();
        HalleyLanes {
            t: usable.select(start, F4::splat(1.0) / range),
            lo: F4::splat(0.0),
            hi: F4::splat(f64::INFINITY),
            mass: F4::splat(1.0),
            fine: F4::splat(0.0),
            has_fine: M4::splat(false),
            active,
        }
    }

    /// [`super::KlHalley::step`] on every active lane, from the tilts' sums `s[k] = sum e y^k`.
    #[inline(always)]
    fn step(&mut self, s: [Lanes; 6], psi: F4, range: F4) {
        let [s0, s1, s2, s3, s4, s5] = s.map(F);
        let (t, mass, zero) = (self.t, s0, F4::splat(0.0));
        let mean = s1 / mass;
        let f = -t * mean - mass.ln() - psi;
        let on = self.active & !f.eq(zero);
        self.mass = self.active.select(mass, self.mass);
        let below = f.lt(zero);
        self.lo = (on & below).select(t, self.lo);
        self.hi = (on & !below).select(t, self.hi);
        let (lo, hi) = (self.lo, self.hi);
        let (m2, m3) = (s2 / mass, s3 / mass);
        // `f64::max` against 0: 0 for NaN too.
        let var = (m2 - mean * mean).max(zero);
        let skew = m3 - F4::splat(3.0) * mean * m2 + F4::splat(2.0) * mean * mean * mean;
        let (d1, d2) = (t * var, var - t * skew);
        let two = F4::splat(2.0);
        let roof = hi.min(F4::splat(4.0) * t);
        let inside = |x: F4| x.gt(lo) & x.lt(roof);
        let halley = t - two * f * d1 / (two * d1 * d1 - f * d2);
        let newton = t - f / d1;
        let positive = d1.gt(zero);
        let take_halley = positive & inside(halley);
        let take_newton = positive & inside(newton);
        let bounded = hi.finite();
        let fallback = bounded.select(F4::splat(0.5) * (lo + hi), F4::splat(4.0) * t);
        let next = take_halley.select(halley, take_newton.select(newton, fallback));
        let step = next - t;
        let eps = F4::splat(f64::EPSILON);
        let tight = bounded & (hi - lo).le(F4::splat(4.0) * eps * hi);
        let close = tight | step.abs().le(two * eps * t);
        let scale = F4::splat(FINE) * t.min(F4::splat(1.0) / range);
        let cumulants = [var, skew, s4 / mass, s5 / mass];
        let fine = quintic_steps(t, f, mean, cumulants, step);
        let go_on = on & !close;
        let finish = go_on & take_halley & step.abs().le(scale) & fine.abs().le(scale);
        self.fine = finish.select(fine, self.fine);
        self.has_fine = self.has_fine | finish;
        self.active = go_on & !finish;
        self.t = self.active.select(next, t);
    }
}

/// [`super::quintic_step`] on every lane, its early returns as selects: a lane whose slope
/// fails, or whose step is not finite, keeps Halley's step `d0`.
#[inline(always)]
fn quintic_steps(t: F4, f: F4, mean: F4, raw: [F4; 4], d0: F4) -> F4 {
    let [k2, k3, m4, m5] = raw;
    let c = |x: f64| F4::splat(x);
    // Raw moments back from the mean, k2 and k3, then k4 and k5.
    let (a, m2) = (mean, k2 + mean * mean);
    let m3 = k3 + c(3.0) * a * m2 - c(2.0) * a * a * a;
    let a2 = a * a;
    let k4 = m4 - c(4.0) * a * m3 - c(3.0) * m2 * m2 + c(12.0) * a2 * m2 - c(6.0) * a2 * a2;
    let k5 = m5 - c(5.0) * m4 * a - c(10.0) * m3 * m2 + c(20.0) * m3 * a2 + c(30.0) * m2 * m2 * a
        - c(60.0) * m2 * a2 * a
        + c(24.0) * a2 * a2 * a;
    let q = [
        t * k2,
        c(0.5) * (k2 - t * k3),
        (c(0.5) * t * k4 - k3) / c(3.0),
        c(0.25) * (c(0.5) * k4 - t * k5 / c(6.0)),
        -k5 / c(30.0),
    ];
    let mut d = d0;
    let mut failed = M4::splat(false);
    for _ in 0..3 {
        let value = f + d * (q[0] + d * (q[1] + d * (q[2] + d * (q[3] + d * q[4]))));
        let slope = q[0]
            + d * (c(2.0) * q[1] + d * (c(3.0) * q[2] + d * (c(4.0) * q[3] + d * c(5.0) * q[4])));
        failed = failed | slope.nan() | slope.le(c(0.0));
        d = failed.select(d, d - value / slope);
    }
    (failed | !d.finite()).select(d0, d)
}

#[inline(always)]
fn solve(psi: Lanes, pbar: &[Lanes], z: &[Lanes], e: &mut [Lanes]) -> Lanes {
    let [zmin, zmax, nominal_mass] = support_range(pbar, z);
    let m = moments(pbar, z, zmin);
    let argmin_mass = m[4];
    // Past `-ln M` (`M` the mass on `argmin z`) the answer is the vertex.
    let vertex = (F(nominal_mass) / F(argmin_mass)).ln().le(F(psi));
    let nominal = !vertex & F(psi).eq(F4::splat(0.0));
    let range = each(|l| zmax[l] - zmin[l]);
    let start = series_starts(nominal_mass, &m, psi);
    let mut lanes = HalleyLanes::new(F(start), F(range), !vertex & !nominal);
    for _ in 0..400 {
        if !lanes.active.any() {
            break;
        }
        let s = tilt(pbar, z, zmin, lanes.t.0, e);
        lanes.step(s, F(psi), F(range));
    }
    // The final Taylor steps, on the last tilts (every lane's last pass was at its own final
    // `t`): `exp(-d y)` to fifth order, `|d y| <= FINE` (a remainder below `FINE^6 / 6!`).
    let c = F4::splat;
    let (fine, zmin) = (lanes.has_fine, F(zmin));
    let d = fine.select(lanes.fine, c(0.0));
    let mut retilted = c(0.0);
    for (zj, ej) in z.iter().zip(e.iter_mut()) {
        let x = -d * (F(*zj) - zmin);
        let taylor = c(1.0 / 24.0) + x * c(1.0 / 120.0);
        let taylor = c(1.0) + x * (c(1.0) + x * (c(0.5) + x * (c(1.0 / 6.0) + x * taylor)));
        let moved = F(*ej) * taylor;
        let kept = fine.select(moved, F(*ej));
        *ej = kept.0;
        retilted = retilted + kept;
    }
    let mass = fine.select(retilted, lanes.mass);
    // The minimiser (the normalised tilt; the vertex and the nominal row as they are) and
    // its value.
    let (vertex, nominal, argmin_mass) = (vertex, nominal, F(argmin_mass));
    let mut value = c(0.0);
    for ((pj, zj), ej) in pbar.iter().zip(z).zip(e.iter_mut()) {
        let (pj, zj) = (F(*pj), F(*zj));
        let on_argmin = pj.gt(c(0.0)) & zj.eq(zmin);
        let at_vertex = on_argmin.select(pj / argmin_mass, c(0.0));
        let q = vertex.select(at_vertex, nominal.select(pj, F(*ej) / mass));
        *ej = q.0;
        value = value + q * zj;
    }
    vertex.select(zmin, value).0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ambiguity::kl::series_start;

    /// The solve compiled for AVX2 and FMA (what [`kl_values`] runs here) gives the bits of
    /// the portable build of the same code (whose `mul_add` is libm's `fma`), on rows with
    /// zeros, ties, the vertex and the nominal budget among them.
    #[test]
    fn kl_values_in_avx2_equal_the_portable_solve() {
        let mut next = crate::testing::uniform(0x853c_49e6_748f_ea9bu64);
        for case in 0..3000 {
            let n = 1 + case % KL_LANE_ROW;
            let mut pbar = vec![[0.0; DUAL_LANES]; n];
            let mut z = vec![[0.0; DUAL_LANES]; n];
            for l in 0..DUAL_LANES {
                let w: Vec<f64> = (0..n)
                    .map(|j| if j > 0 && next() < 0.2 { 0.0 } else { next() })
                    .collect();
                let total: f64 = w.iter().sum();
                for j in 0..n {
                    pbar[j][l] = w[j] / total;
                    let level = [0.1, 1.0, 30.0][case % 3] * next();
                    z[j][l] = if case % 4 == 0 { level.round() } else { level };
                }
            }
            let psi: Lanes =
                std::array::from_fn(|l| [0.0, 1e-6, 0.05, 0.3, 8.0][(case + l) % 5] * next());
            let mut p = vec![[0.0; DUAL_LANES]; n];
            let fast = kl_values(psi, &pbar, &z, Some(&mut p));
            let mut q = vec![[0.0; DUAL_LANES]; n];
            let portable = solve(psi, &pbar, &z, &mut q);
            for l in 0..DUAL_LANES {
                assert_eq!(
                    fast[l].to_bits(),
                    portable[l].to_bits(),
                    "case {case} lane {l}"
                );
                for j in 0..n {
                    assert_eq!(
                        p[j][l].to_bits(),
                        q[j][l].to_bits(),
                        "case {case} entry {j}"
                    );
                }
            }
        }
    }

    /// The lanes' start is the scalar start, bit for bit, including the lanes whose Newton
    /// steps fail (a slope that is not positive) and fall back to the quadratic's root.
    #[test]
    fn series_starts_equal_the_scalar_start() {
        let mut next = crate::testing::uniform(0x2545_f491_4f6c_dd1du64);
        for case in 0..4000 {
            let rows: [(Vec<f64>, Vec<f64>); DUAL_LANES] = std::array::from_fn(|_| {
                let n = 2 + case % 9;
                let w: Vec<f64> = (0..n).map(|_| next()).collect();
                let total: f64 = w.iter().sum();
                let scale = [0.01, 1.0, 40.0][case % 3];
                let y: Vec<f64> = (0..n).map(|_| scale * next() * next()).collect();
                (w.iter().map(|v| v / total).collect(), y)
            });
            let psi: Lanes = std::array::from_fn(|_| [1e-6, 0.05, 0.5, 3.0][case % 4] * next());
            let mut m = [[0.0; DUAL_LANES]; 5];
            let mut mass = [0.0; DUAL_LANES];
            for (l, (p, y)) in rows.iter().enumerate() {
                for (&pj, &yj) in p.iter().zip(y) {
                    mass[l] += pj;
                    for (k, mk) in m.iter_mut().take(4).enumerate() {
                        mk[l] += pj * yj.powi(k as i32 + 1);
                    }
                }
            }
            let got = series_starts(mass, &m, psi);
            for l in 0..DUAL_LANES {
                let want = series_start(mass[l], &[0, 1, 2, 3, 4].map(|k| m[k][l]), psi[l]);
                assert_eq!(got[l].to_bits(), want.to_bits(), "case {case} lane {l}");
            }
        }
    }
}
