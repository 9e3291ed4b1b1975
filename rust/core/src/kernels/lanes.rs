//! `f64` lanes as plain arrays (four: [`F4`]), for the lane solves' scalar steps.
//!
//! Every operation is the IEEE operation on each lane, written as a loop of four that the
//! compiler turns into one vector instruction where the caller is compiled for AVX2 (and into
//! four scalar ones otherwise: the same bits either way). Branches become masks and selects,
//! so that a step taken by four rows at once costs one chain of vector instructions, not four
//! scalar chains one after another.
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

use super::exp::{LN2_HI, LN2_LO};

/// The rows a lane solve takes side by side: four, one AVX2 vector of `f64` per operation.
pub const DUAL_LANES: usize = 4;

/// One `f64` per lane.
pub type Lanes = [f64; DUAL_LANES];

/// One `f64` per lane, `L` lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct F<const L: usize>(pub [f64; L]);

/// One condition per lane: all bits set (true) or none.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct M<const L: usize>(pub [u64; L]);

/// The four lanes of the KL and weighted-L1 solves (one row per lane, [`DUAL_LANES`]).
pub(crate) type F4 = F<DUAL_LANES>;
pub(crate) type M4 = M<DUAL_LANES>;

#[inline(always)]
fn map<const L: usize>(a: F<L>, f: impl Fn(f64) -> f64) -> F<L> {
    F(std::array::from_fn(|l| f(a.0[l])))
}

#[inline(always)]
fn zip<const L: usize>(a: F<L>, b: F<L>, f: impl Fn(f64, f64) -> f64) -> F<L> {
    F(std::array::from_fn(|l| f(a.0[l], b.0[l])))
}

#[inline(always)]
fn test<const L: usize>(a: F<L>, b: F<L>, f: impl Fn(f64, f64) -> bool) -> M<L> {
    M(std::array::from_fn(|l| {
        if f(a.0[l], b.0[l]) {
            u64::MAX
        } else {
            0
        }
    }))
}

impl<const L: usize> F<L> {
    #[inline(always)]
    pub fn splat(x: f64) -> F<L> {
        F([x; L])
    }

    #[inline(always)]
    pub fn lt(self, b: F<L>) -> M<L> {
        test(self, b, |x, y| x < y)
    }

    #[inline(always)]
    pub fn le(self, b: F<L>) -> M<L> {
        test(self, b, |x, y| x <= y)
    }

    #[inline(always)]
    pub fn ge(self, b: F<L>) -> M<L> {
        test(self, b, |x, y| x >= y)
    }

    #[inline(always)]
    pub fn gt(self, b: F<L>) -> M<L> {
        test(self, b, |x, y| x > y)
    }

    #[inline(always)]
    pub fn eq(self, b: F<L>) -> M<L> {
        test(self, b, |x, y| x == y)
    }

    /// `x < y ? x : y` on each lane (`y` where either is NaN).
    #[inline(always)]
    pub fn min(self, b: F<L>) -> F<L> {
        zip(self, b, |x, y| if x < y { x } else { y })
    }

    /// `x > y ? x : y` on each lane (`y` where either is NaN).
    #[inline(always)]
    pub fn max(self, b: F<L>) -> F<L> {
        zip(self, b, |x, y| if x > y { x } else { y })
    }

    #[inline(always)]
    pub fn abs(self) -> F<L> {
        map(self, |x| f64::from_bits(x.to_bits() & !(1 << 63)))
    }

    /// Neither infinite nor NaN.
    #[inline(always)]
    pub fn finite(self) -> M<L> {
        const EXP: u64 = 0x7ff0_0000_0000_0000;
        M(std::array::from_fn(|l| {
            if self.0[l].to_bits() & EXP != EXP {
                u64::MAX
            } else {
                0
            }
        }))
    }

    /// NaN.
    #[inline(always)]
    pub fn nan(self) -> M<L> {
        !self.eq(self)
    }

    /// `ln x` within an ulp for `x > 0` finite (subnormals included): fdlibm's `log` (the
    /// reduction to `[sqrt(2)/2, sqrt(2))` and its polynomial in `s = f / (2 + f)`), with
    /// integer operations on the bits where fdlibm branches. `ln 0 = -inf`, `ln inf = inf`,
    /// NaN for NaN and negative `x`, as libm.
    #[inline(always)]
    pub fn ln(self) -> F<L> {
        const LG: [f64; 7] = [
            0.666_666_666_666_673_5,
            0.399_999_999_994_094_2,
            0.285_714_287_436_623_9,
            0.222_221_984_321_497_84,
            0.181_835_721_616_180_5,
            0.153_138_376_992_093_73,
            0.147_981_986_051_165_86,
        ];
        const TWO54: f64 = 18_014_398_509_481_984.0;
        const MANTISSA: u64 = (1 << 52) - 1;
        let tiny = self.lt(Self::splat(f64::MIN_POSITIVE));
        // Subnormals scaled into the normal range (and 54 taken off the exponent below).
        let x = tiny.select(self * Self::splat(TWO54), self);
        let shift = tiny.select(Self::splat(54.0), Self::splat(0.0));
        let mut k = Self::splat(0.0);
        let mut m = Self::splat(0.0);
        for l in 0..L {
            let bits = x.0[l].to_bits();
            let mant = bits & MANTISSA;
            // Mantissas above sqrt(2) (0x6a09e...) take the next exponent and m / 2: fdlibm's
            // `(hx + 0x95f64) & 0x100000` on the high word.
            let up = ((mant + (0x95f64 << 32)) >> 52) & 1;
            k.0[l] = (((bits >> 52) as i64) - 1023 + up as i64) as f64;
            m.0[l] = f64::from_bits(mant | ((0x3ff - up) << 52));
        }
        let k = k - shift;
        let f = m - Self::splat(1.0);
        let s = f / (Self::splat(2.0) + f);
        let z = s * s;
        let w = z * z;
        let c = |i: usize| Self::splat(LG[i]);
        let t1 = w * (c(1) + w * (c(3) + w * c(5)));
        let t2 = z * (c(0) + w * (c(2) + w * (c(4) + w * c(6))));
        let r = t2 + t1;
        let hfsq = Self::splat(0.5) * f * f;
        let finite =
            k * Self::splat(LN2_HI) - ((hfsq - (s * (hfsq + r) + k * Self::splat(LN2_LO))) - f);
        let zero = Self::splat(0.0);
        let special = self.eq(zero).select(Self::splat(f64::NEG_INFINITY), self);
        let special = self.lt(zero).select(Self::splat(f64::NAN), special);
        // Positive normal or subnormal inputs keep the polynomial; 0, inf, NaN and negative
        // inputs take libm's answers.
        (self.gt(zero) & self.finite()).select(finite, special)
    }
}

impl<const L: usize> M<L> {
    #[inline(always)]
    pub fn splat(b: bool) -> M<L> {
        M([if b { u64::MAX } else { 0 }; L])
    }

    /// `a` where the lane's condition holds, `b` elsewhere.
    #[inline(always)]
    pub fn select(self, a: F<L>, b: F<L>) -> F<L> {
        F(std::array::from_fn(|l| {
            f64::from_bits((a.0[l].to_bits() & self.0[l]) | (b.0[l].to_bits() & !self.0[l]))
        }))
    }

    /// `x` where the lane's condition holds, `+0` elsewhere.
    #[inline(always)]
    pub fn keep(self, x: F<L>) -> F<L> {
        F(std::array::from_fn(|l| {
            f64::from_bits(x.0[l].to_bits() & self.0[l])
        }))
    }

    #[inline(always)]
    pub fn any(self) -> bool {
        self.0.iter().fold(0, |a, &b| a | b) != 0
    }
}

macro_rules! lanewise {
    ($trait:ident, $f:ident, $op:tt) => {
        impl<const L: usize> $trait for F<L> {
            type Output = F<L>;
            #[inline(always)]
            fn $f(self, b: F<L>) -> F<L> {
                zip(self, b, |x, y| x $op y)
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);
lanewise!(Div, div, /);

impl<const L: usize> Neg for F<L> {
    type Output = F<L>;
    #[inline(always)]
    fn neg(self) -> F<L> {
        map(self, |x| -x)
    }
}

impl<const L: usize> BitAnd for M<L> {
    type Output = M<L>;
    #[inline(always)]
    fn bitand(self, b: M<L>) -> M<L> {
        M(std::array::from_fn(|l| self.0[l] & b.0[l]))
    }
}

impl<const L: usize> BitOr for M<L> {
    type Output = M<L>;
    #[inline(always)]
    fn bitor(self, b: M<L>) -> M<L> {
        M(std::array::from_fn(|l| self.0[l] | b.0[l]))
    }
}

impl<const L: usize> Not for M<L> {
    type Output = M<L>;
    #[inline(always)]
    fn not(self) -> M<L> {
        M(std::array::from_fn(|l| !self.0[l]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// fdlibm's `log` is within an ulp of the true value, as libm's is: the two differ by at
    /// most one ulp, on normal and subnormal inputs across the range.
    #[test]
    fn ln_is_within_an_ulp_of_libm() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut worst = 0.0f64;
        for case in 0..400_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Random bits in the positive finite range, and values near 1 (where ln is
            // small and its relative error hardest).
            let v = match case % 3 {
                0 => f64::from_bits(x % 0x7ff0_0000_0000_0000).max(f64::from_bits(1)),
                1 => 1.0 + ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1e-3,
                _ => (x >> 11) as f64 / (1u64 << 53) as f64 + f64::MIN_POSITIVE,
            };
            let got = F([v, v * 0.5, v, v]).ln().0;
            for (g, input) in got.iter().zip([v, v * 0.5, v, v]) {
                let want = input.ln();
                if want != 0.0 {
                    let ulp = f64::from_bits(want.abs().to_bits() + 1) - want.abs();
                    worst = worst.max((g - want).abs() / ulp);
                } else {
                    assert_eq!(*g, 0.0, "ln {input}");
                }
            }
        }
        assert!(worst <= 1.0, "worst {worst} ulp");
        assert_eq!(F4::splat(1.0).ln().0, [0.0; DUAL_LANES]);
        let special = F([0.0, f64::INFINITY, -1.0, f64::NAN]).ln().0;
        assert_eq!(special[..2], [f64::NEG_INFINITY, f64::INFINITY]);
        assert!(special[2].is_nan() && special[3].is_nan());
        let e = F4::splat(std::f64::consts::E).ln().0[0];
        assert!((e - 1.0).abs() <= f64::EPSILON, "{e}");
    }

    #[test]
    fn selects_and_tests_follow_each_lane() {
        let a = F([1.0, f64::NAN, -2.0, 0.0]);
        let b = F([2.0, 1.0, -3.0, -0.0]);
        assert_eq!(a.lt(b), M([u64::MAX, 0, 0, 0]));
        assert_eq!(a.gt(b), M([0, 0, u64::MAX, 0]));
        assert_eq!(a.eq(b), M([0, 0, 0, u64::MAX]));
        assert_eq!(a.nan(), M([0, u64::MAX, 0, 0]));
        assert_eq!(a.min(b).0[..3], [1.0, 1.0, -3.0]);
        assert_eq!(a.max(b).0[..3], [2.0, 1.0, -2.0]);
        let s = a.lt(b).select(F4::splat(7.0), F4::splat(9.0));
        assert_eq!(s, F([7.0, 9.0, 9.0, 9.0]));
        let f = F([1.0, f64::INFINITY, f64::NAN, -5e-324]).finite();
        assert_eq!(f, M([u64::MAX, 0, 0, u64::MAX]));
        assert!(f.any() && !M4::splat(false).any());
    }
}
