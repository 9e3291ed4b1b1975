//! Rows of one state that share their next states: one order for all of them.
use super::Scratch;
use super::SharedOrder;
use super::Sweep;
use super::PREFETCH_AHEAD;
use super::SHORT_ROW;
use crate::kernels::ordered_bits;
use crate::model::Ambiguity;
use crate::model::Kernel;
use crate::model::Support;
use crate::oracle::moved_mass;
use crate::policy::Policy;

impl<'m, 'v> Sweep<'m, 'v> {
    /// [`Sweep::best_actions`] one state at a time, each state's rows in their shared order
    /// where they have one. A loop of its own: the per-state test inside `best_actions`'s
    /// loop slowed the nominal sweep, which never has a shared order.
    pub(super) fn best_actions_in_shared_order(
        &self,
        s0: usize,
        values: &mut [f64],
        mut policy: Option<&mut [u32]>,
        scr: &mut Scratch,
    ) {
        let a_n = self.model.n_actions;
        let mut order = SharedOrder::default();
        for (i, value) in values.iter_mut().enumerate() {
            // The state's rows read `v` once: one hint a state, as far ahead as the rows'.
            self.prefetch_row((s0 + i) * a_n + PREFETCH_AHEAD);
            let shared = self.shared_short_order(s0 + i, &mut order);
            let mut best = (f64::NEG_INFINITY, 0u32);
            for a in 0..a_n {
                let row = (s0 + i) * a_n + a;
                let q = if shared {
                    self.row_in_shared_order(row, &order)
                } else {
                    self.row(row, scr, false)
                };
                if q > best.0 {
                    best = (q, a as u32);
                }
            }
            *value = best.0;
            if let Some(policy) = policy.as_deref_mut() {
                policy[i] = best.1;
            }
        }
    }

    /// Whether state `s`'s rows under a randomised `policy` share an order, which is then
    /// in `scr.shared` (a deterministic policy reads one row a state: nothing to share).
    pub(super) fn shares_rows_of(&self, policy: &Policy<'_>, s: usize, scr: &mut Scratch) -> bool {
        matches!(policy, Policy::Randomized(_))
            && self.shares_short_rows()
            && self.shared_short_order(s, &mut scr.shared)
    }

    /// Whether a state's rows may share one order of their stored states (robust L1 rows of
    /// `v` alone: [`Sweep::short_sparse_row`]'s case), where their patterns agree.
    pub(super) fn shares_short_rows(&self) -> bool {
        self.robust
            && !self.trans
            && matches!(self.model.ambiguity, Ambiguity::L1)
            && matches!(self.model.kernel, Kernel::Sparse { .. })
    }

    /// The order of [`Sweep::short_sparse_row`] for all of state `s`'s rows at once, into
    /// `order`, where they are short, robust and store the same states (a grid's actions
    /// reach the same neighbours with other probabilities): the values are read and ordered
    /// once instead of once a row. Returns whether they do.
    pub(super) fn shared_short_order(&self, s: usize, order: &mut SharedOrder) -> bool {
        let Kernel::Sparse {
            indptr, indices, ..
        } = self.model.kernel
        else {
            return false;
        };
        let a_n = self.model.n_actions;
        let lo = indptr[s * a_n] as usize;
        let n = indptr[s * a_n + 1] as usize - lo;
        if n == 0 || n > SHORT_ROW || self.model.psi(s * a_n) == 0.0 {
            return false;
        }
        let cols = &indices[lo..lo + n];
        for row in s * a_n + 1..(s + 1) * a_n {
            let start = indptr[row] as usize;
            if indptr[row + 1] as usize - start != n || self.model.psi(row) == 0.0 {
                return false;
            }
            // A hand loop: `memcmp` costs more than these few entries.
            #[allow(clippy::needless_range_loop)]
            for k in 0..n {
                if indices[start + k] != cols[k] {
                    return false;
                }
            }
        }
        order.n = n;
        let mut bits = [0u64; SHORT_ROW];
        let mut stores_lowest = false;
        #[allow(clippy::needless_range_loop)] // `k` is a position in three arrays
        for k in 0..n {
            order.x[k] = self.v[cols[k] as usize];
            bits[k] = ordered_bits(order.x[k]);
            stores_lowest |= cols[k] == self.lowest;
        }
        // Decreasing value, the last of equal values first (the scans' order of
        // `short_sparse_row`): each position's rank counts the entries that precede it.
        // Branch-free compares; an insertion sort mispredicts on random keys.
        let bits = &bits[..n];
        for (k, &b) in bits.iter().enumerate() {
            let before = bits[..k].iter().map(|&x| (x > b) as u8).sum::<u8>();
            let after = bits[k + 1..].iter().map(|&x| (x >= b) as u8).sum::<u8>();
            order.top_down[(before + after) as usize] = k as u8;
        }
        // The lowest value's first position comes last.
        order.first = order.top_down[n - 1] as usize;
        // The simplex support's destination off the pattern, as in `sparse_greedy`.
        order.off_pattern = match self.model.support {
            Support::Simplex if !stores_lowest => {
                Some(self.model.gamma * self.v[self.lowest as usize])
            }
            _ => None,
        };
        true
    }

    /// [`Sweep::row`] (not recorded) of a row whose state's rows share `order`: the same
    /// sums as [`Sweep::short_sparse_row`] and [`Sweep::sparse_greedy`].
    pub(super) fn row_in_shared_order(&self, row: usize, order: &SharedOrder) -> f64 {
        self.row_in_shared_order_with(row, order, |_, _| {}).0
    }

    /// [`Sweep::row_in_shared_order`], calling `taken(position, amount)` for each stored
    /// state that loses mass; also returns where the mass goes: its position (`usize::MAX`
    /// off the pattern) and amount.
    #[inline(always)]
    pub(super) fn row_in_shared_order_with(
        &self,
        row: usize,
        order: &SharedOrder,
        mut taken: impl FnMut(usize, f64),
    ) -> (f64, usize, f64) {
        let Kernel::Sparse { indptr, data, .. } = self.model.kernel else {
            unreachable!("shared orders are built for sparse rows")
        };
        let n = order.n;
        let lo = indptr[row] as usize;
        let vals = &data[lo..lo + n];
        let mut c = self.model.reward_sa(self.w, row);
        if !self.offset.is_empty() {
            c += self.offset[row / self.model.n_actions];
        }
        let g = self.model.gamma;
        let mut value = 0.0;
        for (p, x) in vals.iter().zip(&order.x[..n]) {
            value += p * x;
        }
        let mut value = g * value;
        let (dest_pos, dest_mass, dest_z) = match order.off_pattern {
            Some(z) => (usize::MAX, 0.0, z),
            None => {
                let f = order.first;
                (f, vals[f], g * order.x[f])
            }
        };
        let eps = moved_mass(self.model.psi(row), dest_mass);
        value += eps * dest_z;
        // `take_from_top` without its branches: every position, each taking what is left
        // of `eps` up to its mass (then nothing). The same amounts and the same sums, but
        // for a value of exactly -0 that a zero amount may turn into +0. Whether a state
        // still takes mass is random on a grid, and mispredicting it costs more than visiting
        // its few other states in vain.
        let mut rest = eps;
        for &k in &order.top_down[..n] {
            let k = k as usize;
            let mass = if k == dest_pos { 0.0 } else { vals[k] };
            let take = if mass < rest { mass } else { rest };
            rest = if mass < rest { rest - mass } else { 0.0 };
            value -= take * (g * order.x[k]);
            if take > 0.0 {
                taken(k, take);
            }
        }
        (c + value, dest_pos, eps)
    }

    /// The worst-case row of state `s` under a randomised `policy` whose actions' rows share
    /// `scr.shared`, appended to `out`; returns the policy's q-value. The rows have the same
    /// stored states and the same destination, so they add position by position, in the
    /// order of actions: the sums of [`Sweep::push_row_kernel`] merged by `merge_run`,
    /// without its searches, insertions and copies (RCPG's evaluations assemble many such
    /// kernels).
    pub(super) fn push_shared_kernel(
        &self,
        s: usize,
        policy: &Policy<'_>,
        scr: &Scratch,
        out: &mut Vec<(u32, f64)>,
    ) -> f64 {
        let Kernel::Sparse {
            indptr,
            indices,
            data,
        } = self.model.kernel
        else {
            unreachable!("shared orders are built for sparse rows")
        };
        let a_n = self.model.n_actions;
        let order = &scr.shared;
        let n = order.n;
        // The merged row so far: the stored states' entries and the destination's off the
        // pattern (None until a row moves mass there).
        let mut merged = [0.0; SHORT_ROW];
        let mut off: Option<f64> = None;
        let (mut any, mut total) = (false, 0.0);
        policy.for_actions(s, a_n, |a, w| {
            let row = s * a_n + a;
            let lo = indptr[row] as usize;
            let mut entries = [0.0; SHORT_ROW];
            for (e, &p) in entries.iter_mut().zip(&data[lo..lo + n]) {
                *e = w * p;
            }
            let (q, dest, eps) =
                self.row_in_shared_order_with(row, order, |k, amount| entries[k] -= w * amount);
            let mut off_row = None;
            if eps > 0.0 {
                match entries.get_mut(dest) {
                    Some(e) => *e += w * eps,
                    None => off_row = Some(w * eps),
                }
            }
            if any {
                for (m, e) in merged[..n].iter_mut().zip(&entries[..n]) {
                    *m += e;
                }
                off = match (off, off_row) {
                    (Some(m), Some(e)) => Some(m + e),
                    (m, e) => m.or(e),
                };
            } else {
                (merged, off, any) = (entries, off_row, true);
            }
            total += w * q;
        });
        if !any {
            return total;
        }
        let lo = indptr[s * a_n] as usize;
        let cols = &indices[lo..lo + n];
        let at = cols.partition_point(|&c| c < self.lowest);
        let entry = |k: usize| (cols[k], merged[k]);
        out.extend((0..at).map(entry));
        out.extend(off.map(|m| (self.lowest, m)));
        out.extend((at..n).map(entry));
        total
    }
}
