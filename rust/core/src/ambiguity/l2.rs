//! The L2 ball `||p - pbar||_2 <= psi` in the simplex: the projection path
//! `p(t) = proj_simplex(pbar - t z)`, exact on its piecewise-quadratic distance.
use super::InnerProblem;
use crate::kernels::dot;
use std::cell::RefCell;

/// `||p - pbar||_2 <= psi`, `p` in the simplex over the row's candidates.
///
/// KKT (with `t = 1 / lambda`): the minimiser is `p(t) = proj_simplex(pbar - t z)` at the
/// `t >= 0` where `||p(t) - pbar||_2 = psi`; the distance grows with `t`. While the
/// projection's support `K` stays the same, `p_j(t) = a_j - t (z_j - zbar_K)` on `K` (`a_j =
/// pbar_j - (m_K - 1) / |K|`, `m_K` pbar's mass on `K`, `zbar_K` the mean of `z` on `K`) and 0
/// elsewhere, so `||p(t) - pbar||^2 = t^2 V_K + (1 - m_K)^2 / |K| + sum_{j not in K} pbar_j^2`
/// with `V_K = sum_K (z_j - zbar_K)^2`: a quadratic, whose root is exact once `K` is right.
///
/// The support only shrinks as `t` grows (past `t = 0+`): on a segment the shift of the
/// projection falls at rate `zbar_K`, an entry leaves when its `z` is at or above `zbar_K` and
/// enters only below it, so `zbar_K` never rises and an entry that left never returns. The
/// solve therefore projects (Michelot's passes) over the support of the last projection only,
/// compacted in place: after the first projection each step touches `|K|` entries. It takes
/// the root of the support's quadratic and stops when the support holds at that root (checked
/// on `K`, and on every entry where the root lies before the projection's point, since only
/// past it are the entries off `K` known to stay off); otherwise the point moves
/// (safeguarded by a bracket on `t`: bisection where the root leaves it). When `psi` reaches
/// the end of the path, `pbar` projected onto the simplex over `argmin z` (the closest point
/// of value `min z`), that is the answer; `psi = 0` gives `pbar`.
///
/// Cost: a row of `n` candidates takes one pass for its extremes and moments, one projection
/// over all of it (about two passes), passes over the support, and one pass writing the
/// minimiser (a checking one where the root lies before the projection's point); per-thread
/// buffers, no allocation once they have grown.
#[derive(Clone, Copy, Debug)]
pub struct L2 {
    pub psi: f64,
}

impl InnerProblem for L2 {
    fn uses_order(&self) -> bool {
        false
    }

    fn solve(&self, pbar: &[f64], z: &[f64], _order: &[u32], p: &mut [f64]) -> f64 {
        SCRATCH.with(|s| solve_row(self.psi, pbar, z, p, &mut s.borrow_mut()))
    }
}

/// Per-thread buffers: the support of the last projection and its `pbar - t z`. Only their
/// capacity survives a call.
#[derive(Default)]
struct Scratch {
    idx: Vec<u32>,
    y: Vec<f64>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The row's extremes and sums, from one pass.
struct Moments {
    zmin: f64,
    zmax: f64,
    /// `pbar`'s mass and the number of candidates at `argmin z`.
    mass_min: f64,
    k_min: f64,
    /// `sum pbar_j^2` over the candidates above `min z` (summed directly, not as a
    /// difference: tiny budgets compare with it).
    sq_above: f64,
    /// The variance of `z` over `pbar`'s support (times its size; a start only).
    var_support: f64,
}

fn moments(pbar: &[f64], z: &[f64]) -> Moments {
    let z0 = z[0];
    let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut mass_min, mut sq_min, mut k_min, mut sq_above) = (0.0, 0.0, 0.0, 0.0);
    let (mut ks, mut s1, mut s2) = (0.0, 0.0, 0.0);
    for (&pj, &zj) in pbar.iter().zip(z) {
        if zj < zmin {
            // The old minimum's entries are above the new one.
            sq_above += sq_min;
            (zmin, mass_min, sq_min, k_min) = (zj, 0.0, 0.0, 0.0);
        }
        if zj == zmin {
            mass_min += pj;
            sq_min += pj * pj;
            k_min += 1.0;
        } else {
            sq_above += pj * pj;
        }
        zmax = zmax.max(zj);
        if pj > 0.0 {
            let d = zj - z0;
            ks += 1.0;
            s1 += d;
            s2 += d * d;
        }
    }
    Moments {
        zmin,
        zmax,
        mass_min,
        k_min,
        sq_above,
        var_support: if ks > 0.0 { s2 - s1 * s1 / ks } else { 0.0 },
    }
}

/// The quadratic of one support `K`: `||p(t) - pbar||^2 = var t^2 + rest`.
struct Segment {
    k: f64,
    mass: f64,
    zbar: f64,
    var: f64,
    rest: f64,
    /// `sum_K z_j a_j`: the line's value is `za - t var`.
    za: f64,
}

impl Segment {
    /// `a_j = p_j(0)` on the support's line.
    #[inline]
    fn a(&self, pbar_j: f64) -> f64 {
        pbar_j - (self.mass - 1.0) / self.k
    }

    /// Does entry `j` keep its side of the support at `t` (to rounding)?
    #[inline]
    fn keeps(&self, pbar_j: f64, z_j: f64, t: f64, inside: bool) -> bool {
        let (a, slope) = (self.a(pbar_j), z_j - self.zbar);
        let g = a - t * slope;
        let slack = 8.0 * f64::EPSILON * (a.abs() + (t * slope).abs() + 1.0 / self.k);
        if inside {
            g >= -slack
        } else {
            g <= slack
        }
    }
}

/// `mu`, the shift of `proj_simplex(pbar - t z) = max(pbar - t z - mu, 0)`, by Michelot's
/// passes over `idx` (which must hold the projection's support): from the mean shift of the
/// entries listed, drop those at or below it and recompute it from the others, until none
/// drops (the shift only grows; starting from a superset of the support it never passes the
/// true shift). `idx` is left holding the support, `y` its `pbar - t z`; `dropped` gains the
/// `pbar_j^2` of the entries dropped (summed directly: `sum pbar^2` less the support's would
/// cancel where the support holds nearly all of it, and tiny budgets need that remainder).
fn project(
    pbar: &[f64],
    z: &[f64],
    t: f64,
    idx: &mut Vec<u32>,
    y: &mut Vec<f64>,
    dropped: &mut f64,
) -> f64 {
    y.clear();
    let mut total = 0.0;
    for &j in idx.iter() {
        let v = pbar[j as usize] - t * z[j as usize];
        y.push(v);
        total += v;
    }
    let mut mu = (total - 1.0) / idx.len() as f64;
    loop {
        let (mut w, mut sum) = (0, 0.0);
        for r in 0..idx.len() {
            let v = y[r];
            if v > mu {
                y[w] = v;
                idx[w] = idx[r];
                sum += v;
                w += 1;
            } else {
                let pj = pbar[idx[r] as usize];
                *dropped += pj * pj;
            }
        }
        idx.truncate(w);
        y.truncate(w);
        let next = (sum - 1.0) / w as f64;
        // `next <= mu` where no entry dropped (or rounding stopped the growth).
        if next.partial_cmp(&mu) != Some(std::cmp::Ordering::Greater) {
            return mu;
        }
        mu = next;
    }
}

/// The quadratic of the support `idx` (with `y = pbar - t z` on it and the projection's shift
/// `mu`), the squared distance of the projection at `t` and its value.
fn segment(
    pbar: &[f64],
    z: &[f64],
    outside: f64,
    idx: &[u32],
    y: &[f64],
    mu: f64,
) -> (Segment, f64, f64) {
    let (mut mass, mut zsum, mut zp) = (0.0, 0.0, 0.0);
    for &j in idx {
        let (pj, zj) = (pbar[j as usize], z[j as usize]);
        mass += pj;
        zsum += zj;
        zp += zj * pj;
    }
    let k = idx.len() as f64;
    let zbar = zsum / k;
    let (mut var, mut f_in, mut value) = (0.0, 0.0, 0.0);
    for (&j, &v) in idx.iter().zip(y) {
        let zj = z[j as usize];
        let d = zj - zbar;
        var += d * d;
        let x = (v - mu).max(0.0);
        let e = x - pbar[j as usize];
        f_in += e * e;
        value += zj * x;
    }
    let seg = Segment {
        k,
        mass,
        zbar,
        var,
        rest: outside + (1.0 - mass) * (1.0 - mass) / k,
        za: zp - (mass - 1.0) * zbar,
    };
    (seg, f_in + outside, value)
}

/// Checks that every entry off the support `idx` stays off at `t` on the line of `seg`, and
/// writes that line into `p` (where given, 0 off the support); false where one would enter
/// (with `p` partly written).
fn kept_outside(
    pbar: &[f64],
    z: &[f64],
    idx: &[u32],
    seg: &Segment,
    t: f64,
    mut p: Option<&mut [f64]>,
) -> bool {
    let mut next = idx.iter().copied().peekable();
    for j in 0..pbar.len() {
        let inside = next.peek() == Some(&(j as u32));
        if inside {
            next.next();
            if let Some(p) = p.as_deref_mut() {
                p[j] = (seg.a(pbar[j]) - t * (z[j] - seg.zbar)).max(0.0);
            }
        } else {
            if !seg.keeps(pbar[j], z[j], t, false) {
                return false;
            }
            if let Some(p) = p.as_deref_mut() {
                p[j] = 0.0;
            }
        }
    }
    true
}

/// Writes the line of `seg` at `t` into `p` (where given): 0 off the support `idx`.
fn write_line(pbar: &[f64], z: &[f64], idx: &[u32], seg: &Segment, t: f64, p: Option<&mut [f64]>) {
    if let Some(p) = p {
        p.iter_mut().for_each(|x| *x = 0.0);
        for &j in idx {
            let j = j as usize;
            p[j] = (seg.a(pbar[j]) - t * (z[j] - seg.zbar)).max(0.0);
        }
    }
}

/// What a point of the path must meet.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Target {
    /// `||p(t) - pbar||^2 = psi2`.
    Distance(f64),
    /// `p(t) . z = u` (for `min z < u < pbar . z`).
    Value(f64),
    /// `t / ||p(t) - pbar|| = s`: the slope `|phi'(u)|` of `phi(u) = min { ||p - pbar|| : p . z
    /// <= u }` (the multiplier of `p . z <= u` is `t` for the squared distance halved).
    Slope(f64),
}

/// A point of the path: its `t`, distance `||p(t) - pbar||`, value `p(t) . z` and `t / distance`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Point {
    pub xi: f64,
    pub value: f64,
    pub slope: f64,
}

impl Target {
    /// The root of the target on the line of `seg` (NaN where it has none).
    fn root(&self, seg: &Segment) -> f64 {
        match *self {
            Target::Distance(psi2) if seg.var > 0.0 && psi2 >= seg.rest => {
                ((psi2 - seg.rest) / seg.var).sqrt()
            }
            Target::Value(u) if seg.var > 0.0 => {
                let t = (seg.za - u) / seg.var;
                if t >= 0.0 {
                    t
                } else {
                    f64::NAN
                }
            }
            Target::Slope(s) if s * s * seg.var < 1.0 => {
                s * (seg.rest / (1.0 - s * s * seg.var)).sqrt()
            }
            _ => f64::NAN,
        }
    }

    /// Is `t` below the target's point (the target measured on the projection at `t`)? `None`
    /// when it meets it exactly.
    fn below(&self, t: f64, f: f64, value: f64) -> Option<bool> {
        let (got, want, rising) = match *self {
            Target::Distance(psi2) => (f, psi2, true),
            Target::Value(u) => (value, u, false),
            Target::Slope(s) => (t / f.sqrt(), s, true),
        };
        if got == want {
            None
        } else {
            Some((got < want) == rising)
        }
    }
}

/// The point of the path of the row that meets `target` (which the caller has checked lies
/// before the end of the path), with the minimiser written into `p` where given.
fn path_root(
    pbar: &[f64],
    z: &[f64],
    target: Target,
    start: f64,
    mut p: Option<&mut [f64]>,
    scr: &mut Scratch,
) -> Point {
    let n = pbar.len();
    let Scratch { idx, y } = scr;
    idx.clear();
    idx.extend(0..n as u32);
    // `idx` holds the support at every `t >= since` (all candidates from 0), `outside` the
    // sum of `pbar_j^2` off it.
    let (mut since, mut outside) = (0.0, 0.0);
    let (mut lo, mut hi, mut t) = (0.0_f64, f64::INFINITY, start);
    for _ in 0..200 {
        if t < since {
            idx.clear();
            idx.extend(0..n as u32);
            outside = 0.0;
        }
        let mu = project(pbar, z, t, idx, y, &mut outside);
        since = t;
        let (seg, f, value) = segment(pbar, z, outside, idx, y, mu);
        match target.below(t, f, value) {
            None => return projection_point(z, t, mu, idx, y, f, p),
            Some(true) => lo = lo.max(t),
            Some(false) => hi = hi.min(t),
        }
        let root = target.root(&seg);
        if root.is_finite() {
            let kept = idx
                .iter()
                .all(|&j| seg.keeps(pbar[j as usize], z[j as usize], root, true));
            if kept {
                // Past `since` the entries off the support stay off (the support only
                // shrinks); before it, one dropped on the way might be back.
                let outside_kept = if root >= since {
                    write_line(pbar, z, idx, &seg, root, p.as_deref_mut());
                    true
                } else {
                    kept_outside(pbar, z, idx, &seg, root, p.as_deref_mut())
                };
                if outside_kept {
                    let xi = (seg.var * root * root + seg.rest).max(0.0).sqrt();
                    let value = match p {
                        Some(p) => dot(p, z),
                        None => seg.za - root * seg.var,
                    };
                    return Point {
                        xi,
                        value,
                        slope: root / xi,
                    };
                }
                // An entry off the support would enter (rounding at the boundary): widen.
                since = f64::INFINITY;
            }
        }
        let next = if root > lo && root < hi && root != t {
            root
        } else if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            2.0 * t.max(lo).max(f64::MIN_POSITIVE)
        };
        if next == t || (hi.is_finite() && hi - lo <= 4.0 * f64::EPSILON * hi) {
            break;
        }
        t = next;
    }
    // The bracket closed to rounding without a confirmed support: its upper end.
    let t = if hi.is_finite() { hi } else { t };
    idx.clear();
    idx.extend(0..n as u32);
    let mut outside = 0.0;
    let mu = project(pbar, z, t, idx, y, &mut outside);
    let (_, f, _) = segment(pbar, z, outside, idx, y, mu);
    projection_point(z, t, mu, idx, y, f, p)
}

/// The projection at `t` (shift `mu`, support `idx` with `y` on it) as a point.
fn projection_point(
    z: &[f64],
    t: f64,
    mu: f64,
    idx: &[u32],
    y: &[f64],
    f: f64,
    p: Option<&mut [f64]>,
) -> Point {
    let xi = f.max(0.0).sqrt();
    let value = match p {
        Some(p) => {
            p.iter_mut().for_each(|x| *x = 0.0);
            for (&j, &v) in idx.iter().zip(y) {
                p[j as usize] = (v - mu).max(0.0);
            }
            dot(p, z)
        }
        None => idx
            .iter()
            .zip(y)
            .map(|(&j, &v)| z[j as usize] * (v - mu).max(0.0))
            .sum(),
    };
    Point {
        xi,
        value,
        slope: t / xi,
    }
}

fn solve_row(psi: f64, pbar: &[f64], z: &[f64], p: &mut [f64], scr: &mut Scratch) -> f64 {
    let n = pbar.len();
    if psi == 0.0 || n == 1 {
        p.copy_from_slice(pbar);
        return dot(p, z);
    }
    let psi2 = psi * psi;
    let m = moments(pbar, z);
    if m.end_distance2() <= psi2 {
        m.write_end(pbar, z, p);
        return dot(p, z);
    }
    // A start: the root of the quadratic of pbar's own support.
    let start = if m.var_support > 0.0 {
        psi / m.var_support.sqrt()
    } else {
        psi / (m.zmax - m.zmin)
    };
    path_root(pbar, z, Target::Distance(psi2), start, Some(p), scr).value
}

impl Moments {
    /// `||e - pbar||^2` for the end of the path `e`: pbar projected onto the simplex over
    /// `argmin z`.
    fn end_distance2(&self) -> f64 {
        let share = (1.0 - self.mass_min) / self.k_min;
        (1.0 - self.mass_min) * share + self.sq_above
    }

    fn write_end(&self, pbar: &[f64], z: &[f64], p: &mut [f64]) {
        let share = (1.0 - self.mass_min) / self.k_min;
        for j in 0..pbar.len() {
            p[j] = if z[j] == self.zmin {
                pbar[j] + share
            } else {
                0.0
            };
        }
    }
}

/// One row's L2 response for s-rectangular sets: `q(xi) = min { p . z : ||p - pbar||_2 <=
/// xi }` and its inverse `phi(u) = min { ||p - pbar||_2 : p . z <= u }`, both read off the
/// projection path (convex and decreasing; `phi` is linear near `u = pbar . z`, with slope
/// `1 / sqrt(V)` for the variance `V` of `z` on the path's first support).
pub(crate) struct L2Row<'a> {
    pbar: &'a [f64],
    z: &'a [f64],
    m: Moments,
    nominal: f64,
    /// [`L2Row::first_slope`], once computed.
    first: std::cell::Cell<f64>,
}

impl<'a> L2Row<'a> {
    pub(crate) fn new(pbar: &'a [f64], z: &'a [f64]) -> Self {
        L2Row {
            pbar,
            z,
            m: moments(pbar, z),
            nominal: dot(pbar, z),
            first: std::cell::Cell::new(f64::NAN),
        }
    }

    /// `pbar . z`.
    pub(crate) fn nominal(&self) -> f64 {
        self.nominal
    }

    /// `min z` and the budget at which the path reaches it.
    pub(crate) fn end(&self) -> (f64, f64) {
        (self.m.zmin, self.m.end_distance2().max(0.0).sqrt())
    }

    /// The point of the path with value `u` (`min z < u < pbar . z`).
    pub(crate) fn at_value(&self, u: f64) -> Point {
        let start = if self.m.var_support > 0.0 {
            (self.nominal - u) / self.m.var_support
        } else {
            (self.nominal - u) / (self.m.zmax - self.m.zmin)
        };
        SCRATCH.with(|s| {
            path_root(
                self.pbar,
                self.z,
                Target::Value(u),
                start,
                None,
                &mut s.borrow_mut(),
            )
        })
    }

    /// The point of the path with `t / ||p(t) - pbar|| = s` (`s` above the first support's
    /// `1 / sqrt(V)`, [`L2Row::first_slope`]).
    pub(crate) fn at_slope(&self, s: f64) -> Point {
        let start = 0.5 * s * self.end().1;
        SCRATCH.with(|sc| {
            path_root(
                self.pbar,
                self.z,
                Target::Slope(s),
                start,
                None,
                &mut sc.borrow_mut(),
            )
        })
    }

    /// `1 / sqrt(V)` for the path's first support `K0` (the limit of the projection's support as
    /// `t -> 0+`): pbar's support and the entries outside it with `z` below the mean of `z` on
    /// `K0`, found as Michelot's passes find a projection's (start from every entry below the
    /// mean over pbar's support, drop those at or above the new mean, until none drops).
    pub(crate) fn first_slope(&self) -> f64 {
        if self.first.get().is_nan() {
            self.first.set(self.compute_first_slope());
        }
        self.first.get()
    }

    fn compute_first_slope(&self) -> f64 {
        let (pbar, z) = (self.pbar, self.z);
        let (mut k, mut sum) = (0.0, 0.0);
        for (&p, &x) in pbar.iter().zip(z) {
            if p > 0.0 {
                k += 1.0;
                sum += x;
            }
        }
        let base_k = k;
        let base_sum = sum;
        let mut mean = sum / k;
        loop {
            let (mut kk, mut ss) = (base_k, base_sum);
            for (&p, &x) in pbar.iter().zip(z) {
                if p == 0.0 && x < mean {
                    kk += 1.0;
                    ss += x;
                }
            }
            let next = ss / kk;
            if next.partial_cmp(&mean) != Some(std::cmp::Ordering::Less) {
                break;
            }
            mean = next;
        }
        let var: f64 = pbar
            .iter()
            .zip(z)
            .filter(|&(&p, &x)| p > 0.0 || x < mean)
            .map(|(_, &x)| (x - mean) * (x - mean))
            .sum();
        1.0 / var.sqrt()
    }
}
