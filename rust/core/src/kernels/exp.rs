//! Exponentials that vectorise: plain arithmetic and bit operations (libm's `exp` is a call
//! per entry), within about an ulp of libm, one with separate roundings and one with fused
//! multiply-adds.
/// Adding `1.5 * 2^52` rounds to an integer (round to nearest, no fast-math).
const ROUND: f64 = 6_755_399_441_055_744.0;
const LOG2E: f64 = std::f64::consts::LOG2_E;
/// ln 2 split so that `k * LN2_HI` is exact for `|k| < 2^20` (fdlibm's constants; the
/// exponentials here and the lanes' logarithm reduce by them).
pub(super) const LN2_HI: f64 = 0.693_147_180_369_123_8;
pub(super) const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `exp(x)` for `x <= 0` (larger `x` reads as 0), within about an ulp: Cody-Waite reduction
/// `x = k ln 2 + r`, `|r| <= ln 2 / 2`, Taylor to degree 13 (remainder below 5e-18), and `2^k`
/// built from its bits in two factors so that results down to the subnormals stay right.
/// Plain arithmetic and bit operations only, so that a loop of it vectorises (libm's `exp`
/// does not, and it dominated the KL sweep).
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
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
fn pow2(k: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    // k + 1023 + 2^52 carries the biased exponent in its low mantissa bits.
    let biased = (k + 1023.0 + TWO52).to_bits() - TWO52.to_bits();
    f64::from_bits(biased << 52)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_nonpositive_matches_libm_to_about_an_ulp() {
        check_exp_against_libm(exp_nonpositive);
    }

    /// The FMA and Estrin variant is as accurate (its `mul_add` a libm call here, the same
    /// bits as the instruction).
    #[test]
    fn exp_nonpositive_fma_matches_libm_to_about_an_ulp() {
        check_exp_against_libm(exp_nonpositive_fma);
    }

    fn check_exp_against_libm(exp_nonpositive: fn(f64) -> f64) {
        let mut worst: f64 = 0.0;
        for k in 0..=400_000 {
            // Dense near 0, reaching into the subnormals and past the underflow.
            let x = -750.0 * (k as f64 / 400_000.0).powi(2);
            let (got, want) = (exp_nonpositive(x), x.exp());
            if want >= f64::MIN_POSITIVE {
                worst = worst.max(((got - want) / want).abs() / f64::EPSILON);
            } else {
                // Subnormal results: within one step of the subnormal grid.
                assert!((got - want).abs() <= 5e-324, "x = {x}: {got} vs {want}");
            }
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        for (x, want) in [
            (0.0, 1.0),
            (-0.0, 1.0),
            (-1e-300, 1.0),
            (3.0, 1.0), // clamped: callers pass x <= 0
            (-800.0, 0.0),
            (f64::NEG_INFINITY, 0.0),
        ] {
            assert_eq!(exp_nonpositive(x), want, "x = {x}");
        }
    }
}
