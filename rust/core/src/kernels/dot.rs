//! The deterministic dot product: eight accumulators in a fixed order, the same bits with
//! and without AVX2.
#[cfg(target_arch = "x86_64")]
use super::prefetch_read;
use super::simd_fn;

/// Dot product with eight accumulators so that it vectorises; fixed order, so deterministic.
///
/// On x86-64 CPUs with AVX2 the same code is compiled with 256-bit vectors (no FMA, so every
/// lane does the same multiply and add as the portable build: bit-identical results).
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    if n >= 16 {
        return dot_long(a, b);
    }
    // Short rows (a sparse row's entries) take the portable arithmetic inline, without a call.
    dot_portable(a, b)
}

simd_fn!(
    /// [`dot`] of rows of equal length, in AVX2 intrinsics where the CPU has it.
    fn dot_long(a: &[f64], b: &[f64]) -> f64 => avx2 dot_portable, dot_avx2
);

/// [`dot_portable`] in AVX2 registers: lanes 0-3 and 4-7 of the eight accumulators, the same
/// multiply and add per lane. `a` and `b` have the same length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f64], b: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let body = b.len() / 8 * 8;
    let mut acc = [_mm256_setzero_pd(); 2];
    let mut at = 0;
    while at < body {
        // A dense sweep reads its rows one after the other: asking for the entries
        // `DOT_PREFETCH` ahead (into the next row near a row's end) keeps the reads from
        // memory going while the sweep walks the row it has just read.
        prefetch_read(a.as_ptr().wrapping_add(at + DOT_PREFETCH));
        for (half, acc) in acc.iter_mut().enumerate() {
            // SAFETY: `at + 8 <= body <= a.len() == b.len()`.
            let x = _mm256_loadu_pd(a.as_ptr().add(at + 4 * half));
            let y = _mm256_loadu_pd(b.as_ptr().add(at + 4 * half));
            *acc = _mm256_add_pd(*acc, _mm256_mul_pd(x, y));
        }
        at += 8;
    }
    let mut lanes = [0.0f64; 8];
    // SAFETY: `lanes` holds eight values, two vectors of four.
    unsafe {
        _mm256_storeu_pd(lanes.as_mut_ptr(), acc[0]);
        _mm256_storeu_pd(lanes.as_mut_ptr().add(4), acc[1]);
    }
    finish(&lanes, &a[body..], &b[body..])
}

/// How far ahead (in entries) [`dot`] asks for its row: 8 KiB, far enough that the reads of
/// the next row are in flight while the greedy walk of the row just read runs (the distance
/// chosen in `benches/RESULTS.md`).
#[cfg(target_arch = "x86_64")]
const DOT_PREFETCH: usize = 1024;

#[inline(always)]
fn dot_portable(a: &[f64], b: &[f64]) -> f64 {
    let body = b.len() / 8 * 8;
    let mut acc = [0.0f64; 8];
    for (x, y) in a[..body].chunks_exact(8).zip(b[..body].chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    finish(&acc, &a[body..], &b[body..])
}

/// The eight accumulators' sum plus the tail's products, in that order.
#[inline(always)]
fn finish(acc: &[f64; 8], x: &[f64], y: &[f64]) -> f64 {
    let tail: f64 = x.iter().zip(y).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f64>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of [`dot`] and the portable one (what CPUs without AVX2 run) give the
    /// same bits, for every length around the eight-entry blocks.
    #[test]
    fn dot_in_avx2_equals_the_portable_dot() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut draw = |n: usize| -> Vec<f64> {
            (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                    (u - 0.4) * 10f64.powi((x % 7) as i32 - 3)
                })
                .collect()
        };
        for n in [0, 1, 5, 8, 13, 16, 31, 100, 257, 1001] {
            let (a, b) = (draw(n), draw(n));
            let portable = dot_portable(&a, &b);
            assert_eq!(dot(&a, &b).to_bits(), portable.to_bits(), "n {n}");
            #[cfg(target_arch = "x86_64")]
            if n > 0 && crate::kernels::has_avx2() {
                // SAFETY: AVX2 is there, and the slices have the same length.
                let avx2 = unsafe { dot_avx2(&a, &b) };
                assert_eq!(avx2.to_bits(), portable.to_bits(), "n {n}");
            }
        }
    }
}
