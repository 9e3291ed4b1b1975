//! The greedy walk's blocks: eight positions of the shared order weighed at once.

/// Positions of the shared order that [`take_blocks_from_top`] weighs at once.
pub(super) const WALK_BLOCK: usize = 8;

/// The start of [`take_from_top`]'s walk down a dense row in the shared order, a block of
/// `WALK_BLOCK` positions at a time: while a block's mass is less than what is left to move,
/// every state in it gives all its mass. Checking the rest once a block, not once a state,
/// takes the walk's carried chain of subtractions from one per state to one per block.
///
/// Blocks stay at positions `floor..` (above the destination). `whole(lo, m)` is called with
/// each block taken whole (positions `lo..lo + WALK_BLOCK`, masses `m`). Returns the mass left
/// to move, the end of the positions not yet visited (`order[..hi]`, for the state-by-state
/// walk that finishes), and `sum m * z` over the blocks taken.
#[inline]
pub(super) fn take_blocks_from_top(
    p: &[f64],
    order: &[u32],
    z_in_order: &[f64],
    floor: usize,
    eps: f64,
    mut whole: impl FnMut(usize, &[f64; WALK_BLOCK]),
) -> (f64, usize, f64) {
    assert!(
        order.len() == p.len() && z_in_order.len() == p.len(),
        "one position per state"
    );
    let mut rest = eps;
    let mut hi = order.len();
    let mut acc = [0.0f64; WALK_BLOCK];
    while hi >= floor + WALK_BLOCK {
        let lo = hi - WALK_BLOCK;
        let states = &order[lo..hi];
        let m: [f64; WALK_BLOCK] = std::array::from_fn(|i| p[states[i] as usize]);
        let mass = block_sum(&m);
        if mass >= rest {
            break;
        }
        rest -= mass;
        let z = &z_in_order[lo..hi];
        for i in 0..WALK_BLOCK {
            acc[i] += m[i] * z[i];
        }
        whole(lo, &m);
        hi = lo;
    }
    (rest, hi, block_sum(&acc))
}

/// The sum of eight values in a fixed tree: four independent additions (lanes `i` and
/// `i + 4`), then two, then one.
#[inline(always)]
pub(super) fn block_sum(x: &[f64; WALK_BLOCK]) -> f64 {
    ((x[0] + x[4]) + (x[2] + x[6])) + ((x[1] + x[5]) + (x[3] + x[7]))
}
