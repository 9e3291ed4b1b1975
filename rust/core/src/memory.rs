//! Large state vectors on transparent huge pages.
//!
//! A sweep of a large sparse model reads `v` at random columns. With 4 KiB pages nearly every
//! such read also misses the TLB: at 10^7 states `v` spans about 20,000 pages, several times
//! what the second-level TLB maps, so each read pays a page walk besides its cache miss. On
//! 2 MiB pages the same vector is 40 entries. Linux gives anonymous memory huge pages only
//! where asked (`madvise(MADV_HUGEPAGE)`) unless the system is configured for "always", so
//! the solvers allocate the vectors they read at random through [`state_vector`]. It is a
//! hint: where the kernel declines, or on other systems, the vector is an ordinary one.

/// Vectors smaller than this keep ordinary pages (they fit the TLB's reach anyway).
const HUGE_MIN_BYTES: usize = 4 << 20;
const HUGE_PAGE: usize = 2 << 20;

/// A vector of `n` zeros whose pages the kernel is asked to back with huge pages.
pub(crate) fn state_vector(n: usize) -> Vec<f64> {
    let mut v: Vec<f64> = Vec::with_capacity(n);
    let bytes = n * std::mem::size_of::<f64>();
    if bytes >= HUGE_MIN_BYTES {
        // Advised before the first touch, so the zeros below fault huge pages in.
        advise_huge(v.as_mut_ptr() as usize, bytes);
    }
    v.resize(n, 0.0);
    v
}

#[cfg(target_os = "linux")]
fn advise_huge(start: usize, bytes: usize) {
    // The whole huge pages inside the allocation (madvise needs an aligned start).
    let lo = start.next_multiple_of(HUGE_PAGE);
    let hi = (start + bytes) / HUGE_PAGE * HUGE_PAGE;
    if hi > lo {
        // SAFETY: the range lies inside a live allocation of this process; MADV_HUGEPAGE
        // changes no contents and a failure (e.g. THP disabled) is harmless.
        unsafe {
            libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge(_start: usize, _bytes: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_vectors_are_zeros_at_every_size() {
        for n in [0, 1, 1000, (HUGE_MIN_BYTES / 8) + 3] {
            assert!(state_vector(n).iter().all(|&x| x == 0.0));
            assert_eq!(state_vector(n).len(), n);
        }
    }
}
