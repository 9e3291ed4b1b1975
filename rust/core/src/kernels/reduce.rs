//! Deterministic reductions: a fixed number of accumulators, summed in a fixed order, so
//! that a sum is the same bits whichever build computes it; parallel ones over fixed blocks,
//! summed in block order, so that it does not depend on the thread count either.
use rayon::prelude::*;

/// Accumulators of a pass over a whole row (one AVX2 register pair, or eight scalars).
pub(crate) const ROW_LANES: usize = 8;

#[inline(always)]
pub(crate) fn lane_sum(acc: &[f64; ROW_LANES]) -> f64 {
    acc.iter().sum()
}

#[inline(always)]
pub(crate) fn lane_min(acc: &[f64; ROW_LANES]) -> f64 {
    acc.iter()
        .fold(f64::INFINITY, |a, &b| if b < a { b } else { a })
}

// Each kernel walks its slices in chunks of `ROW_LANES` and calls an `#[inline(always)]` lane
// function with the lane index: `chunks_exact` lets the compiler drop the bounds checks, and
// the forced inlining (closures were left as calls) lets it vectorise the chunk.

/// `sum x` with `ROW_LANES` accumulators (vectorises).
#[inline(always)]
pub(crate) fn sum_lanes(x: &[f64]) -> f64 {
    let mut acc = [0.0; ROW_LANES];
    let mut c = x.chunks_exact(ROW_LANES);
    for xb in &mut c {
        for k in 0..ROW_LANES {
            acc[k] += xb[k];
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] += xj;
    }
    lane_sum(&acc)
}

/// `a . b` with `ROW_LANES` accumulators (vectorises).
#[inline(always)]
pub(crate) fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; ROW_LANES];
    let (mut ac, mut bc) = (
        a.chunks_exact(ROW_LANES),
        b[..a.len()].chunks_exact(ROW_LANES),
    );
    for (ab, bb) in (&mut ac).zip(&mut bc) {
        for k in 0..ROW_LANES {
            acc[k] += ab[k] * bb[k];
        }
    }
    for (k, (&x, &y)) in ac.remainder().iter().zip(bc.remainder()).enumerate() {
        acc[k] += x * y;
    }
    lane_sum(&acc)
}

/// `min x` with `ROW_LANES` accumulators (vectorises).
#[inline(always)]
pub(crate) fn min_lanes(x: &[f64]) -> f64 {
    let mut acc = [f64::INFINITY; ROW_LANES];
    let mut c = x.chunks_exact(ROW_LANES);
    for xb in &mut c {
        for k in 0..ROW_LANES {
            acc[k] = if xb[k] < acc[k] { xb[k] } else { acc[k] };
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] = if xj < acc[k] { xj } else { acc[k] };
    }
    lane_min(&acc)
}

/// Block length of [`det_dot`] and [`axpy_dot`].
const BLOCK: usize = 8192;

/// A dot product whose rounding does not depend on the thread count: fixed blocks, summed in
/// order.
pub fn det_dot(a: &[f64], b: &[f64]) -> f64 {
    let partial: Vec<f64> = a
        .par_chunks(BLOCK)
        .zip(b.par_chunks(BLOCK))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
        .collect();
    partial.into_iter().sum()
}

/// `w -= h v`, then `det_dot(w, next)` (`det_dot(w, w)` when `next` is `None`), bit for bit,
/// in one pass over each block: modified Gram-Schmidt's update and its next inner product read
/// `w` once instead of twice.
pub fn axpy_dot(w: &mut [f64], h: f64, v: &[f64], next: Option<&[f64]>) -> f64 {
    let partial: Vec<f64> = w
        .par_chunks_mut(BLOCK)
        .zip(v.par_chunks(BLOCK))
        .enumerate()
        .map(|(blk, (wb, vb))| {
            for (wk, &vk) in wb.iter_mut().zip(vb) {
                *wk -= h * vk;
            }
            let wb = &*wb;
            match next {
                Some(nx) => {
                    let lo = blk * BLOCK;
                    let nb = &nx[lo..lo + wb.len()];
                    wb.iter().zip(nb).map(|(p, q)| p * q).sum::<f64>()
                }
                None => wb.iter().zip(wb).map(|(p, q)| p * q).sum::<f64>(),
            }
        })
        .collect();
    partial.into_iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axpy_dot_is_the_axpy_then_the_dot_bit_for_bit() {
        for n in [0, 1, 7, 8192, 8193, 30_000] {
            let f = |i: usize, a: f64| ((i as f64 * a).sin() * 1e3).exp2().fract() - 0.3;
            let (v, nx): (Vec<f64>, Vec<f64>) = (0..n).map(|i| (f(i, 1.3), f(i, 0.7))).unzip();
            let w0: Vec<f64> = (0..n).map(|i| f(i, 2.9)).collect();
            let h = 0.37;
            let mut w = w0.clone();
            let fused = axpy_dot(&mut w, h, &v, Some(&nx));
            let mut w2 = w0.clone();
            w2.iter_mut().zip(&v).for_each(|(a, b)| *a -= h * b);
            assert_eq!(w, w2);
            assert_eq!(fused.to_bits(), det_dot(&w2, &nx).to_bits());
            let mut w3 = w0.clone();
            let norm2 = axpy_dot(&mut w3, h, &v, None);
            assert_eq!(norm2.to_bits(), det_dot(&w2, &w2).to_bits());
        }
    }
}
