//! The bottom layer and the crate's one SIMD layer: arithmetic kernels that import nothing of
//! the crate (the deterministic dot product and reductions, `f64` lanes, exponentials, the
//! extremes of short rows, order keys, sums of powers, cache hints) and the one runtime
//! dispatch ([`simd_fn!`]).
//!
//! # The determinism rule
//!
//! Every kernel gives the same bits on every CPU and for every thread count:
//!
//! - A SIMD build does, lane by lane, the same multiply, add, compare and select as the
//!   portable code, in the same order: the lanes and accumulators are fixed by the code, not
//!   by the CPU, and a sum of lanes is taken in lane order.
//! - No fused multiply-add unless the portable code fuses too (`f64::mul_add`, libm's
//!   correctly rounded `fma` where the CPU has no instruction): a fused and an unfused
//!   multiply-add round differently.
//! - A parallel reduction sums fixed blocks in block order, never in the order threads finish.
//! - The CPU is asked what it has in one place (`dispatch.rs`, through [`simd_fn!`]), and
//!   intrinsics (`std::arch`) appear in this folder only (`tests/layers.rs` checks both).
//!
//! Every dispatched kernel has a test that its SIMD build and its portable build agree bit for
//! bit.
mod dispatch;
mod dot;
mod exp;
mod extremes;
mod lanes;
mod order;
mod powers;
mod prefetch;
mod reduce;

pub(crate) use dispatch::simd_fn;
#[cfg(target_arch = "x86_64")]
pub(crate) use dispatch::{has_avx2, has_avx2_fma};
pub use dot::dot;
pub(crate) use exp::{exp_nonpositive, exp_nonpositive_fma};
pub(crate) use extremes::{short_row_extremes, store_pair};
pub use lanes::{Lanes, DUAL_LANES};
pub(crate) use lanes::{F, F4, M4};
pub(crate) use order::ordered_bits;
pub(crate) use powers::power_sums;
#[cfg(test)]
pub(crate) use powers::power_sums_portable;
#[cfg(target_arch = "x86_64")]
pub(crate) use prefetch::prefetch_read;
pub use reduce::{axpy_dot, det_dot};
pub(crate) use reduce::{dot_lanes, lane_min, lane_sum, min_lanes, sum_lanes, ROW_LANES};
