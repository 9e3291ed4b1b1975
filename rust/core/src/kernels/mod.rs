//! The bottom layer: arithmetic kernels that import nothing of the crate (the deterministic
//! dot product, order keys, cache hints). Every kernel gives the same bits on every CPU and
//! thread count; SIMD builds do the same multiply and add per lane as the portable code.
mod dot;
mod order;
mod prefetch;

pub use dot::dot;
pub(crate) use order::ordered_bits;
#[cfg(target_arch = "x86_64")]
pub(crate) use prefetch::prefetch_read;
