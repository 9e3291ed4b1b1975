//! [`super::Kl`] on short rows, several at once, one row per lane.
//!
//! The row-by-row Halley solve ([`super::Kl`]) spends a row of ten entries mostly outside
//! arithmetic: a pass of exponentials over eight entries and a scalar tail of two, horizontal
//! sums, and scalar steps in between. Here `DUAL_LANES` rows (a state's actions, in a sweep)
//! take every pass together, entry by entry across the lanes, so the exponentials and sums
//! vectorise without tails or reductions, and the lanes' scalar steps overlap. The solve is
//! the same algorithm (start from the fourth-order expansion of `KL(q_t)`, safeguarded Halley,
//! a fifth-order Taylor step at the end); a finished lane is frozen while the others go on,
//! and its last tilt is recomputed unchanged at its frozen `t`, so a lane's result never
//! depends on the other lanes. Short rows solved alone take this solve too (their row in
//! every lane), so that a row's value is the same bits whichever way it is computed.
use super::lanes::{Lanes, DUAL_LANES};
use super::{exp_nonpositive, KlHalley};

/// Rows up to this length take [`kl_values`] (longer ones the row-by-row solve).
pub const KL_LANE_ROW: usize = 16;

#[inline(always)]
fn each<T>(f: impl FnMut(usize) -> T) -> [T; DUAL_LANES] {
    std::array::from_fn(f)
}

/// [`super::Kl`]'s value and minimiser for `DUAL_LANES` rows: lane `l` is the row with
/// entries `pbar[j][l]`, `z[j][l]` (`j < pbar.len() <= KL_LANE_ROW`) and budget
/// `psi[l] >= 0`. Rows shorter than the longest are padded with `pbar = 0` and any finite `z`
/// (zeros of `pbar` stay zero). Writes each lane's minimiser into `p` when given.
pub fn kl_values(psi: Lanes, pbar: &[Lanes], z: &[Lanes], p: Option<&mut [Lanes]>) -> Lanes {
    let n = pbar.len();
    assert!(
        (1..=KL_LANE_ROW).contains(&n) && z.len() == n && p.as_ref().is_none_or(|p| p.len() == n),
        "rows of equal length, 1 to {KL_LANE_ROW} entries"
    );
    let mut e = [[0.0; DUAL_LANES]; KL_LANE_ROW];
    let e = &mut e[..n];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        fn avx2(psi: Lanes, pbar: &[Lanes], z: &[Lanes], e: &mut [Lanes]) -> Lanes {
            solve(psi, pbar, z, e)
        }
        // SAFETY: the CPU supports AVX2, checked just above.
        let value = unsafe { avx2(psi, pbar, z, e) };
        if let Some(p) = p {
            p.copy_from_slice(e);
        }
        return value;
    }
    let value = solve(psi, pbar, z, e);
    if let Some(p) = p {
        p.copy_from_slice(e);
    }
    value
}

/// Over `pbar > 0`, per lane: `(min z, max z, sum pbar)`.
#[inline(always)]
fn support_range(pbar: &[Lanes], z: &[Lanes]) -> [Lanes; 3] {
    let (mut lo, mut hi, mut mass) = (
        [f64::INFINITY; DUAL_LANES],
        [f64::NEG_INFINITY; DUAL_LANES],
        [0.0; DUAL_LANES],
    );
    for (pj, zj) in pbar.iter().zip(z) {
        for l in 0..DUAL_LANES {
            let inside = pj[l] > 0.0;
            let (a, b) = if inside {
                (zj[l], zj[l])
            } else {
                (f64::INFINITY, f64::NEG_INFINITY)
            };
            lo[l] = if a < lo[l] { a } else { lo[l] };
            hi[l] = if b > hi[l] { b } else { hi[l] };
            mass[l] += if inside { pj[l] } else { 0.0 };
        }
    }
    [lo, hi, mass]
}

/// For `y = z - zmin`, per lane: `[sum pbar y^k for k = 1..=4, pbar's mass on y = 0]`.
#[inline(always)]
fn moments(pbar: &[Lanes], z: &[Lanes], zmin: Lanes) -> [Lanes; 5] {
    let mut m = [[0.0; DUAL_LANES]; 5];
    for (pj, zj) in pbar.iter().zip(z) {
        for l in 0..DUAL_LANES {
            let y = zj[l] - zmin[l];
            let py = pj[l] * y;
            let py2 = py * y;
            m[0][l] += py;
            m[1][l] += py2;
            m[2][l] += py2 * y;
            m[3][l] += py2 * (y * y);
            m[4][l] += if y == 0.0 { pj[l] } else { 0.0 };
        }
    }
    m
}

/// The tilt `e = pbar exp(-t y)` at each lane's `t` into `e`; per lane `[sum e y^k, k = 0..=5]`.
#[inline(always)]
fn tilt(pbar: &[Lanes], z: &[Lanes], zmin: Lanes, t: Lanes, e: &mut [Lanes]) -> [Lanes; 6] {
    let mut s = [[0.0; DUAL_LANES]; 6];
    for ((pj, zj), ej) in pbar.iter().zip(z).zip(e.iter_mut()) {
        for l in 0..DUAL_LANES {
            let y = zj[l] - zmin[l];
            let el = pj[l] * exp_nonpositive(-t[l] * y);
            ej[l] = el;
            let ey = el * y;
            let ey2 = ey * y;
            let y2 = y * y;
            s[0][l] += el;
            s[1][l] += ey;
            s[2][l] += ey2;
            s[3][l] += ey * y2;
            s[4][l] += ey2 * y2;
            s[5][l] += ey * (y2 * y2);
        }
    }
    s
}

/// [`super::series_start`] on every lane, its steps as selects (a lane whose slope fails
/// keeps the quadratic's root, as the scalar function returns it): the same values, and the
/// lanes' divisions and square roots vectorise.
#[inline(always)]
fn series_starts(mass: Lanes, m: &[Lanes; 5], psi: Lanes) -> Lanes {
    let mut out = [0.0; DUAL_LANES];
    let mut t = [0.0; DUAL_LANES];
    let mut failed = [false; DUAL_LANES];
    let mut k = [[0.0; DUAL_LANES]; 3];
    let mut quadratic = [0.0; DUAL_LANES];
    for l in 0..DUAL_LANES {
        let [a, b, c, d] = [0, 1, 2, 3].map(|i| m[i][l] / mass[l]);
        let k2 = b - a * a;
        let k3 = c - 3.0 * a * b + 2.0 * a * a * a;
        let k4 = (d - 4.0 * a * c + 6.0 * a * a * b - 3.0 * a * a * a * a) - 3.0 * k2 * k2;
        (k[0][l], k[1][l], k[2][l]) = (k2, k3, k4);
        quadratic[l] = (2.0 * psi[l] / k2).sqrt();
        t[l] = quadratic[l];
    }
    for _ in 0..4 {
        for l in 0..DUAL_LANES {
            let (k2, k3, k4, tl) = (k[0][l], k[1][l], k[2][l], t[l]);
            let slope = tl * (k2 - tl * (k3 - tl * k4 / 2.0));
            let g = tl * tl * (k2 / 2.0 - tl * (k3 / 3.0 - tl * k4 / 8.0)) - psi[l];
            failed[l] |= slope.is_nan() | (slope <= 0.0);
            t[l] = if failed[l] { tl } else { tl - g / slope };
        }
    }
    for l in 0..DUAL_LANES {
        let (q, tl) = (quadratic[l], t[l]);
        out[l] = if !failed[l] & (tl > 0.5 * q) & (tl < 2.0 * q) {
            tl
        } else {
            q
        };
    }
    out
}

#[inline(always)]
fn solve(psi: Lanes, pbar: &[Lanes], z: &[Lanes], e: &mut [Lanes]) -> Lanes {
    let [zmin, zmax, nominal_mass] = support_range(pbar, z);
    let m = moments(pbar, z, zmin);
    let argmin_mass = m[4];
    let vertex = each(|l| psi[l] >= (nominal_mass[l] / argmin_mass[l]).ln());
    let nominal = each(|l| !vertex[l] && psi[l] == 0.0);
    let range = each(|l| zmax[l] - zmin[l]);
    let start = series_starts(nominal_mass, &m, psi);
    let mut lanes = each(|l| KlHalley {
        active: !vertex[l] && !nominal[l],
        ..KlHalley::new(start[l], range[l])
    });
    for _ in 0..400 {
        if !lanes.iter().any(|x| x.active) {
            break;
        }
        let s = tilt(pbar, z, zmin, each(|l| lanes[l].t), e);
        for (l, lane) in lanes.iter_mut().enumerate() {
            if lane.active {
                lane.step([0, 1, 2, 3, 4, 5].map(|k| s[k][l]), psi[l], range[l]);
            }
        }
    }
    // The final Taylor steps, on the last tilts (every lane's last pass was at its own final
    // `t`): `exp(-d y)` to third order, `|d y| <= 1e-5`.
    const SIXTH: f64 = 1.0 / 6.0;
    let d = each(|l| lanes[l].fine.unwrap_or(0.0));
    let mut retilted = [0.0; DUAL_LANES];
    for (zj, ej) in z.iter().zip(e.iter_mut()) {
        for l in 0..DUAL_LANES {
            let x = -d[l] * (zj[l] - zmin[l]);
            let moved = ej[l] * (1.0 + x * (1.0 + x * (0.5 + x * SIXTH)));
            ej[l] = if lanes[l].fine.is_some() {
                moved
            } else {
                ej[l]
            };
            retilted[l] += ej[l];
        }
    }
    let mass = each(|l| {
        if lanes[l].fine.is_some() {
            retilted[l]
        } else {
            lanes[l].mass
        }
    });
    // The minimiser (the normalised tilt; the vertex and the nominal row as they are) and
    // its value.
    let mut value = [0.0; DUAL_LANES];
    for ((pj, zj), ej) in pbar.iter().zip(z).zip(e.iter_mut()) {
        for l in 0..DUAL_LANES {
            let at_vertex = if pj[l] > 0.0 && zj[l] == zmin[l] {
                pj[l] / argmin_mass[l]
            } else {
                0.0
            };
            let tilted = ej[l] / mass[l];
            ej[l] = if vertex[l] {
                at_vertex
            } else if nominal[l] {
                pj[l]
            } else {
                tilted
            };
            value[l] += ej[l] * zj[l];
        }
    }
    each(|l| if vertex[l] { zmin[l] } else { value[l] })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ambiguity::series_start;

    /// The lanes' start is the scalar start, bit for bit, including the lanes whose Newton
    /// steps fail (a slope that is not positive) and fall back to the quadratic's root.
    #[test]
    fn series_starts_equal_the_scalar_start() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..4000 {
            let rows: [(Vec<f64>, Vec<f64>); DUAL_LANES] = std::array::from_fn(|_| {
                let n = 2 + case % 9;
                let w: Vec<f64> = (0..n).map(|_| next()).collect();
                let total: f64 = w.iter().sum();
                let scale = [0.01, 1.0, 40.0][case % 3];
                let y: Vec<f64> = (0..n).map(|_| scale * next() * next()).collect();
                (w.iter().map(|v| v / total).collect(), y)
            });
            let psi: Lanes = std::array::from_fn(|_| [1e-6, 0.05, 0.5, 3.0][case % 4] * next());
            let mut m = [[0.0; DUAL_LANES]; 5];
            let mut mass = [0.0; DUAL_LANES];
            for (l, (p, y)) in rows.iter().enumerate() {
                for (&pj, &yj) in p.iter().zip(y) {
                    mass[l] += pj;
                    for (k, mk) in m.iter_mut().take(4).enumerate() {
                        mk[l] += pj * yj.powi(k as i32 + 1);
                    }
                }
            }
            let got = series_starts(mass, &m, psi);
            for l in 0..DUAL_LANES {
                let want = series_start(mass[l], &[0, 1, 2, 3, 4].map(|k| m[k][l]), psi[l]);
                assert_eq!(got[l].to_bits(), want.to_bits(), "case {case} lane {l}");
            }
        }
    }
}
