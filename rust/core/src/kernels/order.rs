//! Order keys: floats as integers that sort as `f64::total_cmp` does.

/// Maps `x` to an integer with the order of `f64::total_cmp`.
#[inline]
pub(crate) fn ordered_bits(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}
