//! Passes over a whole row, lane by lane, one build for AVX2 and one portable.
// ---- Row kernels -------------------------------------------------------------------------
//
// The passes over a whole row are written lane by lane (`LANES` accumulators, fixed order) so
// that they vectorise; on x86-64 CPUs with AVX2 the same code is compiled with 256-bit vectors.
// Neither build fuses a multiply and an add, so both round every lane alike: bit-identical
// results whichever runs, and the row's result never depends on the thread that computes it.

pub(super) const LANES: usize = 8;

/// Defines `$name`, which runs `$portable` compiled for AVX2 when the CPU has it.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty => $portable:ident) => {
        $(#[$m])*
        pub(super) fn $name($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($a: $t),*) -> $r {
                    $portable($($a),*)
                }
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { avx2($($a),*) };
            }
            $portable($($a),*)
        }
    };
}

/// Adding `1.5 * 2^52` rounds to an integer (round to nearest, no fast-math).
pub(super) const ROUND: f64 = 6_755_399_441_055_744.0;
pub(super) const LOG2E: f64 = std::f64::consts::LOG2_E;
/// ln 2 split so that `k * LN2_HI` is exact for `|k| < 2^20` (fdlibm's constants; the
/// exponentials here and the lanes' logarithm reduce by them).
pub(crate) const LN2_HI: f64 = 0.693_147_180_369_123_8;
pub(crate) const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `exp(x)` for `x <= 0` (larger `x` reads as 0), within about an ulp: Cody-Waite reduction
/// `x = k ln 2 + r`, `|r| <= ln 2 / 2`, Taylor to degree 13 (remainder below 5e-18), and `2^k`
/// built from its bits in two factors so that results down to the subnormals stay right.
/// Plain arithmetic and bit operations only, so that a loop of it vectorises (libm's `exp`
/// does not, and it dominated the KL sweep).
#[inline(always)]
pub(super) fn exp_nonpositive(x: f64) -> f64 {
    // 1 / k! for k = 13 down to 0 (Horner's order).
    const C: [f64; 14] = [
        1.605_904_383_682_161_3e-10,
        2.087_675_698_786_81e-9,
        2.505_210_838_544_172e-8,
        2.755_731_922_398_589e-7,
        2.755_731_922_398_589_3e-6,
        2.480_158_730_158_73e-5,
        1.984_126_984_126_984e-4,
        1.388_888_888_888_889e-3,
        8.333_333_333_333_333e-3,
        4.166_666_666_666_666_4e-2,
        1.666_666_666_666_666_6e-1,
        0.5,
        1.0,
        1.0,
    ];
    let x = x.clamp(-746.0, 0.0);
    let k = (x * LOG2E + ROUND) - ROUND;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut q = C[0];
    for &c in &C[1..] {
        q = q * r + c;
    }
    // k in [-1077, 0]: two factors 2^k1 2^k2 with both exponents in the normal range.
    let k1 = (k * 0.5 + ROUND) - ROUND;
    q * pow2(k1) * pow2(k - k1)
}

/// [`exp_nonpositive`] with fused multiply-adds and the polynomial by Estrin's scheme (a
/// latency of four levels, not thirteen dependent steps): the same range reduction, a
/// different rounding, within two ulp of libm too. `mul_add` is one instruction where the
/// caller is compiled with FMA, a libm call (the same bits) otherwise.
#[inline(always)]
pub(crate) fn exp_nonpositive_fma(x: f64) -> f64 {
    // 1 / k! for k = 0..=13.
    const C: [f64; 14] = [
        1.0,
        1.0,
        0.5,
        1.666_666_666_666_666_6e-1,
        4.166_666_666_666_666_4e-2,
        8.333_333_333_333_333e-3,
        1.388_888_888_888_889e-3,
        1.984_126_984_126_984e-4,
        2.480_158_730_158_73e-5,
        2.755_731_922_398_589_3e-6,
        2.755_731_922_398_589e-7,
        2.505_210_838_544_172e-8,
        2.087_675_698_786_81e-9,
        1.605_904_383_682_161_3e-10,
    ];
    let x = x.clamp(-746.0, 0.0);
    let k = x.mul_add(LOG2E, ROUND) - ROUND;
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x));
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let pair = |i: usize| C[i + 1].mul_add(r, C[i]);
    let q0 = pair(2).mul_add(r2, pair(0));
    let q1 = pair(6).mul_add(r2, pair(4));
    let q2 = pair(10).mul_add(r2, pair(8));
    let q3 = pair(12);
    let low = q1.mul_add(r4, q0);
    let high = q3.mul_add(r4, q2);
    let q = high.mul_add(r8, low);
    let k1 = (k * 0.5 + ROUND) - ROUND;
    q * pow2(k1) * pow2(k - k1)
}

/// `2^k` for an integer-valued `k` in `[-1022, 1023]`.
#[inline(always)]
pub(super) fn pow2(k: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    // k + 1023 + 2^52 carries the biased exponent in its low mantissa bits.
    let biased = (k + 1023.0 + TWO52).to_bits() - TWO52.to_bits();
    f64::from_bits(biased << 52)
}

#[inline(always)]
pub(super) fn lane_sum(acc: &[f64; LANES]) -> f64 {
    acc.iter().sum()
}

#[inline(always)]
pub(super) fn lane_min(acc: &[f64; LANES]) -> f64 {
    acc.iter()
        .fold(f64::INFINITY, |a, &b| if b < a { b } else { a })
}

// Each kernel walks its slices in chunks of `LANES` and calls an `#[inline(always)]` lane
// function with the lane index: `chunks_exact` lets the compiler drop the bounds checks, and
// the forced inlining (closures were left as calls) lets it vectorise the chunk.

/// `sum x` with `LANES` accumulators (vectorises).
#[inline(always)]
pub(super) fn sum_lanes(x: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let mut c = x.chunks_exact(LANES);
    for xb in &mut c {
        for k in 0..LANES {
            acc[k] += xb[k];
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] += xj;
    }
    lane_sum(&acc)
}

/// `a . b` with `LANES` accumulators (vectorises).
#[inline(always)]
pub(super) fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let (mut ac, mut bc) = (a.chunks_exact(LANES), b[..a.len()].chunks_exact(LANES));
    for (ab, bb) in (&mut ac).zip(&mut bc) {
        for k in 0..LANES {
            acc[k] += ab[k] * bb[k];
        }
    }
    for (k, (&x, &y)) in ac.remainder().iter().zip(bc.remainder()).enumerate() {
        acc[k] += x * y;
    }
    lane_sum(&acc)
}

/// `min x` with `LANES` accumulators (vectorises).
#[inline(always)]
pub(super) fn min_lanes(x: &[f64]) -> f64 {
    let mut acc = [f64::INFINITY; LANES];
    let mut c = x.chunks_exact(LANES);
    for xb in &mut c {
        for k in 0..LANES {
            acc[k] = if xb[k] < acc[k] { xb[k] } else { acc[k] };
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] = if xj < acc[k] { xj } else { acc[k] };
    }
    lane_min(&acc)
}

/// `p = pbar`; returns `(pbar . z, min w)`. Separate simple loops: each vectorises cleanly, and
/// only the first reads the row from memory.
#[inline(always)]
pub(super) fn copy_dot_min_portable(
    pbar: &[f64],
    z: &[f64],
    w: &[f64],
    p: &mut [f64],
) -> (f64, f64) {
    let n = pbar.len();
    p[..n].copy_from_slice(pbar);
    (dot_lanes(pbar, z), min_lanes(&w[..n]))
}

avx2_dispatch!(
    fn copy_dot_min(pbar: &[f64], z: &[f64], w: &[f64], p: &mut [f64]) -> (f64, f64) => copy_dot_min_portable
);

#[inline(always)]
pub(super) fn clip_low(x: f64, shift: f64) -> f64 {
    let d = x - shift;
    if d > 0.0 {
        d
    } else {
        0.0
    }
}

/// `p_j = lower_j`, or `max(pbar_j - psi, 0)` without `lower`; returns `(sum p, p . z)`.
#[inline(always)]
pub(super) fn floor_portable(
    pbar: &[f64],
    z: &[f64],
    lower: Option<&[f64]>,
    psi: f64,
    p: &mut [f64],
) -> (f64, f64) {
    let n = pbar.len();
    let p = &mut p[..n];
    match lower {
        Some(lower) => p.copy_from_slice(&lower[..n]),
        None => {
            for (pj, &b) in p.iter_mut().zip(pbar) {
                *pj = clip_low(b, psi);
            }
        }
    }
    (sum_lanes(p), dot_lanes(p, z))
}

avx2_dispatch!(
    fn floor(pbar: &[f64], z: &[f64], lower: Option<&[f64]>, psi: f64, p: &mut [f64]) -> (f64, f64) => floor_portable
);

#[inline(always)]
pub(super) fn support_range_lane(pj: f64, zj: f64, acc: &mut [[f64; LANES]; 3], k: usize) {
    let inside = pj > 0.0;
    let (a, b) = if inside {
        (zj, zj)
    } else {
        (f64::INFINITY, f64::NEG_INFINITY)
    };
    acc[0][k] = if a < acc[0][k] { a } else { acc[0][k] };
    acc[1][k] = if b > acc[1][k] { b } else { acc[1][k] };
    acc[2][k] += if inside { pj } else { 0.0 };
}

/// Over `pbar > 0`: `(min z, max z, sum pbar)`.
#[inline(always)]
pub(super) fn support_range_portable(pbar: &[f64], z: &[f64]) -> (f64, f64, f64) {
    let n = pbar.len();
    let mut acc = [
        [f64::INFINITY; LANES],
        [f64::NEG_INFINITY; LANES],
        [0.0; LANES],
    ];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..LANES {
            support_range_lane(pb[k], zb[k], &mut acc, k);
        }
    }
    for (k, (&pj, &zj)) in pc.remainder().iter().zip(zc.remainder()).enumerate() {
        support_range_lane(pj, zj, &mut acc, k);
    }
    let max = acc[1]
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    (lane_min(&acc[0]), max, lane_sum(&acc[2]))
}

avx2_dispatch!(
    fn support_range(pbar: &[f64], z: &[f64]) -> (f64, f64, f64) => support_range_portable
);

#[inline(always)]
pub(super) fn moments_lane(pj: f64, zj: f64, zmin: f64, acc: &mut [[f64; LANES]; 5], k: usize) {
    let y = zj - zmin;
    let py = pj * y;
    let py2 = py * y;
    acc[0][k] += py;
    acc[1][k] += py2;
    acc[2][k] += py2 * y;
    acc[3][k] += py2 * (y * y);
    acc[4][k] += if y == 0.0 { pj } else { 0.0 };
}

/// For `y = z - zmin`: `[sum pbar y^k for k = 1..=4, pbar's mass on y = 0]`.
#[inline(always)]
pub(super) fn moments_portable(pbar: &[f64], z: &[f64], zmin: f64) -> [f64; 5] {
    let n = pbar.len();
    let mut acc = [[0.0; LANES]; 5];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..LANES {
            moments_lane(pb[k], zb[k], zmin, &mut acc, k);
        }
    }
    for (k, (&pj, &zj)) in pc.remainder().iter().zip(zc.remainder()).enumerate() {
        moments_lane(pj, zj, zmin, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

avx2_dispatch!(
    fn moments(pbar: &[f64], z: &[f64], zmin: f64) -> [f64; 5] => moments_portable
);

#[inline(always)]
pub(super) fn tilt_lane(
    pj: f64,
    zj: f64,
    zmin: f64,
    t: f64,
    out: &mut f64,
    acc: &mut [[f64; LANES]; 6],
    k: usize,
) {
    let y = zj - zmin;
    let e = pj * exp_nonpositive(-t * y);
    *out = e;
    let ey = e * y;
    let ey2 = ey * y;
    let y2 = y * y;
    acc[0][k] += e;
    acc[1][k] += ey;
    acc[2][k] += ey2;
    acc[3][k] += ey * y2;
    acc[4][k] += ey2 * y2;
    acc[5][k] += ey * (y2 * y2);
}

/// The unnormalised tilt `e = pbar exp(-t y)`, `y = z - zmin`, into `e`; returns
/// `[sum e y^k for k = 0..=5]`. Entries with `pbar = 0` get 0.
#[inline(always)]
pub(super) fn tilt_portable(pbar: &[f64], z: &[f64], zmin: f64, t: f64, e: &mut [f64]) -> [f64; 6] {
    let n = pbar.len();
    let mut acc = [[0.0; LANES]; 6];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    let mut ec = e[..n].chunks_exact_mut(LANES);
    for ((pb, zb), eb) in (&mut pc).zip(&mut zc).zip(&mut ec) {
        for k in 0..LANES {
            tilt_lane(pb[k], zb[k], zmin, t, &mut eb[k], &mut acc, k);
        }
    }
    let tail = pc.remainder().iter().zip(zc.remainder());
    for (k, ((&pj, &zj), out)) in tail.zip(ec.into_remainder()).enumerate() {
        tilt_lane(pj, zj, zmin, t, out, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

avx2_dispatch!(
    fn tilt(pbar: &[f64], z: &[f64], zmin: f64, t: f64, e: &mut [f64]) -> [f64; 6] => tilt_portable
);

#[inline(always)]
pub(super) fn retilt_lane(
    zj: f64,
    zmin: f64,
    d: f64,
    ej: &mut f64,
    acc: &mut [f64; LANES],
    k: usize,
) {
    const SIXTH: f64 = 1.0 / 6.0;
    let x = -d * (zj - zmin);
    *ej *= 1.0 + x * (1.0 + x * (0.5 + x * SIXTH));
    acc[k] += *ej;
}

/// Moves the tilt `e` from `t` to `t + d` for a step so small (`|d y| <= 1e-5`) that
/// `exp(-d y) = 1 - d y + (d y)^2 / 2 - (d y)^3 / 6` to 5e-22; returns the new `sum e`.
#[inline(always)]
pub(super) fn retilt_portable(z: &[f64], zmin: f64, d: f64, e: &mut [f64]) -> f64 {
    let n = e.len();
    let mut acc = [0.0; LANES];
    let (mut zc, mut ec) = (z[..n].chunks_exact(LANES), e.chunks_exact_mut(LANES));
    for (zb, eb) in (&mut zc).zip(&mut ec) {
        for k in 0..LANES {
            retilt_lane(zb[k], zmin, d, &mut eb[k], &mut acc, k);
        }
    }
    for (k, (&zj, ej)) in zc.remainder().iter().zip(ec.into_remainder()).enumerate() {
        retilt_lane(zj, zmin, d, ej, &mut acc, k);
    }
    lane_sum(&acc)
}

avx2_dispatch!(
    fn retilt(z: &[f64], zmin: f64, d: f64, e: &mut [f64]) -> f64 => retilt_portable
);

#[inline(always)]
pub(super) fn normalise_dot_lane(
    zj: f64,
    mass: f64,
    pj: &mut f64,
    acc: &mut [f64; LANES],
    k: usize,
) {
    *pj /= mass;
    acc[k] += *pj * zj;
}

/// `p /= mass`; returns `p . z`.
#[inline(always)]
pub(super) fn normalise_dot_portable(z: &[f64], mass: f64, p: &mut [f64]) -> f64 {
    let n = p.len();
    let mut acc = [0.0; LANES];
    let (mut zc, mut pc) = (z[..n].chunks_exact(LANES), p.chunks_exact_mut(LANES));
    for (zb, pb) in (&mut zc).zip(&mut pc) {
        for k in 0..LANES {
            normalise_dot_lane(zb[k], mass, &mut pb[k], &mut acc, k);
        }
    }
    for (k, (&zj, pj)) in zc.remainder().iter().zip(pc.into_remainder()).enumerate() {
        normalise_dot_lane(zj, mass, pj, &mut acc, k);
    }
    lane_sum(&acc)
}

avx2_dispatch!(
    fn normalise_dot(z: &[f64], mass: f64, p: &mut [f64]) -> f64 => normalise_dot_portable
);

pub(super) const KL_LANES: usize = 4;

/// Adds `x u^n` to `acc[n]` for one chunk of lanes (written across the lanes, so that each
/// step is one vector operation).
#[inline(always)]
pub(super) fn power_chunk(
    x: [f64; KL_LANES],
    u: [f64; KL_LANES],
    acc: &mut [[f64; KL_LANES]; KL_POWERS],
) {
    let mut x = x;
    for (n, a) in acc.iter_mut().enumerate() {
        if n > 0 {
            for k in 0..KL_LANES {
                x[k] *= u[k];
            }
        }
        for k in 0..KL_LANES {
            a[k] += x[k];
        }
    }
}

#[inline(always)]
pub(super) fn exp_tilts_portable(u: &[f64], tau: f64, e: &mut [f64]) {
    for (ej, &uj) in e.iter_mut().zip(u) {
        *ej = exp_nonpositive(-tau * (uj + 0.5));
    }
}

avx2_dispatch!(
    /// `e = exp(-tau (u + 1/2))`.
    fn exp_tilts(u: &[f64], tau: f64, e: &mut [f64]) -> () => exp_tilts_portable
);

/// The chunks past the last whole one, zero-padded (zeros add nothing), then the lanes summed.
#[inline(always)]
pub(super) fn power_sums_finish(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
    mut acc: [[f64; KL_LANES]; KL_POWERS],
) -> [f64; KL_POWERS] {
    let n = pbar.len();
    let (mut x, mut uu) = ([0.0; KL_LANES], [0.0; KL_LANES]);
    for (k, j) in (n - n % KL_LANES..n).enumerate() {
        x[k] = pbar[j] * tilt.map_or(1.0, |t| t[j]);
        uu[k] = u[j];
    }
    power_chunk(x, uu, &mut acc);
    acc.map(|a| a.iter().sum())
}

/// `[sum e u^n for n = 0..KL_POWERS]` with `e = pbar` or `pbar * tilt`.
#[inline(always)]
pub(super) fn power_sums_portable(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
) -> [f64; KL_POWERS] {
    let n = pbar.len();
    let mut acc = [[0.0; KL_LANES]; KL_POWERS];
    let (mut pc, mut uc) = (pbar.chunks_exact(KL_LANES), u[..n].chunks_exact(KL_LANES));
    let lanes = |x: &[f64]| -> [f64; KL_LANES] { x.try_into().expect("a chunk of lanes") };
    match tilt {
        None => {
            for (pb, ub) in (&mut pc).zip(&mut uc) {
                power_chunk(lanes(pb), lanes(ub), &mut acc);
            }
        }
        Some(t) => {
            let mut tc = t[..n].chunks_exact(KL_LANES);
            for ((pb, ub), tb) in (&mut pc).zip(&mut uc).zip(&mut tc) {
                let (pb, tb) = (lanes(pb), lanes(tb));
                let mut x = [0.0; KL_LANES];
                for k in 0..KL_LANES {
                    x[k] = pb[k] * tb[k];
                }
                power_chunk(x, lanes(ub), &mut acc);
            }
        }
    }
    power_sums_finish(pbar, tilt, u, acc)
}

/// [`power_sums_portable`] in AVX2 intrinsics (the compiler did not vectorise the thirteen
/// accumulators): the same multiplies and adds lane by lane, so bit-identical results.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn power_sums_avx2(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
) -> [f64; KL_POWERS] {
    use std::arch::x86_64::*;
    let n = pbar.len();
    assert!(u.len() >= n && tilt.is_none_or(|t| t.len() >= n));
    let whole = n - n % KL_LANES;
    let mut acc = [_mm256_setzero_pd(); KL_POWERS];
    let step = |acc: &mut [__m256d; KL_POWERS], mut x: __m256d, uu: __m256d| {
        acc[0] = _mm256_add_pd(acc[0], x);
        for a in acc[1..].iter_mut() {
            x = _mm256_mul_pd(x, uu);
            *a = _mm256_add_pd(*a, x);
        }
    };
    // SAFETY: every load reads 4 entries at j < whole <= n, inside each slice (checked above).
    unsafe {
        match tilt {
            None => {
                for j in (0..whole).step_by(KL_LANES) {
                    let x = _mm256_loadu_pd(pbar.as_ptr().add(j));
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
            Some(t) => {
                for j in (0..whole).step_by(KL_LANES) {
                    let x = _mm256_mul_pd(
                        _mm256_loadu_pd(pbar.as_ptr().add(j)),
                        _mm256_loadu_pd(t.as_ptr().add(j)),
                    );
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
        }
    }
    let mut lanes = [[0.0; KL_LANES]; KL_POWERS];
    for (l, a) in lanes.iter_mut().zip(&acc) {
        // SAFETY: `l` holds 4 f64.
        unsafe { _mm256_storeu_pd(l.as_mut_ptr(), *a) };
    }
    power_sums_finish(pbar, tilt, u, lanes)
}

/// [`power_sums_portable`], in AVX2 where the CPU has it.
pub(super) fn power_sums(pbar: &[f64], tilt: Option<&[f64]>, u: &[f64]) -> [f64; KL_POWERS] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { power_sums_avx2(pbar, tilt, u) };
    }
    power_sums_portable(pbar, tilt, u)
}

/// Sums `e u^n`, `n = 0..KL_POWERS`, that [`super::SharedKl`] keeps per pass.
pub(super) const KL_POWERS: usize = 13;
