//! The sets' passes over a whole row, lane by lane ([`ROW_LANES`] accumulators in a fixed
//! order), each dispatched to its AVX2 build where the CPU has it (the rule of
//! [`crate::kernels`]: no fused multiply-add in either build, so both round every lane alike).
use crate::kernels::{
    dot_lanes, exp_nonpositive, lane_min, lane_sum, min_lanes, simd_fn, sum_lanes, ROW_LANES,
};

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

simd_fn!(
    pub(super) fn copy_dot_min(pbar: &[f64], z: &[f64], w: &[f64], p: &mut [f64]) -> (f64, f64)
        => avx2 copy_dot_min_portable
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

simd_fn!(
    pub(super) fn floor(
        pbar: &[f64],
        z: &[f64],
        lower: Option<&[f64]>,
        psi: f64,
        p: &mut [f64],
    ) -> (f64, f64) => avx2 floor_portable
);

#[inline(always)]
pub(super) fn support_range_lane(pj: f64, zj: f64, acc: &mut [[f64; ROW_LANES]; 3], k: usize) {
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
        [f64::INFINITY; ROW_LANES],
        [f64::NEG_INFINITY; ROW_LANES],
        [0.0; ROW_LANES],
    ];
    let (mut pc, mut zc) = (pbar.chunks_exact(ROW_LANES), z[..n].chunks_exact(ROW_LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..ROW_LANES {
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

simd_fn!(
    pub(super) fn support_range(pbar: &[f64], z: &[f64]) -> (f64, f64, f64)
        => avx2 support_range_portable
);

#[inline(always)]
pub(super) fn moments_lane(pj: f64, zj: f64, zmin: f64, acc: &mut [[f64; ROW_LANES]; 5], k: usize) {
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
    let mut acc = [[0.0; ROW_LANES]; 5];
    let (mut pc, mut zc) = (pbar.chunks_exact(ROW_LANES), z[..n].chunks_exact(ROW_LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..ROW_LANES {
            moments_lane(pb[k], zb[k], zmin, &mut acc, k);
        }
    }
    for (k, (&pj, &zj)) in pc.remainder().iter().zip(zc.remainder()).enumerate() {
        moments_lane(pj, zj, zmin, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

simd_fn!(
    pub(super) fn moments(pbar: &[f64], z: &[f64], zmin: f64) -> [f64; 5] => avx2 moments_portable
);

#[inline(always)]
pub(super) fn tilt_lane(
    pj: f64,
    zj: f64,
    zmin: f64,
    t: f64,
    out: &mut f64,
    acc: &mut [[f64; ROW_LANES]; 6],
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
    let mut acc = [[0.0; ROW_LANES]; 6];
    let (mut pc, mut zc) = (pbar.chunks_exact(ROW_LANES), z[..n].chunks_exact(ROW_LANES));
    let mut ec = e[..n].chunks_exact_mut(ROW_LANES);
    for ((pb, zb), eb) in (&mut pc).zip(&mut zc).zip(&mut ec) {
        for k in 0..ROW_LANES {
            tilt_lane(pb[k], zb[k], zmin, t, &mut eb[k], &mut acc, k);
        }
    }
    let tail = pc.remainder().iter().zip(zc.remainder());
    for (k, ((&pj, &zj), out)) in tail.zip(ec.into_remainder()).enumerate() {
        tilt_lane(pj, zj, zmin, t, out, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

simd_fn!(
    pub(super) fn tilt(pbar: &[f64], z: &[f64], zmin: f64, t: f64, e: &mut [f64]) -> [f64; 6]
        => avx2 tilt_portable
);

#[inline(always)]
pub(super) fn retilt_lane(
    zj: f64,
    zmin: f64,
    d: f64,
    ej: &mut f64,
    acc: &mut [f64; ROW_LANES],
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
    let mut acc = [0.0; ROW_LANES];
    let (mut zc, mut ec) = (
        z[..n].chunks_exact(ROW_LANES),
        e.chunks_exact_mut(ROW_LANES),
    );
    for (zb, eb) in (&mut zc).zip(&mut ec) {
        for k in 0..ROW_LANES {
            retilt_lane(zb[k], zmin, d, &mut eb[k], &mut acc, k);
        }
    }
    for (k, (&zj, ej)) in zc.remainder().iter().zip(ec.into_remainder()).enumerate() {
        retilt_lane(zj, zmin, d, ej, &mut acc, k);
    }
    lane_sum(&acc)
}

simd_fn!(
    pub(super) fn retilt(z: &[f64], zmin: f64, d: f64, e: &mut [f64]) -> f64 => avx2 retilt_portable
);

#[inline(always)]
pub(super) fn normalise_dot_lane(
    zj: f64,
    mass: f64,
    pj: &mut f64,
    acc: &mut [f64; ROW_LANES],
    k: usize,
) {
    *pj /= mass;
    acc[k] += *pj * zj;
}

/// `p /= mass`; returns `p . z`.
#[inline(always)]
pub(super) fn normalise_dot_portable(z: &[f64], mass: f64, p: &mut [f64]) -> f64 {
    let n = p.len();
    let mut acc = [0.0; ROW_LANES];
    let (mut zc, mut pc) = (
        z[..n].chunks_exact(ROW_LANES),
        p.chunks_exact_mut(ROW_LANES),
    );
    for (zb, pb) in (&mut zc).zip(&mut pc) {
        for k in 0..ROW_LANES {
            normalise_dot_lane(zb[k], mass, &mut pb[k], &mut acc, k);
        }
    }
    for (k, (&zj, pj)) in zc.remainder().iter().zip(pc.into_remainder()).enumerate() {
        normalise_dot_lane(zj, mass, pj, &mut acc, k);
    }
    lane_sum(&acc)
}

simd_fn!(
    pub(super) fn normalise_dot(z: &[f64], mass: f64, p: &mut [f64]) -> f64
        => avx2 normalise_dot_portable
);

#[inline(always)]
pub(super) fn exp_tilts_portable(u: &[f64], tau: f64, e: &mut [f64]) {
    for (ej, &uj) in e.iter_mut().zip(u) {
        *ej = exp_nonpositive(-tau * (uj + 0.5));
    }
}

simd_fn!(
    /// `e = exp(-tau (u + 1/2))`.
    pub(super) fn exp_tilts(u: &[f64], tau: f64, e: &mut [f64]) -> () => avx2 exp_tilts_portable
);

/// Sums `e u^n`, `n = 0..KL_POWERS`, that [`super::SharedKl`] keeps per pass.
pub(super) const KL_POWERS: usize = 13;
