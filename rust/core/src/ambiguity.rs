//! Inner problems of s,a-rectangular ambiguity sets: for one row,
//!
//! `min { p . z : p in simplex over the row's candidates, p in the set }`,
//!
//! returning the value and the minimiser. A row is given compactly: the candidate next states
//! (those nature may use) with their nominal probabilities `pbar`, their `z`, and `order`, the
//! candidate positions in increasing `(z, position)` order. Sort-based sets ([`InnerProblem::
//! uses_order`]) read `order`, so a sweep whose `z` orders like `v` sorts `v` once and hands every
//! row its restriction of that order; the others ignore it.
//!
//! Sets (see docs in each type): [`L1`], [`WeightedL1`] (Ho, Petrik & Wiesemann, ICML 2018,
//! "Fast Bellman updates for robust MDPs": a homotopy in the budget), [`Interval`] (L-infinity
//! or explicit bounds, greedy), [`Kl`] (Nilim & El Ghaoui 2005: exact one-dimensional dual).
use std::cell::RefCell;
use std::sync::OnceLock;

mod f64x4;
mod interval_lanes;
mod kl_lanes;
mod lanes;
pub use interval_lanes::{interval_values, INTERVAL_LANE_ROW};
pub use kl_lanes::{kl_values, KL_LANE_ROW};
pub use lanes::{weighted_l1_values, Lanes, DUAL_LANES, WIDE_LANES};

use crate::error::Result;
use crate::kernels::dot;
use crate::oracle::{moved_mass, take_from_top};
use crate::validate::check_l1_weights;

/// One set's inner problem on one row.
pub trait InnerProblem {
    /// True when the solution needs `order` (the sweep then supplies a shared or own sort).
    fn uses_order(&self) -> bool;
    /// Writes the minimiser into `p` (length of `pbar`) and returns `p . z`.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64;
}

/// `||p - pbar||_1 <= psi`.
#[derive(Clone, Copy, Debug)]
pub struct L1 {
    pub psi: f64,
}

impl InnerProblem for L1 {
    fn uses_order(&self) -> bool {
        true
    }

    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        p.copy_from_slice(pbar);
        let dest = order[0] as usize;
        let eps = moved_mass(self.psi, pbar[dest]);
        p[dest] += eps;
        take_from_top(
            eps,
            dest,
            order.iter().rev().map(|&j| (j as usize, pbar[j as usize])),
            |j, amount| p[j] -= amount,
        );
        dot(p, z)
    }
}

/// `sum_j w_j |p_j - pbar_j| <= psi` with `w > 0`.
///
/// Lagrangian view: at multiplier `lam` the cheapest receiver minimises `z_j + lam w_j` (the
/// lower envelope of lines, built from the sorted `z`), and every donor `i` with
/// `z_i - lam w_i` above that envelope gives all its mass. Each donor joins below its own
/// threshold `lam_i` (the envelope crossing, found by binary search) and the budget used only
/// grows as `lam` falls, so walking the thresholds and the envelope's breakpoints downwards
/// finds the `lam*` where the budget is reached; the minimiser mixes the two Lagrangian
/// solutions on either side of `lam*` to spend the budget exactly. This is the homotopy of
/// Ho, Petrik & Wiesemann (2018) in dual form.
///
/// Cost: one pass over the row from memory (copy; `pbar . z` and the smallest weight `w_min`
/// follow in cache), then work only on the entries the homotopy meets, with the crossing found
/// by partitioning the events (expected linear time) rather than sorting them. The envelope
/// stops at its first line of weight `w_min`. Donors are scanned in decreasing `z` (the shared
/// order backwards): every threshold is at most `(z_i - z_min) / (2 w_min)`, so once that bound
/// for the next unscanned entry lies below the crossing found among the scanned ones, no other
/// entry can join above it and the crossing is final. The bound is loose when the weights are
/// spread (dense rows with weights 0.5 to 2 still scan a large part of the row, see
/// benches/RESULTS.md 1b); a budget that reaches the vertex scans the whole row. Dense rows
/// that share `z` and per-next-state weights take [`SharedWeightedL1`] instead.
#[derive(Clone, Copy, Debug)]
pub struct WeightedL1<'w> {
    pub psi: f64,
    /// One weight per candidate.
    pub w: &'w [f64],
}

/// A weighted-L1 homotopy event: a donor joins, or the receiver becomes envelope line `k - 1`.
#[derive(Clone, Copy, Debug)]
enum Event {
    Donor(usize),
    Receiver(usize),
}

/// Per-thread buffers of the homotopy (rows of ten entries would otherwise spend much of their
/// time allocating). Only their capacity survives a call.
#[derive(Default)]
struct Homotopy {
    /// Envelope line positions, and the multiplier from which each is minimal.
    lines: Vec<usize>,
    starts: Vec<f64>,
    events: Vec<(f64, Event)>,
}

thread_local! {
    static HOMOTOPY: RefCell<Homotopy> = RefCell::new(Homotopy::default());
}

/// Lower envelope of the lines `z_j + lam w_j`, `lam >= 0`, into `(lines, starts)`: line `k`
/// minimal on `[t_k, t_{k+1})` with `t_0 = 0`. Stops at a line of weight `wmin` (the row's
/// smallest): every later one has a larger `z` and no smaller slope.
pub(crate) fn lower_envelope(
    z: &[f64],
    w: &[f64],
    order: &[u32],
    wmin: f64,
    lines: &mut Vec<usize>,
    starts: &mut Vec<f64>,
) {
    lines.clear();
    starts.clear();
    for &j in order {
        let j = j as usize;
        // In increasing z, only strictly smaller slopes can become minimal later.
        if let Some(&last) = lines.last() {
            if w[j] >= w[last] {
                continue;
            }
        }
        loop {
            let Some(&last) = lines.last() else {
                starts.push(0.0);
                break;
            };
            // Where line j undercuts line `last`.
            let t = if z[j] == z[last] {
                0.0
            } else {
                (z[j] - z[last]) / (w[last] - w[j])
            };
            if t <= *starts.last().expect("one start per line") {
                lines.pop();
                starts.pop();
                continue;
            }
            starts.push(t);
            break;
        }
        lines.push(j);
        if w[j] <= wmin {
            break;
        }
    }
}

impl WeightedL1<'_> {
    /// The multiplier below which candidate `i` donates (0: never).
    pub(crate) fn threshold(&self, z: &[f64], lines: &[usize], starts: &[f64], i: usize) -> f64 {
        let w = self.w;
        let gap = |k: usize, lam: f64| {
            let j = lines[k];
            z[i] - lam * w[i] - (z[j] + lam * w[j])
        };
        if gap(0, 0.0) <= 0.0 {
            return 0.0;
        }
        // The last segment whose start still has a positive gap (the gap falls strictly).
        let (mut lo, mut hi) = (0usize, lines.len());
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if gap(mid, starts[mid]) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let j = lines[lo];
        (z[i] - z[j]) / (w[i] + w[j])
    }
}

impl InnerProblem for WeightedL1<'_> {
    fn uses_order(&self) -> bool {
        true
    }

    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        let (nominal, wmin) = copy_dot_min(pbar, z, self.w, p);
        if self.psi == 0.0 {
            return nominal;
        }
        HOMOTOPY.with_borrow_mut(|h| self.homotopy(pbar, z, order, (nominal, wmin), p, h))
    }
}

impl WeightedL1<'_> {
    /// The homotopy on a row already copied into `p`; `row = (pbar . z, min w)`.
    fn homotopy(
        &self,
        pbar: &[f64],
        z: &[f64],
        order: &[u32],
        (nominal, wmin): (f64, f64),
        p: &mut [f64],
        h: &mut Homotopy,
    ) -> f64 {
        let w = self.w;
        lower_envelope(z, w, order, wmin, &mut h.lines, &mut h.starts);
        let (lines, starts) = (&h.lines[..], &h.starts[..]);
        h.events.clear();
        h.events
            .extend((1..lines.len()).map(|k| (starts[k], Event::Receiver(k))));
        let n = order.len();
        let zmin = z[order[0] as usize];
        // No entry from position `k` of `order` down can join above this multiplier.
        let bound = |k: usize| (z[order[k] as usize] - zmin) / (2.0 * wmin);
        // The first round scans just enough donors to spend the budget if all gave everything
        // (a crossing needs that); each later one doubles the scan. Adding donors only raises
        // the crossing, so one found below the bound caps the scan needed (the bound must fall
        // below it) and makes every event under it irrelevant.
        let (mut scanned, mut reach, mut target) = (0usize, 0.0, None);
        loop {
            let (first, goal) = (scanned == 0, (2 * scanned).min(n));
            while scanned < n {
                let go = match target {
                    _ if first => reach <= self.psi,
                    Some(lam) => scanned < goal && bound(n - 1 - scanned) >= lam,
                    None => scanned < goal,
                };
                if !go {
                    break;
                }
                let i = order[n - 1 - scanned] as usize;
                scanned += 1;
                if pbar[i] > 0.0 {
                    let lam = self.threshold(z, lines, starts, i);
                    if lam > 0.0 && target.is_none_or(|low| lam >= low) {
                        h.events.push((lam, Event::Donor(i)));
                        reach += pbar[i] * (w[i] + wmin);
                    }
                }
            }
            let floor = if scanned == n {
                f64::NEG_INFINITY
            } else {
                bound(n - 1 - scanned)
            };
            let walk = Walk {
                set: self,
                pbar,
                z,
                lines,
                floor,
            };
            match walk.run(&mut h.events, nominal, p) {
                Outcome::Value(value) => return value,
                Outcome::Below(lam) => {
                    h.events.retain(|e| e.0 >= lam);
                    target = Some(lam);
                }
                Outcome::Short => target = None,
            }
        }
    }
}

/// Most cutting-plane steps of [`WeightedL1::value`] before it defers to the homotopy.
const DUAL_STEPS: usize = 64;

impl WeightedL1<'_> {
    /// The value alone (no minimiser), from the Lagrangian dual, for rows whose every entry is a
    /// candidate: `max_{lam >= 0} g(lam)` with
    ///
    /// `g(lam) = -lam psi + sum_j pbar_j min(z_j, c(lam) + lam w_j)`, `c(lam) = min_k z_k + lam w_k`
    ///
    /// (each donor `j` moves its mass to the receiver of `c` when that is cheaper than keeping
    /// it: the homotopy's Lagrangian solution). `g` is concave and piecewise linear, so the
    /// maximiser is found by cutting planes: the tangents at a point of positive and one of
    /// negative slope meet at the next point, which is optimal once `g` reaches the tangents
    /// there, and otherwise reveals a new piece (finitely many). No order of `z` is needed, so
    /// a sparse row reads its stored entries in place: on rows of ten entries this costs a
    /// few passes over them, where the homotopy copied, ranked and partitioned them. Returns
    /// `None` if rounding stalls the steps; the caller then solves the homotopy.
    ///
    /// The bracket: at `lam = 0` (right derivative) the receiver is the cheapest minimiser of `z`
    /// and every entry above `z_min` donates; if that spends no more than `psi`, the vertex
    /// (all mass on `argmin z`) is the answer. Above `(z_max - z_min) / (2 w_min)` nothing
    /// donates, since a donor needs `z_j - z_min > lam (w_j + w_min)`; `g` falls there at
    /// slope `-psi`.
    pub fn value(&self, pbar: &[f64], z: &[f64]) -> Option<f64> {
        let n = z.len();
        let (w, pbar, psi) = (&self.w[..n], &pbar[..n], self.psi);
        let (mut zmin, mut zmax, mut wmin, mut w_recv) = (z[0], z[0], w[0], w[0]);
        let (mut mass, mut nominal) = (0.0, 0.0);
        for ((&pj, &zj), &wj) in pbar.iter().zip(z).zip(w) {
            mass += pj;
            nominal += pj * zj;
            wmin = wmin.min(wj);
            zmax = zmax.max(zj);
            let better = zj < zmin || (zj == zmin && wj < w_recv);
            zmin = if better { zj } else { zmin };
            w_recv = if better { wj } else { w_recv };
        }
        let mut slope0 = -psi;
        for ((&pj, &zj), &wj) in pbar.iter().zip(z).zip(w) {
            slope0 += if zj > zmin { pj * (wj + w_recv) } else { 0.0 };
        }
        if slope0 <= 0.0 {
            return Some(zmin * mass);
        }
        // The piece of g at `lam` as a line, `intercept + slope * lam` (its value at 0 summed
        // directly, not as `g - slope * lam`: tangents taken far from the answer must not
        // cancel), in branch-free passes (selects, not jumps: which entries donate is
        // data-dependent).
        let piece = |lam: f64| {
            // The receiver by index: two selects per entry stay branch-free, three did not.
            let (mut c, mut r) = (f64::INFINITY, 0);
            for (k, (&zk, &wk)) in z.iter().zip(w).enumerate() {
                let t = zk + lam * wk;
                let better = t < c;
                c = if better { t } else { c };
                r = if better { k } else { r };
            }
            let (z_r, w_r) = (z[r], w[r]);
            // `intercept = pbar . z + sum over donors pbar_j (z_r - z_j)`. The donor test as a
            // factor 0 or 1 (exact): as a select, the compiler branched on it.
            let (mut moved, mut slope) = (0.0, -psi);
            for ((&pj, &zj), &wj) in pbar.iter().zip(z).zip(w) {
                let gives = f64::from(u8::from(c + lam * wj < zj));
                moved += gives * (pj * (z_r - zj));
                slope += gives * (pj * (wj + w_r));
            }
            (nominal + moved, slope)
        };
        let hi = (zmax - zmin) / (2.0 * wmin);
        if !hi.is_finite() {
            return None;
        }
        // Tangents at a (slope > 0) and b (slope < 0); above `hi` g is `pbar . z - lam psi`.
        let (mut a, mut ia, mut sa) = (0.0, zmin * mass, slope0);
        let (mut b, mut ib, mut sb) = (hi, nominal, -psi);
        // Rounding in g: a few ulps of the values.
        let tol = 64.0 * f64::EPSILON * zmin.abs().max(zmax.abs());
        for _ in 0..DUAL_STEPS {
            // Where the tangents meet; the maximum of g lies below that point's height.
            let lam = ((ib - ia) / (sa - sb)).clamp(a, b);
            let upper = ia + sa * lam;
            let (i, slope) = piece(lam);
            let g = i + slope * lam;
            if g >= upper - tol || slope == 0.0 {
                return Some(g);
            }
            if !(lam > a && lam < b) {
                return None;
            }
            if slope > 0.0 {
                (a, ia, sa) = (lam, i, slope);
            } else {
                (b, ib, sb) = (lam, i, slope);
            }
        }
        None
    }
}

/// [`WeightedL1`] on dense rows that share `z` and the weights (one per next state, no
/// per-transition reward): the lower envelope, every candidate's donor threshold and the
/// events sorted by decreasing multiplier depend on `z` and `w` only, so a sweep builds them
/// once ([`SharedWeightedL1::new`]) and each row walks the events from the top, like L1's greedy
/// walks the shared order: a row costs `pbar . z` plus the events above its crossing.
///
/// The walk is the homotopy of [`WeightedL1::solve`] with the events of every candidate (those
/// with `pbar_i = 0` add no mass), taken group by group (equal multipliers together): the first
/// group after which the budget used exceeds `psi` is the crossing, and the minimiser mixes the
/// Lagrangian solutions on either side of it; a budget never exceeded gives the vertex.
#[derive(Clone, Debug)]
pub struct SharedWeightedL1 {
    /// Envelope line positions (`lines[0]` the smallest `z`).
    lines: Vec<usize>,
    /// Every donor and receiver event, multipliers decreasing (ties: receivers first, then
    /// donors by position; any fixed order gives the same groups).
    events: Vec<(f64, Event)>,
}

/// Mass moved by the events walked so far: donor mass, its weighted and its `z`-weighted sums,
/// and the receiver (an envelope line).
#[derive(Clone, Copy, Debug)]
struct Moved {
    mass: f64,
    mass_w: f64,
    mass_z: f64,
    recv: usize,
}

impl SharedWeightedL1 {
    /// The events of candidates with values `z`, weights `w > 0` and `order` their increasing
    /// `(z, position)` order (every position a candidate).
    pub fn new(z: &[f64], w: &[f64], order: &[u32]) -> Self {
        let wmin = min_lanes(&w[..z.len()]);
        let (mut lines, mut starts) = (Vec::new(), Vec::new());
        lower_envelope(z, w, order, wmin, &mut lines, &mut starts);
        let set = WeightedL1 { psi: 0.0, w };
        let mut events: Vec<(f64, Event)> = (1..lines.len())
            .map(|k| (starts[k], Event::Receiver(k)))
            .collect();
        events.extend((0..z.len()).filter_map(|i| {
            let lam = set.threshold(z, &lines, &starts, i);
            (lam > 0.0).then_some((lam, Event::Donor(i)))
        }));
        let key = |e: &Event| match *e {
            Event::Receiver(k) => (0, k),
            Event::Donor(i) => (1, i),
        };
        events.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(key(&a.1).cmp(&key(&b.1))));
        SharedWeightedL1 { lines, events }
    }

    /// The worst case of one row (`pbar` over the same candidates, budget `psi`): returns its
    /// value and, given `p` (length of `pbar`), writes the minimiser there.
    pub fn solve(
        &self,
        psi: f64,
        pbar: &[f64],
        z: &[f64],
        w: &[f64],
        p: Option<&mut [f64]>,
    ) -> f64 {
        let nominal = dot(pbar, z);
        let start = Moved {
            mass: 0.0,
            mass_w: 0.0,
            mass_z: 0.0,
            recv: self.lines.len() - 1,
        };
        if psi == 0.0 {
            return self.mix_at(pbar, z, (0, 0, 0.0), (start, start), nominal, p);
        }
        let budget = |m: &Moved| m.mass_w + m.mass * w[self.lines[m.recv]];
        let events = &self.events;
        let (mut above, mut k) = (start, 0);
        while k < events.len() {
            let lam = events[k].0;
            let mut with = above;
            let mut end = k;
            while end < events.len() && events[end].0 == lam {
                match events[end].1 {
                    Event::Donor(i) => {
                        let x = pbar[i];
                        with.mass += x;
                        with.mass_w += x * w[i];
                        with.mass_z += x * z[i];
                    }
                    Event::Receiver(r) => with.recv = with.recv.min(r - 1),
                }
                end += 1;
            }
            if budget(&with) > psi {
                let theta =
                    ((psi - budget(&above)) / (budget(&with) - budget(&above))).clamp(0.0, 1.0);
                return self.mix_at(pbar, z, (k, end, theta), (above, with), nominal, p);
            }
            above = with;
            k = end;
        }
        // The budget reaches the vertex: every donor gives all to the smallest z.
        let n = events.len();
        self.mix_at(pbar, z, (n, n, 0.0), (above, above), nominal, p)
    }

    /// The minimiser at the crossing: donors of `events[..k]` give everything, those of the
    /// group `events[k..end]` the share `theta`; the mass goes to the receivers before and after
    /// the group. Returns `p . z` from the moved sums (the same whether `p` is written or not).
    fn mix_at(
        &self,
        pbar: &[f64],
        z: &[f64],
        (k, end, theta): (usize, usize, f64),
        (before, after): (Moved, Moved),
        nominal: f64,
        p: Option<&mut [f64]>,
    ) -> f64 {
        let (r0, r1) = (self.lines[before.recv], self.lines[after.recv]);
        let group_z = after.mass_z - before.mass_z;
        let value = nominal - before.mass_z - theta * group_z
            + (1.0 - theta) * before.mass * z[r0]
            + theta * after.mass * z[r1];
        if let Some(p) = p {
            p.copy_from_slice(pbar);
            for i in donors(&self.events[..k]) {
                p[i] = 0.0;
            }
            for i in donors(&self.events[k..end]) {
                p[i] = (1.0 - theta) * pbar[i];
            }
            p[r0] += (1.0 - theta) * before.mass;
            p[r1] += theta * after.mass;
        }
        value
    }
}

/// What a walk over the events found so far says.
enum Outcome {
    /// The crossing lies above every event left out: the minimiser is in `p`, this its value.
    Value(f64),
    /// The crossing among these events, not above the floor.
    Below(f64),
    /// These events do not spend the budget.
    Short,
}

/// Donor mass, weighted donor mass and receiver (an envelope line) after some events.
#[derive(Clone, Copy, Debug)]
struct Spent {
    mass: f64,
    mass_w: f64,
    recv: usize,
}

/// One walk of the homotopy over the events found so far.
struct Walk<'a> {
    set: &'a WeightedL1<'a>,
    pbar: &'a [f64],
    z: &'a [f64],
    lines: &'a [usize],
    /// No event left out of the walk has a multiplier above this.
    floor: f64,
}

impl Walk<'_> {
    fn add(&self, mut spent: Spent, events: &[(f64, Event)]) -> Spent {
        for e in events {
            match e.1 {
                Event::Donor(i) => {
                    spent.mass += self.pbar[i];
                    spent.mass_w += self.pbar[i] * self.set.w[i];
                }
                Event::Receiver(r) => spent.recv = spent.recv.min(r - 1),
            }
        }
        spent
    }

    fn budget(&self, s: Spent) -> f64 {
        s.mass_w + s.mass * self.set.w[self.lines[s.recv]]
    }

    /// Finds the group of events (equal multipliers) at which the budget used first exceeds
    /// `psi` as the multiplier falls, by quickselect-style partitioning of `events` (reordered
    /// in place; expected linear time, where sorting them dominated the sweep). A crossing
    /// above `floor`: writes the minimiser into `p` (a copy of `pbar`, with `pbar . z =
    /// nominal`) and returns its value. Otherwise None (`p` untouched), or (nothing left out,
    /// `floor = -inf`) the vertex, written to `p`.
    fn run(&self, events: &mut [(f64, Event)], nominal: f64, p: &mut [f64]) -> Outcome {
        // events[..a] lie above the search range events[a..b]; `above` totals them.
        let mut above = Spent {
            mass: 0.0,
            mass_w: 0.0,
            recv: self.lines.len() - 1,
        };
        let (mut a, mut b) = (0, events.len());
        while a < b {
            let pivot = median3(events[a].0, events[(a + b) / 2].0, events[b - 1].0);
            let (gt, eq) = partition3(&mut events[a..b], pivot);
            let with_gt = self.add(above, &events[a..a + gt]);
            if self.budget(with_gt) > self.set.psi {
                b = a + gt;
                continue;
            }
            let with_eq = self.add(with_gt, &events[a + gt..a + gt + eq]);
            if self.budget(with_eq) > self.set.psi {
                if pivot <= self.floor {
                    return Outcome::Below(pivot);
                }
                let (gone, group) = events[..a + gt + eq].split_at(a + gt);
                return Outcome::Value(self.mix(gone, group, (with_gt, with_eq), nominal, p));
            }
            above = with_eq;
            a += gt + eq;
        }
        if self.floor > f64::NEG_INFINITY {
            return Outcome::Short;
        }
        // The budget reaches the vertex: all donors give to the smallest z.
        Outcome::Value(self.mix(events, &[], (above, above), nominal, p))
    }

    /// The minimiser at the crossing: donors in `gone` give everything, those in `group` (at
    /// the crossing's multiplier) give the share `theta` that spends the budget exactly; the
    /// mass goes to the receivers before and after the group. Returns `p . z`.
    fn mix(
        &self,
        gone: &[(f64, Event)],
        group: &[(f64, Event)],
        (before, after): (Spent, Spent),
        nominal: f64,
        p: &mut [f64],
    ) -> f64 {
        let (pbar, z) = (self.pbar, self.z);
        let (spent, used) = (self.budget(before), self.budget(after));
        let theta = if group.is_empty() {
            0.0
        } else {
            ((self.set.psi - spent) / (used - spent)).clamp(0.0, 1.0)
        };
        let mut value = nominal;
        // Sets p[i], keeping `value = p . z`.
        let mut set = |p: &mut [f64], i: usize, x: f64| {
            value += (x - p[i]) * z[i];
            p[i] = x;
        };
        for i in donors(gone) {
            set(p, i, 0.0);
        }
        for i in donors(group) {
            set(p, i, (1.0 - theta) * pbar[i]);
        }
        let (r0, r1) = (self.lines[before.recv], self.lines[after.recv]);
        set(p, r0, p[r0] + (1.0 - theta) * before.mass);
        set(p, r1, p[r1] + theta * after.mass);
        value
    }
}

fn donors(events: &[(f64, Event)]) -> impl Iterator<Item = usize> + '_ {
    events.iter().filter_map(|e| match e.1 {
        Event::Donor(i) => Some(i),
        Event::Receiver(_) => None,
    })
}

fn median3(a: f64, b: f64, c: f64) -> f64 {
    a.max(b).min(a.min(b).max(c))
}

/// Reorders `events` into multipliers `> pivot`, `== pivot`, `< pivot`; returns the first two
/// counts.
fn partition3(events: &mut [(f64, Event)], pivot: f64) -> (usize, usize) {
    let (mut gt, mut i, mut lt) = (0, 0, events.len());
    while i < lt {
        let x = events[i].0;
        if x > pivot {
            events.swap(gt, i);
            gt += 1;
            i += 1;
        } else if x < pivot {
            lt -= 1;
            events.swap(i, lt);
        } else {
            i += 1;
        }
    }
    (gt, lt - gt)
}

/// `lower <= p <= upper` entrywise: the L-infinity ball `|p_j - pbar_j| <= psi` (bounds
/// `pbar -+ psi` clipped to `[0, 1]`) or explicit bounds (the interval-MDP convention).
#[derive(Clone, Copy, Debug)]
pub enum Interval<'b> {
    Ball { psi: f64 },
    Bounds { lower: &'b [f64], upper: &'b [f64] },
}

impl Interval<'_> {
    #[inline]
    fn bounds(&self, pbar: &[f64], j: usize) -> (f64, f64) {
        match *self {
            Interval::Ball { psi } => ((pbar[j] - psi).max(0.0), (pbar[j] + psi).min(1.0)),
            Interval::Bounds { lower, upper } => (lower[j], upper[j]),
        }
    }
}

impl InnerProblem for Interval<'_> {
    fn uses_order(&self) -> bool {
        true
    }

    /// Every entry at its lower bound (the one pass over the row from memory; mass and value
    /// are then summed over `p` in cache), then the remaining mass to increasing `z`: the
    /// greedy touches only the entries it raises.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        let (mass, mut value) = match *self {
            Interval::Ball { psi } => floor(pbar, z, None, psi, p),
            Interval::Bounds { lower, .. } => floor(pbar, z, Some(lower), 0.0, p),
        };
        let mut rest = 1.0 - mass;
        for &j in order {
            if rest <= 0.0 {
                break;
            }
            let j = j as usize;
            let (lo, hi) = self.bounds(pbar, j);
            let add = (hi - lo).min(rest);
            p[j] += add;
            value += add * z[j];
            rest -= add;
        }
        value
    }
}

/// `KL(p || pbar) <= psi`. The dual `max_{lam > 0} -lam psi - lam log sum pbar exp(-z / lam)`
/// is solved in the inverse temperature `t = 1 / lam`: the tilted `q_t ~ pbar exp(-t z)` has
/// `KL(q_t || pbar)` increasing in `t` (derivative `t Var_q(z)`), from 0 to `-log M`, `M` the
/// mass of `pbar` on `argmin z`. Safeguarded Halley on `KL(q_t) = psi` inside a bracket; past
/// `-log M` the answer is the vertex `pbar` restricted to `argmin z`. Zeros of `pbar` stay zero.
///
/// Cost: rows of at most [`KL_LANE_ROW`] entries take the Halley solve below in vector lanes
/// ([`kl_values`]; a sweep solves four such rows side by side; its final fifth-order step
/// starts from up to `1e-3` of the scale, with a fifth-order move of the tilt). Rows of 64 entries or more
/// first try the series passes of [`SharedKl`] with the row's own scaling (range, sums of
/// powers, then usually one pass of exponentials with its sums; the minimiser, when wanted,
/// one more). The rows between and the rows the series decline (the vertex) take the Halley
/// solve row by row: two passes without exponentials (range and moments of `z`
/// under `pbar`, which give a start from the fourth-order expansion of `KL(q_t)` at `t = 0`),
/// one pass of vectorised exponentials ([`exp_nonpositive`]) per Halley step (its sums give
/// the second derivative too: cubic convergence), and a last pass without exponentials that
/// moves the tilt by a final step below `1e-5` of the scale and normalises it: that step is
/// fifth-order, from the tilt's sums of `y^k`, `k <= 5` ([`quintic_step`]), so that the second
/// pass of exponentials usually ends the solve (the Halley step alone had to fall below `1e-8`,
/// which took a third pass on most rows of ten entries).
#[derive(Clone, Copy, Debug)]
pub struct Kl {
    pub psi: f64,
}

impl InnerProblem for Kl {
    fn uses_order(&self) -> bool {
        false
    }

    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        if pbar.len() <= KL_LANE_ROW {
            return self.short_row(pbar, z, Some(p));
        }
        if let Some(value) = kl_series_row(self.psi, pbar, z, Some(p)) {
            return value;
        }
        self.solve_per_row(pbar, z, p)
    }
}

impl Kl {
    /// The value of [`InnerProblem::solve`] without writing the minimiser (where the series
    /// passes or the lanes take the row; the same value either way).
    pub fn value(&self, pbar: &[f64], z: &[f64], p: &mut [f64]) -> f64 {
        if pbar.len() <= KL_LANE_ROW {
            return self.short_row(pbar, z, None);
        }
        match kl_series_row(self.psi, pbar, z, None) {
            Some(value) => value,
            None => self.solve_per_row(pbar, z, p),
        }
    }

    /// A row of at most [`KL_LANE_ROW`] entries by [`kl_values`], the row in every lane: the
    /// same bits as the row's lane when a sweep solves it beside others.
    fn short_row(&self, pbar: &[f64], z: &[f64], p: Option<&mut [f64]>) -> f64 {
        let n = pbar.len();
        let mut lanes = [[[0.0; DUAL_LANES]; KL_LANE_ROW]; 3];
        for j in 0..n {
            lanes[0][j] = [pbar[j]; DUAL_LANES];
            lanes[1][j] = [z[j]; DUAL_LANES];
        }
        let [pb, zl, out] = &mut lanes;
        let want = p.is_some();
        let value = kl_values(
            [self.psi; DUAL_LANES],
            &pb[..n],
            &zl[..n],
            want.then_some(&mut out[..n]),
        )[0];
        if let Some(p) = p {
            for (pj, o) in p.iter_mut().zip(&out[..n]) {
                *pj = o[0];
            }
        }
        value
    }

    /// The safeguarded Halley solve on the row's tilts (every budget, the vertex included).
    fn solve_per_row(&self, pbar: &[f64], z: &[f64], p: &mut [f64]) -> f64 {
        let (zmin, zmax, nominal_mass) = support_range(pbar, z);
        let m = moments(pbar, z, zmin);
        let argmin_mass = m[4];
        if self.psi >= (nominal_mass / argmin_mass).ln() {
            for j in 0..pbar.len() {
                p[j] = if pbar[j] > 0.0 && z[j] == zmin {
                    pbar[j] / argmin_mass
                } else {
                    0.0
                };
            }
            return zmin;
        }
        if self.psi == 0.0 {
            p.copy_from_slice(pbar);
            return dot(p, z);
        }
        let start = series_start(nominal_mass, &m, self.psi);
        let root = KlRoot {
            pbar,
            z,
            zmin,
            range: zmax - zmin,
            psi: self.psi,
        };
        root.tilt_at_root(start, p)
    }
}

/// A start for `t`: the root of `KL(q_t)`'s expansion at `t = 0` to fourth order,
/// `k2 t^2 / 2 - k3 t^3 / 3 + k4 t^4 / 8` (`k` the cumulants of `y` under `pbar`, from the raw
/// moments `m`), by scalar Newton from the quadratic's root; that root where the quartic
/// misbehaves.
#[inline(always)]
fn series_start(mass: f64, m: &[f64; 5], psi: f64) -> f64 {
    let [a, b, c, d] = [m[0] / mass, m[1] / mass, m[2] / mass, m[3] / mass];
    let k2 = b - a * a;
    let k3 = c - 3.0 * a * b + 2.0 * a * a * a;
    let k4 = (d - 4.0 * a * c + 6.0 * a * a * b - 3.0 * a * a * a * a) - 3.0 * k2 * k2;
    let quadratic = (2.0 * psi / k2).sqrt();
    let g = |t: f64| t * t * (k2 / 2.0 - t * (k3 / 3.0 - t * k4 / 8.0)) - psi;
    let slope = |t: f64| t * (k2 - t * (k3 - t * k4 / 2.0));
    let mut t = quadratic;
    for _ in 0..4 {
        let s = slope(t);
        if s.is_nan() || s <= 0.0 {
            return quadratic;
        }
        t -= g(t) / s;
    }
    if t > 0.5 * quadratic && t < 2.0 * quadratic {
        t
    } else {
        quadratic
    }
}

/// The KL root problem of one row: `y = z - zmin`, `range = max y` over the support.
struct KlRoot<'a> {
    pbar: &'a [f64],
    z: &'a [f64],
    zmin: f64,
    range: f64,
    psi: f64,
}

impl KlRoot<'_> {
    /// Writes `q_t` for the `t > 0` with `KL(q_t || pbar) = psi` (`0 < psi < -log M`, to
    /// machine precision) into `p`; returns `q_t . z`.
    fn tilt_at_root(&self, start: f64, p: &mut [f64]) -> f64 {
        let (z, zmin) = (self.z, self.zmin);
        let mut root = KlHalley::new(start, self.range);
        for _ in 0..400 {
            let s = tilt(self.pbar, z, zmin, root.t, p);
            root.step(s, self.psi, self.range);
            if !root.active {
                break;
            }
        }
        let mass = match root.fine {
            Some(fine) => retilt(z, zmin, fine, p),
            None => root.mass,
        };
        normalise_dot(z, mass, p)
    }
}

/// The safeguarded Halley iteration on `KL(q_t || pbar) = psi` of one row (the row-by-row
/// solve and each lane of [`kl_values`] run it alike): the bracket `[lo, hi]`, which grows from
/// `[0, inf)`, the point `t`, and how it ended.
#[derive(Clone, Copy, Debug)]
pub(crate) struct KlHalley {
    pub t: f64,
    lo: f64,
    hi: f64,
    /// The sum of the tilt at the last `t` (of the tilt moved by `fine`, once applied).
    pub mass: f64,
    /// The final fifth-order Taylor step to apply to the last tilt, if the iteration ended
    /// with one.
    pub fine: Option<f64>,
    pub active: bool,
}

impl KlHalley {
    /// From `start` (or `1 / range` where it is not a positive number).
    #[inline(always)]
    pub fn new(start: f64, range: f64) -> Self {
        KlHalley {
            t: if start > 0.0 && start.is_finite() {
                start
            } else {
                1.0 / range
            },
            lo: 0.0,
            hi: f64::INFINITY,
            mass: 1.0,
            fine: None,
            active: true,
        }
    }

    /// One step from the tilt's sums `s = [sum e y^k, k = 0..=5]` at `t`: moves `t`, or ends
    /// the iteration (`active = false`, with `fine` set when the tilt is still to be moved).
    #[inline(always)]
    pub fn step(&mut self, s: [f64; 6], psi: f64, range: f64) {
        let t = self.t;
        let mass = s[0];
        self.mass = mass;
        let mean = s[1] / mass;
        let f = -t * mean - mass.ln() - psi;
        if f == 0.0 {
            self.active = false;
            return;
        }
        if f < 0.0 {
            self.lo = t;
        } else {
            self.hi = t;
        }
        let (lo, hi) = (self.lo, self.hi);
        let (m2, m3) = (s[2] / mass, s[3] / mass);
        let var = (m2 - mean * mean).max(0.0);
        let skew = m3 - 3.0 * mean * m2 + 2.0 * mean * mean * mean;
        // dKL/dt and d2KL/dt2.
        let (d1, d2) = (t * var, var - t * skew);
        let cumulants = [var, skew, s[4] / mass, s[5] / mass];
        // Without an upper end yet, a step grows t at most fourfold (flat KL would otherwise
        // throw a step far out, where bisection back would take many steps).
        let inside = |x: f64| x > lo && x < hi.min(4.0 * t);
        let halley = t - 2.0 * f * d1 / (2.0 * d1 * d1 - f * d2);
        let newton = t - f / d1;
        let (next, cubic) = if d1 > 0.0 && inside(halley) {
            (halley, true)
        } else if d1 > 0.0 && inside(newton) {
            (newton, false)
        } else if hi.is_finite() {
            (0.5 * (lo + hi), false)
        } else {
            (4.0 * t, false)
        };
        let step = next - t;
        // The iterates converge from one side: the bracket alone would not say when to stop.
        let tight = hi.is_finite() && hi - lo <= 4.0 * f64::EPSILON * hi;
        if tight || step.abs() <= 2.0 * f64::EPSILON * t {
            self.active = false;
            return;
        }
        if cubic && step.abs() <= 1e-5 * t.min(1.0 / range) {
            // Near the root: the fifth-order step from the tilt's cumulants has an error of
            // order step^5 (1e-25 of the scale), so it lands on the root to rounding: move the
            // tilt there by a Taylor step, not a pass of exponentials.
            let fine = quintic_step(t, f, mean, cumulants, step);
            if fine.abs() <= 1e-5 * t.min(1.0 / range) {
                self.fine = Some(fine);
                self.active = false;
                return;
            }
        }
        self.t = next;
    }
}

/// The root `d` of `f + F(d)`, `F(d) = KL(t + d) - KL(t)` to fifth order in `d`: `KL' = t k2`
/// and `k2(t + x) = k2 - k3 x + k4 x^2 / 2 - k5 x^3 / 6` (`k` the cumulants of `y` under the
/// tilt at `t`), by Newton from Halley's step `d0`; `raw = [k2, k3, m4, m5]` with `m` the
/// tilt's raw moments, `mean` its first.
#[inline(always)]
fn quintic_step(t: f64, f: f64, mean: f64, raw: [f64; 4], d0: f64) -> f64 {
    let [k2, k3, m4, m5] = raw;
    // Raw moments back from the mean, k2 and k3, then k4 and k5.
    let (a, m2) = (mean, k2 + mean * mean);
    let m3 = k3 + 3.0 * a * m2 - 2.0 * a * a * a;
    let a2 = a * a;
    let k4 = m4 - 4.0 * a * m3 - 3.0 * m2 * m2 + 12.0 * a2 * m2 - 6.0 * a2 * a2;
    let k5 = m5 - 5.0 * m4 * a - 10.0 * m3 * m2 + 20.0 * m3 * a2 + 30.0 * m2 * m2 * a
        - 60.0 * m2 * a2 * a
        + 24.0 * a2 * a2 * a;
    // F(d) = c1 d + c2 d^2 + c3 d^3 + c4 d^4 + c5 d^5, F' the integrand t k2 at t + d.
    let c = [
        t * k2,
        0.5 * (k2 - t * k3),
        (0.5 * t * k4 - k3) / 3.0,
        0.25 * (0.5 * k4 - t * k5 / 6.0),
        -k5 / 30.0,
    ];
    let mut d = d0;
    for _ in 0..3 {
        let value = f + d * (c[0] + d * (c[1] + d * (c[2] + d * (c[3] + d * c[4]))));
        let slope = c[0] + d * (2.0 * c[1] + d * (3.0 * c[2] + d * (4.0 * c[3] + d * 5.0 * c[4])));
        if slope.is_nan() || slope <= 0.0 {
            return d0;
        }
        d -= value / slope;
    }
    if d.is_finite() {
        d
    } else {
        d0
    }
}

/// Sums `e u^n`, `n = 0..KL_POWERS`, that [`SharedKl`] keeps per pass.
const KL_POWERS: usize = 13;
/// `|s| <= KL_CELL` keeps the truncated series of [`SharedKl`] exact to rounding: with
/// `|u| <= 1/2`, `|s u| <= 0.2` and the first moment's remainder is below
/// `0.2^12 / 12! e^0.2 = 1.1e-17` of its terms (the mass's, `0.2^13 / 13!`, smaller still).
const KL_CELL: f64 = 0.4;

/// [`Kl`] on dense rows that share `z` (no per-transition reward): the tilts of every row are
/// `pbar_j exp(-tau (u_j + 1/2))` in the shared scaled values `u = (z - zmin) / range - 1/2`
/// (in `[-1/2, 1/2]`) and the dimensionless `tau = t range`, so the exponentials at the grid
/// points `tau_g = 2 KL_CELL g` are computed once per sweep (lazily, per grid point) and a row
/// needs none. A pass over a row at grid point `g` sums `e u^n` (`e = pbar exp(-tau_g (u +
/// 1/2))`, `n < KL_POWERS`): the mass `A0(s) = sum e exp(-s u)` and first moment `A1(s)` of
/// the tilt at `tau_g + s` follow from their Taylor series in `s`, exact to rounding for
/// `|s| <= KL_CELL`, so Newton on `KL(q) = psi` over the cell finds the root as the per-row
/// solve does. A root outside the cell is estimated from the same series and the next pass
/// runs at its grid point; a row starts at the sweep's hint ([`SharedKl::hint`]) or 0.
///
/// Rows it declines (`None`: a root beyond the grid, as near the vertex, an underflowing
/// tilt, no convergence) go to [`Kl::solve`].
#[derive(Debug)]
pub struct SharedKl {
    /// `(min z + max z) / 2` and `max z - min z > 0`.
    mid: f64,
    range: f64,
    u: Vec<f64>,
    /// `exp(-tau_g (u + 1/2))` per grid point, computed on first use.
    tables: Vec<OnceLock<Box<[f64]>>>,
    /// The grid point a row's first pass uses.
    start: usize,
}

/// What one pass's sums say: the root in the cell (`mean`: of `u` under the tilt there), or
/// an estimate of it outside, above or below the cell.
enum KlPass {
    Root { tau: f64, mean: f64 },
    Outside { tau: f64, above: bool },
}

impl SharedKl {
    /// For the shared `z` of a sweep; None when `z` is constant or not finite.
    pub fn new(z: &[f64]) -> Option<Self> {
        let (lo, hi) = z
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let range = hi - lo;
        if !(range > 0.0 && range.is_finite()) {
            return None;
        }
        let mid = lo + 0.5 * range;
        let u = z
            .iter()
            .map(|&x| ((x - lo) / range - 0.5).clamp(-0.5, 0.5))
            .collect();
        // At most about 8 MB of tables (at S = 2000, tau up to 420).
        let points = ((1usize << 20) / z.len().max(1)).clamp(8, 1024);
        Some(SharedKl {
            mid,
            range,
            u,
            tables: (0..points).map(|_| OnceLock::new()).collect(),
            start: 0,
        })
    }

    fn tau(g: usize) -> f64 {
        g as f64 * (2.0 * KL_CELL)
    }

    fn table(&self, g: usize) -> &[f64] {
        self.tables[g].get_or_init(|| {
            let mut e = vec![0.0; self.u.len()];
            exp_tilts(&self.u, Self::tau(g), &mut e);
            e.into_boxed_slice()
        })
    }

    /// Sets the first grid point of every row to the median of the final ones of `rows` (a
    /// few rows solved up front, so that rows like them need one pass).
    pub fn hint<'a>(&mut self, rows: impl Iterator<Item = (&'a [f64], f64)>) {
        let mut found: Vec<usize> = rows
            .filter_map(|(pbar, psi)| self.root(psi, pbar).map(|(_, _, g)| g))
            .collect();
        if !found.is_empty() {
            found.sort_unstable();
            self.start = found[found.len() / 2];
        }
    }

    /// The worst case of one row (`pbar` over every candidate, `0 < psi`): its value, writing
    /// the minimiser into `p` when given; None where [`Kl::solve`] must take the row.
    pub fn solve(&self, psi: f64, pbar: &[f64], z: &[f64], p: Option<&mut [f64]>) -> Option<f64> {
        let (tau, value, _) = self.root(psi, pbar)?;
        if let Some(p) = p {
            let (zmin, _, _) = support_range(pbar, z);
            let s = tilt(pbar, z, zmin, tau / self.range, p);
            normalise_dot(z, s[0], p);
        }
        Some(value)
    }

    /// `(tau, value, grid point of the last pass)` at the root.
    fn root(&self, psi: f64, pbar: &[f64]) -> Option<(f64, f64, usize)> {
        let mut g = self.start;
        for _ in 0..8 {
            let sums = if g == 0 {
                power_sums(pbar, None, &self.u)
            } else {
                power_sums(pbar, Some(self.table(g)), &self.u)
            };
            // The tilt at tau_g must not underflow (its terms then lose nothing that counts).
            if !(sums[0] > 1e-250 && sums[0].is_finite()) {
                return None;
            }
            match kl_series_pass(&sums, Self::tau(g), psi)? {
                KlPass::Root { tau, mean } => {
                    return Some((tau, self.mid + self.range * mean, g));
                }
                KlPass::Outside { tau, above } => {
                    let want = (tau / (2.0 * KL_CELL)).round().max(0.0) as usize;
                    g = if above {
                        want.max(g + 1)
                    } else {
                        want.min(g.checked_sub(1)?)
                    };
                    if g >= self.tables.len() {
                        return None;
                    }
                }
            }
        }
        None
    }
}

/// One pass's sums `m` at `tau_g` (see [`SharedKl`]): the root if it lies in the cell
/// `|tau - tau_g| <= KL_CELL`, else an estimate of it.
fn kl_series_pass(m: &[f64; KL_POWERS], tau_g: f64, psi: f64) -> Option<KlPass> {
    // 1 / n: the series' coefficients (-s)^n / n! by products alone.
    const INV: [f64; KL_POWERS] = {
        let mut inv = [0.0; KL_POWERS];
        let mut n = 1;
        while n < KL_POWERS {
            inv[n] = 1.0 / n as f64;
            n += 1;
        }
        inv
    };
    let ln_m0 = m[0].ln();
    // Mass, first and second moments (times the mass) of the tilt at tau_g + s.
    let series = |s: f64| {
        let mut c = [0.0; KL_POWERS];
        c[0] = 1.0;
        for n in 1..KL_POWERS {
            c[n] = c[n - 1] * -s * INV[n];
        }
        // `a0 - m[0]` summed on its own, so that ln A0 = ln m0 + ln_1p(rest / m0) keeps
        // its accuracy at small s (KL is then small).
        let (mut rest, mut a1, mut a2) = (0.0, 0.0, 0.0);
        for n in (0..KL_POWERS).rev() {
            if n > 0 {
                rest += c[n] * m[n];
            }
            if n + 1 < KL_POWERS {
                a1 += c[n] * m[n + 1];
            }
            if n + 2 < KL_POWERS {
                a2 += c[n] * m[n + 2];
            }
        }
        (m[0] + rest, ln_m0 + (rest / m[0]).ln_1p(), a1, a2)
    };
    // KL(q) - psi and its derivative in s: KL = -tau_g / 2 - tau mean - ln A0 for the
    // dimensionless tau = tau_g + s (the 1/2 of u's shift folded in).
    let f = |s: f64| {
        let (a0, ln_a0, a1, a2) = series(s);
        let mean = a1 / a0;
        let tau = tau_g + s;
        let var = (a2 / a0 - mean * mean).max(0.0);
        (-0.5 * tau_g - tau * mean - ln_a0 - psi, tau * var, mean)
    };
    let (lo, hi) = ((-KL_CELL).max(-tau_g), KL_CELL);
    let (f_hi, ..) = f(hi);
    let (f_lo, ..) = f(lo);
    if !(f_hi.is_finite() && f_lo.is_finite()) {
        return None;
    }
    if f_hi < 0.0 || f_lo > 0.0 {
        // Outside the cell: Newton on the series (still a good estimate a few cells out).
        let mut s = if f_hi < 0.0 { hi } else { lo };
        for _ in 0..8 {
            let (fs, d, _) = f(s);
            if !(d > 0.0 && fs.is_finite()) {
                break;
            }
            let next = (s - fs / d).clamp(s - 4.0, s + 4.0).max(-tau_g);
            let step = next - s;
            s = next;
            // Close enough for the next cell (half a cell wide either way).
            if step.abs() <= 0.1 * KL_CELL {
                break;
            }
        }
        return Some(KlPass::Outside {
            tau: tau_g + s,
            above: f_hi < 0.0,
        });
    }
    // The root is in [lo, hi]: safeguarded Newton.
    let (mut a, mut b, mut s) = (lo, hi, 0.0f64.clamp(lo, hi));
    for _ in 0..200 {
        let (fs, d, _) = f(s);
        if fs == 0.0 {
            break;
        }
        if fs < 0.0 {
            a = s;
        } else {
            b = s;
        }
        let newton = s - fs / d;
        if d > 0.0 && newton > a && newton < b {
            let step = newton - s;
            s = newton;
            // Quadratic convergence: after a step this small, s is the root to rounding.
            if step.abs() <= 1e-9 * (tau_g + s) {
                break;
            }
        } else {
            s = 0.5 * (a + b);
        }
        if b - a <= 4.0 * f64::EPSILON * (tau_g + b) {
            break;
        }
    }
    let (_, _, mean) = f(s);
    Some(KlPass::Root {
        tau: tau_g + s,
        mean,
    })
}

/// Rows shorter than this take [`Kl`]'s Halley solve (measured on rows of ten entries: the
/// series' scalar work outweighs the passes it saves).
const KL_SERIES_MIN_LEN: usize = 64;

thread_local! {
    /// Per-thread buffers of [`kl_series_row`]: the row's scaled values and its tilt.
    static KL_ROW: RefCell<(Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// [`SharedKl`]'s passes on one row with its own scaling (`u` from the row's support range)
/// and the exponentials computed at each pass's `tau` (the first pass, at 0, needs none): the
/// root where a pass's cell holds it, usually the second. Returns the value and writes the
/// minimiser into `p` when given; None (nothing written) where the row needs [`Kl`]'s own
/// solve (the vertex, a constant `z` on the support, no convergence in eight passes).
fn kl_series_row(psi: f64, pbar: &[f64], z: &[f64], p: Option<&mut [f64]>) -> Option<f64> {
    // Short rows (sparse kernels) spend more on the series than the Halley solve on passes.
    if pbar.len() < KL_SERIES_MIN_LEN {
        return None;
    }
    let (zmin, zmax, _) = support_range(pbar, z);
    let range = zmax - zmin;
    if !(psi > 0.0 && range > 0.0 && range.is_finite()) {
        return None;
    }
    let (tau, mean) = KL_ROW.with_borrow_mut(|(u, e)| {
        u.clear();
        u.extend(
            z.iter()
                .map(|&x| ((x - zmin) / range - 0.5).clamp(-0.5, 0.5)),
        );
        let mut tau_g = 0.0;
        for _ in 0..8 {
            let m = if tau_g == 0.0 {
                power_sums(pbar, None, u)
            } else {
                e.resize(u.len(), 0.0);
                exp_tilts(u, tau_g, e);
                power_sums(pbar, Some(e), u)
            };
            if !(m[0] > 1e-250 && m[0].is_finite()) {
                return None;
            }
            match kl_series_pass(&m, tau_g, psi)? {
                KlPass::Root { tau, mean } => return Some((tau, mean)),
                KlPass::Outside { tau, above } => {
                    tau_g = if above {
                        tau.max(tau_g + KL_CELL)
                    } else {
                        tau.min(tau_g - KL_CELL).max(0.0)
                    };
                    if !tau_g.is_finite() || tau_g > 1e4 {
                        return None;
                    }
                }
            }
        }
        None
    })?;
    if let Some(p) = p {
        let s = tilt(pbar, z, zmin, tau / range, p);
        normalise_dot(z, s[0], p);
    }
    Some(zmin + range * (0.5 + mean))
}

/// Which set a one-row call uses (parameters validated by [`worst_case`]).
#[derive(Clone, Copy, Debug)]
pub enum RowSet<'a> {
    L1,
    WeightedL1(&'a [f64]),
    Linf,
    Kl,
}

/// The worst case of one dense row under `set` with budget `psi`; `mask` restricts where
/// nature may put mass (it must contain `pbar`'s support). Returns `(p, value)`.
pub fn worst_case(
    pbar: &[f64],
    z: &[f64],
    psi: f64,
    set: RowSet<'_>,
    mask: Option<&[bool]>,
) -> Result<(Vec<f64>, f64)> {
    crate::oracle::validate_row(pbar, z, psi, mask)?;
    if let RowSet::WeightedL1(w) = set {
        check_l1_weights(w, pbar.len())?;
    }
    let n = pbar.len();
    let allowed: Vec<usize> = (0..n).filter(|&j| mask.is_none_or(|m| m[j])).collect();
    let pick = |x: &[f64]| allowed.iter().map(|&j| x[j]).collect::<Vec<f64>>();
    let (pb, zc) = (pick(pbar), pick(z));
    let mut order: Vec<u32> = (0..allowed.len() as u32).collect();
    order.sort_unstable_by(|&i, &j| zc[i as usize].total_cmp(&zc[j as usize]).then(i.cmp(&j)));
    let mut pc = vec![0.0; allowed.len()];
    let wc;
    let value = match set {
        RowSet::L1 => L1 { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::WeightedL1(w) => {
            wc = pick(w);
            WeightedL1 { psi, w: &wc }.solve(&pb, &zc, &order, &mut pc)
        }
        RowSet::Linf => Interval::Ball { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::Kl => Kl { psi }.solve(&pb, &zc, &order, &mut pc),
    };
    let mut p = vec![0.0; n];
    for (k, &j) in allowed.iter().enumerate() {
        p[j] = pc[k];
    }
    Ok((p, value))
}

// ---- Row kernels -------------------------------------------------------------------------
//
// The passes over a whole row are written lane by lane (`LANES` accumulators, fixed order) so
// that they vectorise; on x86-64 CPUs with AVX2 the same code is compiled with 256-bit vectors.
// Neither build fuses a multiply and an add, so both round every lane alike: bit-identical
// results whichever runs, and the row's result never depends on the thread that computes it.

const LANES: usize = 8;

/// Defines `$name`, which runs `$portable` compiled for AVX2 when the CPU has it.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty => $portable:ident) => {
        $(#[$m])*
        fn $name($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($a: $t),*) -> $r {
                    $portable($($a),*)
                }
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { avx2($($a),*) };
            }
            $portable($($a),*)
        }
    };
}

/// Adding `1.5 * 2^52` rounds to an integer (round to nearest, no fast-math).
const ROUND: f64 = 6_755_399_441_055_744.0;
const LOG2E: f64 = std::f64::consts::LOG2_E;
/// ln 2 split so that `k * LN2_HI` is exact for `|k| < 2^20` (fdlibm's constants; the
/// exponentials here and the lanes' logarithm reduce by them).
pub(crate) const LN2_HI: f64 = 0.693_147_180_369_123_8;
pub(crate) const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `exp(x)` for `x <= 0` (larger `x` reads as 0), within about an ulp: Cody-Waite reduction
/// `x = k ln 2 + r`, `|r| <= ln 2 / 2`, Taylor to degree 13 (remainder below 5e-18), and `2^k`
/// built from its bits in two factors so that results down to the subnormals stay right.
/// Plain arithmetic and bit operations only, so that a loop of it vectorises (libm's `exp`
/// does not, and it dominated the KL sweep).
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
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

#[inline(always)]
fn lane_sum(acc: &[f64; LANES]) -> f64 {
    acc.iter().sum()
}

#[inline(always)]
fn lane_min(acc: &[f64; LANES]) -> f64 {
    acc.iter()
        .fold(f64::INFINITY, |a, &b| if b < a { b } else { a })
}

// Each kernel walks its slices in chunks of `LANES` and calls an `#[inline(always)]` lane
// function with the lane index: `chunks_exact` lets the compiler drop the bounds checks, and
// the forced inlining (closures were left as calls) lets it vectorise the chunk.

/// `sum x` with `LANES` accumulators (vectorises).
#[inline(always)]
fn sum_lanes(x: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let mut c = x.chunks_exact(LANES);
    for xb in &mut c {
        for k in 0..LANES {
            acc[k] += xb[k];
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] += xj;
    }
    lane_sum(&acc)
}

/// `a . b` with `LANES` accumulators (vectorises).
#[inline(always)]
fn dot_lanes(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; LANES];
    let (mut ac, mut bc) = (a.chunks_exact(LANES), b[..a.len()].chunks_exact(LANES));
    for (ab, bb) in (&mut ac).zip(&mut bc) {
        for k in 0..LANES {
            acc[k] += ab[k] * bb[k];
        }
    }
    for (k, (&x, &y)) in ac.remainder().iter().zip(bc.remainder()).enumerate() {
        acc[k] += x * y;
    }
    lane_sum(&acc)
}

/// `min x` with `LANES` accumulators (vectorises).
#[inline(always)]
fn min_lanes(x: &[f64]) -> f64 {
    let mut acc = [f64::INFINITY; LANES];
    let mut c = x.chunks_exact(LANES);
    for xb in &mut c {
        for k in 0..LANES {
            acc[k] = if xb[k] < acc[k] { xb[k] } else { acc[k] };
        }
    }
    for (k, &xj) in c.remainder().iter().enumerate() {
        acc[k] = if xj < acc[k] { xj } else { acc[k] };
    }
    lane_min(&acc)
}

/// `p = pbar`; returns `(pbar . z, min w)`. Separate simple loops: each vectorises cleanly, and
/// only the first reads the row from memory.
#[inline(always)]
fn copy_dot_min_portable(pbar: &[f64], z: &[f64], w: &[f64], p: &mut [f64]) -> (f64, f64) {
    let n = pbar.len();
    p[..n].copy_from_slice(pbar);
    (dot_lanes(pbar, z), min_lanes(&w[..n]))
}

avx2_dispatch!(
    fn copy_dot_min(pbar: &[f64], z: &[f64], w: &[f64], p: &mut [f64]) -> (f64, f64) => copy_dot_min_portable
);

#[inline(always)]
fn clip_low(x: f64, shift: f64) -> f64 {
    let d = x - shift;
    if d > 0.0 {
        d
    } else {
        0.0
    }
}

/// `p_j = lower_j`, or `max(pbar_j - psi, 0)` without `lower`; returns `(sum p, p . z)`.
#[inline(always)]
fn floor_portable(
    pbar: &[f64],
    z: &[f64],
    lower: Option<&[f64]>,
    psi: f64,
    p: &mut [f64],
) -> (f64, f64) {
    let n = pbar.len();
    let p = &mut p[..n];
    match lower {
        Some(lower) => p.copy_from_slice(&lower[..n]),
        None => {
            for (pj, &b) in p.iter_mut().zip(pbar) {
                *pj = clip_low(b, psi);
            }
        }
    }
    (sum_lanes(p), dot_lanes(p, z))
}

avx2_dispatch!(
    fn floor(pbar: &[f64], z: &[f64], lower: Option<&[f64]>, psi: f64, p: &mut [f64]) -> (f64, f64) => floor_portable
);

#[inline(always)]
fn support_range_lane(pj: f64, zj: f64, acc: &mut [[f64; LANES]; 3], k: usize) {
    let inside = pj > 0.0;
    let (a, b) = if inside {
        (zj, zj)
    } else {
        (f64::INFINITY, f64::NEG_INFINITY)
    };
    acc[0][k] = if a < acc[0][k] { a } else { acc[0][k] };
    acc[1][k] = if b > acc[1][k] { b } else { acc[1][k] };
    acc[2][k] += if inside { pj } else { 0.0 };
}

/// Over `pbar > 0`: `(min z, max z, sum pbar)`.
#[inline(always)]
fn support_range_portable(pbar: &[f64], z: &[f64]) -> (f64, f64, f64) {
    let n = pbar.len();
    let mut acc = [
        [f64::INFINITY; LANES],
        [f64::NEG_INFINITY; LANES],
        [0.0; LANES],
    ];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..LANES {
            support_range_lane(pb[k], zb[k], &mut acc, k);
        }
    }
    for (k, (&pj, &zj)) in pc.remainder().iter().zip(zc.remainder()).enumerate() {
        support_range_lane(pj, zj, &mut acc, k);
    }
    let max = acc[1]
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    (lane_min(&acc[0]), max, lane_sum(&acc[2]))
}

avx2_dispatch!(
    fn support_range(pbar: &[f64], z: &[f64]) -> (f64, f64, f64) => support_range_portable
);

#[inline(always)]
fn moments_lane(pj: f64, zj: f64, zmin: f64, acc: &mut [[f64; LANES]; 5], k: usize) {
    let y = zj - zmin;
    let py = pj * y;
    let py2 = py * y;
    acc[0][k] += py;
    acc[1][k] += py2;
    acc[2][k] += py2 * y;
    acc[3][k] += py2 * (y * y);
    acc[4][k] += if y == 0.0 { pj } else { 0.0 };
}

/// For `y = z - zmin`: `[sum pbar y^k for k = 1..=4, pbar's mass on y = 0]`.
#[inline(always)]
fn moments_portable(pbar: &[f64], z: &[f64], zmin: f64) -> [f64; 5] {
    let n = pbar.len();
    let mut acc = [[0.0; LANES]; 5];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    for (pb, zb) in (&mut pc).zip(&mut zc) {
        for k in 0..LANES {
            moments_lane(pb[k], zb[k], zmin, &mut acc, k);
        }
    }
    for (k, (&pj, &zj)) in pc.remainder().iter().zip(zc.remainder()).enumerate() {
        moments_lane(pj, zj, zmin, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

avx2_dispatch!(
    fn moments(pbar: &[f64], z: &[f64], zmin: f64) -> [f64; 5] => moments_portable
);

#[inline(always)]
fn tilt_lane(
    pj: f64,
    zj: f64,
    zmin: f64,
    t: f64,
    out: &mut f64,
    acc: &mut [[f64; LANES]; 6],
    k: usize,
) {
    let y = zj - zmin;
    let e = pj * exp_nonpositive(-t * y);
    *out = e;
    let ey = e * y;
    let ey2 = ey * y;
    let y2 = y * y;
    acc[0][k] += e;
    acc[1][k] += ey;
    acc[2][k] += ey2;
    acc[3][k] += ey * y2;
    acc[4][k] += ey2 * y2;
    acc[5][k] += ey * (y2 * y2);
}

/// The unnormalised tilt `e = pbar exp(-t y)`, `y = z - zmin`, into `e`; returns
/// `[sum e y^k for k = 0..=5]`. Entries with `pbar = 0` get 0.
#[inline(always)]
fn tilt_portable(pbar: &[f64], z: &[f64], zmin: f64, t: f64, e: &mut [f64]) -> [f64; 6] {
    let n = pbar.len();
    let mut acc = [[0.0; LANES]; 6];
    let (mut pc, mut zc) = (pbar.chunks_exact(LANES), z[..n].chunks_exact(LANES));
    let mut ec = e[..n].chunks_exact_mut(LANES);
    for ((pb, zb), eb) in (&mut pc).zip(&mut zc).zip(&mut ec) {
        for k in 0..LANES {
            tilt_lane(pb[k], zb[k], zmin, t, &mut eb[k], &mut acc, k);
        }
    }
    let tail = pc.remainder().iter().zip(zc.remainder());
    for (k, ((&pj, &zj), out)) in tail.zip(ec.into_remainder()).enumerate() {
        tilt_lane(pj, zj, zmin, t, out, &mut acc, k);
    }
    acc.map(|a| lane_sum(&a))
}

avx2_dispatch!(
    fn tilt(pbar: &[f64], z: &[f64], zmin: f64, t: f64, e: &mut [f64]) -> [f64; 6] => tilt_portable
);

#[inline(always)]
fn retilt_lane(zj: f64, zmin: f64, d: f64, ej: &mut f64, acc: &mut [f64; LANES], k: usize) {
    const SIXTH: f64 = 1.0 / 6.0;
    let x = -d * (zj - zmin);
    *ej *= 1.0 + x * (1.0 + x * (0.5 + x * SIXTH));
    acc[k] += *ej;
}

/// Moves the tilt `e` from `t` to `t + d` for a step so small (`|d y| <= 1e-5`) that
/// `exp(-d y) = 1 - d y + (d y)^2 / 2 - (d y)^3 / 6` to 5e-22; returns the new `sum e`.
#[inline(always)]
fn retilt_portable(z: &[f64], zmin: f64, d: f64, e: &mut [f64]) -> f64 {
    let n = e.len();
    let mut acc = [0.0; LANES];
    let (mut zc, mut ec) = (z[..n].chunks_exact(LANES), e.chunks_exact_mut(LANES));
    for (zb, eb) in (&mut zc).zip(&mut ec) {
        for k in 0..LANES {
            retilt_lane(zb[k], zmin, d, &mut eb[k], &mut acc, k);
        }
    }
    for (k, (&zj, ej)) in zc.remainder().iter().zip(ec.into_remainder()).enumerate() {
        retilt_lane(zj, zmin, d, ej, &mut acc, k);
    }
    lane_sum(&acc)
}

avx2_dispatch!(
    fn retilt(z: &[f64], zmin: f64, d: f64, e: &mut [f64]) -> f64 => retilt_portable
);

#[inline(always)]
fn normalise_dot_lane(zj: f64, mass: f64, pj: &mut f64, acc: &mut [f64; LANES], k: usize) {
    *pj /= mass;
    acc[k] += *pj * zj;
}

/// `p /= mass`; returns `p . z`.
#[inline(always)]
fn normalise_dot_portable(z: &[f64], mass: f64, p: &mut [f64]) -> f64 {
    let n = p.len();
    let mut acc = [0.0; LANES];
    let (mut zc, mut pc) = (z[..n].chunks_exact(LANES), p.chunks_exact_mut(LANES));
    for (zb, pb) in (&mut zc).zip(&mut pc) {
        for k in 0..LANES {
            normalise_dot_lane(zb[k], mass, &mut pb[k], &mut acc, k);
        }
    }
    for (k, (&zj, pj)) in zc.remainder().iter().zip(pc.into_remainder()).enumerate() {
        normalise_dot_lane(zj, mass, pj, &mut acc, k);
    }
    lane_sum(&acc)
}

avx2_dispatch!(
    fn normalise_dot(z: &[f64], mass: f64, p: &mut [f64]) -> f64 => normalise_dot_portable
);

const KL_LANES: usize = 4;

/// Adds `x u^n` to `acc[n]` for one chunk of lanes (written across the lanes, so that each
/// step is one vector operation).
#[inline(always)]
fn power_chunk(x: [f64; KL_LANES], u: [f64; KL_LANES], acc: &mut [[f64; KL_LANES]; KL_POWERS]) {
    let mut x = x;
    for (n, a) in acc.iter_mut().enumerate() {
        if n > 0 {
            for k in 0..KL_LANES {
                x[k] *= u[k];
            }
        }
        for k in 0..KL_LANES {
            a[k] += x[k];
        }
    }
}

#[inline(always)]
fn exp_tilts_portable(u: &[f64], tau: f64, e: &mut [f64]) {
    for (ej, &uj) in e.iter_mut().zip(u) {
        *ej = exp_nonpositive(-tau * (uj + 0.5));
    }
}

avx2_dispatch!(
    /// `e = exp(-tau (u + 1/2))`.
    fn exp_tilts(u: &[f64], tau: f64, e: &mut [f64]) -> () => exp_tilts_portable
);

/// The chunks past the last whole one, zero-padded (zeros add nothing), then the lanes summed.
#[inline(always)]
fn power_sums_finish(
    pbar: &[f64],
    tilt: Option<&[f64]>,
    u: &[f64],
    mut acc: [[f64; KL_LANES]; KL_POWERS],
) -> [f64; KL_POWERS] {
    let n = pbar.len();
    let (mut x, mut uu) = ([0.0; KL_LANES], [0.0; KL_LANES]);
    for (k, j) in (n - n % KL_LANES..n).enumerate() {
        x[k] = pbar[j] * tilt.map_or(1.0, |t| t[j]);
        uu[k] = u[j];
    }
    power_chunk(x, uu, &mut acc);
    acc.map(|a| a.iter().sum())
}

/// `[sum e u^n for n = 0..KL_POWERS]` with `e = pbar` or `pbar * tilt`.
#[inline(always)]
fn power_sums_portable(pbar: &[f64], tilt: Option<&[f64]>, u: &[f64]) -> [f64; KL_POWERS] {
    let n = pbar.len();
    let mut acc = [[0.0; KL_LANES]; KL_POWERS];
    let (mut pc, mut uc) = (pbar.chunks_exact(KL_LANES), u[..n].chunks_exact(KL_LANES));
    let lanes = |x: &[f64]| -> [f64; KL_LANES] { x.try_into().expect("a chunk of lanes") };
    match tilt {
        None => {
            for (pb, ub) in (&mut pc).zip(&mut uc) {
                power_chunk(lanes(pb), lanes(ub), &mut acc);
            }
        }
        Some(t) => {
            let mut tc = t[..n].chunks_exact(KL_LANES);
            for ((pb, ub), tb) in (&mut pc).zip(&mut uc).zip(&mut tc) {
                let (pb, tb) = (lanes(pb), lanes(tb));
                let mut x = [0.0; KL_LANES];
                for k in 0..KL_LANES {
                    x[k] = pb[k] * tb[k];
                }
                power_chunk(x, lanes(ub), &mut acc);
            }
        }
    }
    power_sums_finish(pbar, tilt, u, acc)
}

/// [`power_sums_portable`] in AVX2 intrinsics (the compiler did not vectorise the thirteen
/// accumulators): the same multiplies and adds lane by lane, so bit-identical results.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn power_sums_avx2(pbar: &[f64], tilt: Option<&[f64]>, u: &[f64]) -> [f64; KL_POWERS] {
    use std::arch::x86_64::*;
    let n = pbar.len();
    assert!(u.len() >= n && tilt.is_none_or(|t| t.len() >= n));
    let whole = n - n % KL_LANES;
    let mut acc = [_mm256_setzero_pd(); KL_POWERS];
    let step = |acc: &mut [__m256d; KL_POWERS], mut x: __m256d, uu: __m256d| {
        acc[0] = _mm256_add_pd(acc[0], x);
        for a in acc[1..].iter_mut() {
            x = _mm256_mul_pd(x, uu);
            *a = _mm256_add_pd(*a, x);
        }
    };
    // SAFETY: every load reads 4 entries at j < whole <= n, inside each slice (checked above).
    unsafe {
        match tilt {
            None => {
                for j in (0..whole).step_by(KL_LANES) {
                    let x = _mm256_loadu_pd(pbar.as_ptr().add(j));
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
            Some(t) => {
                for j in (0..whole).step_by(KL_LANES) {
                    let x = _mm256_mul_pd(
                        _mm256_loadu_pd(pbar.as_ptr().add(j)),
                        _mm256_loadu_pd(t.as_ptr().add(j)),
                    );
                    step(&mut acc, x, _mm256_loadu_pd(u.as_ptr().add(j)));
                }
            }
        }
    }
    let mut lanes = [[0.0; KL_LANES]; KL_POWERS];
    for (l, a) in lanes.iter_mut().zip(&acc) {
        // SAFETY: `l` holds 4 f64.
        unsafe { _mm256_storeu_pd(l.as_mut_ptr(), *a) };
    }
    power_sums_finish(pbar, tilt, u, lanes)
}

/// [`power_sums_portable`], in AVX2 where the CPU has it.
fn power_sums(pbar: &[f64], tilt: Option<&[f64]>, u: &[f64]) -> [f64; KL_POWERS] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { power_sums_avx2(pbar, tilt, u) };
    }
    power_sums_portable(pbar, tilt, u)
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

    /// Random row data of length `n`, some probabilities zero.
    fn row(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let pbar: Vec<f64> = (0..n)
            .map(|_| if next() < 0.2 { 0.0 } else { next() })
            .collect();
        let z = (0..n).map(|_| next() * 3.0 - 1.0).collect();
        (pbar, z)
    }

    #[test]
    fn dispatched_kernels_equal_the_portable_ones_bit_for_bit() {
        for n in [1, 7, 8, 9, 1003] {
            let (pbar, z) = row(n, n as u64);
            let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
            let zmin = -1.0;
            assert_eq!(
                tilt(&pbar, &z, zmin, 1.7, &mut a),
                tilt_portable(&pbar, &z, zmin, 1.7, &mut b)
            );
            assert_eq!(a, b);
            assert_eq!(
                retilt(&z, zmin, 1e-9, &mut a),
                retilt_portable(&z, zmin, 1e-9, &mut b)
            );
            assert_eq!(a, b);
            assert_eq!(
                normalise_dot(&z, 3.0, &mut a),
                normalise_dot_portable(&z, 3.0, &mut b)
            );
            assert_eq!(a, b);
            assert_eq!(moments(&pbar, &z, zmin), moments_portable(&pbar, &z, zmin));
            assert_eq!(support_range(&pbar, &z), support_range_portable(&pbar, &z));
            assert_eq!(
                copy_dot_min(&pbar, &z, &z, &mut a),
                copy_dot_min_portable(&pbar, &z, &z, &mut b)
            );
            assert_eq!(a, b);
            assert_eq!(
                floor(&pbar, &z, None, 0.1, &mut a),
                floor_portable(&pbar, &z, None, 0.1, &mut b)
            );
            assert_eq!(a, b);
            let u: Vec<f64> = z.iter().map(|x| x / 4.0).collect();
            assert_eq!(
                power_sums(&pbar, None, &u),
                power_sums_portable(&pbar, None, &u)
            );
            assert_eq!(
                power_sums(&pbar, Some(&z), &u),
                power_sums_portable(&pbar, Some(&z), &u)
            );
        }
    }

    #[test]
    fn kl_series_rows_agree_with_the_halley_solve() {
        // Rows long enough for the series passes: the same root as the Halley solve on the
        // row's tilts (up to a KL error of 1e-15 times d value / d psi), the value the same
        // bits whether the minimiser is written or not.
        let mut taken = 0;
        for (case, n) in [64, 65, 100, 501, 2000].into_iter().enumerate() {
            for zeros in [0.0, 0.5, 0.9] {
                let (mut pbar, mut z) = row(n, 100 + case as u64);
                if zeros > 0.0 {
                    let (mask, _) = row(n, 200 + case as u64);
                    for j in 0..n {
                        if mask[j] < zeros {
                            pbar[j] = 0.0;
                        }
                    }
                }
                if case % 2 == 1 {
                    z.iter_mut().for_each(|x| *x = (*x * 2.0).floor()); // ties
                }
                let total: f64 = pbar.iter().sum();
                pbar.iter_mut().for_each(|x| *x /= total);
                for psi in [1e-6, 1e-3, 0.1, 0.7, 3.0, 40.0] {
                    let set = Kl { psi };
                    let (mut p, mut q) = (vec![0.0; n], vec![0.0; n]);
                    let halley = |psi: f64, q: &mut [f64]| Kl { psi }.solve_per_row(&pbar, &z, q);
                    let want = halley(psi, &mut q);
                    let got = set.solve(&pbar, &z, &[], &mut p);
                    assert_eq!(got.to_bits(), set.value(&pbar, &z, &mut q).to_bits());
                    if kl_series_row(psi, &pbar, &z, None).is_none() {
                        continue;
                    }
                    taken += 1;
                    let slope = (halley(psi * 1.001, &mut q) - want) / (0.001 * psi);
                    assert!(
                        (got - want).abs() <= 1e-12 + 1e-15 * slope.abs(),
                        "n {n} zeros {zeros} psi {psi}: {got} vs {want}"
                    );
                    let kl: f64 = (0..n)
                        .filter(|&j| p[j] > 0.0)
                        .map(|j| p[j] * (p[j] / pbar[j]).ln())
                        .sum();
                    assert!(
                        (kl - psi).abs() <= 1e-12 * psi.max(1.0),
                        "kl {kl} psi {psi}"
                    );
                    assert!((dot(&p, &z) - got).abs() <= 1e-12);
                }
            }
        }
        assert!(taken >= 40, "taken {taken}");
    }

    #[test]
    fn weighted_l1_scan_rounds_agree_with_a_full_scan() {
        // Budgets whose crossing falls after the first, second and later scan rounds give the
        // same answer as a walk over every event at once (floor = -inf): the early stop is
        // exact.
        let n = 500;
        let (pbar, z) = row(n, 3);
        let w: Vec<f64> = (0..n).map(|j| [0.5, 1.0, 2.0][j % 3]).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
        for psi in [1e-4, 0.01, 0.05, 0.2, 0.8, 1.5, 3.0] {
            let set = WeightedL1 { psi, w: &w };
            let mut p = vec![0.0; n];
            let value = set.solve(&pbar, &z, &order, &mut p);
            // Every event, one walk.
            let (nominal, wmin) = copy_dot_min(&pbar, &z, &w, &mut vec![0.0; n]);
            let (mut lines, mut starts) = (Vec::new(), Vec::new());
            lower_envelope(&z, &w, &order, wmin, &mut lines, &mut starts);
            let mut events: Vec<(f64, Event)> = (1..lines.len())
                .map(|k| (starts[k], Event::Receiver(k)))
                .collect();
            for (i, &pi) in pbar.iter().enumerate() {
                let lam = set.threshold(&z, &lines, &starts, i);
                if pi > 0.0 && lam > 0.0 {
                    events.push((lam, Event::Donor(i)));
                }
            }
            let walk = Walk {
                set: &set,
                pbar: &pbar,
                z: &z,
                lines: &lines,
                floor: f64::NEG_INFINITY,
            };
            let mut q = pbar.clone();
            let Outcome::Value(full) = walk.run(&mut events, nominal, &mut q) else {
                panic!("a walk over every event ends in a value");
            };
            assert!(
                (value - full).abs() <= 1e-13,
                "psi {psi}: {value} vs {full}"
            );
            for j in 0..n {
                assert!((p[j] - q[j]).abs() <= 1e-15, "psi {psi}, entry {j}");
            }
        }
    }
}
