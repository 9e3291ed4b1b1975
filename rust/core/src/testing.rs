//! Helpers of the crate's unit tests.

/// Uniform draws in `[0, 1)` from a xorshift generator seeded with `seed` (not zero): the
/// unit tests' random rows, reproducible and independent of any crate.
pub fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut x = seed;
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }
}
