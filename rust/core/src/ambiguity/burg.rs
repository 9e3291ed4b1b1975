//! The Burg entropy ball `sum_j pbar_j log(pbar_j / p_j) <= psi` (that is `KL(pbar || p)`),
//! `p` on pbar's support: a one-dimensional dual in closed form per point.
use super::InnerProblem;
use crate::kernels::dot;
use std::cell::Cell;

/// `sum_j pbar_j log(pbar_j / p_j) <= psi`; nature keeps `pbar`'s support (the divergence is
/// infinite where `p` leaves it empty, and `p` gains nothing off it).
///
/// KKT: the minimiser is `p_j = pbar_j / (w_j S)` with `w_j = z_j - min z + nu`, `S = sum_j
/// pbar_j / w_j` (so that `p` sums to 1), for the `nu > 0` where the divergence, `sum_j pbar_j
/// log(w_j S)`, equals `psi`: it falls from infinity (`nu -> 0`, all mass on `argmin z` but
/// never all of it) to 0 (`nu -> infinity`, `p -> pbar`). The value `p . z = min z + T / S`
/// with `T = sum_j pbar_j (z_j - min z) / w_j`, and the divergence is summed as `sum_j pbar_j
/// log1p(y_j S - T)` (`y = z - min z`), both free of cancellation at large `nu`. Safeguarded
/// Newton steps on `log nu` (the divergence's logarithm is nearly linear there) inside a
/// bracket, each one pass of divisions and one of `log1p`.
#[derive(Clone, Copy, Debug)]
pub struct Burg {
    pub psi: f64,
}

impl InnerProblem for Burg {
    fn uses_order(&self) -> bool {
        false
    }

    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        let row = BurgRow::new(pbar, z);
        if self.psi == 0.0 || row.flat() {
            p.copy_from_slice(pbar);
            return dot(p, z);
        }
        let nu = row.nu_for(BurgTarget::Divergence(self.psi));
        let sums = row.sums(nu);
        for j in 0..pbar.len() {
            p[j] = if pbar[j] > 0.0 {
                pbar[j] / ((z[j] - row.zmin + nu) * sums.s1)
            } else {
                0.0
            };
        }
        dot(p, z)
    }
}

/// One row of the Burg set: its support's `min z`, spread and nominal value.
pub(crate) struct BurgRow<'a> {
    pbar: &'a [f64],
    z: &'a [f64],
    pub(crate) zmin: f64,
    zmax: f64,
    pub(crate) nominal: f64,
    /// `Var_pbar(z)`, for a start (`psi ~ Var / (2 nu^2)` for small `psi`).
    var: f64,
    /// The last `nu` solved for: the next solve's start (an s-rectangular level search asks
    /// for nearby points).
    last: Cell<f64>,
}

/// A point of the path at `nu`: `S`, `T` and `sum_j pbar_j / w_j^2`.
pub(crate) struct Sums {
    s1: f64,
    t1: f64,
    s2: f64,
}

/// What a point must meet.
#[derive(Clone, Copy, Debug)]
pub(crate) enum BurgTarget {
    Divergence(f64),
    /// `p . z = u`, `min z < u < pbar . z`.
    Value(f64),
    /// `S = s`: the slope `|phi'(u)|` of `phi(u) = min { D(p) : p . z <= u }`.
    Rate(f64),
}

impl<'a> BurgRow<'a> {
    pub(crate) fn new(pbar: &'a [f64], z: &'a [f64]) -> Self {
        let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for (&p, &x) in pbar.iter().zip(z) {
            if p > 0.0 {
                zmin = zmin.min(x);
                zmax = zmax.max(x);
            }
        }
        let nominal = dot(pbar, z);
        let var = pbar
            .iter()
            .zip(z)
            .map(|(&p, &x)| p * (x - nominal) * (x - nominal))
            .sum();
        BurgRow {
            pbar,
            z,
            zmin,
            zmax,
            nominal,
            var,
            last: Cell::new(f64::NAN),
        }
    }

    /// Every state of the support has the same `z`: no budget moves the value.
    pub(crate) fn flat(&self) -> bool {
        self.zmax <= self.zmin
    }

    pub(crate) fn sums(&self, nu: f64) -> Sums {
        let (mut s1, mut t1, mut s2) = (0.0, 0.0, 0.0);
        for (&p, &x) in self.pbar.iter().zip(self.z) {
            if p > 0.0 {
                let y = x - self.zmin;
                let r = p / (y + nu);
                s1 += r;
                t1 += r * y;
                s2 += r / (y + nu);
            }
        }
        Sums { s1, t1, s2 }
    }

    /// `sum_j pbar_j log(pbar_j / p_j)` at the point of `sums`.
    pub(crate) fn divergence(&self, sums: &Sums) -> f64 {
        let mut d = 0.0;
        for (&p, &x) in self.pbar.iter().zip(self.z) {
            if p > 0.0 {
                d += p * ((x - self.zmin) * sums.s1 - sums.t1).ln_1p();
            }
        }
        d.max(0.0)
    }

    /// `(p . z, |phi'|)` at the point of `sums`.
    pub(crate) fn value_rate(&self, sums: &Sums) -> (f64, f64) {
        (self.zmin + sums.t1 / sums.s1, sums.s1)
    }

    /// The `nu` that meets `target`: safeguarded Newton on `s = log nu`.
    pub(crate) fn nu_for(&self, target: BurgTarget) -> f64 {
        // h(s) and dh/ds, increasing in s for `Value`, decreasing for the others.
        let eval = |s: f64| -> (f64, f64) {
            let nu = s.exp();
            let sums = self.sums(nu);
            match target {
                BurgTarget::Divergence(_) => {
                    let d = self.divergence(&sums);
                    (d.ln(), nu * (sums.s1 - sums.s2 / sums.s1) / d)
                }
                BurgTarget::Value(_) => {
                    let v = self.zmin + sums.t1 / sums.s1;
                    (v, nu * (sums.s2 / (sums.s1 * sums.s1) - 1.0))
                }
                BurgTarget::Rate(_) => (sums.s1.ln(), -nu * sums.s2 / sums.s1),
            }
        };
        let (want, increasing) = match target {
            BurgTarget::Divergence(psi) => (psi.ln(), false),
            BurgTarget::Value(u) => (u, true),
            BurgTarget::Rate(r) => (r.ln(), false),
        };
        let start = match (target, self.last.get()) {
            (_, nu) if nu > 0.0 && nu.is_finite() => nu,
            (BurgTarget::Divergence(psi), _) => (self.var / (2.0 * psi)).sqrt(),
            (BurgTarget::Value(u), _) => self.var / (self.nominal - u).max(f64::MIN_POSITIVE),
            (BurgTarget::Rate(r), _) => 1.0 / r,
        };
        // Past budgets whose other entries would keep less than about 1e-290 of the mass
        // (subnormal or nothing), `nu` stops there: the divergence stays within the budget
        // and the value moves by as little.
        let nu = self
            .solve_log(start, want, increasing, eval)
            .max(1e-290 * (self.zmax - self.zmin));
        self.last.set(nu);
        nu
    }

    fn solve_log(
        &self,
        start: f64,
        want: f64,
        increasing: bool,
        eval: impl Fn(f64) -> (f64, f64),
    ) -> f64 {
        let spread = self.zmax - self.zmin;
        let mut s = start.clamp(1e-300 * spread, 1e300 * spread).ln();
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for _ in 0..300 {
            let (h, dh) = eval(s);
            if h == want {
                return s.exp();
            }
            // Is s below the root?
            if (h < want) == increasing {
                lo = s;
            } else {
                hi = s;
            }
            let newton = s - (h - want) / dh;
            let next = if newton > lo && newton < hi && newton.is_finite() {
                newton
            } else if lo.is_finite() && hi.is_finite() {
                0.5 * (lo + hi)
            } else if lo.is_finite() {
                lo + 2.0
            } else {
                hi - 2.0
            };
            let width = if lo.is_finite() && hi.is_finite() {
                hi - lo
            } else {
                f64::INFINITY
            };
            if next == s || width <= 4.0 * f64::EPSILON * (1.0 + s.abs()) {
                return next.exp();
            }
            // Newton's step has become smaller than rounding: converged.
            if (next - s).abs() <= 2.0 * f64::EPSILON * (1.0 + s.abs()) {
                return next.exp();
            }
            s = next;
        }
        s.exp()
    }
}
