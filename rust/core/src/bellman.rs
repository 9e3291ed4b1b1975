//! Robust and RCMDP Bellman operators (paper, eq. "rcmdp_bellman" and
//! "rcmdp_bellman_optimality"): for the reward `r' = w_r * r + w_d * d` (the Lagrangian
//! `r + lam * d`),
//!
//! `q(s, a) = min_{p in P_sa} sum_s' p(s') (r'(s, a, s') + gamma v(s'))`.
//!
//! When `r'` does not depend on `s'`, the order of `z = r' + gamma v` over next states is the
//! order of `v` for every row, so a sweep sorts once ([`Sweep::new`]) and each row pays its
//! nonzeros plus the greedy walk. Rows whose reward depends on `s'` sort on their own.
use crate::ambiguity::{
    interval_values, kl_values, weighted_l1_values, InnerProblem, Interval, Kl, Lanes, SharedKl,
    SharedWeightedL1, WeightedL1, DUAL_LANES, INTERVAL_LANE_ROW, KL_LANE_ROW, WIDE_LANES,
};
use crate::csr::Csr;
use crate::error::{Error, Result};
use crate::exec::Exec;
use crate::kernels::dot;
use crate::kernels::ordered_bits;
#[cfg(target_arch = "x86_64")]
use crate::kernels::prefetch_read;
use crate::model::{Ambiguity, Kernel, Model, RowView, Support, Weights};
use crate::oracle::{moved_mass, take_from_top};
use crate::policy::Policy;
use rayon::prelude::*;
use std::borrow::Cow;
use std::mem::take;

mod srows;

/// Per-thread scratch of a sweep.
#[derive(Default)]
pub struct Scratch {
    order: Vec<u32>,
    pos: Vec<u32>,
    keys: Vec<u64>,
    /// Sort keys (v, position) of a long sparse L1 row.
    wide_keys: Vec<u128>,
    /// A sparse row's z, one per stored entry.
    z: Vec<f64>,
    /// Filled by [`Sweep::row`] when asked to record: how the L1 greedy changed `pbar`.
    moves: Moves,
    /// Sets other than L1: the row's candidates (state, pbar, z, weight), in increasing z
    /// when the set reads the order.
    cand: Candidates,
    /// Filled when recording a set other than L1: the minimiser's entries (state, p).
    minimiser: Vec<(u32, f64)>,
    /// s-rectangular models: the responses, policy and allocation of one state.
    state: srows::StateScratch,
    /// [`merge_run`]'s output before it is copied back.
    merged: Vec<(u32, f64)>,
    /// Rows solved side by side ([`Sweep::dual_rows`]): `pbar`, `z` and `w`, entry-major.
    lanes: [[[f64; DUAL_LANES]; SHORT_ROW]; 3],
    /// The same for [`WIDE_LANES`] rows (weighted L1).
    wide: [[[f64; WIDE_LANES]; SHORT_ROW]; 3],
    /// The order that the current state's rows share, if they do.
    shared: SharedOrder,
}

#[derive(Default)]
struct Candidates {
    states: Vec<u32>,
    pbar: Vec<f64>,
    z: Vec<f64>,
    w: Vec<f64>,
    /// Explicit bounds of each candidate ([`Ambiguity::Bounds`] only, else empty).
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// `0..n`: the candidates are stored in increasing z, so this is their order.
    iota: Vec<u32>,
    /// A sparse row's `ordered_bits(v)` per entry, scratch for [`sparse_order`], and the
    /// positions in that order.
    bits: Vec<u64>,
    keys: Vec<u128>,
    order: Vec<u32>,
    p: Vec<f64>,
}

impl Candidates {
    fn clear(&mut self) {
        self.states.clear();
        self.pbar.clear();
        self.z.clear();
        self.w.clear();
        self.lower.clear();
        self.upper.clear();
    }

    fn push(&mut self, state: u32, pbar: f64, z: f64, w: f64) {
        self.states.push(state);
        self.pbar.push(pbar);
        self.z.push(z);
        self.w.push(w);
    }

    fn push_bounds(&mut self, lower: f64, upper: f64) {
        self.lower.push(lower);
        self.upper.push(upper);
    }

    /// Reorders every candidate field by `idx` (candidate `k` moves to where `idx` names it).
    fn permute(&mut self, idx: &[u32]) {
        let take = |x: &[f64]| idx.iter().map(|&k| x[k as usize]).collect::<Vec<f64>>();
        let (pbar, z, w) = (take(&self.pbar), take(&self.z), take(&self.w));
        if !self.lower.is_empty() {
            (self.lower, self.upper) = (take(&self.lower), take(&self.upper));
        }
        self.states = idx.iter().map(|&k| self.states[k as usize]).collect();
        (self.pbar, self.z, self.w) = (pbar, z, w);
    }

    /// Sorts the candidates by `(z, state)` (rows whose reward depends on the next state).
    fn sort_by_z(&mut self) {
        let n = self.states.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        idx.sort_unstable_by(|&i, &j| {
            let (i, j) = (i as usize, j as usize);
            self.z[i]
                .total_cmp(&self.z[j])
                .then(self.states[i].cmp(&self.states[j]))
        });
        self.permute(&idx);
    }
}

/// One sweep's shared state: the value it is applied to and the shared order of `v`.
///
/// With shaping (`r + phi(s) - next * phi(s')`, weighted by `w_r`; the same for `d`) the sweep
/// works on the effective value `u = v - (w_r next / gamma) phi`, so that `z = r' + gamma u`
/// keeps one shared order, and adds `w_r phi(s)` to every row of state `s`.
pub struct Sweep<'m, 'v> {
    pub model: Model<'m>,
    pub w: Weights,
    /// The effective value `u` (`v` itself without shaping).
    pub v: Cow<'v, [f64]>,
    /// Per-state reward offset `w_r phi_r(s) + w_d phi_d(s)` (empty without shaping).
    offset: Vec<f64>,
    robust: bool,
    /// The weighted reward has a per-transition part.
    trans: bool,
    per_row_sort: bool,
    /// States sorted by `(v, index)` ascending: built for dense kernels and for sparse rows
    /// in simplex support that look off their pattern (empty otherwise: sparse rows in
    /// nominal support order their few entries by [`sparse_order`], and KL reads no order).
    order: Vec<u32>,
    /// The first state of the shared order (robust models; also when `order` is not built).
    lowest: u32,
    /// `gamma u`, the `z` of every dense row whose reward does not depend on the next state
    /// (sets other than L1 only; empty otherwise).
    gz: Vec<f64>,
    /// `0 + gamma u` of the states in `order`, position by position: the `z` of L1's greedy
    /// walk on dense rows whose reward does not depend on the next state (empty otherwise, and
    /// for the other sets).
    z_in_order: Vec<f64>,
    /// Weighted L1 with one weight per next state on dense rows in simplex support: the
    /// homotopy's events, shared by every row (see [`SharedWeightedL1`]).
    shared_l1w: Option<SharedWeightedL1>,
    /// KL on dense rows: the exponentials of the shared `z` (see [`SharedKl`]).
    shared_kl: Option<SharedKl>,
    /// Sparse rows of weighted L1 or L-infinity (nominal support) or KL, whose values the
    /// optimality sweeps may solve side by side ([`Sweep::dual_rows`]).
    side_by_side: bool,
}

/// States per parallel task of a sweep of dense rows.
const DENSE_STATES_PER_TASK: usize = 4;

/// How many rows ahead a sparse sweep prefetches `v` (a few rows' worth of random reads in
/// flight).
const PREFETCH_AHEAD: usize = 4;

/// The values and order that a state's short rows share ([`Sweep::shared_short_order`]).
#[derive(Default)]
struct SharedOrder {
    n: usize,
    /// The lowest position (the first of equal values).
    first: usize,
    /// `gamma v` at the simplex support's destination where it is off the pattern.
    off_pattern: Option<f64>,
    /// `v` at the stored states.
    x: [f64; SHORT_ROW],
    /// The positions by decreasing value.
    top_down: [u8; SHORT_ROW],
}

/// Sparse rows up to this length are held on the stack and scanned, not sorted.
const SHORT_ROW: usize = 16;

/// A sparse row's entry `k` with value `x = v[s']`: keys order like the shared sort of v.
#[inline]
fn v_key(x: f64, k: usize) -> u128 {
    ((ordered_bits(x) as u128) << 32) | k as u128
}

/// Writes into `out` the positions of a sparse row's entries in the shared order of `v`, from
/// `bits[k] = ordered_bits(v[s'_k])`: by `(bits, position)`, which is the shared sort's rule as
/// a row's columns are sorted. Short rows count each entry's rank (branch-free compares that
/// vectorise; insertion sort mispredicts on random keys); longer ones sort [`v_key`]s in
/// `wide`.
fn sparse_order(bits: &[u64], wide: &mut Vec<u128>, out: &mut Vec<u32>) {
    let n = bits.len();
    out.clear();
    if n <= SHORT_ROW {
        let mut order = [0u32; SHORT_ROW];
        for (k, &b) in bits.iter().enumerate() {
            // Entries before k come first when not greater, those after it when smaller.
            let before = bits[..k].iter().map(|&x| (x <= b) as u32).sum::<u32>();
            let after = bits[k + 1..].iter().map(|&x| (x < b) as u32).sum::<u32>();
            order[(before + after) as usize] = k as u32;
        }
        out.extend_from_slice(&order[..n]);
    } else {
        wide.clear();
        wide.extend(
            bits.iter()
                .enumerate()
                .map(|(k, &b)| ((b as u128) << 32) | k as u128),
        );
        wide.sort_unstable();
        out.extend(wide.iter().map(|&key| key as u32));
    }
}

/// A sparse row for the L1 greedy: its entries, the z of entry `k`, and the position of the
/// smallest z.
struct RowGreedy<'a, Z> {
    cols: &'a [u32],
    vals: &'a [f64],
    z: Z,
    first: usize,
    psi: f64,
}

impl<'a, Z: Fn(usize) -> f64> RowGreedy<'a, Z> {
    fn new(cols: &'a [u32], vals: &'a [f64], z: Z, first: usize, psi: f64) -> Self {
        RowGreedy {
            cols,
            vals,
            z,
            first,
            psi,
        }
    }
}

/// The L1 greedy's change to `pbar`: the mass taken, as (state, amount), and the state that
/// received it, with how much.
#[derive(Default)]
struct Moves {
    removed: Vec<(u32, f64)>,
    dest: (u32, f64),
}

/// Where the L1 greedy moves its mass: a stored position (`usize::MAX` for a state off the
/// row's pattern), the state, its nominal mass and its z.
#[derive(Clone, Copy)]
struct Dest {
    pos: usize,
    state: u32,
    mass: f64,
    z: f64,
}

/// The first position of the lowest of `x[..n]` and the last position of the highest, with
/// the two values (`1 <= n <= SHORT_ROW`), by compares of values (-0 equals +0). On x86-64
/// two entries at a time: half the instructions of a scalar pass.
#[inline]
fn extremes(x: &[f64; SHORT_ROW], n: usize) -> (usize, f64, usize, f64) {
    #[cfg(target_arch = "x86_64")]
    {
        extremes_sse2(x, n)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        extremes_scalar(&x[..n])
    }
}

/// `two = [a, b]`, in one store where the target has one.
#[inline(always)]
fn store_pair(two: &mut [f64; 2], a: f64, b: f64) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `two` is two writable f64 (unaligned stores are allowed); SSE2 is part of every
    // x86-64.
    unsafe {
        use std::arch::x86_64::*;
        _mm_storeu_pd(two.as_mut_ptr(), _mm_set_pd(b, a));
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        *two = [a, b];
    }
}

/// [`extremes`] one entry at a time.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn extremes_scalar(x: &[f64]) -> (usize, f64, usize, f64) {
    let (mut first, mut low, mut top, mut high) = (0, x[0], 0, x[0]);
    for (k, &x) in x.iter().enumerate().skip(1) {
        if x < low {
            (first, low) = (k, x);
        }
        if x >= high {
            (top, high) = (k, x);
        }
    }
    (first, low, top, high)
}

/// [`extremes`] in SSE2 (part of every x86-64): minima and maxima of pairs, then the
/// positions where the values equal them, as bit masks. An odd `n` has its last entry
/// repeated in `x[n]` ([`Sweep::gather_short`]), whose position the masks leave out.
#[cfg(target_arch = "x86_64")]
#[inline]
fn extremes_sse2(x: &[f64; SHORT_ROW], n: usize) -> (usize, f64, usize, f64) {
    use std::arch::x86_64::*;
    debug_assert!((1..=SHORT_ROW).contains(&n));
    let pairs = n.div_ceil(2);
    let pair = |i: usize| {
        let two: &[f64; 2] = x[2 * i..2 * i + 2].try_into().expect("a pair");
        // SAFETY: `two` is two readable f64 (unaligned loads are allowed); SSE2 is part of
        // every x86-64.
        unsafe { _mm_loadu_pd(two.as_ptr()) }
    };
    // SAFETY: SSE2 is part of every x86-64 (no other feature is used).
    let (low, high, lows, highs) = unsafe {
        let (mut lo, mut hi) = (pair(0), pair(0));
        for i in 1..pairs {
            let v = pair(i);
            lo = _mm_min_pd(lo, v);
            hi = _mm_max_pd(hi, v);
        }
        let low = _mm_cvtsd_f64(_mm_min_sd(lo, _mm_unpackhi_pd(lo, lo)));
        let high = _mm_cvtsd_f64(_mm_max_sd(hi, _mm_unpackhi_pd(hi, hi)));
        let (at_low, at_high) = (_mm_set1_pd(low), _mm_set1_pd(high));
        let (mut lows, mut highs) = (0u32, 0u32);
        for i in 0..pairs {
            let v = pair(i);
            lows |= (_mm_movemask_pd(_mm_cmpeq_pd(v, at_low)) as u32) << (2 * i);
            highs |= (_mm_movemask_pd(_mm_cmpeq_pd(v, at_high)) as u32) << (2 * i);
        }
        (low, high, lows, highs)
    };
    let stored = (1u32 << n) - 1;
    let first = (lows & stored).trailing_zeros() as usize;
    let top = 31 - (highs & stored).leading_zeros() as usize;
    (first, low, top, high)
}

/// The positions of the lowest and highest of `x[..n]` in the shared order's rule: by value,
/// ties by position, the lowest value's first position and the highest's last. Compares of
/// values ([`extremes`]) agree with it but between -0 and +0, which `ordered_bits` tells
/// apart: where an extreme is zero, the keys decide.
#[inline]
fn short_row_extremes(x: &[f64; SHORT_ROW], n: usize) -> (usize, usize) {
    let (first, low, top, high) = extremes(x, n);
    if low == 0.0 || high == 0.0 {
        return extremes_by_bits(&x[..n]);
    }
    (first, top)
}

/// The positions of the lowest (the first of equal keys) and highest (the last) of `x` in
/// the order of [`ordered_bits`].
fn extremes_by_bits(x: &[f64]) -> (usize, usize) {
    let (mut first, mut top) = (0, 0);
    for (k, b) in x.iter().map(|&x| ordered_bits(x)).enumerate() {
        if b < ordered_bits(x[first]) {
            first = k;
        }
        if b >= ordered_bits(x[top]) {
            top = k;
        }
    }
    (first, top)
}

/// Positions of the shared order that [`take_blocks_from_top`] weighs at once.
const WALK_BLOCK: usize = 8;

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
fn take_blocks_from_top(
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
fn block_sum(x: &[f64; WALK_BLOCK]) -> f64 {
    ((x[0] + x[4]) + (x[2] + x[6])) + ((x[1] + x[5]) + (x[3] + x[7]))
}

impl<'m, 'v> Sweep<'m, 'v> {
    /// Prepares a sweep against `v` (sorting it once when the model is robust).
    pub fn new(model: Model<'m>, w: Weights, v: &'v [f64], exec: &Exec<'_>) -> Result<Self> {
        if v.len() != model.n_states {
            return Err(Error::invalid(
                "v",
                format!(
                    "expected {} values (one per state), got {}",
                    model.n_states,
                    v.len()
                ),
            ));
        }
        if let Some(s) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::invalid("v", format!("entry {s} is not finite")));
        }
        model.check_weights(w)?;
        let (v, offset) = match model.weighted_shaping(w) {
            Some((offset, next)) => {
                // z = r' + offset(s) + gamma v(s') - next(s') = r' + offset(s) + gamma u(s').
                let g = model.gamma;
                let u: Vec<f64> = v
                    .iter()
                    .zip(&next)
                    .map(|(x, nx)| if *nx == 0.0 { *x } else { x - nx / g })
                    .collect();
                if let Some(s) = u.iter().position(|x| !x.is_finite()) {
                    return Err(Error::invalid(
                        "potential",
                        format!("state {s}: the shaped value overflows"),
                    ));
                }
                (Cow::Owned(u), offset)
            }
            None => (Cow::Borrowed(v), Vec::new()),
        };
        let robust = !model.is_nominal();
        let trans = model.depends_on_next_state(w);
        let per_row_sort = robust && trans;
        let other_set =
            robust && (!matches!(model.ambiguity, Ambiguity::L1) || model.is_s_rectangular());
        let dense = matches!(model.kernel, Kernel::Dense(_));
        // Sparse rows compare their few entries by v itself ([`sparse_order`], the shared order's
        // rule); only rows in simplex support look off their pattern in the shared order:
        // the sets other than L1, and L1 rows whose reward depends on s' (the other L1 rows
        // read its first state alone). KL reads no order at all.
        let kl = matches!(model.ambiguity, Ambiguity::Kl);
        let simplex = model.support == Support::Simplex;
        let shared_order = robust && !kl && (dense || (simplex && (other_set || per_row_sort)));
        let mut order = Vec::new();
        let mut lowest = 0;
        if shared_order {
            // Sorting (key, index) pairs in place beats an indirect comparator on v; the keys
            // order like `f64::total_cmp` and the index breaks ties, so the order is unique.
            order = exec.run(|| {
                let mut keyed: Vec<(u64, u32)> = v
                    .par_iter()
                    .enumerate()
                    .map(|(i, &x)| (ordered_bits(x), i as u32))
                    .collect();
                keyed.par_sort_unstable();
                keyed.into_par_iter().map(|(_, i)| i).collect()
            });
            lowest = order[0];
        } else if robust && !kl {
            // The first state of the shared order: the minimum of (v, index), unique.
            lowest = exec.run(|| {
                v.par_iter()
                    .enumerate()
                    .map(|(i, &x)| (ordered_bits(x), i as u32))
                    .min()
                    .map_or(0, |(_, i)| i)
            });
        }
        let gz = if other_set && dense && !trans {
            v.iter().map(|x| model.gamma * x).collect()
        } else {
            Vec::new()
        };
        // Only L1 rows walk it (other sets reach `dense_row` at budget 0 alone, before any walk).
        let z_in_order =
            if dense && shared_order && !trans && matches!(model.ambiguity, Ambiguity::L1) {
                let g = model.gamma;
                order.iter().map(|&j| 0.0 + g * v[j as usize]).collect()
            } else {
                Vec::new()
            };
        let shared_l1w = match model.ambiguity {
            Ambiguity::WeightedL1(weights)
                if !gz.is_empty()
                    && weights.len() == model.n_states
                    && model.support == Support::Simplex
                    && !model.is_s_rectangular() =>
            {
                Some(SharedWeightedL1::new(&gz, weights, &order))
            }
            _ => None,
        };
        let shared_kl = match model.ambiguity {
            Ambiguity::Kl if !gz.is_empty() => SharedKl::new(&gz).map(|mut kl| {
                // A few rows spread over the model set where the others start.
                let rows = model.n_rows();
                let sample = (0..8).map(|k| k * rows / 8).filter_map(|row| {
                    let psi = model.psi(row);
                    match model.row_view(row) {
                        RowView::Dense(p) if psi > 0.0 => Some((p, psi)),
                        _ => None,
                    }
                });
                kl.hint(sample);
                kl
            }),
            _ => None,
        };
        let side_by_side = robust
            && !per_row_sort
            && matches!(model.kernel, Kernel::Sparse { .. })
            && match model.ambiguity {
                Ambiguity::Kl => true,
                Ambiguity::WeightedL1(_) | Ambiguity::Linf => model.support == Support::Nominal,
                _ => false,
            };
        Ok(Sweep {
            model,
            w,
            v,
            offset,
            robust,
            trans,
            per_row_sort,
            order,
            lowest,
            gz,
            z_in_order,
            shared_l1w,
            shared_kl,
            side_by_side,
        })
    }

    /// The robust q-value of row `row = s*A + a`: `r'_sa + min_p p . (r'_sas' + gamma v)`.
    /// With `record`, `scr.moves.dest` and `scr.moves.removed` describe the minimiser's change to `pbar`.
    pub fn row(&self, row: usize, scr: &mut Scratch, record: bool) -> f64 {
        self.row_at(row, self.model.psi(row), scr, record)
    }

    /// [`Sweep::row`] with the budget `psi` (s-rectangular rows take their allocated share).
    fn row_at(&self, row: usize, psi: f64, scr: &mut Scratch, record: bool) -> f64 {
        // Cleared first: callers that record read these even on the nominal fast path.
        scr.moves.removed.clear();
        scr.moves.dest = (0, 0.0);
        let mut c = self.model.reward_sa(self.w, row);
        if !self.offset.is_empty() {
            c += self.offset[row / self.model.n_actions];
        }
        let view = self.model.row_view(row);
        self.prefetch_row(row + PREFETCH_AHEAD);
        if !self.robust && !self.trans {
            // Nominal fast path: the expectation of gamma v under pbar, nothing to record.
            let g = self.model.gamma;
            return c + g * match view {
                RowView::Dense(p) => dot(p, &self.v),
                RowView::Sparse { cols, vals, .. } => cols
                    .iter()
                    .zip(vals)
                    .map(|(&c, &p)| p * self.v[c as usize])
                    .sum::<f64>(),
            };
        }
        let psi = if self.robust { psi } else { 0.0 };
        if self.uses_set(psi) {
            return c + self.set_row(view, row, psi, scr, record);
        }
        c + match view {
            RowView::Dense(p) => self.dense_row(p, dot(p, &self.v), row, psi, scr, record),
            RowView::Sparse { cols, vals, lo } => self.sparse_row(cols, vals, lo, psi, scr, record),
        }
    }

    /// Asks the cache for `v` at the columns of a later sparse row: on large models each entry
    /// of a row is a random read of `v`, and these reads, not arithmetic, bound the sweep.
    #[inline]
    fn prefetch_row(&self, row: usize) {
        #[cfg(target_arch = "x86_64")]
        if let Kernel::Sparse {
            indptr, indices, ..
        } = self.model.kernel
        {
            if row + 1 < indptr.len() {
                let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                for &c in &indices[lo..hi] {
                    prefetch_read(self.v.as_ptr().wrapping_add(c as usize));
                }
            }
        }
    }

    /// Does a row at budget `psi` solve its set's own inner problem (rather than L1's greedy,
    /// or nothing at budget 0)? Explicit bounds define the set whatever the budget.
    fn uses_set(&self, psi: f64) -> bool {
        self.robust
            && match self.model.ambiguity {
                Ambiguity::L1 => false,
                Ambiguity::Bounds { .. } => true,
                _ => psi > 0.0,
            }
    }

    /// A row of a set other than L1: gathers the candidates (in increasing z where the set
    /// reads the order, from the shared sort when there is one) and solves the set's inner
    /// problem on them.
    fn set_row(
        &self,
        view: RowView<'_>,
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let set = self.model.ambiguity;
        let sorted = !matches!(set, Ambiguity::Kl);
        if let (RowView::Dense(p), false) = (view, self.gz.is_empty()) {
            // KL never leaves pbar's support, whatever the model's support says.
            if !sorted || self.model.support == Support::Simplex {
                return self.dense_set_row(p, row, psi, scr, record);
            }
        }
        if let (RowView::Sparse { cols, vals, .. }, Ambiguity::Linf) = (view, set) {
            if self.model.support == Support::Nominal && !self.per_row_sort {
                return self.sparse_linf_row(cols, vals, psi, scr, record);
            }
        }
        let cand = &mut scr.cand;
        // Sparse rows in nominal support without per-transition rewards: the candidates are
        // the stored entries as they are (copied in tight loops) and `order` their ranks in
        // the shared order, sorted; other rows are gathered in increasing z.
        let in_place = match view {
            RowView::Sparse { cols, vals, lo } if !self.per_row_sort => {
                (self.model.support == Support::Nominal || !sorted).then_some((cols, vals, lo))
            }
            _ => None,
        };
        if let (Some((cols, vals, w)), false) = (self.dual_row(view, psi), record) {
            // The value alone needs no order of the row: its dual, read in place.
            let set = WeightedL1 { psi, w };
            if let Some(value) = self.sparse_value_by_dual(cols, vals, set, &mut scr.z) {
                return value;
            }
        }
        if let Some((cols, vals, lo)) = in_place {
            self.copy_sparse_row(cols, vals, lo, sorted, cand);
        } else {
            self.gather(view, row, psi, sorted, cand);
            if sorted && self.per_row_sort {
                cand.sort_by_z();
            }
        }
        let n = cand.states.len();
        cand.p.resize(n, 0.0);
        if cand.iota.len() < n {
            cand.iota = (0..n as u32).collect();
        }
        let order = if in_place.is_some() && sorted {
            &cand.order[..]
        } else {
            &cand.iota[..n]
        };
        let (pbar, z) = (&cand.pbar[..], &cand.z[..]);
        let p = &mut cand.p[..n];
        let value = match set {
            Ambiguity::WeightedL1(_) => WeightedL1 { psi, w: &cand.w }.solve(pbar, z, order, p),
            Ambiguity::Linf => Interval::Ball { psi }.solve(pbar, z, order, p),
            Ambiguity::Bounds { .. } => {
                let (lower, upper) = (&cand.lower[..], &cand.upper[..]);
                Interval::Bounds { lower, upper }.solve(pbar, z, order, p)
            }
            // Without recording, only the value (the same either way).
            Ambiguity::Kl if record => Kl { psi }.solve(pbar, z, order, p),
            Ambiguity::Kl => Kl { psi }.value(pbar, z, p),
            Ambiguity::L1 => unreachable!("L1 rows take the greedy fast path"),
        };
        if record {
            scr.minimiser.clear();
            scr.minimiser.extend(
                cand.states
                    .iter()
                    .zip(cand.p.iter())
                    .filter(|e| *e.1 != 0.0 || self.keeps_zeros())
                    .map(|(&s, &x)| (s, x)),
            );
            if in_place.is_none() {
                scr.minimiser.sort_unstable_by_key(|e| e.0);
            }
        }
        value
    }

    /// A row whose value [`WeightedL1::value`] reads in place, when no minimiser is wanted:
    /// weighted L1 on a sparse row in nominal support without a per-transition reward (`z` is
    /// `gamma v` at the stored columns). Its columns, nominal probabilities and weights.
    fn dual_row<'r>(&self, view: RowView<'r>, psi: f64) -> Option<(&'r [u32], &'r [f64], &'r [f64])>
    where
        'm: 'r,
    {
        match (view, self.model.ambiguity) {
            (RowView::Sparse { cols, vals, lo }, Ambiguity::WeightedL1(w))
                if self.uses_set(psi)
                    && !self.per_row_sort
                    && self.model.support == Support::Nominal =>
            {
                Some((cols, vals, &w[lo..lo + cols.len()]))
            }
            _ => None,
        }
    }

    /// A sparse KL or L-infinity row whose value a sweep may take from [`kl_values`] or
    /// [`interval_values`] beside others (no per-transition reward, budget above 0, no
    /// minimiser wanted): its columns and nominal probabilities (KL keeps `pbar`'s support,
    /// whatever the model's support; L-infinity rows in nominal support).
    fn lane_row<'r>(&self, view: RowView<'r>, psi: f64) -> Option<(&'r [u32], &'r [f64])>
    where
        'm: 'r,
    {
        let nominal = self.model.support == Support::Nominal;
        match (view, self.model.ambiguity) {
            (RowView::Sparse { cols, vals, .. }, Ambiguity::Kl)
                if self.uses_set(psi) && !self.per_row_sort =>
            {
                Some((cols, vals))
            }
            (RowView::Sparse { cols, vals, .. }, Ambiguity::Linf)
                if self.uses_set(psi) && !self.per_row_sort && nominal =>
            {
                Some((cols, vals))
            }
            _ => None,
        }
    }

    /// The q-values of the `k <= L` rows from `first`, side by side, where they are short
    /// [`Sweep::dual_row`]s ([`weighted_l1_values`]) or short [`Sweep::lane_row`]s
    /// ([`kl_values`], [`interval_values`]); lane `i` is None where row `first + i` is not (a
    /// budget of 0, a long row) or where the weighted-L1 dual declined: that row then takes
    /// [`Sweep::row`]. None when fewer than two rows can take the lanes. The same values as
    /// [`Sweep::row`] bit for bit: the weighted-L1 lanes repeat the scalar solve, and short KL
    /// and L-infinity rows take the lanes either way.
    fn dual_rows<const L: usize>(
        &self,
        first: usize,
        k: usize,
        lanes: &mut [[[f64; L]; SHORT_ROW]; 3],
        solve: impl FnOnce([f64; L], &[[f64; L]], &[[f64; L]], &[[f64; L]]) -> [Option<f64>; L],
    ) -> Option<[Option<f64>; L]> {
        if !self.side_by_side || !(2..=L).contains(&k) {
            return None;
        }
        let kl = matches!(self.model.ambiguity, Ambiguity::Kl);
        let linf = matches!(self.model.ambiguity, Ambiguity::Linf);
        let longest = SHORT_ROW.min(KL_LANE_ROW).min(INTERVAL_LANE_ROW);
        let mut rows = [(&[][..], &[][..], &[][..]); L];
        let mut psi = [0.0; L];
        // Lane `l` holds row `first + l` where bit `l` is set; the others repeat a row that
        // takes the lanes (any finite row will do).
        let (mut taken, mut n) = (0u32, 0);
        for l in 0..L {
            // Lanes past `k` repeat the last row.
            let row = first + l.min(k - 1);
            psi[l] = self.model.psi(row);
            let view = self.model.row_view(row);
            let lane_row = if kl || linf {
                // KL and L-infinity read no weights: the probabilities stand in for them
                // (copied; L-infinity's lanes hold 1 there instead, 0 in the padding).
                self.lane_row(view, psi[l])
                    .map(|(cols, vals)| (cols, vals, vals))
            } else {
                self.dual_row(view, psi[l])
            };
            match lane_row {
                Some(lane_row) if lane_row.0.len() <= longest => {
                    rows[l] = lane_row;
                    n = n.max(lane_row.0.len());
                    taken |= u32::from(l < k) << l;
                }
                _ => {}
            }
        }
        if taken.count_ones() < 2 {
            return None;
        }
        if taken != (1 << k) - 1 {
            let stand_in = taken.trailing_zeros() as usize;
            for l in (0..L).filter(|l| taken & 1 << l == 0) {
                (rows[l], psi[l]) = (rows[stand_in], psi[stand_in]);
            }
        }
        for row in first..first + k {
            self.prefetch_row(row + PREFETCH_AHEAD);
        }
        let (g, v) = (self.model.gamma, &self.v[..]);
        let [pbar, z, w] = lanes;
        let (pbar, z, w) = (&mut pbar[..n], &mut z[..n], &mut w[..n]);
        for (l, &(cols, vals, wts)) in rows.iter().enumerate() {
            let len = cols.len();
            let entries = cols.iter().zip(vals).zip(wts);
            for (((p, zj), wj), ((&c, &pj), &wt)) in pbar
                .iter_mut()
                .zip(z.iter_mut())
                .zip(w.iter_mut())
                .zip(entries)
            {
                (p[l], zj[l], wj[l]) = (pj, g * v[c as usize], if linf { 1.0 } else { wt });
            }
            // Padding: the first entry's z and w with pbar 0 (see `weighted_l1_values`), and
            // for L-infinity no room (`live = 0`, see `interval_values`).
            let (z0, w0) = (z[0][l], if linf { 0.0 } else { w[0][l] });
            for ((p, zj), wj) in pbar[len..].iter_mut().zip(&mut z[len..]).zip(&mut w[len..]) {
                (p[l], zj[l], wj[l]) = (0.0, z0, w0);
            }
        }
        let values = solve(psi, pbar, z, w);
        Some(std::array::from_fn(|l| {
            if taken & 1 << l == 0 {
                return None;
            }
            let mut c = self.model.reward_sa(self.w, first + l);
            if !self.offset.is_empty() {
                c += self.offset[(first + l) / self.model.n_actions];
            }
            values[l].map(|x| c + x)
        }))
    }

    /// [`WeightedL1::value`] on a sparse row's stored entries (`z = gamma v`, on the stack for
    /// short rows).
    fn sparse_value_by_dual(
        &self,
        cols: &[u32],
        vals: &[f64],
        set: WeightedL1<'_>,
        buf: &mut Vec<f64>,
    ) -> Option<f64> {
        let g = self.model.gamma;
        let n = cols.len();
        if n <= SHORT_ROW {
            let mut z = [0.0; SHORT_ROW];
            for (zk, &c) in z.iter_mut().zip(cols) {
                *zk = g * self.v[c as usize];
            }
            return set.value(vals, &z[..n]);
        }
        buf.clear();
        buf.extend(cols.iter().map(|&c| g * self.v[c as usize]));
        set.value(vals, buf)
    }

    /// A dense row in simplex support against the shared sort: the set reads the row, `gamma u`
    /// and the shared order in place (no gathering).
    fn dense_set_row(
        &self,
        pbar: &[f64],
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let n = self.model.n_states;
        let p = &mut scr.cand.p;
        p.resize(n, 0.0);
        let (z, order) = (&self.gz[..], &self.order[..]);
        let shared = match (&self.shared_l1w, &self.shared_kl, self.model.ambiguity) {
            (Some(set), _, Ambiguity::WeightedL1(w)) => {
                Some(set.solve(psi, pbar, z, w, record.then_some(&mut p[..])))
            }
            (_, Some(set), Ambiguity::Kl) => set.solve(psi, pbar, z, record.then_some(&mut p[..])),
            _ => None,
        };
        if let Some(value) = shared {
            if record {
                scr.minimiser.clear();
                scr.minimiser.extend(
                    p.iter()
                        .enumerate()
                        .filter(|e| *e.1 != 0.0)
                        .map(|(j, &x)| (j as u32, x)),
                );
            }
            return value;
        }
        let value = match self.model.ambiguity {
            Ambiguity::WeightedL1(w) => {
                let w = self.model.dense_weights(w, row);
                WeightedL1 { psi, w }.solve(pbar, z, order, p)
            }
            Ambiguity::Linf => Interval::Ball { psi }.solve(pbar, z, order, p),
            Ambiguity::Bounds { lower, upper } => {
                let rows = row * n..(row + 1) * n;
                let (lower, upper) = (&lower[rows.clone()], &upper[rows]);
                Interval::Bounds { lower, upper }.solve(pbar, z, order, p)
            }
            // Without recording, only the value (the same either way).
            Ambiguity::Kl if record => Kl { psi }.solve(pbar, z, order, p),
            Ambiguity::Kl => Kl { psi }.value(pbar, z, p),
            Ambiguity::L1 => unreachable!("L1 rows take the greedy fast path"),
        };
        if record {
            scr.minimiser.clear();
            scr.minimiser.extend(
                p.iter()
                    .enumerate()
                    .filter(|e| *e.1 != 0.0)
                    .map(|(j, &x)| (j as u32, x)),
            );
        }
        value
    }

    /// The stored entries of a sparse row as candidates, in storage order (increasing state),
    /// and (`sorted`) their order in the shared sort of `v` into `cand.order` (by [`sparse_order`]:
    /// ties go by position, that is by state, as a row's columns are sorted).
    fn copy_sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        sorted: bool,
        cand: &mut Candidates,
    ) {
        let n = cols.len();
        let g = self.model.gamma;
        cand.clear();
        // Element loops, not `extend_from_slice`: rows of ten entries spent more in the
        // calls to `memmove` than in the copies.
        let copy = |to: &mut Vec<f64>, from: &[f64]| from.iter().for_each(|&x| to.push(x));
        cols.iter().for_each(|&c| cand.states.push(c));
        copy(&mut cand.pbar, vals);
        cand.bits.clear();
        for &c in cols {
            let x = self.v[c as usize];
            cand.z.push(g * x);
            if sorted {
                cand.bits.push(ordered_bits(x));
            }
        }
        match self.model.ambiguity {
            Ambiguity::WeightedL1(w) => copy(&mut cand.w, &w[lo..lo + n]),
            Ambiguity::Bounds { lower, upper } => {
                copy(&mut cand.lower, &lower[lo..lo + n]);
                copy(&mut cand.upper, &upper[lo..lo + n]);
            }
            _ => {}
        }
        if sorted {
            sparse_order(&cand.bits, &mut cand.keys, &mut cand.order);
        }
    }

    /// L-infinity on a sparse row in nominal support, without per-transition rewards: the
    /// greedy of [`Interval`] in place (no gathering), like [`Sweep::sparse_row`]: every entry
    /// at its lower bound `max(pbar - psi, 0)`, then the remaining mass to increasing `z` (the
    /// entries in [`sparse_order`]) up to `min(pbar + psi, 1)`.
    fn sparse_linf_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let n = cols.len();
        if !record && n <= INTERVAL_LANE_ROW {
            // The value alone: the dual, as the sweeps' lanes take it (the row in every lane,
            // so the same bits either way).
            let [pbar, z, live] = &mut scr.lanes;
            for (k, (&c, &x)) in cols.iter().zip(vals).enumerate() {
                (pbar[k], z[k], live[k]) = (
                    [x; DUAL_LANES],
                    [g * self.v[c as usize]; DUAL_LANES],
                    [1.0; DUAL_LANES],
                );
            }
            return interval_values([psi; DUAL_LANES], &pbar[..n], &z[..n], &live[..n])[0];
        }
        let (mut value, mut mass) = (0.0, 0.0);
        let p = &mut scr.cand.p;
        if record {
            p.clear();
            p.extend(vals.iter().map(|&x| (x - psi).max(0.0)));
        }
        // Raises entry `k` (with `z`) from its lower bound by what the remaining mass allows.
        let mut raise = |k: usize, z: f64, value: &mut f64, rest: &mut f64| {
            let x = vals[k];
            let add = ((x + psi).min(1.0) - (x - psi).max(0.0)).min(*rest);
            *value += add * z;
            *rest -= add;
            if record {
                p[k] += add;
            }
        };
        if n <= SHORT_ROW {
            // On the stack; the entries in increasing (v, position) picked by scans until the
            // mass runs out (usually after a few): the minimum keeps the first of equal keys,
            // and `u64::MAX` (above every finite v) marks a position already taken.
            let (mut bits, mut zs) = ([u64::MAX; SHORT_ROW], [0.0; SHORT_ROW]);
            for k in 0..n {
                let v = self.v[cols[k] as usize];
                zs[k] = g * v;
                let lo = (vals[k] - psi).max(0.0);
                value += lo * zs[k];
                mass += lo;
                bits[k] = ordered_bits(v);
            }
            let mut rest = 1.0 - mass;
            while rest > 0.0 {
                let (mut low, mut at) = (u64::MAX, SHORT_ROW);
                for (k, &b) in bits[..n].iter().enumerate() {
                    if b < low {
                        (low, at) = (b, k);
                    }
                }
                if at == SHORT_ROW {
                    break;
                }
                bits[at] = u64::MAX;
                raise(at, zs[at], &mut value, &mut rest);
            }
        } else {
            let (zs, bits) = (&mut scr.z, &mut scr.keys);
            zs.clear();
            bits.clear();
            for (&c, &x) in cols.iter().zip(vals) {
                let v = self.v[c as usize];
                let z = g * v;
                let lo = (x - psi).max(0.0);
                value += lo * z;
                mass += lo;
                zs.push(z);
                bits.push(ordered_bits(v));
            }
            sparse_order(bits, &mut scr.wide_keys, &mut scr.pos);
            let mut rest = 1.0 - mass;
            for &k in scr.pos.iter() {
                if rest <= 0.0 {
                    break;
                }
                raise(k as usize, zs[k as usize], &mut value, &mut rest);
            }
        }
        if record {
            scr.minimiser.clear();
            scr.minimiser
                .extend(cols.iter().zip(p.iter()).map(|(&s, &x)| (s, x)));
        }
        value
    }

    /// Sparse kernels keep their stored entries in the worst-case kernel (zeros included).
    fn keeps_zeros(&self) -> bool {
        matches!(self.model.kernel, Kernel::Sparse { .. })
    }

    /// The candidates of `row`: the states nature may use, with pbar, z and weight.
    fn gather(&self, view: RowView<'_>, row: usize, psi: f64, sorted: bool, cand: &mut Candidates) {
        cand.clear();
        let g = self.model.gamma;
        let nominal_only =
            self.model.support == Support::Nominal || matches!(self.model.ambiguity, Ambiguity::Kl);
        let n_states = self.model.n_states;
        let weight = |pos: usize| match self.model.ambiguity {
            // One weight per next state (dense kernels only): position `row * S + j` reads `j`.
            Ambiguity::WeightedL1(w) if w.len() == n_states && !self.keeps_zeros() => {
                w[pos % n_states]
            }
            Ambiguity::WeightedL1(w) => w[pos],
            _ => 1.0,
        };
        let bounds = match self.model.ambiguity {
            Ambiguity::Bounds { lower, upper } => Some((lower, upper)),
            _ => None,
        };
        match view {
            RowView::Dense(p) => {
                let n = self.model.n_states;
                let base = row * n;
                let mut add = |j: usize| {
                    if !nominal_only || p[j] > 0.0 {
                        let t = if self.trans {
                            self.model.reward_trans(self.w, base + j)
                        } else {
                            0.0
                        };
                        cand.push(j as u32, p[j], t + g * self.v[j], weight(base + j));
                        if let Some((lo, hi)) = bounds {
                            cand.push_bounds(lo[base + j], hi[base + j]);
                        }
                    }
                };
                if sorted && !self.per_row_sort {
                    self.order.iter().for_each(|&j| add(j as usize));
                } else {
                    (0..n).for_each(add);
                }
            }
            RowView::Sparse { cols, vals, lo } => {
                let z = |k: usize| {
                    let t = if self.trans {
                        self.model.reward_trans(self.w, lo + k)
                    } else {
                        0.0
                    };
                    t + g * self.v[cols[k] as usize]
                };
                let (mut bits, mut keys) = (take(&mut cand.bits), take(&mut cand.keys));
                let mut order = take(&mut cand.order);
                let mut add = |k: usize| {
                    cand.push(cols[k], vals[k], z(k), weight(lo + k));
                    if let Some((lower, upper)) = bounds {
                        cand.push_bounds(lower[lo + k], upper[lo + k]);
                    }
                };
                if sorted && !self.per_row_sort {
                    // The entries in the shared order of v, by (v, position).
                    bits.clear();
                    bits.extend(cols.iter().map(|&c| ordered_bits(self.v[c as usize])));
                    sparse_order(&bits, &mut keys, &mut order);
                    order.iter().for_each(|&k| add(k as usize));
                } else {
                    (0..cols.len()).for_each(add);
                }
                (cand.bits, cand.keys, cand.order) = (bits, keys, order);
                if !nominal_only {
                    self.gather_off_pattern(cols, psi, cand);
                }
            }
        }
    }

    /// L-infinity on a sparse row with simplex support: each state off the pattern can take
    /// at most `psi`, so the cheapest `ceil(1 / psi)` of them (in the shared order of `v`, their
    /// reward part being 0) are all nature can use.
    fn gather_off_pattern(&self, cols: &[u32], psi: f64, cand: &mut Candidates) {
        let g = self.model.gamma;
        let wanted = (1.0 / psi).ceil().min(self.model.n_states as f64) as usize;
        let extra = self
            .order
            .iter()
            .filter(|&&s| cols.binary_search(&s).is_err())
            .take(wanted);
        let off: Vec<u32> = extra.copied().collect();
        for s in off {
            cand.push(s, 0.0, g * self.v[s as usize], 1.0);
        }
        if !self.per_row_sort {
            // Merge into the sorted candidates: one more sort of a short list.
            self.sort_merged(cand);
        }
    }

    /// Sorts the candidates (distinct states, `z = gamma v`) in the shared order of `v`:
    /// by `(v, state)`.
    fn sort_merged(&self, cand: &mut Candidates) {
        let n = cand.states.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        idx.sort_unstable_by_key(|&k| {
            let s = cand.states[k as usize];
            (ordered_bits(self.v[s as usize]), s)
        });
        cand.permute(&idx);
    }

    /// `p` is the row's `S` probabilities, `pv` their expectation of `v`.
    fn dense_row(
        &self,
        p: &[f64],
        pv: f64,
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let n = self.model.n_states;
        let base = row * n;
        let g = self.model.gamma;
        let trans = self.trans;
        let t = |j: usize| {
            if trans {
                self.model.reward_trans(self.w, base + j)
            } else {
                0.0
            }
        };
        let z = |j: usize| t(j) + g * self.v[j];
        let mut value = g * pv;
        if trans {
            value += (0..n).map(|j| p[j] * t(j)).sum::<f64>();
        }
        if psi == 0.0 {
            return value;
        }
        let order: &[u32] = if self.per_row_sort {
            scr.order.clear();
            scr.order.extend(0..n as u32);
            let zs: Vec<f64> = (0..n).map(z).collect();
            scr.order.sort_unstable_by(|&i, &j| {
                zs[i as usize].total_cmp(&zs[j as usize]).then(i.cmp(&j))
            });
            &scr.order
        } else {
            &self.order
        };
        // The destination's position in the order: the lowest state, or the lowest in the
        // row's support.
        let dest_at = match self.model.support {
            Support::Simplex => 0,
            Support::Nominal => order
                .iter()
                .position(|&j| p[j as usize] > 0.0)
                .expect("a distribution has a positive entry"),
        };
        let dest = order[dest_at] as usize;
        let eps = moved_mass(psi, p[dest]);
        value += eps * z(dest);
        let mut rest = eps;
        let mut unvisited = order;
        if !self.z_in_order.is_empty() {
            // Whole blocks first (they stay above the destination), then state by state.
            let removed = &mut scr.moves.removed;
            let (left, hi, taken) =
                take_blocks_from_top(p, order, &self.z_in_order, dest_at + 1, eps, |lo, m| {
                    if record {
                        for i in (0..WALK_BLOCK).rev() {
                            if m[i] > 0.0 {
                                removed.push((order[lo + i], m[i]));
                            }
                        }
                    }
                });
            value -= taken;
            (rest, unvisited) = (left, &order[..hi]);
        }
        let top_down = unvisited.iter().rev().map(|&j| (j as usize, p[j as usize]));
        if !trans && !record {
            // The common case in a loop of its own: nothing recorded, `z` read from `v` alone.
            take_from_top(rest, dest, top_down, |j, amount| {
                value -= amount * (0.0 + g * self.v[j])
            });
            return value;
        }
        let removed = &mut scr.moves.removed;
        take_from_top(rest, dest, top_down, |j, amount| {
            value -= amount * z(j);
            if record {
                removed.push((j as u32, amount));
            }
        });
        if record {
            scr.moves.dest = (dest as u32, eps);
        }
        value
    }

    /// A sparse row of L1 (or a nominal row whose reward depends on the next state).
    fn sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        if psi == 0.0 || self.per_row_sort {
            return self.sparse_row_by_z(cols, vals, lo, psi, scr, record);
        }
        if cols.len() <= SHORT_ROW {
            return self.short_sparse_row(cols, vals, psi, scr, record);
        }
        // z = gamma v (rows that read the shared order have no reward on s'); keys ordered
        // like the shared sort of v, whose ties go by state index because a row's columns
        // are sorted, with the position in the low bits.
        let g = self.model.gamma;
        let keys = &mut scr.wide_keys;
        keys.clear();
        let mut value = 0.0;
        for (k, (&c, &p)) in cols.iter().zip(vals).enumerate() {
            let x = self.v[c as usize];
            value += p * x;
            keys.push(v_key(x, k));
        }
        keys.sort_unstable();
        let first = keys[0] as u32 as usize;
        let top_down = keys.iter().rev().map(|&key| key as u32 as usize);
        let z = |k: usize| g * self.v[cols[k] as usize];
        let greedy = RowGreedy::new(cols, vals, z, first, psi);
        let value = g * value;
        self.sparse_greedy(greedy, value, top_down, &mut scr.moves, record)
    }

    /// A short sparse row against the shared order, held on the stack: its values are
    /// gathered as the nominal sweep gathers them, its extremes found side by side
    /// ([`extremes`]), and the walk usually stops after the highest state or one more, found
    /// by a scan of their order's keys.
    fn short_sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let n = cols.len();
        let (cols, vals) = (&cols[..n], &vals[..n]);
        let mut x = [0.0; SHORT_ROW];
        let value = self.gather_short(cols, vals, &mut x);
        let value = g * value;
        let (first, top) = short_row_extremes(&x, n);
        let dest = self.short_row_dest(cols, vals, first, x[first]);
        // Keys in the order's rule, made when the walk goes past the highest state; a
        // finite v never maps to 0, so 0 marks a position already taken.
        let mut bits = [0u64; SHORT_ROW];
        let (mut next, mut made) = (Some(top), false);
        // The closure holds references: the arrays are not copied into it.
        let (bits, xs) = (&mut bits, &x);
        let top_down = std::iter::from_fn(move || {
            if let Some(top) = next.take() {
                return Some(top);
            }
            if !made {
                for (b, &x) in bits.iter_mut().zip(&xs[..n]) {
                    *b = ordered_bits(x);
                }
                (bits[top], made) = (0, true);
            }
            let (mut at, mut high) = (0, 0);
            for (k, &b) in bits[..n].iter().enumerate() {
                if b >= high {
                    (at, high) = (k, b);
                }
            }
            if high == 0 {
                return None;
            }
            bits[at] = 0;
            Some(at)
        });
        let z = |k: usize| g * x[k];
        let walk = (cols, vals, psi, record);
        self.walk_to(dest, walk, value, top_down, z, &mut scr.moves)
    }

    /// `pbar . v` over a short row, summed in order, with `v` at its states into `x`, the
    /// last repeated once where the row's length is odd ([`extremes`] reads pairs). On
    /// x86-64 each pair goes in with one 16-byte store: two 8-byte stores that a 16-byte load
    /// then reads cannot be forwarded to it, and that stall cost the robust sweep of random
    /// rows of 10 a fifth (one thread, extremes found pairwise: 14.4 ms against 11.1-11.5 ms).
    #[inline]
    fn gather_short(&self, cols: &[u32], vals: &[f64], x: &mut [f64; SHORT_ROW]) -> f64 {
        let n = cols.len();
        let mut value = 0.0;
        let mut k = 0;
        while k < n {
            let a = self.v[cols[k] as usize];
            value += vals[k] * a;
            let b = match cols.get(k + 1) {
                Some(&c) => {
                    let b = self.v[c as usize];
                    value += vals[k + 1] * b;
                    b
                }
                None => a,
            };
            let two: &mut [f64; 2] = (&mut x[k..k + 2]).try_into().expect("a pair");
            store_pair(two, a, b);
            k += 2;
        }
        value
    }

    /// Where a short row's greedy moves its mass: the simplex support's lowest state when
    /// the row does not store it, else the row's lowest position `first` (value `low`).
    fn short_row_dest(&self, cols: &[u32], vals: &[f64], first: usize, low: f64) -> Dest {
        let g = self.model.gamma;
        let lowest = self.v[self.lowest as usize];
        // A row that stores the lowest state has its value as its own lowest.
        let stored = low == lowest && cols.binary_search(&self.lowest).is_ok();
        match self.model.support {
            Support::Simplex if !stored => Dest {
                pos: usize::MAX,
                state: self.lowest,
                mass: 0.0,
                z: g * lowest,
            },
            _ => Dest {
                pos: first,
                state: cols[first],
                mass: vals[first],
                z: g * low,
            },
        }
    }

    /// [`Sweep::best_actions`] one state at a time, each state's rows in their shared order
    /// where they have one. A loop of its own: the per-state test inside `best_actions`'s
    /// loop cost the nominal sweep 17% (1.8 to 2.1 ms on the 316 x 316 grid).
    fn best_actions_in_shared_order(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
    ) {
        let a_n = self.model.n_actions;
        let mut order = SharedOrder::default();
        for (i, value) in values.iter_mut().enumerate() {
            // The state's rows read `v` once: one hint a state, as far ahead as the rows'.
            self.prefetch_row((s0 + i) * a_n + PREFETCH_AHEAD);
            let shared = self.shared_short_order(s0 + i, &mut order);
            let mut best = (f64::NEG_INFINITY, 0u32);
            for a in 0..a_n {
                let row = (s0 + i) * a_n + a;
                let q = if shared {
                    self.row_in_shared_order(row, &order)
                } else {
                    self.row(row, scr, false)
                };
                if q > best.0 {
                    best = (q, a as u32);
                }
            }
            *value = best.0;
            if let Some(policy) = policy.as_deref_mut() {
                policy[i] = best.1;
            }
        }
    }

    /// Whether state `s`'s rows under a randomised `policy` share an order, which is then
    /// in `scr.shared` (a deterministic policy reads one row a state: nothing to share).
    fn shares_rows_of(&self, policy: &Policy<'_>, s: usize, scr: &mut Scratch) -> bool {
        matches!(policy, Policy::Randomized(_))
            && self.shares_short_rows()
            && self.shared_short_order(s, &mut scr.shared)
    }

    /// Whether a state's rows may share one order of their stored states (robust L1 rows of
    /// `v` alone: [`Sweep::short_sparse_row`]'s case), where their patterns agree.
    fn shares_short_rows(&self) -> bool {
        self.robust
            && !self.trans
            && matches!(self.model.ambiguity, Ambiguity::L1)
            && matches!(self.model.kernel, Kernel::Sparse { .. })
    }

    /// The order of [`Sweep::short_sparse_row`] for all of state `s`'s rows at once, into
    /// `order`, where they are short, robust and store the same states (a grid's actions
    /// reach the same neighbours with other probabilities): the values are read and ordered
    /// once instead of once a row. Returns whether they do.
    fn shared_short_order(&self, s: usize, order: &mut SharedOrder) -> bool {
        let Kernel::Sparse {
            indptr, indices, ..
        } = self.model.kernel
        else {
            return false;
        };
        let a_n = self.model.n_actions;
        let lo = indptr[s * a_n] as usize;
        let n = indptr[s * a_n + 1] as usize - lo;
        if n == 0 || n > SHORT_ROW || self.model.psi(s * a_n) == 0.0 {
            return false;
        }
        let cols = &indices[lo..lo + n];
        for row in s * a_n + 1..(s + 1) * a_n {
            let start = indptr[row] as usize;
            if indptr[row + 1] as usize - start != n || self.model.psi(row) == 0.0 {
                return false;
            }
            // A hand loop: `memcmp` costs more than these few entries.
            #[allow(clippy::needless_range_loop)]
            for k in 0..n {
                if indices[start + k] != cols[k] {
                    return false;
                }
            }
        }
        order.n = n;
        let mut bits = [0u64; SHORT_ROW];
        let mut stores_lowest = false;
        #[allow(clippy::needless_range_loop)] // `k` is a position in three arrays
        for k in 0..n {
            order.x[k] = self.v[cols[k] as usize];
            bits[k] = ordered_bits(order.x[k]);
            stores_lowest |= cols[k] == self.lowest;
        }
        // Decreasing value, the last of equal values first (the scans' order of
        // `short_sparse_row`): each position's rank counts the entries that precede it.
        // Branch-free compares; an insertion sort mispredicts on random keys.
        let bits = &bits[..n];
        for (k, &b) in bits.iter().enumerate() {
            let before = bits[..k].iter().map(|&x| (x > b) as u8).sum::<u8>();
            let after = bits[k + 1..].iter().map(|&x| (x >= b) as u8).sum::<u8>();
            order.top_down[(before + after) as usize] = k as u8;
        }
        // The lowest value's first position comes last.
        order.first = order.top_down[n - 1] as usize;
        // The simplex support's destination off the pattern, as in `sparse_greedy`.
        order.off_pattern = match self.model.support {
            Support::Simplex if !stores_lowest => {
                Some(self.model.gamma * self.v[self.lowest as usize])
            }
            _ => None,
        };
        true
    }

    /// [`Sweep::row`] (not recorded) of a row whose state's rows share `order`: the same
    /// sums as [`Sweep::short_sparse_row`] and [`Sweep::sparse_greedy`].
    fn row_in_shared_order(&self, row: usize, order: &SharedOrder) -> f64 {
        self.row_in_shared_order_with(row, order, |_, _| {}).0
    }

    /// [`Sweep::row_in_shared_order`], calling `taken(position, amount)` for each stored
    /// state that loses mass; also returns where the mass goes: its position (`usize::MAX`
    /// off the pattern) and amount.
    #[inline(always)]
    fn row_in_shared_order_with(
        &self,
        row: usize,
        order: &SharedOrder,
        mut taken: impl FnMut(usize, f64),
    ) -> (f64, usize, f64) {
        let Kernel::Sparse { indptr, data, .. } = self.model.kernel else {
            unreachable!("shared orders are built for sparse rows")
        };
        let n = order.n;
        let lo = indptr[row] as usize;
        let vals = &data[lo..lo + n];
        let mut c = self.model.reward_sa(self.w, row);
        if !self.offset.is_empty() {
            c += self.offset[row / self.model.n_actions];
        }
        let g = self.model.gamma;
        let mut value = 0.0;
        for (p, x) in vals.iter().zip(&order.x[..n]) {
            value += p * x;
        }
        let mut value = g * value;
        let (dest_pos, dest_mass, dest_z) = match order.off_pattern {
            Some(z) => (usize::MAX, 0.0, z),
            None => {
                let f = order.first;
                (f, vals[f], g * order.x[f])
            }
        };
        let eps = moved_mass(self.model.psi(row), dest_mass);
        value += eps * dest_z;
        // `take_from_top` without its branches: every position, each taking what is left
        // of `eps` up to its mass (then nothing). The same amounts and the same sums, but
        // for a value of exactly -0 that a zero amount may turn into +0. Whether a state
        // still takes mass is random on a grid, and mispredicting it cost more (the grid's
        // robust sweep 3.85 ms against 3.43 ms) than visiting its few other states in vain.
        let mut rest = eps;
        for &k in &order.top_down[..n] {
            let k = k as usize;
            let mass = if k == dest_pos { 0.0 } else { vals[k] };
            let take = if mass < rest { mass } else { rest };
            rest = if mass < rest { rest - mass } else { 0.0 };
            value -= take * (g * order.x[k]);
            if take > 0.0 {
                taken(k, take);
            }
        }
        (c + value, dest_pos, eps)
    }

    /// The worst-case row of state `s` under a randomised `policy` whose actions' rows share
    /// `scr.shared`, appended to `out`; returns the policy's q-value. The rows have the same
    /// stored states and the same destination, so they add position by position, in the
    /// order of actions: the sums of [`Sweep::push_row_kernel`] merged by `merge_run`,
    /// without its searches, insertions and copies (a third of RCPG's evaluations went into
    /// those kernels).
    fn push_shared_kernel(
        &self,
        s: usize,
        policy: &Policy<'_>,
        scr: &Scratch,
        out: &mut Vec<(u32, f64)>,
    ) -> f64 {
        let Kernel::Sparse {
            indptr,
            indices,
            data,
        } = self.model.kernel
        else {
            unreachable!("shared orders are built for sparse rows")
        };
        let a_n = self.model.n_actions;
        let order = &scr.shared;
        let n = order.n;
        // The merged row so far: the stored states' entries and the destination's off the
        // pattern (None until a row moves mass there).
        let mut merged = [0.0; SHORT_ROW];
        let mut off: Option<f64> = None;
        let (mut any, mut total) = (false, 0.0);
        policy.for_actions(s, a_n, |a, w| {
            let row = s * a_n + a;
            let lo = indptr[row] as usize;
            let mut entries = [0.0; SHORT_ROW];
            for (e, &p) in entries.iter_mut().zip(&data[lo..lo + n]) {
                *e = w * p;
            }
            let (q, dest, eps) =
                self.row_in_shared_order_with(row, order, |k, amount| entries[k] -= w * amount);
            let mut off_row = None;
            if eps > 0.0 {
                match entries.get_mut(dest) {
                    Some(e) => *e += w * eps,
                    None => off_row = Some(w * eps),
                }
            }
            if any {
                for (m, e) in merged[..n].iter_mut().zip(&entries[..n]) {
                    *m += e;
                }
                off = match (off, off_row) {
                    (Some(m), Some(e)) => Some(m + e),
                    (m, e) => m.or(e),
                };
            } else {
                (merged, off, any) = (entries, off_row, true);
            }
            total += w * q;
        });
        if !any {
            return total;
        }
        let lo = indptr[s * a_n] as usize;
        let cols = &indices[lo..lo + n];
        let at = cols.partition_point(|&c| c < self.lowest);
        let entry = |k: usize| (cols[k], merged[k]);
        out.extend((0..at).map(entry));
        out.extend(off.map(|m| (self.lowest, m)));
        out.extend((at..n).map(entry));
        total
    }

    /// A sparse row whose entries are sorted by their own z (rewards on the next state, or
    /// budget 0, where only the value is needed).
    fn sparse_row_by_z(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let zs = &mut scr.z;
        zs.clear();
        zs.extend((0..cols.len()).map(|k| {
            let t = if self.trans {
                self.model.reward_trans(self.w, lo + k)
            } else {
                0.0
            };
            t + g * self.v[cols[k] as usize]
        }));
        let value: f64 = vals.iter().zip(zs.iter()).map(|(p, z)| p * z).sum();
        if psi == 0.0 {
            return value;
        }
        let pos = &mut scr.pos;
        pos.clear();
        pos.extend(0..cols.len() as u32);
        pos.sort_unstable_by(|&i, &j| {
            let (i, j) = (i as usize, j as usize);
            zs[i].total_cmp(&zs[j]).then(cols[i].cmp(&cols[j]))
        });
        let first = pos[0] as usize;
        let top_down = pos.iter().rev().map(|&k| k as usize);
        let z = |k: usize| zs[k];
        let greedy = RowGreedy::new(cols, vals, z, first, psi);
        self.sparse_greedy(greedy, value, top_down, &mut scr.moves, record)
    }

    /// The L1 greedy on a sparse row: nature moves `psi / 2` of mass (at most what the
    /// destination lacks) to the destination from the positions of `top_down` (decreasing z).
    fn sparse_greedy(
        &self,
        row: RowGreedy<'_, impl Fn(usize) -> f64>,
        value: f64,
        top_down: impl Iterator<Item = usize>,
        moves: &mut Moves,
        record: bool,
    ) -> f64 {
        let RowGreedy {
            cols,
            vals,
            z,
            first,
            psi,
        } = row;
        let g = self.model.gamma;
        let stored = Dest {
            pos: first,
            state: cols[first],
            mass: vals[first],
            z: z(first),
        };
        // The destination: a stored position, or (simplex support) a state off the pattern.
        let dest = match self.model.support {
            Support::Nominal => stored,
            Support::Simplex => {
                // The smallest z off the pattern is that of the first unstored state in the
                // order of v (its reward part is 0): at most `cols.len() + 1` probes.
                let off = if self.per_row_sort {
                    self.order
                        .iter()
                        .find(|&&s| cols.binary_search(&s).is_err())
                        .filter(|&&s| g * self.v[s as usize] < z(first))
                } else {
                    Some(&self.lowest).filter(|&&s| cols.binary_search(&s).is_err())
                };
                match off {
                    Some(&s) => Dest {
                        pos: usize::MAX,
                        state: s,
                        mass: 0.0,
                        z: g * self.v[s as usize],
                    },
                    None => stored,
                }
            }
        };
        self.walk_to(dest, (cols, vals, psi, record), value, top_down, z, moves)
    }

    /// The L1 greedy's walk once its destination is known: `eps` of mass to `dest`, taken
    /// from the positions of `top_down`; `value` is `pbar . z`, and the result the row's.
    fn walk_to(
        &self,
        dest: Dest,
        (cols, vals, psi, record): (&[u32], &[f64], f64, bool),
        mut value: f64,
        top_down: impl Iterator<Item = usize>,
        z: impl Fn(usize) -> f64,
        moves: &mut Moves,
    ) -> f64 {
        let eps = moved_mass(psi, dest.mass);
        value += eps * dest.z;
        let top_down = top_down.map(|k| (k, vals[k]));
        take_from_top(eps, dest.pos, top_down, |k, amount| {
            value -= amount * z(k);
            if record {
                moves.removed.push((cols[k], amount));
            }
        });
        if record {
            moves.dest = (dest.state, eps);
        }
        value
    }

    /// The worst-case distribution of `row` (sorted by state), scaled by `weight`, appended
    /// to `out`; returns the row's q-value.
    fn push_row_kernel(
        &self,
        row: usize,
        psi: f64,
        weight: f64,
        scr: &mut Scratch,
        out: &mut Vec<(u32, f64)>,
    ) -> f64 {
        let q = self.row_at(row, psi, scr, true);
        let start = out.len();
        if self.uses_set(psi) {
            out.extend(scr.minimiser.iter().map(|&(j, x)| (j, weight * x)));
            return q;
        }
        match self.model.row_view(row) {
            RowView::Dense(p) => {
                out.extend(p.iter().enumerate().map(|(j, &x)| (j as u32, weight * x)));
                let seg = &mut out[start..];
                seg[scr.moves.dest.0 as usize].1 += weight * scr.moves.dest.1;
                for &(j, amount) in &scr.moves.removed {
                    seg[j as usize].1 -= weight * amount;
                }
            }
            RowView::Sparse { cols, vals, .. } => {
                out.extend(cols.iter().zip(vals).map(|(&c, &x)| (c, weight * x)));
                for &(j, amount) in &scr.moves.removed {
                    let k = cols.binary_search(&j).expect("removed from a stored entry");
                    out[start + k].1 -= weight * amount;
                }
                let (dest, eps) = scr.moves.dest;
                if eps > 0.0 {
                    match cols.binary_search(&dest) {
                        Ok(k) => out[start + k].1 += weight * eps,
                        Err(k) => out.insert(start + k, (dest, weight * eps)),
                    }
                }
            }
        }
        q
    }

    /// `(T v)(s) = max_a q(s, a)` and the greedy action (the first maximiser).
    /// s-rectangular models: the optimal value and the most likely action of the optimal
    /// randomised policy ([`Sweep::s_optimality`] gives the policy).
    pub fn optimality(&self, exec: &Exec<'_>) -> (Vec<f64>, Vec<u32>) {
        let a_n = self.model.n_actions;
        if self.model.is_s_rectangular() {
            let (tv, pi) = self.s_optimality(exec);
            return (tv, crate::policy::first_maximisers(&pi, a_n));
        }
        let (mut tv, mut policy) = (
            vec![0.0; self.model.n_states],
            vec![0u32; self.model.n_states],
        );
        let chunk = self.states_per_task();
        exec.run(|| {
            tv.par_chunks_mut(chunk)
                .zip(policy.par_chunks_mut(chunk))
                .enumerate()
                .for_each_init(Scratch::default, |scr, (i, (tv, policy))| {
                    self.best_actions(i * chunk, tv, Some(policy), scr)
                })
        });
        (tv, policy)
    }

    /// States per parallel task of the optimality sweeps: on sparse rows, enough for the rows
    /// that [`Sweep::dual_rows`] takes side by side (eight weighted-L1 rows, four of the other
    /// sets), so that the lanes fill from consecutive states.
    fn states_per_task(&self) -> usize {
        if matches!(self.model.kernel, Kernel::Dense(_)) {
            // A few states whatever the number of actions: dense rows are long.
            return DENSE_STATES_PER_TASK;
        }
        let lanes = match self.model.ambiguity {
            Ambiguity::Kl | Ambiguity::Linf => DUAL_LANES,
            _ => WIDE_LANES,
        };
        (lanes / self.model.n_actions).max(1)
    }

    /// The best robust q-value of each state from `s0` into `values` and, when given, its first
    /// maximiser into `policy` (whatever the sign of a zero). The states' rows are taken in
    /// order, several at a time side by side where [`Sweep::dual_rows`] takes them.
    fn best_actions(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
    ) {
        let a_n = self.model.n_actions;
        if !self.side_by_side {
            // Where the block's first state's rows share their pattern, the others' most
            // likely do too (a model's actions reach the same neighbours or do not).
            if self.shares_short_rows() && self.shared_short_order(s0, &mut SharedOrder::default())
            {
                return self.best_actions_in_shared_order(s0, values, policy, scr);
            }
            // One row at a time (the loop below costs the nominal sweep a fifth more).
            for (i, value) in values.iter_mut().enumerate() {
                let mut best = (f64::NEG_INFINITY, 0u32);
                for a in 0..a_n {
                    let q = self.row((s0 + i) * a_n + a, scr, false);
                    if q > best.0 {
                        best = (q, a as u32);
                    }
                }
                *value = best.0;
                if let Some(policy) = policy.as_deref_mut() {
                    policy[i] = best.1;
                }
            }
            return;
        }
        let kl = matches!(self.model.ambiguity, Ambiguity::Kl);
        let linf = matches!(self.model.ambiguity, Ambiguity::Linf);
        if !kl && !linf {
            // Weighted L1: two states' rows at once (see `WIDE_LANES`).
            self.in_groups::<WIDE_LANES>(s0, values, policy, scr, |first, k, scr| {
                self.dual_rows(first, k, &mut scr.wide, weighted_l1_values)
            });
        } else {
            let solve = |psi, pbar: &[Lanes], z: &[Lanes], w: &[Lanes]| {
                if kl {
                    kl_values(psi, pbar, z, None).map(Some)
                } else {
                    interval_values(psi, pbar, z, w).map(Some)
                }
            };
            self.in_groups::<DUAL_LANES>(s0, values, policy, scr, |first, k, scr| {
                self.dual_rows(first, k, &mut scr.lanes, solve)
            });
        }
    }

    /// [`Sweep::best_actions`] on `L` rows at a time, whose q-values `group(first, k, scr)`
    /// gives side by side where it can (`None`, or `None` in a lane, leaves the row to
    /// [`Sweep::row`]).
    fn in_groups<const L: usize>(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
        mut group: impl FnMut(usize, usize, &mut Scratch) -> Option<[Option<f64>; L]>,
    ) {
        let a_n = self.model.n_actions;
        let rows = s0 * a_n..(s0 + values.len()) * a_n;
        let mut best = (f64::NEG_INFINITY, 0u32);
        // The state and action of the current row, counted (a division per row showed in the
        // nominal sweep's time).
        let (mut s, mut a) = (0, 0);
        for first in rows.clone().step_by(L) {
            let k = L.min(rows.end - first);
            let side_by_side = group(first, k, scr);
            for (i, row) in (first..first + k).enumerate() {
                let q = match side_by_side.and_then(|q| q[i]) {
                    Some(q) => q,
                    None => self.row(row, scr, false),
                };
                if a == 0 || q > best.0 {
                    best = (q, a as u32);
                }
                a += 1;
                if a == a_n {
                    values[s] = best.0;
                    if let Some(policy) = policy.as_deref_mut() {
                        policy[s] = best.1;
                    }
                    (s, a) = (s + 1, 0);
                }
            }
        }
    }

    /// The values of [`Sweep::optimality`] written into `out` (one per state), without the
    /// greedy policy: value iteration's sweep, which reuses its vectors.
    pub fn optimal_values_into(&self, out: &mut [f64], exec: &Exec<'_>) {
        assert_eq!(out.len(), self.model.n_states, "one value per state");
        if self.model.is_s_rectangular() {
            out.copy_from_slice(&self.s_optimality(exec).0);
            return;
        }
        let chunk = self.states_per_task();
        exec.run(|| {
            out.par_chunks_mut(chunk)
                .enumerate()
                .for_each_init(Scratch::default, |scr, (i, out)| {
                    self.best_actions(i * chunk, out, None, scr)
                })
        });
    }

    /// All robust q-values, `(S, A)` row-major. s-rectangular models: the q-values under
    /// nature's answer to the optimal randomised policy ([`Sweep::s_greedy`]).
    pub fn q_values(&self, exec: &Exec<'_>) -> Vec<f64> {
        if self.model.is_s_rectangular() {
            return self.s_greedy(exec).1;
        }
        let a_n = self.model.n_actions;
        let states = self.states_per_task();
        let mut q = vec![0.0; self.model.n_rows()];
        exec.run(|| {
            q.par_chunks_mut(states * a_n).enumerate().for_each_init(
                || (Scratch::default(), SharedOrder::default()),
                |(scr, order), (i, q)| self.states_q_values(i * states, q, scr, order),
            )
        });
        q
    }

    /// The q-values of the states from `s0` into `q` (`A` a state), each state's rows read and
    /// ordered once where they share their stored states, as in the optimality sweep.
    fn states_q_values(
        &self,
        s0: usize,
        q: &mut [f64],
        scr: &mut Scratch,
        order: &mut SharedOrder,
    ) {
        let a_n = self.model.n_actions;
        let shared = self.shares_short_rows();
        for (i, q) in q.chunks_exact_mut(a_n).enumerate() {
            let s = s0 + i;
            let in_order = shared && self.shared_short_order(s, order);
            if in_order {
                self.prefetch_row(s * a_n + PREFETCH_AHEAD);
            }
            for (a, q) in q.iter_mut().enumerate() {
                let row = s * a_n + a;
                *q = if in_order {
                    self.row_in_shared_order(row, order)
                } else {
                    self.row(row, scr, false)
                };
            }
        }
    }

    /// `(T_pi v)(s) = sum_a pi(a|s) q(s, a)`: the robust policy-evaluation operator.
    pub fn evaluation(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> Vec<f64> {
        if self.model.is_s_rectangular() {
            return self.s_evaluation(policy, exec);
        }
        let a_n = self.model.n_actions;
        exec.run(|| {
            (0..self.model.n_states)
                .into_par_iter()
                .map_init(Scratch::default, |scr, s| {
                    let shared = self.shares_rows_of(policy, s, scr);
                    let mut total = 0.0;
                    policy.for_actions(s, a_n, |a, w| {
                        let row = s * a_n + a;
                        total += w * if shared {
                            self.row_in_shared_order(row, &scr.shared)
                        } else {
                            self.row(row, scr, false)
                        }
                    });
                    total
                })
                .collect()
        })
    }

    /// The worst-case kernel of every row `(s, a)`: an `(S*A) x S` CSR (sorted indices).
    /// s-rectangular models: nature's answer to the optimal randomised policy.
    pub fn worst_case_kernel(&self, exec: &Exec<'_>) -> Csr {
        if self.model.is_s_rectangular() {
            return self.s_greedy(exec).2;
        }
        let rows = self.model.n_rows();
        let fill = |row, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            self.push_row_kernel(row, self.model.psi(row), 1.0, scr, out)
        };
        assemble(rows, self.model.n_states, exec, fill).0
    }

    /// The worst-case kernel of `policy` (`S x S`, rows mixed over the policy's actions) and
    /// `T_pi v`.
    pub fn policy_kernel(&self, policy: &Policy<'_>, exec: &Exec<'_>) -> (Csr, Vec<f64>) {
        if self.model.is_s_rectangular() {
            return self.s_policy_kernel(policy, exec);
        }
        if let Policy::Deterministic(actions) = *policy {
            if let Some(kernel) = self.nominal_policy_kernel(actions, exec) {
                return kernel;
            }
        }
        let a_n = self.model.n_actions;
        let fill = |s, scr: &mut Scratch, out: &mut Vec<(u32, f64)>| {
            if self.shares_rows_of(policy, s, scr) {
                return self.push_shared_kernel(s, policy, scr, out);
            }
            let start = out.len();
            let mut total = 0.0;
            policy.for_actions(s, a_n, |a, w| {
                let row = s * a_n + a;
                let psi = self.model.psi(row);
                let run = out.len();
                total += w * self.push_row_kernel(row, psi, w, scr, out);
                merge_run(out, start, run, &mut scr.merged);
            });
            total
        };
        assemble(self.model.n_states, self.model.n_states, exec, fill)
    }
}

impl Sweep<'_, '_> {
    /// A nominal sweep's kernel of a deterministic policy: P's sparse rows of the policy's
    /// actions, copied straight into their places, and their values (`None` where the sweep
    /// is robust or has per-transition rewards, or the rows are dense). The same entries and
    /// values, bit for bit, as [`assemble`] builds them, without its buffers: a kernel of the
    /// 316 x 316 grid took 4.5-5.7 ms instead of 5.4-8.0 on two threads, 6.7-8.5 instead of
    /// 16.6 on one.
    fn nominal_policy_kernel(&self, actions: &[u32], exec: &Exec<'_>) -> Option<(Csr, Vec<f64>)> {
        if self.robust || self.trans {
            return None;
        }
        let (n, a_n) = (self.model.n_states, self.model.n_actions);
        let row_of = |s: usize| s * a_n + actions[s] as usize;
        let cols_of = |row: usize| match self.model.row_view(row) {
            RowView::Sparse { cols, vals, .. } => Some((cols, vals)),
            RowView::Dense(_) => None,
        };
        let mut indptr = Vec::with_capacity(n + 1);
        indptr.push(0u64);
        for s in 0..n {
            let (cols, _) = cols_of(row_of(s))?;
            indptr.push(indptr[s] + cols.len() as u64);
        }
        let nnz = indptr[n] as usize;
        let (mut indices, mut data, mut values) = (vec![0u32; nnz], vec![0.0; nnz], vec![0.0; n]);
        // Disjoint parts of the outputs, a block of states each.
        let firsts: Vec<usize> = (0..n).step_by(ASSEMBLY_BLOCK).collect();
        let entries = |f: usize| (indptr[(f + ASSEMBLY_BLOCK).min(n)] - indptr[f]) as usize;
        let parts = firsts
            .iter()
            .copied()
            .zip(cut(&mut indices, firsts.iter().map(|&f| entries(f))))
            .zip(cut(&mut data, firsts.iter().map(|&f| entries(f))))
            .zip(values.chunks_mut(ASSEMBLY_BLOCK))
            .map(|(((first, i), d), v)| (first, i, d, v))
            .collect::<Vec<_>>();
        exec.run(|| {
            parts
                .into_par_iter()
                .for_each_init(Scratch::default, |scr, (first, i, d, v)| {
                    let mut at = 0;
                    for (o, value) in v.iter_mut().enumerate() {
                        let row = row_of(first + o);
                        let (cols, vals) = cols_of(row).expect("sparse rows, checked above");
                        i[at..at + cols.len()].copy_from_slice(cols);
                        d[at..at + cols.len()].copy_from_slice(vals);
                        at += cols.len();
                        // As the general assembly sums a state's actions (one here).
                        let mut total = 0.0;
                        total += self.row_at(row, self.model.psi(row), scr, true);
                        *value = total;
                    }
                })
        });
        let csr = Csr {
            n_rows: n,
            n_cols: n,
            indptr,
            indices,
            data,
        };
        Some((csr, values))
    }
}

/// Rows this many at a time share one buffer in [`assemble`].
const ASSEMBLY_BLOCK: usize = 1024;

/// A CSR of `n_rows` rows and every row's value: `fill(row, scratch, out)` appends the row's
/// entries (sorted by state) to `out` and returns its value. Blocks of rows are built in
/// parallel, each into one buffer, and copied in parallel into the final arrays: a vector per
/// row and a sequential join cost about as much as the sweep itself on sparse rows, and a
/// sequential copy of the blocks was a third of a policy kernel on the 316 x 316 grid
/// (a deterministic policy, two threads: 10-11 ms a kernel before, 6-9 ms now).
pub(crate) fn assemble<F>(n_rows: usize, n_cols: usize, exec: &Exec<'_>, fill: F) -> (Csr, Vec<f64>)
where
    F: Fn(usize, &mut Scratch, &mut Vec<(u32, f64)>) -> f64 + Sync,
{
    let blocks: Vec<Block> = exec.run(|| {
        (0..n_rows.div_ceil(ASSEMBLY_BLOCK))
            .into_par_iter()
            .map_init(Scratch::default, |scr, blk| {
                let rows = blk * ASSEMBLY_BLOCK..((blk + 1) * ASSEMBLY_BLOCK).min(n_rows);
                let mut block: Block = (Vec::new(), Vec::with_capacity(rows.len()), Vec::new());
                block.2.reserve_exact(rows.len());
                for (i, row) in rows.clone().enumerate() {
                    block.2.push(fill(row, scr, &mut block.0));
                    block.1.push(block.0.len() as u64);
                    if i == 0 {
                        // Rows of a kernel are alike in length: room for the block at once
                        // saves the buffer's doublings (and their copies).
                        block.0.reserve(block.0.len() * rows.len() + rows.len());
                    }
                }
                block
            })
            .collect()
    });
    join_blocks(n_rows, n_cols, blocks, exec)
}

/// A block of [`assemble`]'s rows: their entries, each row's end within them, their values.
type Block = (Vec<(u32, f64)>, Vec<u64>, Vec<f64>);

/// The CSR and the values of [`assemble`]'s blocks, in order, each block copied by its own task.
fn join_blocks(
    n_rows: usize,
    n_cols: usize,
    blocks: Vec<Block>,
    exec: &Exec<'_>,
) -> (Csr, Vec<f64>) {
    let nnz: usize = blocks.iter().map(|b| b.0.len()).sum();
    let mut csr = Csr {
        n_rows,
        n_cols,
        indptr: vec![0; n_rows + 1],
        indices: vec![0; nnz],
        data: vec![0.0; nnz],
    };
    let mut values = vec![0.0; n_rows];
    // Disjoint parts of the outputs, one per block: `(indptr, indices, data, values, base)`.
    let rows = || blocks.iter().map(|b| b.1.len());
    let entries = || blocks.iter().map(|b| b.0.len());
    let bases = entries().scan(0u64, |base, len| {
        *base += len as u64;
        Some(*base - len as u64)
    });
    let parts = cut(&mut csr.indptr[1..], rows())
        .into_iter()
        .zip(cut(&mut csr.indices, entries()))
        .zip(cut(&mut csr.data, entries()))
        .zip(cut(&mut values, rows()))
        .zip(bases)
        .map(|((((p, i), d), v), base)| (p, i, d, v, base))
        .collect::<Vec<_>>();
    exec.run(|| {
        parts.into_par_iter().zip(blocks.par_iter()).for_each(
            |((p, i, d, v, base), (entries, ends, vals))| {
                p.iter_mut().zip(ends).for_each(|(p, e)| *p = base + e);
                i.iter_mut().zip(entries).for_each(|(i, e)| *i = e.0);
                d.iter_mut().zip(entries).for_each(|(d, e)| *d = e.1);
                v.copy_from_slice(vals);
            },
        )
    });
    (csr, values)
}

/// `slice` cut into consecutive disjoint parts of the given lengths, in order (the parallel
/// tasks of one output array).
fn cut<T>(mut slice: &mut [T], lens: impl IntoIterator<Item = usize>) -> Vec<&mut [T]> {
    lens.into_iter()
        .map(|len| {
            let (part, rest) = std::mem::take(&mut slice).split_at_mut(len);
            slice = rest;
            part
        })
        .collect()
}

/// Merges the row just appended, `row[run..]`, into the merged rows `row[start..run]` (sorted
/// by state, one entry a state), adding up the entries of the same state in the order they
/// were appended: the bits of [`merge_duplicates`] (a stable sort, then the sums in order) in
/// a linear pass instead of a sort of all the actions' entries, where each run names a state
/// at most once (as every kernel row does; a run with repeats is summed on its own first).
fn merge_run(row: &mut Vec<(u32, f64)>, start: usize, run: usize, buf: &mut Vec<(u32, f64)>) {
    let increasing = |r: &[(u32, f64)]| r.windows(2).all(|e| e[0].0 < e[1].0);
    if !increasing(&row[run..]) {
        merge_duplicates(row, run);
    }
    if run == start {
        return;
    }
    buf.clear();
    let (mut i, mut j) = (start, run);
    while i < run && j < row.len() {
        let (a, b) = (row[i], row[j]);
        if a.0 < b.0 {
            buf.push(a);
            i += 1;
        } else if b.0 < a.0 {
            buf.push(b);
            j += 1;
        } else {
            buf.push((a.0, a.1 + b.1));
            i += 1;
            j += 1;
        }
    }
    buf.extend_from_slice(&row[i..run]);
    buf.extend_from_slice(&row[j..]);
    row.truncate(start);
    row.extend_from_slice(buf);
}

/// Sorts `row[start..]` by state and adds up the entries of the same state.
fn merge_duplicates(row: &mut Vec<(u32, f64)>, start: usize) {
    row[start..].sort_by_key(|e| e.0);
    let mut kept = start;
    for k in start..row.len() {
        if kept > start && row[kept - 1].0 == row[k].0 {
            row[kept - 1].1 += row[k].1;
        } else {
            row[kept] = row[k];
            kept += 1;
        }
    }
    row.truncate(kept);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Budget, Kernel, Reward, Support};

    /// A xorshift generator: reproducible test data without a dependency.
    fn xorshift(mut x: u64) -> impl FnMut() -> u64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    /// Where a state's actions store the same states, the sweep orders their values once for
    /// all its rows: the same bits as each row on its own (`Sweep::row`), whose values the LP
    /// tests cover. 3000 states in blocks; rows of 1 to 17 entries (17 takes the long-row
    /// path), tied values, both supports, and some states whose actions differ.
    #[test]
    fn extremes_in_pairs_are_the_scalar_scans_and_zeros_follow_the_keys() {
        let mut next = xorshift(0x9e37_79b9_7f4a_7c15);
        for case in 0..30_000 {
            let n = 1 + case % SHORT_ROW;
            let mut x = [0.0; SHORT_ROW];
            for e in &mut x[..n] {
                // Few values: ties at the extremes; zeros of both signs.
                let sign = if next() % 2 == 0 { 1.0 } else { -1.0 };
                *e = sign * ((next() % 5) as f64 - 2.0) * 0.5;
            }
            if n % 2 == 1 && n < SHORT_ROW {
                x[n] = x[n - 1];
            }
            let (first, low, top, high) = extremes(&x, n);
            let scalar = extremes_scalar(&x[..n]);
            assert_eq!((first, top), (scalar.0, scalar.2), "{:?}", &x[..n]);
            assert!(low == scalar.1 && high == scalar.3, "{:?}", &x[..n]);
            let keys = extremes_by_bits(&x[..n]);
            if low != 0.0 && high != 0.0 {
                assert_eq!((first, top), keys, "{:?}", &x[..n]);
            }
            assert_eq!(short_row_extremes(&x, n), keys, "{:?}", &x[..n]);
        }
    }

    #[test]
    fn rows_sharing_their_states_give_each_rows_own_bits() {
        let (n, a_n, gamma) = (3000usize, 3usize, 0.9);
        let mut next = xorshift(0x2545_f491_4f6c_dd1du64);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for s in 0..n {
            let mut cols: Vec<u32> = (0..1 + s % 17)
                .map(|_| (next() % n as u64) as u32)
                .collect();
            cols.sort_unstable();
            cols.dedup();
            for a in 0..a_n {
                if s % 11 == 0 && a == 1 {
                    cols.push((cols[cols.len() - 1] + 1) % n as u32);
                    cols.sort_unstable();
                    cols.dedup();
                }
                let w: Vec<f64> = cols.iter().map(|_| (next() % 7) as f64).collect();
                let total: f64 = w.iter().sum::<f64>() + 1.0;
                indices.extend(&cols);
                data.extend(
                    w.iter()
                        .enumerate()
                        .map(|(k, w)| (w + (k == 0) as u8 as f64) / total),
                );
                indptr.push(indices.len() as u64);
            }
        }
        let r: Vec<f64> = (0..n * a_n)
            .map(|_| (next() % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let v: Vec<f64> = (0..n).map(|_| (next() % 50) as f64 / 7.0).collect();
        let exec = Exec::default();
        for (psi, support) in [
            (0.1, Support::Nominal),
            (0.7, Support::Simplex),
            (2.5, Support::Simplex),
            (0.3, Support::Nominal),
        ] {
            let kernel = Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            };
            let reward = Reward::StateAction(&r);
            let model = Model::new(
                n,
                a_n,
                kernel,
                reward,
                None,
                Budget::Uniform(psi),
                gamma,
                support,
            );
            let model = model.unwrap();
            let sweep = Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
            let (values, policy) = sweep.optimality(&exec);
            let mut scr = Scratch::default();
            let mut shared = 0;
            for s in 0..n {
                let q: Vec<f64> = (0..a_n)
                    .map(|a| sweep.row(s * a_n + a, &mut scr, false))
                    .collect();
                let best = (0..a_n).fold(0, |b, a| if q[a] > q[b] { a } else { b });
                assert_eq!(
                    values[s].to_bits(),
                    q[best].to_bits(),
                    "state {s} psi {psi}"
                );
                assert_eq!(policy[s] as usize, best, "state {s} psi {psi}");
                shared += sweep.shared_short_order(s, &mut SharedOrder::default()) as usize;
            }
            assert!(shared > n / 2, "only {shared} states shared their order");
            // A randomised policy's rows (some actions left out): T_pi v against each row's
            // own bits, and the kernel's rows reproduce those values (r_pi + gamma K v).
            let pi: Vec<f64> = (0..n * a_n)
                .map(|i| {
                    ((next() % 4) as f64) * (i % 5 != 0) as u8 as f64 + (i % 3 == 0) as u8 as f64
                })
                .collect();
            let pi: Vec<f64> = pi
                .chunks(a_n)
                .flat_map(|c| {
                    let t: f64 = c.iter().sum();
                    c.iter().map(move |x| x / t)
                })
                .collect();
            let policy = Policy::Randomized(&pi);
            let tv = sweep.evaluation(&policy, &exec);
            let (k, tk) = sweep.policy_kernel(&policy, &exec);
            let mut kv = vec![0.0; n];
            k.matvec(&v, &mut kv);
            for s in 0..n {
                let mut own = 0.0;
                policy.for_actions(s, a_n, |a, w| {
                    own += w * sweep.row(s * a_n + a, &mut scr, false)
                });
                assert_eq!(tv[s].to_bits(), own.to_bits(), "state {s} psi {psi}");
                assert_eq!(tk[s].to_bits(), own.to_bits(), "state {s} psi {psi}");
                let r_pi: f64 = (0..a_n).map(|a| pi[s * a_n + a] * r[s * a_n + a]).sum();
                let from_kernel = r_pi + gamma * kv[s];
                assert!(
                    (from_kernel - own).abs() <= 1e-12 * (1.0 + own.abs()),
                    "state {s}"
                );
            }
            // Each state's row is the policy's mixture of its actions' worst cases, as the
            // kernels of deterministic policies give them one row at a time.
            let mut mixed = vec![vec![0.0; n]; n];
            for a in 0..a_n {
                let actions = vec![a as u32; n];
                let (ka, _) = sweep.policy_kernel(&Policy::Deterministic(&actions), &exec);
                for (s, row) in mixed.iter_mut().enumerate() {
                    for e in ka.indptr[s] as usize..ka.indptr[s + 1] as usize {
                        row[ka.indices[e] as usize] += pi[s * a_n + a] * ka.data[e];
                    }
                }
            }
            for (s, row) in mixed.iter().enumerate() {
                let (lo, hi) = (k.indptr[s] as usize, k.indptr[s + 1] as usize);
                let cols = &k.indices[lo..hi];
                assert!(cols.windows(2).all(|w| w[0] < w[1]), "state {s}: columns");
                let mut dense = vec![0.0; n];
                for (&c, &x) in cols.iter().zip(&k.data[lo..hi]) {
                    dense[c as usize] = x;
                }
                for (c, (&got, &want)) in dense.iter().zip(row).enumerate() {
                    assert!(
                        (got - want).abs() <= 1e-15,
                        "state {s} column {c}: {got} {want}"
                    );
                }
            }
        }
    }

    /// A nominal model's kernel of a deterministic policy (copied straight from P) holds the
    /// policy's rows of P and their values `r + gamma P v`, written out here, and equals bit
    /// for bit the general assembly's kernel of the same policy given as probabilities; for
    /// 3000 states (three blocks of rows), rows of 0 to 5 entries.
    #[test]
    fn nominal_kernel_of_a_deterministic_policy_is_p_rows_and_their_values() {
        let (n, a_n, gamma) = (3000usize, 3usize, 0.9);
        let mut next = xorshift(0x51_7cc1_b727_220au64);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for row in 0..n * a_n {
            let mut cols: Vec<u32> = (0..1 + row % 5)
                .map(|_| (next() % n as u64) as u32)
                .collect();
            cols.sort_unstable();
            cols.dedup();
            let w: Vec<f64> = cols.iter().map(|_| 1.0 + (next() % 7) as f64).collect();
            let total: f64 = w.iter().sum();
            indices.extend(&cols);
            data.extend(w.iter().map(|w| w / total));
            indptr.push(indices.len() as u64);
        }
        let r: Vec<f64> = (0..n * a_n)
            .map(|_| (next() % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let (reward, budget) = (Reward::StateAction(&r), Budget::Uniform(0.0));
        let model = Model::new(
            n,
            a_n,
            kernel,
            reward,
            None,
            budget,
            gamma,
            Support::Nominal,
        );
        let model = model.unwrap();
        let v: Vec<f64> = (0..n).map(|_| (next() % 10_000) as f64 / 77.0).collect();
        let actions: Vec<u32> = (0..n).map(|_| (next() % a_n as u64) as u32).collect();
        let exec = Exec::default();
        let sweep = Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
        let (k, tv) = sweep.policy_kernel(&Policy::Deterministic(&actions), &exec);
        for s in 0..n {
            let row = s * a_n + actions[s] as usize;
            let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
            let (klo, khi) = (k.indptr[s] as usize, k.indptr[s + 1] as usize);
            assert_eq!(&k.indices[klo..khi], &indices[lo..hi], "state {s}");
            assert_eq!(&k.data[klo..khi], &data[lo..hi], "state {s}");
            let pv: f64 = (lo..hi).map(|e| data[e] * v[indices[e] as usize]).sum();
            assert!((tv[s] - (r[row] + gamma * pv)).abs() <= 1e-12, "state {s}");
        }
        let mut one_hot = vec![0.0; n * a_n];
        for (s, &a) in actions.iter().enumerate() {
            one_hot[s * a_n + a as usize] = 1.0;
        }
        let (k2, tv2) = sweep.policy_kernel(&Policy::Randomized(&one_hot), &exec);
        assert_eq!(k, k2);
        let bits = |x: &[f64]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&tv), bits(&tv2));
    }

    /// Rows merged run by run equal the sort-then-add of all the runs, bit for bit: the same
    /// states in order, each sum taken in the order the runs were appended.
    #[test]
    fn merged_runs_equal_one_stable_sort_and_the_sums_in_order() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for case in 0..2000 {
            let (n_runs, span) = (1 + case % 5, 1 + case % 23);
            let prefix: Vec<(u32, f64)> = (0..case % 3).map(|k| (k as u32, 7.0)).collect();
            let (mut merged, mut buf) = (prefix.clone(), Vec::new());
            let mut all = prefix.clone();
            let start = prefix.len();
            for _ in 0..n_runs {
                let mut states: Vec<u32> = (0..span as u32).filter(|_| next() % 3 > 0).collect();
                if next() % 4 == 0 {
                    states.reverse(); // a run out of order: sorted first
                }
                let run: Vec<(u32, f64)> = states
                    .iter()
                    .map(|&c| (c, (next() >> 11) as f64 / (1u64 << 53) as f64 * 1e-3))
                    .collect();
                let at = merged.len();
                merged.extend_from_slice(&run);
                merge_run(&mut merged, start, at, &mut buf);
                all.extend_from_slice(&run);
            }
            merge_duplicates(&mut all, start);
            let bits =
                |r: &[(u32, f64)]| r.iter().map(|e| (e.0, e.1.to_bits())).collect::<Vec<_>>();
            assert_eq!(bits(&merged), bits(&all), "case {case}");
        }
    }
}
