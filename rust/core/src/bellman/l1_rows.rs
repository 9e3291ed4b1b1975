//! L1 rows: dense, sparse and short sparse rows by the oracle's greedy walk in the sweep's
//! order, and the kernels they record.
use super::v_key;
use super::walk::take_blocks_from_top;
use super::walk::WALK_BLOCK;
use super::Dest;
use super::Moves;
use super::RowGreedy;
use super::Scratch;
use super::Sweep;
use super::SHORT_ROW;
use crate::kernels::ordered_bits;
use crate::kernels::short_row_extremes;
use crate::kernels::store_pair;
use crate::model::RowView;
use crate::model::Support;
use crate::oracle::moved_mass;
use crate::oracle::take_from_top;

impl<'m, 'v> Sweep<'m, 'v> {
    /// `p` is the row's `S` probabilities, `pv` their expectation of `v`.
    pub(super) fn dense_row(
        &self,
        p: &[f64],
        pv: f64,
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let n = self.model.n_states;
        let base = row * n;
        let g = self.model.gamma;
        let trans = self.trans;
        let t = |j: usize| {
            if trans {
                self.model.reward_trans(self.w, base + j)
            } else {
                0.0
            }
        };
        let z = |j: usize| t(j) + g * self.v[j];
        let mut value = g * pv;
        if trans {
            value += (0..n).map(|j| p[j] * t(j)).sum::<f64>();
        }
        if psi == 0.0 {
            return value;
        }
        let order: &[u32] = if self.per_row_sort {
            scr.order.clear();
            scr.order.extend(0..n as u32);
            let zs: Vec<f64> = (0..n).map(z).collect();
            scr.order.sort_unstable_by(|&i, &j| {
                zs[i as usize].total_cmp(&zs[j as usize]).then(i.cmp(&j))
            });
            &scr.order
        } else {
            &self.order
        };
        // The destination's position in the order: the lowest state, or the lowest in the
        // row's support.
        let dest_at = match self.model.support {
            Support::Simplex => 0,
            Support::Nominal => order
                .iter()
                .position(|&j| p[j as usize] > 0.0)
                .expect("a distribution has a positive entry"),
        };
        let dest = order[dest_at] as usize;
        let eps = moved_mass(psi, p[dest]);
        value += eps * z(dest);
        let mut rest = eps;
        let mut unvisited = order;
        if !self.z_in_order.is_empty() {
            // Whole blocks first (they stay above the destination), then state by state.
            let removed = &mut scr.moves.removed;
            let (left, hi, taken) =
                take_blocks_from_top(p, order, &self.z_in_order, dest_at + 1, eps, |lo, m| {
                    if record {
                        for i in (0..WALK_BLOCK).rev() {
                            if m[i] > 0.0 {
                                removed.push((order[lo + i], m[i]));
                            }
                        }
                    }
                });
            value -= taken;
            (rest, unvisited) = (left, &order[..hi]);
        }
        let top_down = unvisited.iter().rev().map(|&j| (j as usize, p[j as usize]));
        if !trans && !record {
            // The common case in a loop of its own: nothing recorded, `z` read from `v` alone.
            take_from_top(rest, dest, top_down, |j, amount| {
                value -= amount * (0.0 + g * self.v[j])
            });
            return value;
        }
        let removed = &mut scr.moves.removed;
        take_from_top(rest, dest, top_down, |j, amount| {
            value -= amount * z(j);
            if record {
                removed.push((j as u32, amount));
            }
        });
        if record {
            scr.moves.dest = (dest as u32, eps);
        }
        value
    }

    /// A sparse row of L1 (or a nominal row whose reward depends on the next state).
    pub(super) fn sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        if psi == 0.0 || self.per_row_sort {
            return self.sparse_row_by_z(cols, vals, lo, psi, scr, record);
        }
        if cols.len() <= SHORT_ROW {
            return self.short_sparse_row(cols, vals, psi, scr, record);
        }
        // z = gamma v (rows that read the shared order have no reward on s'); keys ordered
        // like the shared sort of v, whose ties go by state index because a row's columns
        // are sorted, with the position in the low bits.
        let g = self.model.gamma;
        let keys = &mut scr.wide_keys;
        keys.clear();
        let mut value = 0.0;
        for (k, (&c, &p)) in cols.iter().zip(vals).enumerate() {
            let x = self.v[c as usize];
            value += p * x;
            keys.push(v_key(x, k));
        }
        keys.sort_unstable();
        let first = keys[0] as u32 as usize;
        let top_down = keys.iter().rev().map(|&key| key as u32 as usize);
        let z = |k: usize| g * self.v[cols[k] as usize];
        let greedy = RowGreedy::new(cols, vals, z, first, psi);
        let value = g * value;
        self.sparse_greedy(greedy, value, top_down, &mut scr.moves, record)
    }

    /// A short sparse row against the shared order, held on the stack: its values are
    /// gathered as the nominal sweep gathers them, its extremes found side by side
    /// ([`crate::kernels::extremes`]), and the walk usually stops after the highest state or
    /// one more, found
    /// by a scan of their order's keys.
    pub(super) fn short_sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let n = cols.len();
        let (cols, vals) = (&cols[..n], &vals[..n]);
        let mut x = [0.0; SHORT_ROW];
        let value = self.gather_short(cols, vals, &mut x);
        let value = g * value;
        let (first, top) = short_row_extremes(&x, n);
        let dest = self.short_row_dest(cols, vals, first, x[first]);
        // Keys in the order's rule, made when the walk goes past the highest state; a
        // finite v never maps to 0, so 0 marks a position already taken.
        let mut bits = [0u64; SHORT_ROW];
        let (mut next, mut made) = (Some(top), false);
        // The closure holds references: the arrays are not copied into it.
        let (bits, xs) = (&mut bits, &x);
        let top_down = std::iter::from_fn(move || {
            if let Some(top) = next.take() {
                return Some(top);
            }
            if !made {
                for (b, &x) in bits.iter_mut().zip(&xs[..n]) {
                    *b = ordered_bits(x);
                }
                (bits[top], made) = (0, true);
            }
            let (mut at, mut high) = (0, 0);
            for (k, &b) in bits[..n].iter().enumerate() {
                if b >= high {
                    (at, high) = (k, b);
                }
            }
            if high == 0 {
                return None;
            }
            bits[at] = 0;
            Some(at)
        });
        let z = |k: usize| g * x[k];
        let walk = (cols, vals, psi, record);
        self.walk_to(dest, walk, value, top_down, z, &mut scr.moves)
    }

    /// `pbar . v` over a short row, summed in order, with `v` at its states into `x`, the
    /// last repeated once where the row's length is odd ([`crate::kernels::extremes`] reads
    /// pairs). On x86-64 each pair goes in with one 16-byte store: two 8-byte stores that a
    /// 16-byte load then reads cannot be forwarded to it, a stall on every short row.
    #[inline]
    pub(super) fn gather_short(&self, cols: &[u32], vals: &[f64], x: &mut [f64; SHORT_ROW]) -> f64 {
        let n = cols.len();
        let mut value = 0.0;
        let mut k = 0;
        while k < n {
            let a = self.v[cols[k] as usize];
            value += vals[k] * a;
            let b = match cols.get(k + 1) {
                Some(&c) => {
                    let b = self.v[c as usize];
                    value += vals[k + 1] * b;
                    b
                }
                None => a,
            };
            let two: &mut [f64; 2] = (&mut x[k..k + 2]).try_into().expect("a pair");
            store_pair(two, a, b);
            k += 2;
        }
        value
    }

    /// Where a short row's greedy moves its mass: the simplex support's lowest state when
    /// the row does not store it, else the row's lowest position `first` (value `low`).
    pub(super) fn short_row_dest(
        &self,
        cols: &[u32],
        vals: &[f64],
        first: usize,
        low: f64,
    ) -> Dest {
        let g = self.model.gamma;
        let lowest = self.v[self.lowest as usize];
        // A row that stores the lowest state has its value as its own lowest.
        let stored = low == lowest && cols.binary_search(&self.lowest).is_ok();
        match self.model.support {
            Support::Simplex if !stored => Dest {
                pos: usize::MAX,
                state: self.lowest,
                mass: 0.0,
                z: g * lowest,
            },
            _ => Dest {
                pos: first,
                state: cols[first],
                mass: vals[first],
                z: g * low,
            },
        }
    }

    /// A sparse row whose entries are sorted by their own z (rewards on the next state, or
    /// budget 0, where only the value is needed).
    pub(super) fn sparse_row_by_z(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let zs = &mut scr.z;
        zs.clear();
        zs.extend((0..cols.len()).map(|k| {
            let t = if self.trans {
                self.model.reward_trans(self.w, lo + k)
            } else {
                0.0
            };
            t + g * self.v[cols[k] as usize]
        }));
        let value: f64 = vals.iter().zip(zs.iter()).map(|(p, z)| p * z).sum();
        if psi == 0.0 {
            return value;
        }
        let pos = &mut scr.pos;
        pos.clear();
        pos.extend(0..cols.len() as u32);
        pos.sort_unstable_by(|&i, &j| {
            let (i, j) = (i as usize, j as usize);
            zs[i].total_cmp(&zs[j]).then(cols[i].cmp(&cols[j]))
        });
        let first = pos[0] as usize;
        let top_down = pos.iter().rev().map(|&k| k as usize);
        let z = |k: usize| zs[k];
        let greedy = RowGreedy::new(cols, vals, z, first, psi);
        self.sparse_greedy(greedy, value, top_down, &mut scr.moves, record)
    }

    /// The L1 greedy on a sparse row: nature moves `psi / 2` of mass (at most what the
    /// destination lacks) to the destination from the positions of `top_down` (decreasing z).
    pub(super) fn sparse_greedy(
        &self,
        row: RowGreedy<'_, impl Fn(usize) -> f64>,
        value: f64,
        top_down: impl Iterator<Item = usize>,
        moves: &mut Moves,
        record: bool,
    ) -> f64 {
        let RowGreedy {
            cols,
            vals,
            z,
            first,
            psi,
        } = row;
        let g = self.model.gamma;
        let stored = Dest {
            pos: first,
            state: cols[first],
            mass: vals[first],
            z: z(first),
        };
        // The destination: a stored position, or (simplex support) a state off the pattern.
        let dest = match self.model.support {
            Support::Nominal => stored,
            Support::Simplex => {
                // The smallest z off the pattern is that of the first unstored state in the
                // order of v (its reward part is 0): at most `cols.len() + 1` probes.
                let off = if self.per_row_sort {
                    self.order
                        .iter()
                        .find(|&&s| cols.binary_search(&s).is_err())
                        .filter(|&&s| g * self.v[s as usize] < z(first))
                } else {
                    Some(&self.lowest).filter(|&&s| cols.binary_search(&s).is_err())
                };
                match off {
                    Some(&s) => Dest {
                        pos: usize::MAX,
                        state: s,
                        mass: 0.0,
                        z: g * self.v[s as usize],
                    },
                    None => stored,
                }
            }
        };
        self.walk_to(dest, (cols, vals, psi, record), value, top_down, z, moves)
    }

    /// The L1 greedy's walk once its destination is known: `eps` of mass to `dest`, taken
    /// from the positions of `top_down`; `value` is `pbar . z`, and the result the row's.
    pub(super) fn walk_to(
        &self,
        dest: Dest,
        (cols, vals, psi, record): (&[u32], &[f64], f64, bool),
        mut value: f64,
        top_down: impl Iterator<Item = usize>,
        z: impl Fn(usize) -> f64,
        moves: &mut Moves,
    ) -> f64 {
        let eps = moved_mass(psi, dest.mass);
        value += eps * dest.z;
        let top_down = top_down.map(|k| (k, vals[k]));
        take_from_top(eps, dest.pos, top_down, |k, amount| {
            value -= amount * z(k);
            if record {
                moves.removed.push((cols[k], amount));
            }
        });
        if record {
            moves.dest = (dest.state, eps);
        }
        value
    }

    /// The worst-case distribution of `row` (sorted by state), scaled by `weight`, appended
    /// to `out`; returns the row's q-value.
    pub(super) fn push_row_kernel(
        &self,
        row: usize,
        psi: f64,
        weight: f64,
        scr: &mut Scratch,
        out: &mut Vec<(u32, f64)>,
    ) -> f64 {
        let q = self.row_at(row, psi, scr, true);
        let start = out.len();
        if self.uses_set(psi) {
            out.extend(scr.minimiser.iter().map(|&(j, x)| (j, weight * x)));
            return q;
        }
        match self.model.row_view(row) {
            RowView::Dense(p) => {
                out.extend(p.iter().enumerate().map(|(j, &x)| (j as u32, weight * x)));
                let seg = &mut out[start..];
                seg[scr.moves.dest.0 as usize].1 += weight * scr.moves.dest.1;
                for &(j, amount) in &scr.moves.removed {
                    seg[j as usize].1 -= weight * amount;
                }
            }
            RowView::Sparse { cols, vals, .. } => {
                out.extend(cols.iter().zip(vals).map(|(&c, &x)| (c, weight * x)));
                for &(j, amount) in &scr.moves.removed {
                    let k = cols.binary_search(&j).expect("removed from a stored entry");
                    out[start + k].1 -= weight * amount;
                }
                let (dest, eps) = scr.moves.dest;
                if eps > 0.0 {
                    match cols.binary_search(&dest) {
                        Ok(k) => out[start + k].1 += weight * eps,
                        Err(k) => out.insert(start + k, (dest, weight * eps)),
                    }
                }
            }
        }
        q
    }
}
