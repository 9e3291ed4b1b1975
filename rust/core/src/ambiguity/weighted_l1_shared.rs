//! Weighted L1 on dense rows that share `z` and the weights: one sort per sweep.
use super::weighted_l1::donors;
use super::weighted_l1::lower_envelope;
use super::weighted_l1::Event;
use super::weighted_l1::WeightedL1;
use crate::kernels::dot;
use crate::kernels::min_lanes;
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
pub(super) struct Moved {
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
