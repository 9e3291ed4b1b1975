//! Cache hints.

/// A hint to the cache; it reads nothing and never faults, whatever the address.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn prefetch_read<T>(at: *const T) {
    // SAFETY: a prefetch is a hint: it reads nothing and never faults.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(at as *const i8)
    };
}
