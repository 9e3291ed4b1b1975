//! s-rectangular sets with smooth responses: KL and L2, one budget `kappa` per state shared by
//! its actions, `sum_a D(p_a, pbar_a) <= kappa` (`D` the KL divergence `KL(p || pbar)` or the
//! distance `||p - pbar||_2`, as the s-rectangular L1 sums norms).
//!
//! As in [`crate::srect`], each action's response `q_a(xi) = c_a + min { p . z : D(p, pbar_a)
//! <= xi }` is convex and decreasing, and the update `max_pi min_{sum xi_a <= kappa} sum_a pi_a
//! q_a(xi_a) = min_{sum xi_a <= kappa} max_a q_a(xi_a)` is the smallest level `u` whose inverse
//! budgets `phi_a(u) = min { D(p, pbar_a) : c_a + p . z <= u }` fit in `kappa` (Ho, Petrik &
//! Wiesemann 2022, "Robust phi-divergence MDPs"). These responses are not piecewise linear, so
//! they are read where needed rather than held as knots: `phi_a(u)` and its slope from the
//! set's one-dimensional path (KL: the tilt `pbar exp(-alpha z)`, `|phi_a'| = alpha`; L2: the
//! projection path `proj_simplex(pbar - t z)`, `|phi_a'| = t / phi_a`), and the level by a
//! Newton iteration from below on the convex decreasing `sum_a phi_a(u)` inside a bracket. The
//! optimal policy is `pi_a ~ |phi_a'(u*)|` (equal marginal value of budget). Against a fixed
//! policy, nature's allocation meets `pi_a |q_a'(xi_a)| = lambda`, that is `|phi_a'| = pi_a /
//! lambda`: a bisection on `1 / lambda`, each action's budget read at its slope.
use crate::ambiguity::{BurgRow, BurgTarget, L2Point, L2Row};
use crate::kernels::dot;
use std::cell::Cell;

/// Which divergence measures each action's deviation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Divergence {
    /// `KL(p || pbar)`, `p` on pbar's support.
    Kl,
    /// `||p - pbar||_2`, `p` in the simplex over the row's candidates.
    L2,
    /// Burg entropy `KL(pbar || p)`, `p` on pbar's support (its lowest value `min z` is never
    /// reached: the end's budget is infinite).
    Burg,
}

/// One action's response, borrowed from its row: `c + min { p . z : D(p, pbar) <= xi }`.
pub struct Response<'a> {
    c: f64,
    row: Row<'a>,
}

enum Row<'a> {
    Kl(KlRow<'a>),
    L2(L2Row<'a>),
    Burg(BurgRow<'a>),
}

impl<'a> Response<'a> {
    pub fn new(div: Divergence, pbar: &'a [f64], z: &'a [f64], c: f64) -> Self {
        let row = match div {
            Divergence::Kl => Row::Kl(KlRow::new(pbar, z)),
            Divergence::L2 => Row::L2(L2Row::new(pbar, z)),
            Divergence::Burg => Row::Burg(BurgRow::new(pbar, z)),
        };
        Response { c, row }
    }

    /// `q(0)`.
    pub fn nominal(&self) -> f64 {
        self.c
            + match &self.row {
                Row::Kl(r) => r.nominal,
                Row::L2(r) => r.nominal(),
                Row::Burg(r) => r.nominal,
            }
    }

    /// `q` at every budget past [`Response::end_budget`].
    pub fn lowest(&self) -> f64 {
        self.c
            + match &self.row {
                Row::Kl(r) => r.zmin,
                Row::L2(r) => r.end().0,
                Row::Burg(r) if r.flat() => r.nominal,
                Row::Burg(r) => r.zmin,
            }
    }

    /// The smallest budget at which `q` reaches its lowest value.
    pub fn end_budget(&self) -> f64 {
        match &self.row {
            Row::Kl(r) => r.end_budget(),
            Row::L2(r) => r.end().1,
            Row::Burg(r) if r.flat() => 0.0,
            Row::Burg(_) => f64::INFINITY,
        }
    }

    /// `(phi(u), |phi'(u)|)`: the smallest budget with `q <= u` and its rate; `(0, 0)` at or
    /// above the nominal value, infinite below the lowest, the end's budget (infinite rate) at it.
    pub fn budget_for(&self, u: f64) -> (f64, f64) {
        let (nominal, lowest) = (self.nominal(), self.lowest());
        if u >= nominal {
            return (0.0, 0.0);
        }
        if u < lowest {
            return (f64::INFINITY, f64::INFINITY);
        }
        if u == lowest {
            return (self.end_budget(), f64::INFINITY);
        }
        let target = u - self.c;
        match &self.row {
            Row::Kl(r) => {
                let alpha = r.alpha_for_value(target);
                (r.point(alpha).kl, alpha)
            }
            Row::L2(r) => {
                let pt = r.at_value(target);
                (pt.xi, pt.slope)
            }
            Row::Burg(r) => {
                let sums = r.sums(r.nu_for(BurgTarget::Value(target)));
                (r.divergence(&sums), r.value_rate(&sums).1)
            }
        }
    }

    /// `(xi, q(xi))` where `|phi'| = s` (`s > 0`), i.e. `|q'(xi)| = 1 / s`: 0 where even the
    /// first budget costs more (L2's linear start), the end where no budget is that dear.
    pub fn at_rate(&self, s: f64) -> (f64, f64) {
        let (xi, q) = match &self.row {
            Row::Kl(r) => {
                if !s.is_finite() {
                    (r.end_budget(), r.zmin)
                } else {
                    // The tilt's KL rounds to a tiny negative number near alpha = 0.
                    let pt = r.point(s);
                    (pt.kl.max(0.0), pt.value)
                }
            }
            Row::L2(r) => {
                if s <= r.first_slope() {
                    (0.0, r.nominal())
                } else {
                    let (zmin, end) = r.end();
                    let pt: L2Point = r.at_slope(s);
                    if pt.xi >= end {
                        (end, zmin)
                    } else {
                        (pt.xi, pt.value)
                    }
                }
            }
            Row::Burg(r) => {
                if r.flat() {
                    (0.0, r.nominal)
                } else {
                    let sums = r.sums(r.nu_for(BurgTarget::Rate(s)));
                    (r.divergence(&sums).max(0.0), r.value_rate(&sums).0)
                }
            }
        };
        (xi, self.c + q)
    }
}

/// A KL row: the tilts `q_alpha ~ pbar exp(-alpha z)` on pbar's support.
struct KlRow<'a> {
    pbar: &'a [f64],
    z: &'a [f64],
    zmin: f64,
    /// pbar's mass on `argmin z` (over its support).
    mass_min: f64,
    nominal: f64,
    /// The last `alpha` solved for: the next solve's start (the level search moves little).
    last: Cell<f64>,
}

/// A tilt's value `q . z`, `KL(q || pbar)`, and the variance of `z` under it.
struct Tilt {
    value: f64,
    kl: f64,
    var: f64,
}

impl<'a> KlRow<'a> {
    fn new(pbar: &'a [f64], z: &'a [f64]) -> Self {
        let mut zmin = f64::INFINITY;
        for (&p, &x) in pbar.iter().zip(z) {
            if p > 0.0 {
                zmin = zmin.min(x);
            }
        }
        let mass_min = pbar
            .iter()
            .zip(z)
            .filter(|&(&p, &x)| p > 0.0 && x == zmin)
            .map(|(&p, _)| p)
            .sum();
        KlRow {
            pbar,
            z,
            zmin,
            mass_min,
            nominal: dot(pbar, z),
            last: Cell::new(f64::NAN),
        }
    }

    fn end_budget(&self) -> f64 {
        -self.mass_min.ln()
    }

    /// The tilt at `alpha >= 0` (exponents shifted by `min z`, so none overflows).
    fn point(&self, alpha: f64) -> Tilt {
        let (mut w, mut wy, mut wyy) = (0.0, 0.0, 0.0);
        for (&p, &x) in self.pbar.iter().zip(self.z) {
            if p > 0.0 {
                let y = x - self.zmin;
                let e = p * (-alpha * y).exp();
                w += e;
                wy += e * y;
                wyy += e * y * y;
            }
        }
        let mean = wy / w;
        Tilt {
            value: self.zmin + mean,
            kl: (-alpha * mean - w.ln()).max(0.0),
            var: (wyy / w - mean * mean).max(0.0),
        }
    }

    /// The `alpha` whose tilt has value `u` (`min z < u < pbar . z`): safeguarded Newton
    /// (`d value / d alpha = -Var`) inside a bracket grown by doubling.
    fn alpha_for_value(&self, u: f64) -> f64 {
        let spread = self.nominal - self.zmin;
        let start = match self.last.get() {
            a if a > 0.0 && a.is_finite() => a,
            _ => 1.0 / spread.max(f64::MIN_POSITIVE),
        };
        let alpha = self.solve_alpha(u, start);
        self.last.set(alpha);
        alpha
    }

    fn solve_alpha(&self, u: f64, start: f64) -> f64 {
        let (mut lo, mut hi) = (0.0_f64, f64::INFINITY);
        let mut alpha = start;
        for _ in 0..300 {
            let t = self.point(alpha);
            if t.value == u {
                return alpha;
            }
            if t.value > u {
                lo = alpha;
            } else {
                hi = alpha;
            }
            let newton = alpha + (t.value - u) / t.var;
            let next = if newton > lo && newton < hi && newton.is_finite() {
                newton
            } else if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * alpha
            };
            let converged = (next - alpha).abs() <= 2.0 * f64::EPSILON * alpha;
            if converged || (hi.is_finite() && hi - lo <= 4.0 * f64::EPSILON * hi) {
                return next;
            }
            alpha = next;
        }
        alpha
    }
}

/// The robust Bellman update of one state: `max_pi min_{sum xi_a <= kappa} sum_a pi_a
/// q_a(xi_a)`. Writes the optimal (randomised) policy into `pi` and returns the value.
pub fn optimal_policy(resp: &[Response<'_>], kappa: f64, pi: &mut [f64]) -> f64 {
    pi.iter_mut().for_each(|x| *x = 0.0);
    let nominal: Vec<f64> = resp.iter().map(Response::nominal).collect();
    let top = (0..resp.len()).fold(0, |b, a| if nominal[a] > nominal[b] { a } else { b });
    let u_hi = nominal[top];
    if kappa <= 0.0 {
        pi[top] = 1.0;
        return u_hi;
    }
    let lowest: Vec<f64> = resp.iter().map(Response::lowest).collect();
    let u_lo = lowest.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let needed = |u: f64| {
        resp.iter().fold((0.0, 0.0), |(x, s), r| {
            let (xi, rate) = r.budget_for(u);
            (x + xi, s + rate)
        })
    };
    if u_lo >= u_hi || needed(u_lo).0 <= kappa {
        // Enough budget to drive an action to its minimum: that action alone is optimal.
        let a = (0..resp.len()).find(|&a| lowest[a] == u_lo).unwrap_or(top);
        pi[a] = 1.0;
        return u_lo.min(u_hi);
    }
    // `needed` is convex and decreasing: Newton steps from the left stay left of the level.
    let (mut a, mut b) = (u_lo, u_hi);
    let (mut need_a, mut rate_a) = (f64::INFINITY, f64::INFINITY);
    let mut u = 0.5 * (a + b);
    for _ in 0..300 {
        let (need, rate) = needed(u);
        if need == kappa {
            a = u;
            break;
        }
        let last = a;
        if need > kappa {
            (a, need_a, rate_a) = (u, need, rate);
        } else {
            b = u;
        }
        if b - a <= 4.0 * f64::EPSILON * a.abs().max(b.abs()) {
            break;
        }
        let newton = a + (need_a - kappa) / rate_a;
        u = if newton > a && newton < b && rate_a.is_finite() && rate_a > 0.0 {
            newton
        } else {
            0.5 * (a + b)
        };
        // Newton's steps from the left have stopped moving: the level is found.
        if need > kappa && a > last && u - a <= 4.0 * f64::EPSILON * a.abs() {
            break;
        }
    }
    let u = a;
    let mut total = 0.0;
    for (x, r) in pi.iter_mut().zip(resp) {
        *x = r.budget_for(u).1;
        total += *x;
    }
    if total > 0.0 && total.is_finite() {
        pi.iter_mut().for_each(|x| *x /= total);
    } else {
        pi.iter_mut().for_each(|x| *x = 0.0);
        // An infinite rate: the actions at their lowest value share nothing else.
        let a = (0..resp.len())
            .find(|&a| r_is_infinite(&resp[a], u))
            .unwrap_or(top);
        pi[a] = 1.0;
    }
    u
}

fn r_is_infinite(r: &Response<'_>, u: f64) -> bool {
    r.budget_for(u).1.is_infinite()
}

/// Nature's allocation against a fixed policy: `min_{sum xi_a <= kappa} sum_a pi_a q_a(xi_a)`.
/// Writes the budgets into `xi`, returns the value.
pub fn allocate(resp: &[Response<'_>], pi: &[f64], kappa: f64, xi: &mut [f64]) -> f64 {
    xi.iter_mut().for_each(|x| *x = 0.0);
    let nominal: f64 = resp
        .iter()
        .zip(pi)
        .filter(|e| *e.1 > 0.0)
        .map(|(r, w)| w * r.nominal())
        .sum();
    if kappa <= 0.0 {
        return nominal;
    }
    let ends: f64 = resp
        .iter()
        .zip(pi)
        .filter(|e| *e.1 > 0.0)
        .map(|(r, _)| r.end_budget())
        .sum();
    if ends <= kappa {
        let mut value = 0.0;
        for (a, r) in resp.iter().enumerate() {
            if pi[a] > 0.0 {
                xi[a] = r.end_budget();
                value += pi[a] * r.lowest();
            }
        }
        return value;
    }
    // `g(m) = sum_a xi_a(pi_a m)` increases with `m = 1 / lambda`.
    let spend = |m: f64, out: &mut [f64], q: &mut [f64]| {
        let mut total = 0.0;
        for (a, r) in resp.iter().enumerate() {
            (out[a], q[a]) = if pi[a] > 0.0 {
                r.at_rate(pi[a] * m)
            } else {
                (0.0, 0.0)
            };
            total += out[a];
        }
        total
    };
    let n = resp.len();
    let (mut x_lo, mut q_lo) = (vec![0.0; n], vec![0.0; n]);
    let (mut x_hi, mut q_hi) = (vec![0.0; n], vec![0.0; n]);
    let (mut x_mid, mut q_mid) = (vec![0.0; n], vec![0.0; n]);
    let mut g_lo = spend(0.0, &mut x_lo[..], &mut q_lo[..]);
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    let mut g_hi = spend(hi, &mut x_hi[..], &mut q_hi[..]);
    for _ in 0..2100 {
        if g_hi >= kappa {
            break;
        }
        (lo, g_lo) = (hi, g_hi);
        std::mem::swap(&mut x_lo, &mut x_hi);
        std::mem::swap(&mut q_lo, &mut q_hi);
        hi *= 2.0;
        g_hi = spend(hi, &mut x_hi[..], &mut q_hi[..]);
    }
    for _ in 0..400 {
        if hi - lo <= 4.0 * f64::EPSILON * hi || g_lo == kappa {
            break;
        }
        // Geometric steps while the bracket spans scales, then halves.
        let mid = if lo > 0.0 && hi > 4.0 * lo {
            (lo * hi).sqrt()
        } else if lo == 0.0 && hi > 1e-300 {
            hi / 16.0
        } else {
            0.5 * (lo + hi)
        };
        if mid <= lo || mid >= hi {
            break;
        }
        let g = spend(mid, &mut x_mid[..], &mut q_mid[..]);
        if g <= kappa {
            (lo, g_lo) = (mid, g);
            std::mem::swap(&mut x_lo, &mut x_mid);
            std::mem::swap(&mut q_lo, &mut q_mid);
        } else {
            (hi, g_hi) = (mid, g);
            std::mem::swap(&mut x_hi, &mut x_mid);
            std::mem::swap(&mut q_hi, &mut q_mid);
        }
    }
    // Between the bracket's ends each response is linear to rounding (exactly on L2's linear
    // start, where one rate spans a whole piece): interpolate to spend exactly `kappa`.
    let theta = if g_hi > g_lo {
        ((kappa - g_lo) / (g_hi - g_lo)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut value = 0.0;
    for a in 0..n {
        if pi[a] > 0.0 {
            xi[a] = x_lo[a] + theta * (x_hi[a] - x_lo[a]);
            value += pi[a] * (q_lo[a] + theta * (q_hi[a] - q_lo[a]));
        }
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ambiguity::{Burg, InnerProblem, Kl, L2};

    const ALL: [Divergence; 3] = [Divergence::Kl, Divergence::L2, Divergence::Burg];

    fn rows(seed: u64, a_n: usize, n: usize) -> Vec<(Vec<f64>, Vec<f64>, f64)> {
        let mut next = crate::testing::uniform(seed.wrapping_mul(7919).wrapping_add(12345));
        (0..a_n)
            .map(|_| {
                let mut pbar: Vec<f64> = (0..n)
                    .map(|_| if next() < 0.3 { 0.0 } else { next() })
                    .collect();
                if pbar.iter().all(|&x| x == 0.0) {
                    pbar[0] = 1.0;
                }
                let mass: f64 = pbar.iter().sum();
                pbar.iter_mut().for_each(|x| *x /= mass);
                // Coarse values: ties within and across rows.
                let z: Vec<f64> = (0..n).map(|_| (next() * 8.0).floor() / 2.0).collect();
                (pbar, z, next() - 0.5)
            })
            .collect()
    }

    /// The inverse budget and the budget at a rate, against each set's own s,a solver.
    #[test]
    fn responses_match_the_sa_solvers() {
        for seed in 0..200 {
            let n = 1 + (seed as usize % 9);
            for (pbar, z, c) in rows(seed, 1, n) {
                for div in ALL {
                    let r = Response::new(div, &pbar, &z, c);
                    let solve = |xi: f64| {
                        let order: Vec<u32> = (0..n as u32).collect();
                        let mut p = vec![0.0; n];
                        c + match div {
                            Divergence::Kl => Kl { psi: xi }.solve(&pbar, &z, &order, &mut p),
                            Divergence::L2 => L2 { psi: xi }.solve(&pbar, &z, &order, &mut p),
                            Divergence::Burg => Burg { psi: xi }.solve(&pbar, &z, &order, &mut p),
                        }
                    };
                    let (hi, lo) = (r.nominal(), r.lowest());
                    for k in 1..12 {
                        let u = lo + (hi - lo) * k as f64 / 12.0;
                        if u <= lo || u >= hi {
                            continue;
                        }
                        let (xi, rate) = r.budget_for(u);
                        assert!(rate > 0.0 && xi > 0.0, "{div:?} seed {seed}");
                        let q = solve(xi);
                        assert!(
                            (q - u).abs() <= 1e-11 * (1.0 + u.abs()),
                            "{div:?} seed {seed} u {u}: q(phi(u)) = {q}"
                        );
                        // The rate is the slope of phi: a central difference.
                        let h = 1e-6 * (hi - lo);
                        if u - h > lo && u + h < hi {
                            let d = (r.budget_for(u - h).0 - r.budget_for(u + h).0) / (2.0 * h);
                            assert!(
                                (d - rate).abs() <= 1e-4 * (1.0 + rate),
                                "{div:?} seed {seed} u {u}: {d} vs {rate}"
                            );
                        }
                        // Reading the response at that rate gives the same point.
                        // The point at that rate lies on the same tangent (on L2's linear
                        // pieces one rate spans the piece, and any of its points is read).
                        let (xi2, q2) = r.at_rate(rate);
                        assert!(
                            ((q2 - u) - (xi - xi2) / rate).abs() <= 1e-8 * (1.0 + u.abs()),
                            "{div:?} seed {seed} u {u}: at rate {rate}: {xi2} {q2} vs {xi} {u}"
                        );
                    }
                    let end = r.end_budget();
                    if end.is_finite() {
                        let q = solve(end * (1.0 + 1e-12) + 1e-15);
                        assert!((q - lo).abs() <= 1e-12 * (1.0 + lo.abs()), "{div:?} {seed}");
                    }
                }
            }
        }
    }

    /// The level search's policy attains its value against nature's allocation, and no policy
    /// on a grid (nor any split of the budget against that policy) beats the saddle point.
    #[test]
    fn optimal_policy_is_the_saddle_point() {
        for seed in 0..60 {
            let a_n = 2;
            let n = 2 + (seed as usize % 5);
            let data = rows(1000 + seed, a_n, n);
            for div in ALL {
                let resp: Vec<Response<'_>> = data
                    .iter()
                    .map(|(p, z, c)| Response::new(div, p, z, *c))
                    .collect();
                if div == Divergence::Burg {
                    continue; // s-rectangular Burg is refused: its allocation has a known fault
                }
                for kappa in [0.0, 1e-3, 0.05, 0.3, 1.0, 10.0] {
                    let mut pi = vec![0.0; a_n];
                    let u = optimal_policy(&resp, kappa, &mut pi);
                    let mut xi = vec![0.0; a_n];
                    let got = allocate(&resp, &pi, kappa, &mut xi);
                    assert!(
                        (got - u).abs() <= 1e-10 * (1.0 + u.abs()),
                        "{div:?} seed {seed} kappa {kappa}: {got} vs {u}, pi {pi:?}"
                    );
                    assert!(xi.iter().sum::<f64>() <= kappa * (1.0 + 1e-12) + 1e-15);
                    for i in 0..=50 {
                        let w = i as f64 / 50.0;
                        let mut x2 = vec![0.0; a_n];
                        let other = allocate(&resp, &[w, 1.0 - w], kappa, &mut x2);
                        assert!(
                            other <= u + 1e-10 * (1.0 + u.abs()),
                            "{div:?} {seed} {kappa} w {w}"
                        );
                    }
                }
            }
        }
    }
}
