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
use crate::error::{Error, Result};
use crate::oracle::{moved_mass, take_from_top};

/// One set's inner problem on one row.
pub trait InnerProblem {
    /// True when the solution needs `order` (the sweep then supplies a shared or own sort).
    fn uses_order(&self) -> bool;
    /// Writes the minimiser into `p` (length of `pbar`) and returns `p . z`.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64;
}

fn dot(p: &[f64], z: &[f64]) -> f64 {
    p.iter().zip(z).map(|(a, b)| a * b).sum()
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
/// Ho, Petrik & Wiesemann (2018) in dual form; `O(n log n)`.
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

/// Lower envelope of the lines `z_j + lam w_j`, `lam >= 0`: `(line positions, breakpoints)`,
/// line `k` minimal on `[t_k, t_{k+1})` with `t_0 = 0`.
pub(crate) fn lower_envelope(z: &[f64], w: &[f64], order: &[u32]) -> (Vec<usize>, Vec<f64>) {
    let mut lines: Vec<usize> = Vec::new();
    let mut starts: Vec<f64> = Vec::new();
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
    }
    (lines, starts)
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
        p.copy_from_slice(pbar);
        if self.psi == 0.0 {
            return dot(p, z);
        }
        let w = self.w;
        let (lines, starts) = lower_envelope(z, w, order);
        let mut events: Vec<(f64, Event)> = (0..pbar.len())
            .filter(|&i| pbar[i] > 0.0)
            .map(|i| (self.threshold(z, &lines, &starts, i), Event::Donor(i)))
            .filter(|e| e.0 > 0.0)
            .collect();
        events.extend((1..lines.len()).map(|k| (starts[k], Event::Receiver(k))));
        // Small budgets stop after the first few events: select the largest `k` multipliers,
        // sort only those, and widen `k` when the budget is not reached within them.
        let desc = |a: &(f64, Event), b: &(f64, Event)| b.0.total_cmp(&a.0);
        let mut k = events.len().min(32);
        loop {
            if k < events.len() {
                events.select_nth_unstable_by(k - 1, desc);
            }
            events[..k].sort_by(desc);
            // A crossing is final only above every event left outside the prefix.
            let floor = if k < events.len() {
                events[k - 1].0
            } else {
                f64::NEG_INFINITY
            };
            if let Some(value) = self.walk(pbar, z, &lines, &events[..k], floor, p) {
                return value;
            }
            if k == events.len() {
                return dot(p, z);
            }
            k = (k * 8).min(events.len());
        }
    }
}

impl WeightedL1<'_> {
    /// Applies `events` (sorted by decreasing multiplier) until the budget is exceeded, at a
    /// multiplier above `floor`: writes the minimiser, returns its value. Without a crossing
    /// above `floor`: None, or (no events outside, `floor = -inf`) the vertex written to `p`.
    fn walk(
        &self,
        pbar: &[f64],
        z: &[f64],
        lines: &[usize],
        events: &[(f64, Event)],
        floor: f64,
        p: &mut [f64],
    ) -> Option<f64> {
        let w = self.w;
        // Above every event: the receiver is the last envelope line, nobody donates.
        let (mut mass, mut mass_w) = (0.0, 0.0);
        let mut recv = lines.len() - 1;
        let budget = |mass: f64, mass_w: f64, recv: usize| mass_w + mass * w[lines[recv]];
        let mut donors: Vec<usize> = Vec::new();
        let mut k = 0;
        while k < events.len() {
            let (before, before_w, before_recv, n_before) = (mass, mass_w, recv, donors.len());
            let lam = events[k].0;
            while k < events.len() && events[k].0 == lam {
                match events[k].1 {
                    Event::Donor(i) => {
                        mass += pbar[i];
                        mass_w += pbar[i] * w[i];
                        donors.push(i);
                    }
                    Event::Receiver(r) => recv = recv.min(r - 1),
                }
                k += 1;
            }
            let used = budget(mass, mass_w, recv);
            if used > self.psi && lam > floor {
                // Mix: theta of the solution below lam*, the rest of the one above.
                let spent = budget(before, before_w, before_recv);
                let theta = ((self.psi - spent) / (used - spent)).clamp(0.0, 1.0);
                for &i in &donors[..n_before] {
                    p[i] = 0.0;
                }
                for &i in &donors[n_before..] {
                    p[i] = (1.0 - theta) * pbar[i];
                }
                p[lines[before_recv]] += (1.0 - theta) * before;
                p[lines[recv]] += theta * mass;
                return Some(dot(p, z));
            }
            if lam <= floor {
                return None;
            }
        }
        if floor > f64::NEG_INFINITY {
            return None;
        }
        // The budget reaches the vertex: all donors give to the smallest z.
        for &i in &donors {
            p[i] = 0.0;
        }
        p[lines[recv]] += mass;
        Some(dot(p, z))
    }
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

    /// Every entry at its lower bound, then the remaining mass to increasing `z`.
    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        let mut rest = 1.0;
        for (j, pj) in p.iter_mut().enumerate() {
            *pj = self.bounds(pbar, j).0;
            rest -= *pj;
        }
        for &j in order {
            if rest <= 0.0 {
                break;
            }
            let j = j as usize;
            let (lo, hi) = self.bounds(pbar, j);
            let add = (hi - lo).min(rest);
            p[j] += add;
            rest -= add;
        }
        dot(p, z)
    }
}

/// `KL(p || pbar) <= psi`. The dual `max_{lam > 0} -lam psi - lam log sum pbar exp(-z / lam)`
/// is solved in the inverse temperature `t = 1 / lam`: the tilted `q_t ~ pbar exp(-t z)` has
/// `KL(q_t || pbar)` increasing in `t` (derivative `t Var_q(z)`), from 0 to `-log M`, `M` the
/// mass of `pbar` on `argmin z`. Safeguarded Newton on `KL(q_t) = psi` inside a bracket; past
/// `-log M` the answer is the vertex `pbar` restricted to `argmin z`. Zeros of `pbar` stay zero.
#[derive(Clone, Copy, Debug)]
pub struct Kl {
    pub psi: f64,
}

/// `q_t` into `p`; returns `(KL(q_t || pbar), E_q[y], Var_q[y])` for `y = z - min z`.
fn tilt(pbar: &[f64], y: &[f64], t: f64, p: &mut [f64]) -> (f64, f64, f64) {
    let mut mass = 0.0;
    for j in 0..pbar.len() {
        p[j] = if pbar[j] > 0.0 {
            pbar[j] * (-t * y[j]).exp()
        } else {
            0.0
        };
        mass += p[j];
    }
    let (mut mean, mut second) = (0.0, 0.0);
    for j in 0..pbar.len() {
        p[j] /= mass;
        mean += p[j] * y[j];
        second += p[j] * y[j] * y[j];
    }
    let var = (second - mean * mean).max(0.0);
    (-t * mean - mass.ln(), mean, var)
}

impl InnerProblem for Kl {
    fn uses_order(&self) -> bool {
        false
    }

    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        let zmin = (0..pbar.len())
            .filter(|&j| pbar[j] > 0.0)
            .map(|j| z[j])
            .fold(f64::INFINITY, f64::min);
        let y: Vec<f64> = z.iter().map(|&x| x - zmin).collect();
        let argmin_mass: f64 = (0..pbar.len())
            .filter(|&j| pbar[j] > 0.0 && y[j] == 0.0)
            .map(|j| pbar[j])
            .sum();
        let nominal_mass: f64 = pbar.iter().filter(|&&x| x > 0.0).sum();
        if self.psi >= (nominal_mass / argmin_mass).ln() {
            for j in 0..pbar.len() {
                p[j] = if pbar[j] > 0.0 && y[j] == 0.0 {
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
        let t = kl_root(pbar, &y, self.psi, p);
        tilt(pbar, &y, t, p);
        zmin + dot(p, &y)
    }
}

/// The `t > 0` with `KL(q_t || pbar) = psi` (`0 < psi < -log M`), to machine precision.
fn kl_root(pbar: &[f64], y: &[f64], psi: f64, p: &mut [f64]) -> f64 {
    // Start where KL(q_t) ~ t^2 Var_pbar(y) / 2 (its expansion at t = 0) meets psi: Newton then
    // needs a handful of steps. The bracket [lo, hi] grows from [0, inf).
    let mean: f64 = pbar.iter().zip(y).map(|(p, y)| p * y).sum();
    let var0: f64 = pbar
        .iter()
        .zip(y)
        .map(|(p, y)| p * (y - mean) * (y - mean))
        .sum();
    let mut t = (2.0 * psi / var0).sqrt();
    let (mut lo, mut hi) = (0.0, f64::INFINITY);
    for _ in 0..400 {
        let (kl, _, var) = tilt(pbar, y, t, p);
        if kl == psi {
            break;
        }
        if kl < psi {
            lo = t;
        } else {
            hi = t;
        }
        let slope = t * var;
        let newton = t - (kl - psi) / slope;
        // Without an upper end yet, a step grows t at most fourfold (flat KL would otherwise
        // throw Newton far out, where bisection back would take a thousand steps).
        let next = if slope > 0.0 && newton > lo && newton < hi.min(4.0 * t) {
            newton
        } else if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            4.0 * t
        };
        // Newton converges from one side, so the bracket alone would not say when to stop.
        let tight = hi.is_finite() && hi - lo <= 4.0 * f64::EPSILON * hi;
        if tight || (next - t).abs() <= 2.0 * f64::EPSILON * t {
            break;
        }
        t = next;
    }
    t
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
        check_weights(w, pbar.len())?;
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

/// Weighted-L1 weights: finite and positive (a zero weight leaves a transition free of the
/// budget, so the budget would no longer bound the set).
pub fn check_weights(w: &[f64], want: usize) -> Result<()> {
    if w.len() != want {
        return Err(Error::invalid(
            "weights",
            format!("expected {want} entries, got {}", w.len()),
        ));
    }
    if let Some(j) = w.iter().position(|x| !x.is_finite()) {
        return Err(Error::invalid(
            "weights",
            format!("entry {j} is not finite"),
        ));
    }
    if let Some(j) = w.iter().position(|&x| x <= 0.0) {
        return Err(Error::invalid(
            "weights",
            format!(
                "entry {j} is {} but weights must be > 0 (a zero weight would leave that transition outside the budget)",
                w[j]
            ),
        ));
    }
    Ok(())
}
