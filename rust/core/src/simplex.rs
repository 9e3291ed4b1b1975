//! Euclidean projection on the probability simplex, row by row, and the Polyak-sized projected
//! step of the epigraph method's first-order inner loop (Python's `rcmdp.algorithms.epirc`).
//! A leaf: it uses nothing of the crate but its errors.
//!
//! The arithmetic is numpy's, operation for operation (sort-based projection, Held, Wolfe &
//! Crowder 1974; numpy's pairwise summation for the gain), so that a step computed here is bit
//! for bit the one the package computed in numpy before: the learners' results do not move.
use crate::error::{Error, Result};

/// Projects every row (of length `a`) of `y` on the simplex, in place. Each row is first
/// shifted by its maximum (the projection does not change along `(1, ..., 1)`): near
/// gamma = 1 the steps reach 1e16, where `tau` from the raw row loses the 0.5 that separates
/// two equal entries. `sorted` is scratch of length `a`.
fn project_rows(y: &mut [f64], a: usize, sorted: &mut [f64]) {
    for row in y.chunks_exact_mut(a) {
        let top = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for v in row.iter_mut() {
            *v -= top;
        }
        sorted.copy_from_slice(row);
        sorted.sort_unstable_by(|u, v| v.total_cmp(u));
        // tau from the last prefix whose mean condition holds (numpy: `rho`).
        let (mut css, mut tau) = (0.0, 0.0);
        for (k, &u) in sorted.iter().enumerate() {
            css += u;
            let shifted = css - 1.0;
            if u - shifted / (k + 1) as f64 > 0.0 {
                tau = shifted / (k as f64 + 1.0);
            }
        }
        for v in row.iter_mut() {
            let d = *v - tau;
            *v = if d >= 0.0 || d.is_nan() { d } else { 0.0 }; // numpy's maximum, -0.0 kept
        }
    }
}

/// The projection of every row of `y` (`n` rows of `a` entries, row-major) on the simplex.
pub fn project_simplex(y: &[f64], a: usize) -> Result<Vec<f64>> {
    if a == 0 || y.len() % a != 0 {
        return Err(Error::invalid(
            "y",
            format!("expected rows of {a} entries, got {} values", y.len()),
        ));
    }
    let mut out = y.to_vec();
    project_rows(&mut out, a, &mut vec![0.0; a]);
    Ok(out)
}

/// numpy's pairwise sum of a contiguous array (`np.sum`): blocks of 8 partial sums up to 128
/// values, halves above, started from 0.
fn pairwise_sum(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 8 {
        return x.iter().fold(0.0, |acc, v| acc + v);
    }
    if n <= 128 {
        let mut r = [0.0; 8];
        r.copy_from_slice(&x[..8]);
        let whole = n - n % 8;
        for block in x[8..whole].chunks_exact(8) {
            for (acc, v) in r.iter_mut().zip(block) {
                *acc += v;
            }
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for v in &x[whole..] {
            res += v;
        }
        return res;
    }
    let half = n / 2 - (n / 2) % 8;
    pairwise_sum(&x[..half]) + pairwise_sum(&x[half..])
}

/// The inputs of one projected step on an `n x a` policy (row-major slices).
pub struct PolyakStep<'a> {
    /// The policy, every row on the simplex.
    pub pi: &'a [f64],
    /// The step's direction (the gradient `x q`, or `q`).
    pub direction: &'a [f64],
    /// The occupancy `x` (length `n`) and the action values `q` of the first-order gain
    /// `sum_s x(s) (pi'(s) - pi(s)) . q(s)`.
    pub x: &'a [f64],
    pub q: &'a [f64],
    /// Actions per state.
    pub a: usize,
}

impl PolyakStep<'_> {
    fn check(&self) -> Result<()> {
        let n = self.x.len();
        let size = n.checked_mul(self.a);
        for (arg, v) in [
            ("pi", self.pi),
            ("direction", self.direction),
            ("q", self.q),
        ] {
            if self.a == 0 || Some(v.len()) != size {
                return Err(Error::invalid(
                    arg,
                    format!("expected {n} x {} values, got {}", self.a, v.len()),
                ));
            }
        }
        Ok(())
    }

    /// `project(pi + alpha * direction)` into `out`.
    fn moved(&self, alpha: f64, out: &mut [f64], sorted: &mut [f64]) {
        for ((o, p), d) in out.iter_mut().zip(self.pi).zip(self.direction) {
            *o = p + alpha * d;
        }
        project_rows(out, self.a, sorted);
    }

    /// The first-order gain of `p` over `pi`; `terms` is scratch.
    fn gain(&self, p: &[f64], terms: &mut [f64]) -> f64 {
        for (i, t) in terms.iter_mut().enumerate() {
            *t = self.x[i / self.a] * (p[i] - self.pi[i]) * self.q[i];
        }
        pairwise_sum(terms)
    }

    /// The projected step of size `alpha` in `[0, alpha_max]` whose gain first reaches
    /// `target` (bisection, `iterations` halvings), or the full step when even that gains
    /// at most `target`.
    pub fn solve(&self, target: f64, alpha_max: f64, iterations: usize) -> Result<Vec<f64>> {
        self.check()?;
        let mut out = vec![0.0; self.pi.len()];
        let mut terms = vec![0.0; self.pi.len()];
        let mut sorted = vec![0.0; self.a];
        self.moved(alpha_max, &mut out, &mut sorted);
        if self.gain(&out, &mut terms) <= target {
            return Ok(out);
        }
        let (mut lo, mut hi) = (0.0, alpha_max);
        for _ in 0..iterations {
            let mid = 0.5 * (lo + hi);
            self.moved(mid, &mut out, &mut sorted);
            if self.gain(&out, &mut terms) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.moved(hi, &mut out, &mut sorted);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_land_on_the_simplex_and_points_on_it_stay() {
        let y = [0.3, -2.0, 5.0, 1e16, 1e16, 0.0];
        let p = project_simplex(&y, 3).unwrap();
        for row in p.chunks(3) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            assert!(row.iter().all(|&v| v >= 0.0));
        }
        assert_eq!(&p[..3], &[0.0, 0.0, 1.0]);
        assert_eq!(&p[3..], &[0.5, 0.5, 0.0]);
        let inside = [0.25, 0.25, 0.5];
        assert_eq!(project_simplex(&inside, 3).unwrap(), inside.to_vec());
    }

    #[test]
    fn pairwise_sum_is_exact_on_integers() {
        for n in [0usize, 1, 7, 8, 9, 127, 128, 129, 1000] {
            let x: Vec<f64> = (0..n).map(|i| i as f64).collect();
            assert_eq!(pairwise_sum(&x), (n * n.saturating_sub(1) / 2) as f64);
        }
    }

    #[test]
    fn bad_shapes_name_the_argument() {
        assert!(project_simplex(&[1.0, 2.0, 3.0], 2).is_err());
        let step = PolyakStep {
            pi: &[1.0],
            direction: &[1.0, 0.0],
            x: &[1.0],
            q: &[1.0],
            a: 1,
        };
        let err = step.solve(0.1, 1.0, 30).unwrap_err();
        assert!(err.to_string().starts_with("direction:"), "{err}");
    }
}
