//! The L2 ball `||p - pbar||_2 <= psi` in the simplex: the projection path
//! `p(t) = proj_simplex(pbar - t z)`, exact on its piecewise-quadratic distance.
use super::InnerProblem;
use crate::kernels::dot;

/// `||p - pbar||_2 <= psi`, `p` in the simplex over the row's candidates.
///
/// KKT (with `t = 1 / lambda`): the minimiser is `p(t) = proj_simplex(pbar - t z)` at the
/// `t >= 0` where `||p(t) - pbar||_2 = psi`; the distance grows with `t`. While the
/// projection's support `K` stays the same, `p_j(t) = a_j - t (z_j - zbar_K)` on `K` (`a_j =
/// pbar_j - (m_K - 1) / |K|`, `m_K` pbar's mass on `K`, `zbar_K` the mean of `z` on `K`) and 0
/// elsewhere, so `||p(t) - pbar||^2 = t^2 V_K + (1 - m_K)^2 / |K| + sum_{j not in K} pbar_j^2`
/// with `V_K = sum_K (z_j - zbar_K)^2`: a quadratic, whose root is exact once `K` is right.
/// The solve projects (Michelot's passes, no sort) at a point `t`, takes the root of its support's quadratic,
/// and stops when the projection at that root keeps the support (checked in one pass, no
/// sort); otherwise the point moves (safeguarded by a bracket on `t`: bisection where the root
/// leaves it). When `psi` reaches the end of the path, `pbar` projected onto the simplex over
/// `argmin z` (the closest point of value `min z`), that is the answer; `psi = 0` gives `pbar`.
///
/// Cost: a row of `n` candidates takes one projection per step (a few passes of `O(n)`), and
/// usually a few steps.
#[derive(Clone, Copy, Debug)]
pub struct L2 {
    pub psi: f64,
}

impl InnerProblem for L2 {
    fn uses_order(&self) -> bool {
        false
    }

    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        let n = pbar.len();
        let psi2 = self.psi * self.psi;
        if self.psi == 0.0 || n == 1 {
            p.copy_from_slice(pbar);
            return dot(p, z);
        }
        // The end of the path: pbar projected onto the simplex over argmin z.
        let zmin = z.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        let (mut mass, mut k, mut outside) = (0.0, 0usize, 0.0);
        for j in 0..n {
            if z[j] == zmin {
                mass += pbar[j];
                k += 1;
            } else {
                outside += pbar[j] * pbar[j];
            }
        }
        let share = (1.0 - mass) / k as f64;
        if (1.0 - mass) * share + outside <= psi2 {
            for j in 0..n {
                p[j] = if z[j] == zmin { pbar[j] + share } else { 0.0 };
            }
            return dot(p, z);
        }
        let mut path = Path {
            pbar,
            z,
            y: vec![0.0; n],
        };
        // A start: the root of the quadratic of pbar's own support.
        let start = {
            let on = |j: usize| pbar[j] > 0.0;
            let seg = path.segment(&on);
            let range = z.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b)) - zmin;
            if seg.var > 0.0 {
                self.psi / seg.var.sqrt()
            } else {
                self.psi / range
            }
        };
        let (mut lo, mut hi, mut t) = (0.0_f64, f64::INFINITY, start);
        for _ in 0..200 {
            let mu = path.project(t);
            let y = &path.y;
            let inside = |j: usize| y[j] > mu;
            let f: f64 = (0..n)
                .map(|j| {
                    let d = (y[j] - mu).max(0.0) - pbar[j];
                    d * d
                })
                .sum();
            if f == psi2 {
                for j in 0..n {
                    p[j] = (y[j] - mu).max(0.0);
                }
                return dot(p, z);
            }
            if f < psi2 {
                lo = lo.max(t);
            } else {
                hi = hi.min(t);
            }
            let seg = path.segment(&inside);
            let root = if seg.var > 0.0 && psi2 >= seg.rest {
                ((psi2 - seg.rest) / seg.var).sqrt()
            } else {
                f64::NAN
            };
            if root.is_finite() && path.keeps(&inside, &seg, root) {
                for j in 0..n {
                    p[j] = if inside(j) {
                        (seg.a(pbar[j]) - root * (z[j] - seg.zbar)).max(0.0)
                    } else {
                        0.0
                    };
                }
                return dot(p, z);
            }
            let next = if root > lo && root < hi && root != t {
                root
            } else if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * t.max(lo)
            };
            if next == t || (hi.is_finite() && hi - lo <= 4.0 * f64::EPSILON * hi) {
                break;
            }
            t = next;
        }
        // The bracket closed to rounding without a confirmed support: its upper end.
        let t = if hi.is_finite() { hi } else { t };
        let mu = path.project(t);
        for (pj, &y) in p.iter_mut().zip(&path.y) {
            *pj = (y - mu).max(0.0);
        }
        dot(p, z)
    }
}

/// The row and the projection's buffers.
struct Path<'a> {
    pbar: &'a [f64],
    z: &'a [f64],
    y: Vec<f64>,
}

/// The quadratic of one support `K`: `||p(t) - pbar||^2 = var t^2 + rest`.
struct Segment {
    k: f64,
    mass: f64,
    zbar: f64,
    var: f64,
    rest: f64,
}

impl Segment {
    /// `a_j = p_j(0)` on the support's line.
    #[inline]
    fn a(&self, pbar_j: f64) -> f64 {
        pbar_j - (self.mass - 1.0) / self.k
    }
}

impl Path<'_> {
    /// `y = pbar - t z` and the shift `mu` of its projection onto the simplex
    /// (`proj(y) = max(y - mu, 0)`), by Michelot's passes (no sort): from the mean shift of
    /// every entry, drop the entries at or below the shift and recompute it from the others,
    /// until none drops (the shift only grows).
    fn project(&mut self, t: f64) -> f64 {
        let mut total = 0.0;
        for ((y, &p), &z) in self.y.iter_mut().zip(self.pbar).zip(self.z) {
            *y = p - t * z;
            total += *y;
        }
        let mut mu = (total - 1.0) / self.y.len() as f64;
        loop {
            let (mut sum, mut k) = (0.0, 0.0);
            for &y in &self.y {
                let inside = y > mu;
                sum += if inside { y } else { 0.0 };
                k += if inside { 1.0 } else { 0.0 };
            }
            let next = (sum - 1.0) / k;
            // `next <= mu` where no entry dropped (or rounding stopped the growth).
            if next.partial_cmp(&mu) != Some(std::cmp::Ordering::Greater) {
                return mu;
            }
            mu = next;
        }
    }

    fn segment(&self, inside: &dyn Fn(usize) -> bool) -> Segment {
        let (pbar, z) = (self.pbar, self.z);
        let (mut k, mut mass, mut zsum, mut rest) = (0.0, 0.0, 0.0, 0.0);
        for j in 0..pbar.len() {
            if inside(j) {
                k += 1.0;
                mass += pbar[j];
                zsum += z[j];
            } else {
                rest += pbar[j] * pbar[j];
            }
        }
        let zbar = zsum / k;
        let var = (0..pbar.len())
            .filter(|&j| inside(j))
            .map(|j| (z[j] - zbar) * (z[j] - zbar))
            .sum();
        Segment {
            k,
            mass,
            zbar,
            var,
            rest: rest + (1.0 - mass) * (1.0 - mass) / k,
        }
    }

    /// Does the projection at `t` keep the support `K` (to rounding)?
    fn keeps(&self, inside: &dyn Fn(usize) -> bool, seg: &Segment, t: f64) -> bool {
        (0..self.pbar.len()).all(|j| {
            let (a, slope) = (seg.a(self.pbar[j]), self.z[j] - seg.zbar);
            let g = a - t * slope;
            let slack = 8.0 * f64::EPSILON * (a.abs() + (t * slope).abs() + 1.0 / seg.k);
            if inside(j) {
                g >= -slack
            } else {
                g <= slack
            }
        })
    }
}
