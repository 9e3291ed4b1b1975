//! KL rows that share `z`: the dual's sums as a power series, one pass per row.
use super::row_passes::exp_tilts;
use super::row_passes::normalise_dot;
use super::row_passes::support_range;
use super::row_passes::tilt;
use super::row_passes::KL_POWERS;
use crate::kernels::power_sums;
use std::cell::RefCell;
use std::sync::OnceLock;
/// `|s| <= KL_CELL` keeps the truncated series of [`SharedKl`] exact to rounding: with
/// `|u| <= 1/2`, `|s u| <= 0.2` and the first moment's remainder is below
/// `0.2^12 / 12! e^0.2 = 1.1e-17` of its terms (the mass's, `0.2^13 / 13!`, smaller still).
pub(super) const KL_CELL: f64 = 0.4;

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
pub(super) enum KlPass {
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
                power_sums::<KL_POWERS>(pbar, None, &self.u)
            } else {
                power_sums::<KL_POWERS>(pbar, Some(self.table(g)), &self.u)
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
pub(super) fn kl_series_pass(m: &[f64; KL_POWERS], tau_g: f64, psi: f64) -> Option<KlPass> {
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

/// Rows shorter than this take [`Kl`]'s Halley solve (on short rows the series' scalar work
/// outweighs the passes it saves).
pub(super) const KL_SERIES_MIN_LEN: usize = 64;

thread_local! {
    /// Per-thread buffers of [`kl_series_row`]: the row's scaled values and its tilt.
    static KL_ROW: RefCell<(Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// [`SharedKl`]'s passes on one row with its own scaling (`u` from the row's support range)
/// and the exponentials computed at each pass's `tau` (the first pass, at 0, needs none): the
/// root where a pass's cell holds it, usually the second. Returns the value and writes the
/// minimiser into `p` when given; None (nothing written) where the row needs [`Kl`]'s own
/// solve (the vertex, a constant `z` on the support, no convergence in eight passes).
pub(super) fn kl_series_row(
    psi: f64,
    pbar: &[f64],
    z: &[f64],
    p: Option<&mut [f64]>,
) -> Option<f64> {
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
                power_sums::<KL_POWERS>(pbar, None, u)
            } else {
                e.resize(u.len(), 0.0);
                exp_tilts(u, tau_g, e);
                power_sums::<KL_POWERS>(pbar, Some(e), u)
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
