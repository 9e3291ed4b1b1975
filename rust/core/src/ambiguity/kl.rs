//! The KL ball `KL(p || pbar) <= psi`: the exact one-dimensional dual (Nilim & El Ghaoui
//! 2005) by Halley steps.
use super::kl_lanes::kl_values;
use super::kl_lanes::KL_LANE_ROW;
use super::kl_shared::kl_series_row;
use super::row_passes::moments;
use super::row_passes::normalise_dot;
use super::row_passes::retilt;
use super::row_passes::support_range;
use super::row_passes::tilt;
use super::InnerProblem;
use crate::kernels::dot;
use crate::kernels::DUAL_LANES;
/// `KL(p || pbar) <= psi`. The dual `max_{lam > 0} -lam psi - lam log sum pbar exp(-z / lam)`
/// is solved in the inverse temperature `t = 1 / lam`: the tilted `q_t ~ pbar exp(-t z)` has
/// `KL(q_t || pbar)` increasing in `t` (derivative `t Var_q(z)`), from 0 to `-log M`, `M` the
/// mass of `pbar` on `argmin z`. Safeguarded Halley on `KL(q_t) = psi` inside a bracket; past
/// `-log M` the answer is the vertex `pbar` restricted to `argmin z`. Zeros of `pbar` stay zero.
///
/// Cost: rows of at most [`KL_LANE_ROW`] entries take the Halley solve below in vector lanes
/// ([`kl_values`]; a sweep solves four such rows side by side; its final fifth-order step
/// starts from up to `1e-3` of the scale, with a fifth-order move of the tilt). Rows of 64
/// entries or more first try the series passes of [`SharedKl`] with the row's own scaling
/// (range, sums of powers, then usually one pass of exponentials with its sums; the minimiser,
/// when wanted, one more). The rows between and the rows the series decline (the vertex) take
/// the Halley solve row by row: two passes without exponentials (range and moments of `z` under
/// `pbar`, which give a start from the fourth-order expansion of `KL(q_t)` at `t = 0`), one
/// pass of vectorised exponentials ([`exp_nonpositive`]) per Halley step (its sums give the
/// second derivative too: cubic convergence), and a last pass without exponentials that moves
/// the tilt by a final step below `1e-5` of the scale and normalises it: that step is
/// fifth-order, from the tilt's sums of `y^k`, `k <= 5` ([`quintic_step`]), so that the second
/// pass of exponentials usually ends the solve.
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
    pub(super) fn solve_per_row(&self, pbar: &[f64], z: &[f64], p: &mut [f64]) -> f64 {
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
pub(super) fn series_start(mass: f64, m: &[f64; 5], psi: f64) -> f64 {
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
pub(super) struct KlRoot<'a> {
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
pub(super) fn quintic_step(t: f64, f: f64, mean: f64, raw: [f64; 4], d0: f64) -> f64 {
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
