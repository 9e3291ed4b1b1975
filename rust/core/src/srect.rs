//! s-rectangular sets: one budget `kappa` per state, shared by its actions,
//!
//! `{ (p_a)_a : p_a in the simplex (or the support), sum_a ||p_a - pbar_a|| <= kappa }`,
//!
//! for the L1, weighted-L1 and L-infinity norms (Ho, Petrik & Wiesemann 2021, "Partial policy
//! iteration for L1-robust Markov decision processes").
//!
//! Each action's *response* `q_a(xi) = c_a + min { p . z : ||p - pbar_a|| <= xi }` is convex,
//! decreasing and piecewise linear in its own budget `xi` (an LP's value as a function of its
//! right-hand side), so it is held exactly as its knots ([`Knots`]). The robust Bellman update
//!
//! `max_pi min_{sum_a xi_a <= kappa} sum_a pi_a q_a(xi_a) = min_{sum xi_a <= kappa} max_a q_a(xi_a)`
//!
//! (a saddle point: convex in `xi`, linear in `pi`) is the smallest level `u` whose inverse
//! budgets `xi_a(u) = min { xi : q_a(xi) <= u }` fit in `kappa`. `sum_a xi_a(u)` is piecewise
//! linear in `u` with breaks only at knot values, so a binary search over the sorted knot
//! values finds the segment and one interpolation the exact level ([`optimal_policy`]). The
//! optimal policy is randomised: on that segment `pi_a` is proportional to `1 / |q_a'|`, which
//! equalises every active action's marginal value of budget (the KKT condition of nature's
//! allocation). For a fixed policy nature's allocation is a fractional knapsack over the
//! pieces, taken greedily by weighted slope ([`allocate`]).
use crate::ambiguity::{lower_envelope, WeightedL1};

/// Which norm measures each action's deviation.
#[derive(Clone, Copy, Debug)]
pub enum Norm<'w> {
    L1,
    /// One weight per candidate of the row.
    WeightedL1(&'w [f64]),
    Linf,
}

/// The knots `(xi_k, q_k)` of one action's response: `xi_0 = 0`, `xi` strictly increasing, `q`
/// strictly decreasing, linear in between. `complete`: the last knot is the minimum over all
/// budgets (the response is flat beyond it); otherwise it lies at or beyond the cap it was
/// built for and nothing is known past it.
#[derive(Clone, Debug, Default)]
pub struct Knots {
    pub xi: Vec<f64>,
    pub q: Vec<f64>,
    pub complete: bool,
    /// The last knot while the response is built, in registers rather than read back from
    /// the vectors (that read was a dependence on the previous push).
    last: (f64, f64),
}

impl Knots {
    fn start(&mut self, q0: f64) {
        self.xi.clear();
        self.q.clear();
        self.xi.push(0.0);
        self.q.push(q0);
        self.complete = false;
        self.last = (0.0, q0);
    }

    /// Appends a knot unless it adds no decrease (an empty piece, or rounding within one;
    /// a flat piece of a convex response only follows its minimum, which the builders detect
    /// from their slopes).
    fn push(&mut self, xi: f64, q: f64) {
        let (last_xi, last_q) = self.last;
        if xi > last_xi && q < last_q {
            self.xi.push(xi);
            self.q.push(q);
            self.last = (xi, q);
        }
    }

    /// The nominal value `q0` alone, nothing known at any budget (not complete).
    pub fn nominal_only(&mut self, q0: f64) {
        self.start(q0);
    }

    /// Adds `c` to every value (the row's own reward).
    pub fn shift(&mut self, c: f64) {
        self.q.iter_mut().for_each(|x| *x += c);
    }

    pub fn nominal(&self) -> f64 {
        self.q[0]
    }

    /// The smallest value the knots reach.
    pub fn lowest(&self) -> f64 {
        self.q[self.q.len() - 1]
    }

    /// `q(x)` for `0 <= x` (flat past the last knot).
    pub fn value_at(&self, x: f64) -> f64 {
        let k = self.xi.partition_point(|&t| t <= x);
        if k >= self.xi.len() {
            return self.lowest();
        }
        let (x0, x1, q0, q1) = (self.xi[k - 1], self.xi[k], self.q[k - 1], self.q[k]);
        q0 + (q1 - q0) * ((x - x0) / (x1 - x0))
    }

    /// `min { xi : q(xi) <= u }`, infinite below the lowest knot.
    pub fn budget_for(&self, u: f64) -> f64 {
        if u >= self.q[0] {
            return 0.0;
        }
        // The first knot at or below u (q decreases).
        let k = self.q.partition_point(|&q| q > u);
        if k >= self.q.len() {
            return f64::INFINITY;
        }
        let (x0, x1, q0, q1) = (self.xi[k - 1], self.xi[k], self.q[k - 1], self.q[k]);
        x0 + (x1 - x0) * ((q0 - u) / (q0 - q1))
    }

    /// `1 / |q'|` on the piece that crosses level `u` (0 when `u` is at or above `q(0)`).
    fn inverse_slope_at(&self, u: f64) -> f64 {
        if u >= self.q[0] {
            return 0.0;
        }
        let k = self.q.partition_point(|&q| q > u).min(self.q.len() - 1);
        if k == 0 {
            // A nominal value alone (nothing known below it): no slope to read.
            return 0.0;
        }
        (self.xi[k] - self.xi[k - 1]) / (self.q[k - 1] - self.q[k])
    }
}

impl Norm<'_> {
    /// The response of one row, `min { p . z : ||p - pbar|| <= xi }`, into `out`, up to at
    /// least `cap`. `order` lists the candidate positions in increasing `(z, position)`.
    pub fn response(&self, pbar: &[f64], z: &[f64], order: &[u32], cap: f64, out: &mut Knots) {
        match *self {
            Norm::L1 => l1_response(pbar, z, order, cap, out),
            Norm::WeightedL1(w) => weighted_response(pbar, z, w, order, cap, out),
            Norm::Linf => linf_response(pbar, z, order, cap, out),
        }
    }
}

fn nominal_value(pbar: &[f64], z: &[f64]) -> f64 {
    crate::kernels::dot(pbar, z)
}

/// L1: budget `xi` moves `xi / 2` to the smallest `z`, taken from the largest `z` down, so
/// each donor with mass is one piece of slope `(z_dest - z_j) / 2`. Donors without mass
/// (zeros of `pbar`) are pieces of length zero and are skipped.
fn l1_response(pbar: &[f64], z: &[f64], order: &[u32], cap: f64, out: &mut Knots) {
    out.start(nominal_value(pbar, z));
    let dest = order[0] as usize;
    let (mut xi, mut q) = (0.0, out.q[0]);
    for &j in order[1..].iter().rev() {
        let j = j as usize;
        if z[j] <= z[dest] {
            break; // the rest cost as much as the destination: the minimum is reached
        }
        if pbar[j] <= 0.0 {
            continue;
        }
        xi += 2.0 * pbar[j];
        q += pbar[j] * (z[dest] - z[j]);
        out.push(xi, q);
        if xi >= cap {
            return;
        }
    }
    out.complete = true;
}

/// Weighted L1: the vertices of the homotopy of [`WeightedL1`] (events in decreasing
/// multiplier; after each group every donor has given all its mass to the current receiver),
/// with the budget each vertex uses. The minimiser between two vertices mixes them, so the
/// response is linear in between.
fn weighted_response(pbar: &[f64], z: &[f64], w: &[f64], order: &[u32], cap: f64, out: &mut Knots) {
    out.start(nominal_value(pbar, z));
    let set = WeightedL1 { psi: 0.0, w };
    // The envelope may stop at a line of the smallest weight among the lines it considers.
    let wmin = order
        .iter()
        .map(|&j| w[j as usize])
        .fold(f64::INFINITY, f64::min);
    let (mut lines, mut starts) = (Vec::new(), Vec::new());
    lower_envelope(z, w, order, wmin, &mut lines, &mut starts);
    // Some(i): donor i joins; None with k: the receiver becomes envelope line k - 1.
    let mut events: Vec<(f64, Option<usize>, usize)> = (0..pbar.len())
        .filter(|&i| pbar[i] > 0.0)
        .map(|i| (set.threshold(z, &lines, &starts, i), Some(i), 0))
        .filter(|e| e.0 > 0.0)
        .collect();
    events.extend((1..lines.len()).map(|k| (starts[k], None, k)));
    events.sort_by(|a, b| b.0.total_cmp(&a.0));
    let base = out.q[0];
    // Donors' mass, weighted mass and value; the receiver (a line index).
    let (mut mass, mut mass_w, mut mass_z) = (0.0, 0.0, 0.0);
    let mut recv = lines.len() - 1;
    let mut k = 0;
    while k < events.len() {
        let lam = events[k].0;
        while k < events.len() && events[k].0 == lam {
            match events[k].1 {
                Some(i) => {
                    mass += pbar[i];
                    mass_w += pbar[i] * w[i];
                    mass_z += pbar[i] * z[i];
                }
                None => recv = recv.min(events[k].2 - 1),
            }
            k += 1;
        }
        let r = lines[recv];
        let budget = mass_w + mass * w[r];
        let value = base - mass_z + mass * z[r];
        out.push(budget, value);
        if budget >= cap {
            return;
        }
    }
    out.complete = true;
}

/// L-infinity (`|p_j - pbar_j| <= xi`, bounds clipped to `[0, 1]`): the greedy solution keeps
/// every candidate below a pivot `k` (in increasing `z`) at its upper bound, every one above at
/// its lower bound, and the pivot in between. Between events everything is linear in `xi`; an
/// event is a bound reaching 0 or 1 (at `xi = pbar_j` or `1 - pbar_j`) or the pivot reaching
/// one of its bounds (the pivot moves by one). A walk over the events, with running counts
/// and sums, builds the response in `O(n log n)`.
fn linf_response(pbar: &[f64], z: &[f64], order: &[u32], cap: f64, out: &mut Knots) {
    out.start(nominal_value(pbar, z));
    let n = order.len();
    let pb = |k: usize| pbar[order[k] as usize];
    let zz = |k: usize| z[order[k] as usize];
    let upper = |k: usize, x: f64| (pb(k) + x).min(1.0);
    let lower = |k: usize, x: f64| (pb(k) - x).max(0.0);
    // Whose bounds still move (cleared by their events, so counts never depend on rounding).
    let mut rises: Vec<bool> = (0..n).map(|k| pb(k) < 1.0).collect();
    let mut falls: Vec<bool> = (0..n).map(|k| pb(k) > 0.0).collect();
    // The pivot at xi = 0+: its balance (falling above minus rising below) fits its bounds.
    let mut n_up = 0usize; // below the pivot, upper bound still rising
    let mut n_dn = falls.iter().filter(|&&f| f).count(); // above it, lower bound still falling
    let mut piv = 0;
    loop {
        n_dn -= usize::from(falls[piv]);
        if piv + 1 == n || n_dn as f64 - n_up as f64 <= f64::from(u8::from(rises[piv])) {
            break;
        }
        n_up += usize::from(rises[piv]);
        piv += 1;
    }
    let mut s_up: f64 = (0..piv).filter(|&k| rises[k]).map(zz).sum();
    let mut s_dn: f64 = (piv + 1..n).filter(|&k| falls[k]).map(zz).sum();
    // Bound events: (budget, candidate rank, true = upper bound reaches 1).
    let mut events: Vec<(f64, usize, bool)> = (0..n)
        .flat_map(|k| [(pb(k), k, false), (1.0 - pb(k), k, true)])
        .filter(|e| e.0 > 0.0)
        .collect();
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut x, mut q, mut p_piv) = (0.0, out.q[0], pb(piv));
    let mut next = 0;
    for _ in 0..4 * n + 8 {
        let dp = n_dn as f64 - n_up as f64;
        let slope = s_up - s_dn + zz(piv) * dp;
        if slope >= 0.0 {
            out.complete = true;
            return;
        }
        let du = f64::from(u8::from(rises[piv]));
        let dl = -f64::from(u8::from(falls[piv]));
        let t_bound = events.get(next).map_or(f64::INFINITY, |e| e.0);
        let t_up = if dp > du {
            x + (upper(piv, x) - p_piv) / (dp - du)
        } else {
            f64::INFINITY
        };
        let t_dn = if dp < dl {
            x + (p_piv - lower(piv, x)) / (dl - dp)
        } else {
            f64::INFINITY
        };
        let t = t_bound.min(t_up).min(t_dn).max(x);
        if !t.is_finite() {
            out.complete = true;
            return;
        }
        q += slope * (t - x);
        p_piv += dp * (t - x);
        x = t;
        out.push(x, q);
        if x >= cap {
            return;
        }
        if t_up <= t_bound.min(t_dn) {
            // The pivot is full: it joins those at their upper bound, the next one pivots.
            if rises[piv] {
                n_up += 1;
                s_up += zz(piv);
            }
            piv += 1;
            if piv == n {
                out.complete = true;
                return;
            }
            if falls[piv] {
                n_dn -= 1;
                s_dn -= zz(piv);
            }
            p_piv = lower(piv, x);
        } else if t_dn <= t_bound {
            // The pivot is empty: it joins those at their lower bound, the previous one pivots.
            if falls[piv] {
                n_dn += 1;
                s_dn += zz(piv);
            }
            piv -= 1;
            if rises[piv] {
                n_up -= 1;
                s_up -= zz(piv);
            }
            p_piv = upper(piv, x);
        } else {
            // A bound stops moving (the pivot's own flags are read afresh each step).
            let (_, k, is_upper) = events[next];
            next += 1;
            if is_upper {
                rises[k] = false;
                if k < piv {
                    n_up -= 1;
                    s_up -= zz(k);
                }
            } else {
                falls[k] = false;
                if k > piv {
                    n_dn -= 1;
                    s_dn -= zz(k);
                }
            }
        }
    }
    // Unreachable for a valid row (each event happens once, the pivot never cycles): the
    // knots so far are exact, so stop there.
}

/// The robust Bellman update of one state: `max_pi min_{sum xi_a <= kappa} sum_a pi_a
/// q_a(xi_a)`. Writes the optimal (randomised) policy into `pi` and returns the value.
pub fn optimal_policy(resp: &[Knots], kappa: f64, pi: &mut [f64]) -> f64 {
    pi.iter_mut().for_each(|x| *x = 0.0);
    let top = (0..resp.len()).fold(0, |b, a| {
        if resp[a].nominal() > resp[b].nominal() {
            a
        } else {
            b
        }
    });
    let u_hi = resp[top].nominal();
    if kappa <= 0.0 {
        pi[top] = 1.0;
        return u_hi;
    }
    let u_lo = resp
        .iter()
        .map(Knots::lowest)
        .fold(f64::NEG_INFINITY, f64::max);
    let needed = |u: f64| resp.iter().map(|k| k.budget_for(u)).sum::<f64>();
    if needed(u_lo) <= kappa {
        // Enough budget to drive an action to its minimum: that action alone is optimal.
        if let Some(a) = (0..resp.len()).find(|&a| resp[a].complete && resp[a].lowest() == u_lo) {
            pi[a] = 1.0;
            return u_lo;
        }
    }
    let (ul, ur) = level_segment(resp, kappa, u_lo, u_hi, needed);
    let (gl, gr) = (needed(ul), needed(ur));
    let u = if gl <= kappa {
        ul
    } else {
        ul + (ur - ul) * ((gl - kappa) / (gl - gr))
    };
    let mid = 0.5 * (ul + ur);
    let mut total = 0.0;
    for (a, k) in resp.iter().enumerate() {
        pi[a] = k.inverse_slope_at(mid);
        total += pi[a];
    }
    if total > 0.0 && total.is_finite() {
        pi.iter_mut().for_each(|x| *x /= total);
    } else {
        pi.iter_mut().for_each(|x| *x = 0.0);
        pi[top] = 1.0;
    }
    u
}

/// The segment `[ul, ur]` of consecutive knot values (over all actions) on which the budget
/// `needed(u)` falls through `kappa`: bisection over the knots, each step halving the knots
/// of the action with the most of them strictly inside the bracket (`needed` is linear
/// between consecutive knot values). `O(A^2 log^2 K)` per state, with no sort of the knots.
fn level_segment(
    resp: &[Knots],
    kappa: f64,
    mut lo: f64,
    mut hi: f64,
    needed: impl Fn(f64) -> f64,
) -> (f64, f64) {
    loop {
        let mut widest: Option<(usize, usize, usize)> = None;
        for (a, k) in resp.iter().enumerate() {
            // q decreases: the knots strictly inside (lo, hi) are q[first..end].
            let first = k.q.partition_point(|&x| x >= hi);
            let end = k.q.partition_point(|&x| x > lo);
            if end > first && widest.is_none_or(|(_, f, e)| end - first > e - f) {
                widest = Some((a, first, end));
            }
        }
        let Some((a, first, end)) = widest else {
            return (lo, hi);
        };
        let mid = resp[a].q[first + (end - first) / 2];
        if needed(mid) >= kappa {
            lo = mid;
        } else {
            hi = mid;
        }
    }
}

/// Nature's allocation against a fixed policy: `min_{sum xi_a <= kappa} sum_a pi_a q_a(xi_a)`,
/// greedily by the steepest weighted piece of each action's lower convex hull (each action's
/// pieces in order; convexity makes that the global order). The exact responses are convex,
/// but rounding can leave a computed knot above the chord of its neighbours (two events a few
/// ulps apart give a piece of length ~1e-17 whose slope is noise): read in order, such a
/// shallow piece would hide the steeper ones after it from the greedy, which then stops
/// short of nature's optimum. The hull drops exactly those knots, so a response whose
/// computed slopes already increase is read as before. `hull: false` reads every knot
/// (the L1 responses, whose pieces have lengths `2 pbar_j` and no such twins: their
/// allocations stay as they were, bit for bit). Writes the budgets into `xi`, returns the
/// value.
pub fn allocate(resp: &[Knots], pi: &[f64], kappa: f64, hull: bool, xi: &mut [f64]) -> f64 {
    xi.iter_mut().for_each(|x| *x = 0.0);
    let mut value: f64 = resp.iter().zip(pi).map(|(k, w)| w * k.nominal()).sum();
    let hulls: Vec<Vec<usize>> = resp
        .iter()
        .map(|k| {
            if hull {
                lower_hull(k)
            } else {
                (0..k.xi.len()).collect()
            }
        })
        .collect();
    let mut left = kappa;
    // The position in each action's hull of the knot its budget has reached.
    let mut next = vec![0usize; resp.len()];
    while left > 0.0 {
        let mut best: Option<(usize, f64)> = None;
        for (a, k) in resp.iter().enumerate() {
            if pi[a] <= 0.0 || next[a] + 1 >= hulls[a].len() {
                continue;
            }
            let (i, j) = (hulls[a][next[a]], hulls[a][next[a] + 1]);
            let slope = pi[a] * (k.q[j] - k.q[i]) / (k.xi[j] - k.xi[i]);
            if best.is_none_or(|(_, s)| slope < s) {
                best = Some((a, slope));
            }
        }
        let Some((a, slope)) = best else { break };
        let (i, j) = (hulls[a][next[a]], hulls[a][next[a] + 1]);
        let length = resp[a].xi[j] - resp[a].xi[i];
        let take = length.min(left);
        value += slope * take;
        xi[a] = if take < length {
            resp[a].xi[i] + take
        } else {
            resp[a].xi[j]
        };
        left -= take;
        next[a] += 1;
    }
    value
}

/// The knots of the lower convex hull of a response, by index (the first and last always
/// among them): a knot goes when the piece into it is shallower than the piece out of it.
fn lower_hull(k: &Knots) -> Vec<usize> {
    let slope = |i: usize, j: usize| (k.q[j] - k.q[i]) / (k.xi[j] - k.xi[i]);
    let mut hull: Vec<usize> = Vec::with_capacity(k.xi.len());
    for j in 0..k.xi.len() {
        while hull.len() >= 2 {
            let (h0, h1) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            if slope(h0, h1) > slope(h1, j) {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(j);
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ambiguity::{InnerProblem, Interval, L1};

    fn sorted(z: &[f64]) -> Vec<u32> {
        let mut o: Vec<u32> = (0..z.len() as u32).collect();
        o.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
        o
    }

    /// The response's knots against the set's own solver on a fine grid of budgets.
    fn check_response(norm: Norm<'_>, pbar: &[f64], z: &[f64]) {
        let order = sorted(z);
        let mut k = Knots::default();
        norm.response(pbar, z, &order, f64::INFINITY, &mut k);
        assert!(k.complete);
        let mut p = vec![0.0; pbar.len()];
        for step in 0..=400 {
            let psi = 2.5 * step as f64 / 400.0;
            let direct = match norm {
                Norm::L1 => L1 { psi }.solve(pbar, z, &order, &mut p),
                Norm::WeightedL1(w) => WeightedL1 { psi, w }.solve(pbar, z, &order, &mut p),
                Norm::Linf => Interval::Ball { psi }.solve(pbar, z, &order, &mut p),
            };
            let got = k.value_at(psi);
            assert!(
                (got - direct).abs() < 1e-12,
                "{norm:?} psi {psi}: {got} vs {direct}, pbar {pbar:?} z {z:?} knots {k:?}"
            );
        }
        for w in k.q.windows(2) {
            assert!(w[1] < w[0]);
        }
    }

    fn rows() -> Vec<(Vec<f64>, Vec<f64>)> {
        vec![
            (vec![0.2, 0.3, 0.5], vec![1.0, 3.0, 2.0]),
            // Zeros of pbar above the minimum of z (pieces of length zero).
            (vec![0.0, 0.6, 0.0, 0.4, 0.0], vec![2.0, 0.5, 5.0, 1.0, 0.1]),
            (vec![0.5, 0.0, 0.5, 0.0], vec![-1.0, 4.0, 3.0, 4.0]),
            // Ties in z and a deterministic row.
            (vec![0.25, 0.25, 0.25, 0.25], vec![1.0, 1.0, 2.0, 2.0]),
            (vec![0.0, 1.0, 0.0], vec![0.0, 1.0, 2.0]),
            (
                vec![0.1, 0.05, 0.3, 0.15, 0.4],
                vec![0.3, -0.2, 0.9, 0.0, 0.1],
            ),
        ]
    }

    #[test]
    fn responses_match_the_sets_solvers() {
        for (pbar, z) in rows() {
            check_response(Norm::L1, &pbar, &z);
            check_response(Norm::Linf, &pbar, &z);
            let w: Vec<f64> = (0..pbar.len()).map(|j| 0.5 + 0.37 * j as f64).collect();
            check_response(Norm::WeightedL1(&w), &pbar, &z);
        }
    }

    /// Random rows with many zeros of pbar and ties in z (a small LCG: no test dependency).
    #[test]
    fn random_responses_match_the_sets_solvers() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..300 {
            let n = 1 + (next() * 9.0) as usize;
            let mut pbar: Vec<f64> = (0..n)
                .map(|_| if next() < 0.4 { 0.0 } else { next() })
                .collect();
            if pbar.iter().all(|&x| x == 0.0) {
                pbar[0] = 1.0;
            }
            let total: f64 = pbar.iter().sum();
            pbar.iter_mut().for_each(|x| *x /= total);
            let z: Vec<f64> = (0..n).map(|_| (next() * 6.0).floor() - 2.0).collect();
            let w: Vec<f64> = (0..n).map(|_| 0.2 + 2.0 * next()).collect();
            check_response(Norm::L1, &pbar, &z);
            check_response(Norm::Linf, &pbar, &z);
            check_response(Norm::WeightedL1(&w), &pbar, &z);
        }
    }

    /// Long rows of small integer weights (many ties in pbar and z, zeros), as dense kernels
    /// of tens of states give them.
    #[test]
    fn long_linf_responses_match_the_sets_solver() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..300 {
            let n = 10 + (next() * 40.0) as usize;
            let mut pbar: Vec<f64> = (0..n).map(|_| (next() * 4.0).floor()).collect();
            pbar[(next() * n as f64) as usize] += 1.0;
            let total: f64 = pbar.iter().sum();
            pbar.iter_mut().for_each(|x| *x /= total);
            let z: Vec<f64> = (0..n)
                .map(|_| ((next() * 60.0).floor() - 30.0) / 20.0)
                .collect();
            check_response(Norm::Linf, &pbar, &z);
        }
    }

    #[test]
    fn capped_responses_are_exact_up_to_the_cap() {
        let (pbar, z) = (
            vec![0.1, 0.05, 0.3, 0.15, 0.4],
            vec![0.3, -0.2, 0.9, 0.0, 0.1],
        );
        let order = sorted(&z);
        let (mut full, mut capped) = (Knots::default(), Knots::default());
        for norm in [Norm::L1, Norm::Linf] {
            norm.response(&pbar, &z, &order, f64::INFINITY, &mut full);
            norm.response(&pbar, &z, &order, 0.15, &mut capped);
            assert!(*capped.xi.last().unwrap() >= 0.15);
            for step in 0..=30 {
                let x = 0.15 * step as f64 / 30.0;
                assert!((full.value_at(x) - capped.value_at(x)).abs() < 1e-14);
            }
        }
    }

    fn line(points: &[(f64, f64)]) -> Knots {
        Knots {
            xi: points.iter().map(|p| p.0).collect(),
            q: points.iter().map(|p| p.1).collect(),
            complete: true,
            last: *points.last().unwrap(),
        }
    }

    /// The segment by its definition, over every knot value sorted: the largest with
    /// `needed >= kappa` strictly inside `(lo, hi)` (else `lo`) and the next one above it.
    fn segment_by_sorting(resp: &[Knots], kappa: f64, lo: f64, hi: f64) -> (f64, f64) {
        let needed = |u: f64| resp.iter().map(|k| k.budget_for(u)).sum::<f64>();
        let mut values: Vec<f64> = resp.iter().flat_map(|k| k.q.iter().copied()).collect();
        values.retain(|&x| x > lo && x < hi);
        values.sort_by(f64::total_cmp);
        values.dedup();
        let ul = values
            .iter()
            .copied()
            .filter(|&x| needed(x) >= kappa)
            .fold(lo, f64::max);
        let ur = values.iter().copied().find(|&x| x > ul).unwrap_or(hi);
        (ul, ur)
    }

    /// Random convex responses (some sharing knot values across actions, some flat past a
    /// few pieces), budgets from tiny to past every minimum: the bisection's segment is the
    /// one the definition gives, bit for bit.
    #[test]
    fn level_segment_is_the_sorted_definition() {
        let mut next = crate::testing::uniform(0x9e37_79b9_7f4a_7c15u64);
        let mut moved = 0;
        for case in 0..3000 {
            let actions = 1 + case % 5;
            let resp: Vec<Knots> = (0..actions)
                .map(|_| {
                    let pieces = 1 + (next() * 12.0) as usize;
                    let (mut xi, mut q, mut slope) = (0.0, 1.0 + next(), -(0.5 + 4.0 * next()));
                    let mut points = vec![(xi, q)];
                    for _ in 0..pieces {
                        let dx = if case % 3 == 0 {
                            0.125
                        } else {
                            0.01 + next() * 0.3
                        };
                        xi += dx;
                        q += slope * dx;
                        // Coarse values on some cases, so that actions share knot values.
                        if case % 3 == 0 {
                            q = (q * 64.0).round() / 64.0;
                        }
                        if q < points.last().unwrap().1 {
                            points.push((xi, q));
                        }
                        slope *= 0.3 + 0.6 * next();
                    }
                    line(&points)
                })
                .collect();
            let lo = resp
                .iter()
                .map(Knots::lowest)
                .fold(f64::NEG_INFINITY, f64::max);
            let hi = resp
                .iter()
                .map(Knots::nominal)
                .fold(f64::NEG_INFINITY, f64::max);
            let needed = |u: f64| resp.iter().map(|k| k.budget_for(u)).sum::<f64>();
            let kappa = [1e-4, 0.05, 0.3, 1.0, 5.0][case % 5] * next();
            let got = level_segment(&resp, kappa, lo, hi, needed);
            let want = segment_by_sorting(&resp, kappa, lo, hi);
            assert_eq!(got, want, "case {case} kappa {kappa}");
            moved += usize::from(got.0 > lo);
        }
        assert!(moved > 1000, "{moved} segments above the lowest level");
    }

    /// A response known only at budget 0 (an action the sweep left out) reads no slope, and
    /// needs an infinite budget to go below its nominal value.
    #[test]
    fn a_nominal_value_alone_has_no_slope() {
        let mut k = Knots::default();
        k.nominal_only(1.0);
        assert_eq!(k.inverse_slope_at(0.5), 0.0);
        assert_eq!(k.inverse_slope_at(1.5), 0.0);
        assert_eq!(k.budget_for(0.5), f64::INFINITY);
        assert_eq!(k.budget_for(1.0), 0.0);
        assert!(!k.complete && k.lowest() == 1.0);
    }

    /// Brute force over a grid of policies and allocations of a two-action state.
    #[test]
    fn optimal_policy_is_the_saddle_point() {
        let a = line(&[(0.0, 3.0), (0.4, 2.0), (1.0, 1.5)]);
        let b = line(&[(0.0, 2.8), (0.2, 2.6), (2.0, 2.5)]);
        let resp = [a, b];
        for kappa in [0.0, 0.1, 0.3, 0.5, 0.9, 3.0] {
            let mut pi = [0.0; 2];
            let u = optimal_policy(&resp, kappa, &mut pi);
            // Nature's best allocation against pi gives u ...
            let mut xi = [0.0; 2];
            let got = allocate(&resp, &pi, kappa, false, &mut xi);
            assert!((got - u).abs() < 1e-12, "kappa {kappa}: {got} vs {u}");
            assert!(xi.iter().sum::<f64>() <= kappa + 1e-15);
            // ... and no policy on a grid does better, nor any allocation against pi.
            let n = 2000;
            for i in 0..=n {
                let w = i as f64 / n as f64;
                let mut x2 = [0.0; 2];
                assert!(allocate(&resp, &[w, 1.0 - w], kappa, false, &mut x2) <= u + 1e-12);
                let x0 = kappa * w;
                let direct = pi[0] * resp[0].value_at(x0) + pi[1] * resp[1].value_at(kappa - x0);
                assert!(direct >= u - 1e-12);
            }
        }
    }

    #[test]
    fn allocation_is_the_best_split() {
        let a = line(&[(0.0, 1.0), (0.5, 0.0)]);
        let b = line(&[(0.0, 2.0), (0.1, 1.5), (0.3, 1.4)]);
        let resp = [a, b];
        let pi = [0.3, 0.7];
        let mut xi = [0.0; 2];
        let v = allocate(&resp, &pi, 0.4, false, &mut xi);
        let best = (0..=4000)
            .map(|i| {
                let x = 0.4 * i as f64 / 4000.0;
                pi[0] * resp[0].value_at(x) + pi[1] * resp[1].value_at(0.4 - x)
            })
            .fold(f64::INFINITY, f64::min);
        assert!((v - best).abs() < 1e-12, "{v} vs {best}");
        assert!(
            (pi[0] * resp[0].value_at(xi[0]) + pi[1] * resp[1].value_at(xi[1]) - v).abs() < 1e-12
        );
    }
}
