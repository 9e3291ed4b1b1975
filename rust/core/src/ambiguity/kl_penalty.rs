//! The penalised KL nature (the KL setting of Kitamura et al., ICLR 2025, "Near-Optimal Policy
//! Identification in Robust Constrained MDPs via Epigraph Form"): nature minimises
//! `p . z + tau KL(p || pbar)` over the simplex, in closed form.
use super::row_passes::support_range;
use super::row_passes::tilt;
use super::InnerProblem;
use crate::kernels::dot;

/// `min_p p . z + tau KL(p || pbar)`, `tau >= 0` the temperature (the model's budget).
///
/// The minimiser is the Gibbs tilt `p ~ pbar exp(-z / tau)` and the value is the penalised
/// minimum `-tau log sum_j pbar_j exp(-z_j / tau)` (the paper's worst-case value: the penalty
/// is part of nature's objective, so the value is **not** `p . z`), computed as
/// `zmin - tau log1p(sum_j pbar_j (exp(-(z_j - zmin) / tau) - 1) / m)` with `zmin = min z` over
/// `pbar`'s support and `m` `pbar`'s mass (rows normalised, so `KL` is that of `pbar / m`).
/// `tau = 0` (or `1 / tau` overflowing) is the plain minimum over the support: `p` on the
/// argmin of `z` within `pbar`'s support, split by `pbar`'s mass. The tilt never leaves `pbar`'s
/// support, so the model's support ("simplex" or "nominal") makes no difference.
///
/// Cost: two passes over the row (the support's range, then one pass of vectorised
/// exponentials with its sums); no iteration.
#[derive(Clone, Copy, Debug)]
pub struct KlPenalty {
    pub tau: f64,
}

impl InnerProblem for KlPenalty {
    fn uses_order(&self) -> bool {
        false
    }

    /// Writes the tilt into `p`; returns the penalised value `p . z + tau KL(p || pbar)`.
    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        let (zmin, _, mass) = support_range(pbar, z);
        let t = 1.0 / self.tau;
        if !t.is_finite() {
            let mut argmin = 0.0;
            for j in 0..pbar.len() {
                if pbar[j] > 0.0 && z[j] == zmin {
                    argmin += pbar[j];
                }
            }
            for j in 0..pbar.len() {
                p[j] = if pbar[j] > 0.0 && z[j] == zmin {
                    pbar[j] / argmin
                } else {
                    0.0
                };
            }
            if self.tau == 0.0 {
                return zmin;
            }
            return zmin - self.tau * (argmin / mass).ln();
        }
        let s = tilt(pbar, z, zmin, t, p);
        let sum = s[0];
        for x in p.iter_mut() {
            *x /= sum;
        }
        zmin - self.tau * ((sum - mass) / mass).ln_1p()
    }
}

/// [`KlPenalty`] on dense rows that share `z` and one temperature (a sweep's rows without
/// per-transition rewards, uniform budget): `E_j = exp(-(z_j - zg) / tau)` and `D_j = E_j - 1`
/// (by `exp_m1`), `zg = min z` over all states, tabulated once, so that a row's value is
/// `zg - tau log(pbar . E / m)` (by `log1p(pbar . D / m)` where `pbar . E >= m / 2`): one or
/// two dot products a row. Rows whose tilt underflows (`pbar . E` below `1e-200 m`) decline
/// (`None`) and take [`KlPenalty::solve`].
#[derive(Clone, Debug)]
pub struct SharedTilt {
    pub tau: f64,
    zg: f64,
    e: Vec<f64>,
    d: Vec<f64>,
}

impl SharedTilt {
    /// None where `tau` is 0 or `1 / tau` overflows (the plain minimum, row by row).
    pub fn new(z: &[f64], tau: f64) -> Option<Self> {
        let t = 1.0 / tau;
        if !t.is_finite() || tau <= 0.0 || z.is_empty() {
            return None;
        }
        let zg = z.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        // Both from the exponent: `d + 1` would lose the small `E_j` to rounding.
        let d: Vec<f64> = z.iter().map(|&x| (-(x - zg) * t).exp_m1()).collect();
        let e = z.iter().map(|&x| (-(x - zg) * t).exp()).collect();
        Some(SharedTilt { tau, zg, e, d })
    }

    /// The value of the dense row `pbar` and, when `p` is given, its tilt.
    pub fn solve(&self, pbar: &[f64], p: Option<&mut [f64]>) -> Option<f64> {
        let mass: f64 = pbar.iter().sum();
        let s = dot(pbar, &self.e);
        if s.is_nan() || s < 1e-200 * mass {
            return None;
        }
        let log = if s >= 0.5 * mass {
            (dot(pbar, &self.d) / mass).ln_1p()
        } else {
            (s / mass).ln()
        };
        if let Some(p) = p {
            for ((pj, &q), &e) in p.iter_mut().zip(pbar).zip(&self.e) {
                *pj = q * e / s;
            }
        }
        Some(self.zg - self.tau * log)
    }
}
