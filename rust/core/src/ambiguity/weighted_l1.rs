//! The weighted L1 ball `sum_j w_j |p_j - pbar_j| <= psi`: a homotopy in the budget (Ho,
//! Petrik & Wiesemann, ICML 2018) and its dual on long rows.
use super::row_passes::copy_dot_min;
use super::InnerProblem;
use std::cell::RefCell;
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
pub(super) enum Event {
    Donor(usize),
    Receiver(usize),
}

/// Per-thread buffers of the homotopy (rows of ten entries would otherwise spend much of their
/// time allocating). Only their capacity survives a call.
#[derive(Default)]
pub(super) struct Homotopy {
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

/// The states on the first `layers` lower envelopes of the lines `z_j + lam w_j`, `lam >= 0`,
/// each envelope built from the states the earlier ones left (`order`: the states in increasing
/// `z`), sorted. A row that stores fewer than `layers` states leaves one of these envelopes
/// whole, and every state on none of them lies on or above that envelope for every `lam`: so
/// off a row's pattern (where `pbar` is 0 and only receiving is possible) these are the states
/// that can receive mass, and the others change no row's value (weighted L1 in the simplex).
pub(crate) fn envelope_layers(z: &[f64], w: &[f64], order: &[u32], layers: usize) -> Vec<u32> {
    let mut left = order.to_vec();
    let (mut lines, mut starts) = (Vec::new(), Vec::new());
    let mut taken = vec![false; z.len()];
    let mut out = Vec::new();
    for _ in 0..layers {
        if left.is_empty() {
            break;
        }
        let wmin = left
            .iter()
            .map(|&j| w[j as usize])
            .fold(f64::INFINITY, f64::min);
        lower_envelope(z, w, &left, wmin, &mut lines, &mut starts);
        for &j in &lines {
            taken[j] = true;
            out.push(j as u32);
        }
        left.retain(|&j| !taken[j as usize]);
    }
    out.sort_unstable();
    out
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
pub(super) const DUAL_STEPS: usize = 64;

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

/// What a walk over the events found so far says.
pub(super) enum Outcome {
    /// The crossing lies above every event left out: the minimiser is in `p`, this its value.
    Value(f64),
    /// The crossing among these events, not above the floor.
    Below(f64),
    /// These events do not spend the budget.
    Short,
}

/// Donor mass, weighted donor mass and receiver (an envelope line) after some events.
#[derive(Clone, Copy, Debug)]
pub(super) struct Spent {
    mass: f64,
    mass_w: f64,
    recv: usize,
}

/// One walk of the homotopy over the events found so far.
pub(super) struct Walk<'a> {
    pub(super) set: &'a WeightedL1<'a>,
    pub(super) pbar: &'a [f64],
    pub(super) z: &'a [f64],
    pub(super) lines: &'a [usize],
    /// No event left out of the walk has a multiplier above this.
    pub(super) floor: f64,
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
    pub(super) fn run(&self, events: &mut [(f64, Event)], nominal: f64, p: &mut [f64]) -> Outcome {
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

pub(super) fn donors(events: &[(f64, Event)]) -> impl Iterator<Item = usize> + '_ {
    events.iter().filter_map(|e| match e.1 {
        Event::Donor(i) => Some(i),
        Event::Receiver(_) => None,
    })
}

pub(super) fn median3(a: f64, b: f64, c: f64) -> f64 {
    a.max(b).min(a.min(b).max(c))
}

/// Reorders `events` into multipliers `> pivot`, `== pivot`, `< pivot`; returns the first two
/// counts.
pub(super) fn partition3(events: &mut [(f64, Event)], pivot: f64) -> (usize, usize) {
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
