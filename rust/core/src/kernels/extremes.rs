//! The lowest and highest entry of a short row held in an array of `N` (SSE2 pairs, a scalar
//! scan, order keys). SSE2 is part of every x86-64, so the pairs need no runtime dispatch.
use super::ordered_bits;

/// The first position of the lowest of `x[..n]` and the last position of the highest, with
/// the two values (`1 <= n <= N`), by compares of values (-0 equals +0). On x86-64
/// two entries at a time: half the instructions of a scalar pass.
#[inline]
pub(crate) fn extremes<const N: usize>(x: &[f64; N], n: usize) -> (usize, f64, usize, f64) {
    #[cfg(target_arch = "x86_64")]
    {
        extremes_sse2(x, n)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        extremes_scalar(&x[..n])
    }
}

/// `two = [a, b]`, in one store where the target has one.
#[inline(always)]
pub(crate) fn store_pair(two: &mut [f64; 2], a: f64, b: f64) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `two` is two writable f64 (unaligned stores are allowed); SSE2 is part of every
    // x86-64.
    unsafe {
        use std::arch::x86_64::*;
        _mm_storeu_pd(two.as_mut_ptr(), _mm_set_pd(b, a));
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        *two = [a, b];
    }
}

/// [`extremes`] one entry at a time.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
pub(crate) fn extremes_scalar(x: &[f64]) -> (usize, f64, usize, f64) {
    let (mut first, mut low, mut top, mut high) = (0, x[0], 0, x[0]);
    for (k, &x) in x.iter().enumerate().skip(1) {
        if x < low {
            (first, low) = (k, x);
        }
        if x >= high {
            (top, high) = (k, x);
        }
    }
    (first, low, top, high)
}

/// [`extremes`] in SSE2 (part of every x86-64): minima and maxima of pairs, then the
/// positions where the values equal them, as bit masks. An odd `n` has its last entry
/// repeated in `x[n]` (as a sweep gathers a short row), whose position the masks leave out.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn extremes_sse2<const N: usize>(x: &[f64; N], n: usize) -> (usize, f64, usize, f64) {
    use std::arch::x86_64::*;
    // The positions' masks are `u32`, read in pairs.
    const { assert!(N % 2 == 0 && N < 32, "an even N below 32") };
    debug_assert!((1..=N).contains(&n));
    let pairs = n.div_ceil(2);
    let pair = |i: usize| {
        let two: &[f64; 2] = x[2 * i..2 * i + 2].try_into().expect("a pair");
        // SAFETY: `two` is two readable f64 (unaligned loads are allowed); SSE2 is part of
        // every x86-64.
        unsafe { _mm_loadu_pd(two.as_ptr()) }
    };
    // SAFETY: SSE2 is part of every x86-64 (no other feature is used).
    let (low, high, lows, highs) = unsafe {
        let (mut lo, mut hi) = (pair(0), pair(0));
        for i in 1..pairs {
            let v = pair(i);
            lo = _mm_min_pd(lo, v);
            hi = _mm_max_pd(hi, v);
        }
        let low = _mm_cvtsd_f64(_mm_min_sd(lo, _mm_unpackhi_pd(lo, lo)));
        let high = _mm_cvtsd_f64(_mm_max_sd(hi, _mm_unpackhi_pd(hi, hi)));
        let (at_low, at_high) = (_mm_set1_pd(low), _mm_set1_pd(high));
        let (mut lows, mut highs) = (0u32, 0u32);
        for i in 0..pairs {
            let v = pair(i);
            lows |= (_mm_movemask_pd(_mm_cmpeq_pd(v, at_low)) as u32) << (2 * i);
            highs |= (_mm_movemask_pd(_mm_cmpeq_pd(v, at_high)) as u32) << (2 * i);
        }
        (low, high, lows, highs)
    };
    let stored = (1u32 << n) - 1;
    let first = (lows & stored).trailing_zeros() as usize;
    let top = 31 - (highs & stored).leading_zeros() as usize;
    (first, low, top, high)
}

/// The positions of the lowest and highest of `x[..n]` in the shared order's rule: by value,
/// ties by position, the lowest value's first position and the highest's last. Compares of
/// values ([`extremes`]) agree with it but between -0 and +0, which `ordered_bits` tells
/// apart: where an extreme is zero, the keys decide.
#[inline]
pub(crate) fn short_row_extremes<const N: usize>(x: &[f64; N], n: usize) -> (usize, usize) {
    let (first, low, top, high) = extremes(x, n);
    if low == 0.0 || high == 0.0 {
        return extremes_by_bits(&x[..n]);
    }
    (first, top)
}

/// The positions of the lowest (the first of equal keys) and highest (the last) of `x` in
/// the order of [`ordered_bits`].
pub(crate) fn extremes_by_bits(x: &[f64]) -> (usize, usize) {
    let (mut first, mut top) = (0, 0);
    for (k, b) in x.iter().map(|&x| ordered_bits(x)).enumerate() {
        if b < ordered_bits(x[first]) {
            first = k;
        }
        if b >= ordered_bits(x[top]) {
            top = k;
        }
    }
    (first, top)
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: usize = 16;

    /// The pairs' extremes are the scalar scan's, and the keys' where an extreme is zero: on
    /// rows of every length up to `N` with ties at the extremes and zeros of both signs.
    #[test]
    fn extremes_in_pairs_are_the_scalar_scans_and_zeros_follow_the_keys() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for case in 0..30_000 {
            let n = 1 + case % N;
            let mut x = [0.0; N];
            for e in &mut x[..n] {
                // Few values: ties at the extremes; zeros of both signs.
                let sign = if next() % 2 == 0 { 1.0 } else { -1.0 };
                *e = sign * ((next() % 5) as f64 - 2.0) * 0.5;
            }
            if n % 2 == 1 && n < N {
                x[n] = x[n - 1];
            }
            let (first, low, top, high) = extremes(&x, n);
            let scalar = extremes_scalar(&x[..n]);
            assert_eq!((first, top), (scalar.0, scalar.2), "{:?}", &x[..n]);
            assert!(low == scalar.1 && high == scalar.3, "{:?}", &x[..n]);
            let keys = extremes_by_bits(&x[..n]);
            if low != 0.0 && high != 0.0 {
                assert_eq!((first, top), keys, "{:?}", &x[..n]);
            }
            assert_eq!(short_row_extremes(&x, n), keys, "{:?}", &x[..n]);
        }
    }
}
