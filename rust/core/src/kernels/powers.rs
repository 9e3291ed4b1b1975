//! Sums of powers, `[sum e u^n for n < P]`, four entries at a time across the lanes (the
//! series passes of KL rows that share `z`).
use super::simd_fn;

/// Entries a step of [`power_sums`] takes together (one AVX2 vector).
const POWER_LANES: usize = 4;

/// Adds `x u^n` to `acc[n]` for one chunk of lanes (written across the lanes, so that each
/// step is one vector operation).
#[inline(always)]
fn power_chunk<const P: usize>(
    x: [f64; POWER_LANES],
    u: [f64; POWER_LANES],
    acc: &mut [[f64; POWER_LANES]; P],
) {
    let mut x = x;
    for (n, a) in acc.iter_mut().enumerate() {
        if n > 0 {
            for k in 0..POWER_LANES {
                x[k] *= u[k];
            }
        }
        for k in 0..POWER_LANES {
            a[k] += x[k];
        }
    }
}

/// The chunks past the last whole one, zero-padded (zeros add nothing), then the lanes summed.
#[inline(always)]
fn power_sums_finish<const P: usize>(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
    mut acc: [[f64; POWER_LANES]; P],
) -> [f64; P] {
    let n = pbar.len();
    let (mut x, mut uu) = ([0.0; POWER_LANES], [0.0; POWER_LANES]);
    for (k, j) in (n - n % POWER_LANES..n).enumerate() {
        x[k] = pbar[j] * tilt.map_or(1.0, |t| t[j]);
        uu[k] = u[j];
    }
    power_chunk(x, uu, &mut acc);
    acc.map(|a| a.iter().sum())
}

/// `[sum e u^n for n = 0..P]` with `e = pbar` or `pbar * tilt`.
#[inline(always)]
pub(crate) fn power_sums_portable<const P: usize>(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
) -> [f64; P] {
    let n = pbar.len();
    let mut acc = [[0.0; POWER_LANES]; P];
    let (mut pc, mut uc) = (
        pbar.chunks_exact(POWER_LANES),
        u[..n].chunks_exact(POWER_LANES),
    );
    let lanes = |x: &[f64]| -> [f64; POWER_LANES] { x.try_into().expect("a chunk of lanes") };
    match tilt {
        None => {
            for (pb, ub) in (&mut pc).zip(&mut uc) {
                power_chunk(lanes(pb), lanes(ub), &mut acc);
            }
        }
        Some(t) => {
            let mut tc = t[..n].chunks_exact(POWER_LANES);
            for ((pb, ub), tb) in (&mut pc).zip(&mut uc).zip(&mut tc) {
                let (pb, tb) = (lanes(pb), lanes(tb));
                let mut x = [0.0; POWER_LANES];
                for k in 0..POWER_LANES {
                    x[k] = pb[k] * tb[k];
                }
                power_chunk(x, lanes(ub), &mut acc);
            }
        }
    }
    power_sums_finish(pbar, tilt, u, acc)
}

/// [`power_sums_portable`] in AVX2 intrinsics (the compiler does not vectorise
/// thirteen accumulators): the same multiplies and adds lane by lane, so bit-identical results.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn power_sums_avx2<const P: usize>(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
) -> [f64; P] {
    use std::arch::x86_64::*;
    let n = pbar.len();
    assert!(u.len() >= n && tilt.is_none_or(|t| t.len() >= n));
    let whole = n - n % POWER_LANES;
    let mut acc = [_mm256_setzero_pd(); P];
    let step = |acc: &mut [__m256d; P], mut x: __m256d, uu: __m256d| {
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
                for j in (0..whole).step_by(POWER_LANES) {
                    let x = _mm256_loadu_pd(pbar.as_ptr().add(j));
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
            Some(t) => {
                for j in (0..whole).step_by(POWER_LANES) {
                    let x = _mm256_mul_pd(
                        _mm256_loadu_pd(pbar.as_ptr().add(j)),
                        _mm256_loadu_pd(t.as_ptr().add(j)),
                    );
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
        }
    }
    let mut lanes = [[0.0; POWER_LANES]; P];
    for (l, a) in lanes.iter_mut().zip(&acc) {
        // SAFETY: `l` holds 4 f64.
        unsafe { _mm256_storeu_pd(l.as_mut_ptr(), *a) };
    }
    power_sums_finish(pbar, tilt, u, lanes)
}

simd_fn!(
    /// `[sum e u^n for n = 0..P]` with `e = pbar` or `pbar * tilt`: [`power_sums_portable`],
    /// in AVX2 intrinsics where the CPU has it.
    pub(crate) fn power_sums<const P: usize>(
        pbar: &[f64],
        tilt: Option<&[f64]>,
        u: &[f64],
    ) -> [f64; P] => avx2 power_sums_portable, power_sums_avx2
);
