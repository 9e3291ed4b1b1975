//! The symmetric Gauss-Seidel preconditioner in the upwind order: the splitting of `K` by
//! position in the order, built in parallel blocks, and the sweep.
use crate::csr::Csr;
use crate::kernels::ordered_bits;
use rayon::prelude::*;

/// Positions per parallel block when the Gauss-Seidel splitting is built.
pub(super) const SPLIT_BLOCK: usize = 4096;

/// One half of a block's split rows: entries `(state, gamma * K)`, each row's end.
#[derive(Debug, Default)]
pub(super) struct Half {
    pub(super) states: Vec<u32>,
    pub(super) coef: Vec<f64>,
    pub(super) ends: Vec<u32>,
}

impl Half {
    /// Room for `n` entries (written by index, then truncated), in `self`'s allocations.
    fn resized(&mut self, n: usize) {
        self.states.clear();
        self.states.resize(n, 0);
        self.coef.clear();
        self.coef.resize(n, 0.0);
        self.ends.clear();
    }

    fn truncate(&mut self, n: usize) {
        self.states.truncate(n);
        self.coef.truncate(n);
    }

    /// Row `o` of the block: `acc + sum gamma K(s, s') y(s')` over its entries, in order.
    #[inline]
    fn row_sum(&self, o: usize, mut acc: f64, y: &[f64]) -> f64 {
        let lo = if o == 0 { 0 } else { self.ends[o - 1] as usize };
        let hi = self.ends[o] as usize;
        for (&c, &g) in self.states[lo..hi].iter().zip(&self.coef[lo..hi]) {
            acc += g * y[c as usize];
        }
        acc
    }
}

/// The split rows of a block of [`SPLIT_BLOCK`] positions, towards earlier and later
/// positions, and their inverted diagonals. Kept per block (a join into one matrix would cost
/// as much as the split).
#[derive(Debug, Default)]
pub(super) struct Split {
    pub(super) lower: Half,
    pub(super) upper: Half,
    pub(super) inv_diag: Vec<f64>,
}

/// The split rows of the states at positions `first..` (`states`, in order): entries towards
/// earlier positions into `lower`, the others into `upper`, the diagonal apart. Without
/// branches on the side: which side an entry of the upwind order falls on is a coin toss for
/// the branch predictor. `part` is an earlier block whose allocations are reused.
fn split_block(
    k: &Csr,
    gamma: f64,
    pos: &[u32],
    first: usize,
    states: &[u32],
    mut part: Split,
) -> Split {
    let row = |s: u32| {
        (
            k.indptr[s as usize] as usize,
            k.indptr[s as usize + 1] as usize,
        )
    };
    let nnz: usize = states.iter().map(|&s| row(s).1 - row(s).0).sum();
    part.lower.resized(nnz);
    part.upper.resized(nnz);
    part.inv_diag.clear();
    part.inv_diag.reserve(states.len());
    let (mut nl, mut nu) = (0, 0);
    for (o, &s) in states.iter().enumerate() {
        let i = first + o;
        let (lo, hi) = row(s);
        let mut diag = 1.0;
        for (&c, &p) in k.indices[lo..hi].iter().zip(&k.data[lo..hi]) {
            let g = gamma * p;
            let on_diag = c == s;
            diag -= if on_diag { g } else { 0.0 };
            let earlier = (pos[c as usize] as usize) < i;
            // Written to both sides; only the side it belongs to keeps it.
            part.lower.states[nl] = c;
            part.lower.coef[nl] = g;
            part.upper.states[nu] = c;
            part.upper.coef[nu] = g;
            nl += (earlier & !on_diag) as usize;
            nu += (!earlier & !on_diag) as usize;
        }
        part.inv_diag.push(1.0 / diag);
        part.lower.ends.push(nl as u32);
        part.upper.ends.push(nu as u32);
    }
    part.lower.truncate(nl);
    part.upper.truncate(nu);
    part
}

/// One symmetric Gauss-Seidel sweep for `(I - gamma K) y = z` in a fixed order of the states
/// (forward, then backward): `M = (I - gamma (D + L)) (I - gamma D)^{-1} (I - gamma (D + U))`,
/// `L` the entries towards states earlier in the order, `U` towards later ones. The backward
/// half catches the slip against the flow, which saves GMRES more products than it costs.
pub(super) struct GaussSeidel {
    pub(super) order: Vec<u32>,
    pub(super) blocks: Vec<Split>,
}

impl GaussSeidel {
    /// The order is `priority` descending, then `ties` ascending (none where empty), then by
    /// state index (a unique order). `spare`: an earlier splitting's blocks, whose allocations
    /// are reused.
    pub(super) fn new(
        k: &Csr,
        gamma: f64,
        priority: &[f64],
        ties: &[u32],
        previous: &[u32],
        mut spare: Vec<Split>,
    ) -> Self {
        let n = k.n_rows;
        let tie = |i: u32| ties.get(i as usize).copied().unwrap_or(0);
        let key = |i: u32| (!ordered_bits(priority[i as usize]), tie(i), i);
        let keyed: Vec<(u64, u32, u32)> = if previous.len() == n {
            let mut keyed: Vec<_> = previous.par_iter().map(|&i| key(i)).collect();
            keyed.par_sort();
            keyed
        } else {
            let mut keyed: Vec<_> = (0..n as u32).into_par_iter().map(key).collect();
            keyed.par_sort_unstable();
            keyed
        };
        let order: Vec<u32> = keyed.into_iter().map(|(_, _, i)| i).collect();
        let mut pos = vec![0u32; n];
        for (i, &s) in order.iter().enumerate() {
            pos[s as usize] = i as u32;
        }
        spare.resize_with(n.div_ceil(SPLIT_BLOCK), Split::default);
        let blocks: Vec<Split> = order
            .par_chunks(SPLIT_BLOCK)
            .zip(spare)
            .enumerate()
            .map(|(blk, (states, part))| {
                split_block(k, gamma, &pos, blk * SPLIT_BLOCK, states, part)
            })
            .collect();
        GaussSeidel { order, blocks }
    }

    /// `y = M^{-1} z`: forward `(I - gamma (D + L)) y = z`, then backward.
    pub(super) fn apply(&self, z: &[f64], y: &mut [f64]) {
        let mut i = 0;
        for part in &self.blocks {
            for (o, &inv) in part.inv_diag.iter().enumerate() {
                let s = self.order[i] as usize;
                y[s] = part.lower.row_sum(o, z[s], y) * inv;
                i += 1;
            }
        }
        // y <- (D - U)^{-1} D y, backwards.
        for part in self.blocks.iter().rev() {
            for (o, &inv) in part.inv_diag.iter().enumerate().rev() {
                i -= 1;
                let s = self.order[i] as usize;
                y[s] = part.upper.row_sum(o, y[s] / inv, y) * inv;
            }
        }
    }
}
