//! The L1 ball `||p - pbar||_1 <= psi`: the oracle's greedy.
use super::InnerProblem;
use crate::kernels::dot;
use crate::oracle::moved_mass;
use crate::oracle::take_from_top;
/// `||p - pbar||_1 <= psi`.
#[derive(Clone, Copy, Debug)]
pub struct L1 {
    pub psi: f64,
}

impl InnerProblem for L1 {
    fn uses_order(&self) -> bool {
        true
    }

    fn solve(&self, pbar: &[f64], z: &[f64], order: &[u32], p: &mut [f64]) -> f64 {
        p.copy_from_slice(pbar);
        let dest = order[0] as usize;
        let eps = moved_mass(self.psi, pbar[dest]);
        p[dest] += eps;
        take_from_top(
            eps,
            dest,
            order.iter().rev().map(|&j| (j as usize, pbar[j as usize])),
            |j, amount| p[j] -= amount,
        );
        dot(p, z)
    }
}
