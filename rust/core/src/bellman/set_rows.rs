//! Rows of the sets other than L1 (weighted L1, intervals, KL, penalised KL): gathering a row's
//! candidates, dual and lane solves of several rows at once, dense and sparse rows.
use super::sparse_order;
use super::Candidates;
use super::Scratch;
use super::Sweep;
use super::PREFETCH_AHEAD;
use super::SHORT_ROW;
use crate::ambiguity::interval_values;
use crate::ambiguity::Burg;
use crate::ambiguity::InnerProblem;
use crate::ambiguity::Interval;
use crate::ambiguity::Kl;
use crate::ambiguity::KlPenalty;
use crate::ambiguity::WeightedL1;
use crate::ambiguity::DUAL_LANES;
use crate::ambiguity::INTERVAL_LANE_ROW;
use crate::ambiguity::KL_LANE_ROW;
use crate::ambiguity::L2;
use crate::kernels::ordered_bits;
use crate::model::Ambiguity;
use crate::model::Kernel;
use crate::model::RowView;
use crate::model::Support;
use std::mem::take;

impl<'m, 'v> Sweep<'m, 'v> {
    /// A row of a set other than L1: gathers the candidates (in increasing z where the set
    /// reads the order, from the shared sort when there is one) and solves the set's inner
    /// problem on them.
    pub(super) fn set_row(
        &self,
        view: RowView<'_>,
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let set = self.model.ambiguity;
        let sorted = !matches!(
            set,
            Ambiguity::Kl | Ambiguity::KlPenalty | Ambiguity::L2 | Ambiguity::Burg
        );
        let keeps_support = matches!(set, Ambiguity::Kl | Ambiguity::KlPenalty | Ambiguity::Burg);
        if let (RowView::Dense(p), false) = (view, self.gz.is_empty()) {
            // KL never leaves pbar's support, whatever the model's support says.
            if keeps_support || self.model.support == Support::Simplex {
                return self.dense_set_row(p, row, psi, scr, record);
            }
        }
        if let (RowView::Sparse { cols, vals, .. }, Ambiguity::Linf) = (view, set) {
            if self.model.support == Support::Nominal && !self.per_row_sort {
                return self.sparse_linf_row(cols, vals, psi, scr, record);
            }
        }
        let cand = &mut scr.cand;
        // Sparse rows in nominal support without per-transition rewards: the candidates are
        // the stored entries as they are (copied in tight loops) and `order` their ranks in
        // the shared order, sorted; other rows are gathered in increasing z.
        let in_place = match view {
            RowView::Sparse { cols, vals, lo } if !self.per_row_sort => {
                (self.model.support == Support::Nominal || !sorted).then_some((cols, vals, lo))
            }
            _ => None,
        };
        if let (Some((cols, vals, w)), false) = (self.dual_row(view, psi), record) {
            // The value alone needs no order of the row: its dual, read in place.
            let set = WeightedL1 { psi, w };
            if let Some(value) = self.sparse_value_by_dual(cols, vals, set, &mut scr.z) {
                return value;
            }
        }
        if let Some((cols, vals, lo)) = in_place {
            self.copy_sparse_row(cols, vals, lo, sorted, cand);
        } else {
            self.gather(view, row, psi, sorted, cand);
            if sorted && self.per_row_sort {
                cand.sort_by_z();
            }
        }
        let n = cand.states.len();
        cand.p.resize(n, 0.0);
        if cand.iota.len() < n {
            cand.iota = (0..n as u32).collect();
        }
        let order = if in_place.is_some() && sorted {
            &cand.order[..]
        } else {
            &cand.iota[..n]
        };
        let (pbar, z) = (&cand.pbar[..], &cand.z[..]);
        let p = &mut cand.p[..n];
        let value = match set {
            Ambiguity::WeightedL1(_) => WeightedL1 { psi, w: &cand.w }.solve(pbar, z, order, p),
            Ambiguity::Linf => Interval::Ball { psi }.solve(pbar, z, order, p),
            Ambiguity::Bounds { .. } => {
                let (lower, upper) = (&cand.lower[..], &cand.upper[..]);
                Interval::Bounds { lower, upper }.solve(pbar, z, order, p)
            }
            // Without recording, only the value (the same either way).
            Ambiguity::Kl if record => Kl { psi }.solve(pbar, z, order, p),
            Ambiguity::Kl => Kl { psi }.value(pbar, z, p),
            // `z = t + gamma v`: nature's penalty `gamma tau KL` is a temperature `gamma tau`.
            Ambiguity::KlPenalty => self.kl_penalty(psi).solve(pbar, z, order, p),
            Ambiguity::L2 => L2 { psi }.solve(pbar, z, order, p),
            Ambiguity::Burg => Burg { psi }.solve(pbar, z, order, p),
            Ambiguity::L1 => unreachable!("L1 rows take the greedy fast path"),
        };
        if record {
            scr.minimiser.clear();
            scr.minimiser.extend(
                cand.states
                    .iter()
                    .zip(cand.p.iter())
                    .filter(|e| *e.1 != 0.0 || self.keeps_zeros())
                    .map(|(&s, &x)| (s, x)),
            );
            if in_place.is_none() {
                scr.minimiser.sort_unstable_by_key(|e| e.0);
            }
        }
        value
    }

    /// A row whose value [`WeightedL1::value`] reads in place, when no minimiser is wanted:
    /// weighted L1 on a sparse row in nominal support without a per-transition reward (`z` is
    /// `gamma v` at the stored columns). Its columns, nominal probabilities and weights.
    pub(super) fn dual_row<'r>(
        &self,
        view: RowView<'r>,
        psi: f64,
    ) -> Option<(&'r [u32], &'r [f64], &'r [f64])>
    where
        'm: 'r,
    {
        match (view, self.model.ambiguity) {
            (RowView::Sparse { cols, vals, lo }, Ambiguity::WeightedL1(w))
                if self.uses_set(psi)
                    && !self.per_row_sort
                    && self.model.support == Support::Nominal =>
            {
                Some((cols, vals, &w[lo..lo + cols.len()]))
            }
            _ => None,
        }
    }

    /// A sparse KL or L-infinity row whose value a sweep may take from [`kl_values`] or
    /// [`interval_values`] beside others (no per-transition reward, budget above 0, no
    /// minimiser wanted): its columns and nominal probabilities (KL keeps `pbar`'s support,
    /// whatever the model's support; L-infinity rows in nominal support).
    pub(super) fn lane_row<'r>(&self, view: RowView<'r>, psi: f64) -> Option<(&'r [u32], &'r [f64])>
    where
        'm: 'r,
    {
        let nominal = self.model.support == Support::Nominal;
        match (view, self.model.ambiguity) {
            (RowView::Sparse { cols, vals, .. }, Ambiguity::Kl)
                if self.uses_set(psi) && !self.per_row_sort =>
            {
                Some((cols, vals))
            }
            (RowView::Sparse { cols, vals, .. }, Ambiguity::Linf)
                if self.uses_set(psi) && !self.per_row_sort && nominal =>
            {
                Some((cols, vals))
            }
            _ => None,
        }
    }

    /// The q-values of the `k <= L` rows from `first`, side by side, where they are short
    /// [`Sweep::dual_row`]s ([`weighted_l1_values`]) or short [`Sweep::lane_row`]s
    /// ([`kl_values`], [`interval_values`]); lane `i` is None where row `first + i` is not (a
    /// budget of 0, a long row) or where the weighted-L1 dual declined: that row then takes
    /// [`Sweep::row`]. None when fewer than two rows can take the lanes. The same values as
    /// [`Sweep::row`] bit for bit: the weighted-L1 lanes repeat the scalar solve, and short KL
    /// and L-infinity rows take the lanes either way.
    pub(super) fn dual_rows<const L: usize>(
        &self,
        first: usize,
        k: usize,
        lanes: &mut [[[f64; L]; SHORT_ROW]; 3],
        solve: impl FnOnce([f64; L], &[[f64; L]], &[[f64; L]], &[[f64; L]]) -> [Option<f64>; L],
    ) -> Option<[Option<f64>; L]> {
        if !self.side_by_side || !(2..=L).contains(&k) {
            return None;
        }
        let kl = matches!(self.model.ambiguity, Ambiguity::Kl);
        let linf = matches!(self.model.ambiguity, Ambiguity::Linf);
        let longest = SHORT_ROW.min(KL_LANE_ROW).min(INTERVAL_LANE_ROW);
        let mut rows = [(&[][..], &[][..], &[][..]); L];
        let mut psi = [0.0; L];
        // Lane `l` holds row `first + l` where bit `l` is set; the others repeat a row that
        // takes the lanes (any finite row will do).
        let (mut taken, mut n) = (0u32, 0);
        for l in 0..L {
            // Lanes past `k` repeat the last row.
            let row = first + l.min(k - 1);
            psi[l] = self.model.psi(row);
            let view = self.model.row_view(row);
            let lane_row = if kl || linf {
                // KL and L-infinity read no weights: the probabilities stand in for them
                // (copied; L-infinity's lanes hold 1 there instead, 0 in the padding).
                self.lane_row(view, psi[l])
                    .map(|(cols, vals)| (cols, vals, vals))
            } else {
                self.dual_row(view, psi[l])
            };
            match lane_row {
                Some(lane_row) if lane_row.0.len() <= longest => {
                    rows[l] = lane_row;
                    n = n.max(lane_row.0.len());
                    taken |= u32::from(l < k) << l;
                }
                _ => {}
            }
        }
        if taken.count_ones() < 2 {
            return None;
        }
        if taken != (1 << k) - 1 {
            let stand_in = taken.trailing_zeros() as usize;
            for l in (0..L).filter(|l| taken & 1 << l == 0) {
                (rows[l], psi[l]) = (rows[stand_in], psi[stand_in]);
            }
        }
        for row in first..first + k {
            self.prefetch_row(row + PREFETCH_AHEAD);
        }
        let (g, v) = (self.model.gamma, &self.v[..]);
        let [pbar, z, w] = lanes;
        let (pbar, z, w) = (&mut pbar[..n], &mut z[..n], &mut w[..n]);
        for (l, &(cols, vals, wts)) in rows.iter().enumerate() {
            let len = cols.len();
            let entries = cols.iter().zip(vals).zip(wts);
            for (((p, zj), wj), ((&c, &pj), &wt)) in pbar
                .iter_mut()
                .zip(z.iter_mut())
                .zip(w.iter_mut())
                .zip(entries)
            {
                (p[l], zj[l], wj[l]) = (pj, g * v[c as usize], if linf { 1.0 } else { wt });
            }
            // Padding: the first entry's z and w with pbar 0 (see `weighted_l1_values`), and
            // for L-infinity no room (`live = 0`, see `interval_values`).
            let (z0, w0) = (z[0][l], if linf { 0.0 } else { w[0][l] });
            for ((p, zj), wj) in pbar[len..].iter_mut().zip(&mut z[len..]).zip(&mut w[len..]) {
                (p[l], zj[l], wj[l]) = (0.0, z0, w0);
            }
        }
        let values = solve(psi, pbar, z, w);
        Some(std::array::from_fn(|l| {
            if taken & 1 << l == 0 {
                return None;
            }
            let mut c = self.model.reward_sa(self.w, first + l);
            if !self.offset.is_empty() {
                c += self.offset[(first + l) / self.model.n_actions];
            }
            values[l].map(|x| c + x)
        }))
    }

    /// [`WeightedL1::value`] on a sparse row's stored entries (`z = gamma v`, on the stack for
    /// short rows).
    pub(super) fn sparse_value_by_dual(
        &self,
        cols: &[u32],
        vals: &[f64],
        set: WeightedL1<'_>,
        buf: &mut Vec<f64>,
    ) -> Option<f64> {
        let g = self.model.gamma;
        let n = cols.len();
        if n <= SHORT_ROW {
            let mut z = [0.0; SHORT_ROW];
            for (zk, &c) in z.iter_mut().zip(cols) {
                *zk = g * self.v[c as usize];
            }
            return set.value(vals, &z[..n]);
        }
        buf.clear();
        buf.extend(cols.iter().map(|&c| g * self.v[c as usize]));
        set.value(vals, buf)
    }

    /// A dense row in simplex support against the shared sort: the set reads the row, `gamma u`
    /// and the shared order in place (no gathering).
    pub(super) fn dense_set_row(
        &self,
        pbar: &[f64],
        row: usize,
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let n = self.model.n_states;
        let p = &mut scr.cand.p;
        p.resize(n, 0.0);
        let (z, order) = (&self.gz[..], &self.order[..]);
        let shared = match (&self.shared_l1w, &self.shared_kl, self.model.ambiguity) {
            (Some(set), _, Ambiguity::WeightedL1(w)) => {
                Some(set.solve(psi, pbar, z, w, record.then_some(&mut p[..])))
            }
            (_, Some(set), Ambiguity::Kl) => set.solve(psi, pbar, z, record.then_some(&mut p[..])),
            _ => match &self.shared_tilt {
                Some(set) => set.solve(pbar, record.then_some(&mut p[..])),
                None => None,
            },
        };
        if let Some(value) = shared {
            if record {
                scr.minimiser.clear();
                scr.minimiser.extend(
                    p.iter()
                        .enumerate()
                        .filter(|e| *e.1 != 0.0)
                        .map(|(j, &x)| (j as u32, x)),
                );
            }
            return value;
        }
        let value = match self.model.ambiguity {
            Ambiguity::WeightedL1(w) => {
                let w = self.model.dense_weights(w, row);
                WeightedL1 { psi, w }.solve(pbar, z, order, p)
            }
            Ambiguity::Linf => Interval::Ball { psi }.solve(pbar, z, order, p),
            Ambiguity::Bounds { lower, upper } => {
                let rows = row * n..(row + 1) * n;
                let (lower, upper) = (&lower[rows.clone()], &upper[rows]);
                Interval::Bounds { lower, upper }.solve(pbar, z, order, p)
            }
            // Without recording, only the value (the same either way).
            Ambiguity::Kl if record => Kl { psi }.solve(pbar, z, order, p),
            Ambiguity::Kl => Kl { psi }.value(pbar, z, p),
            // `z = t + gamma v`: nature's penalty `gamma tau KL` is a temperature `gamma tau`.
            Ambiguity::KlPenalty => self.kl_penalty(psi).solve(pbar, z, order, p),
            Ambiguity::L2 => L2 { psi }.solve(pbar, z, order, p),
            Ambiguity::Burg => Burg { psi }.solve(pbar, z, order, p),
            Ambiguity::L1 => unreachable!("L1 rows take the greedy fast path"),
        };
        if record {
            scr.minimiser.clear();
            scr.minimiser.extend(
                p.iter()
                    .enumerate()
                    .filter(|e| *e.1 != 0.0)
                    .map(|(j, &x)| (j as u32, x)),
            );
        }
        value
    }

    /// The stored entries of a sparse row as candidates, in storage order (increasing state),
    /// and (`sorted`) their order in the shared sort of `v` into `cand.order` (by [`sparse_order`]:
    /// ties go by position, that is by state, as a row's columns are sorted).
    pub(super) fn copy_sparse_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        lo: usize,
        sorted: bool,
        cand: &mut Candidates,
    ) {
        let n = cols.len();
        let g = self.model.gamma;
        cand.clear();
        // Element loops, not `extend_from_slice`: rows of ten entries spent more in the
        // calls to `memmove` than in the copies.
        let copy = |to: &mut Vec<f64>, from: &[f64]| from.iter().for_each(|&x| to.push(x));
        cols.iter().for_each(|&c| cand.states.push(c));
        copy(&mut cand.pbar, vals);
        cand.bits.clear();
        for &c in cols {
            let x = self.v[c as usize];
            cand.z.push(g * x);
            if sorted {
                cand.bits.push(ordered_bits(x));
            }
        }
        match self.model.ambiguity {
            Ambiguity::WeightedL1(w) => copy(&mut cand.w, &w[lo..lo + n]),
            Ambiguity::Bounds { lower, upper } => {
                copy(&mut cand.lower, &lower[lo..lo + n]);
                copy(&mut cand.upper, &upper[lo..lo + n]);
            }
            _ => {}
        }
        if sorted {
            sparse_order(&cand.bits, &mut cand.keys, &mut cand.order);
        }
    }

    /// L-infinity on a sparse row in nominal support, without per-transition rewards: the
    /// greedy of [`Interval`] in place (no gathering), like [`Sweep::sparse_row`]: every entry
    /// at its lower bound `max(pbar - psi, 0)`, then the remaining mass to increasing `z` (the
    /// entries in [`sparse_order`]) up to `min(pbar + psi, 1)`.
    pub(super) fn sparse_linf_row(
        &self,
        cols: &[u32],
        vals: &[f64],
        psi: f64,
        scr: &mut Scratch,
        record: bool,
    ) -> f64 {
        let g = self.model.gamma;
        let n = cols.len();
        if !record && n <= INTERVAL_LANE_ROW {
            // The value alone: the dual, as the sweeps' lanes take it (the row in every lane,
            // so the same bits either way).
            let [pbar, z, live] = &mut scr.lanes;
            for (k, (&c, &x)) in cols.iter().zip(vals).enumerate() {
                (pbar[k], z[k], live[k]) = (
                    [x; DUAL_LANES],
                    [g * self.v[c as usize]; DUAL_LANES],
                    [1.0; DUAL_LANES],
                );
            }
            return interval_values([psi; DUAL_LANES], &pbar[..n], &z[..n], &live[..n])[0];
        }
        let (mut value, mut mass) = (0.0, 0.0);
        let p = &mut scr.cand.p;
        if record {
            p.clear();
            p.extend(vals.iter().map(|&x| (x - psi).max(0.0)));
        }
        // Raises entry `k` (with `z`) from its lower bound by what the remaining mass allows.
        let mut raise = |k: usize, z: f64, value: &mut f64, rest: &mut f64| {
            let x = vals[k];
            let add = ((x + psi).min(1.0) - (x - psi).max(0.0)).min(*rest);
            *value += add * z;
            *rest -= add;
            if record {
                p[k] += add;
            }
        };
        if n <= SHORT_ROW {
            // On the stack; the entries in increasing (v, position) picked by scans until the
            // mass runs out (usually after a few): the minimum keeps the first of equal keys,
            // and `u64::MAX` (above every finite v) marks a position already taken.
            let (mut bits, mut zs) = ([u64::MAX; SHORT_ROW], [0.0; SHORT_ROW]);
            for k in 0..n {
                let v = self.v[cols[k] as usize];
                zs[k] = g * v;
                let lo = (vals[k] - psi).max(0.0);
                value += lo * zs[k];
                mass += lo;
                bits[k] = ordered_bits(v);
            }
            let mut rest = 1.0 - mass;
            while rest > 0.0 {
                let (mut low, mut at) = (u64::MAX, SHORT_ROW);
                for (k, &b) in bits[..n].iter().enumerate() {
                    if b < low {
                        (low, at) = (b, k);
                    }
                }
                if at == SHORT_ROW {
                    break;
                }
                bits[at] = u64::MAX;
                raise(at, zs[at], &mut value, &mut rest);
            }
        } else {
            let (zs, bits) = (&mut scr.z, &mut scr.keys);
            zs.clear();
            bits.clear();
            for (&c, &x) in cols.iter().zip(vals) {
                let v = self.v[c as usize];
                let z = g * v;
                let lo = (x - psi).max(0.0);
                value += lo * z;
                mass += lo;
                zs.push(z);
                bits.push(ordered_bits(v));
            }
            sparse_order(bits, &mut scr.wide_keys, &mut scr.pos);
            let mut rest = 1.0 - mass;
            for &k in scr.pos.iter() {
                if rest <= 0.0 {
                    break;
                }
                raise(k as usize, zs[k as usize], &mut value, &mut rest);
            }
        }
        if record {
            scr.minimiser.clear();
            scr.minimiser
                .extend(cols.iter().zip(p.iter()).map(|(&s, &x)| (s, x)));
        }
        value
    }

    /// The penalised KL nature of a row with temperature `tau`: the row's `z` is `t + gamma v`
    /// and nature's penalty is discounted with `v` (`gamma tau KL`), a temperature `gamma tau`.
    pub(super) fn kl_penalty(&self, tau: f64) -> KlPenalty {
        KlPenalty {
            tau: self.model.gamma * tau,
        }
    }

    /// Sparse kernels keep their stored entries in the worst-case kernel (zeros included).
    pub(super) fn keeps_zeros(&self) -> bool {
        matches!(self.model.kernel, Kernel::Sparse { .. })
    }

    /// The candidates of `row`: the states nature may use, with pbar, z and weight.
    pub(super) fn gather(
        &self,
        view: RowView<'_>,
        row: usize,
        psi: f64,
        sorted: bool,
        cand: &mut Candidates,
    ) {
        cand.clear();
        let g = self.model.gamma;
        let nominal_only = self.model.support == Support::Nominal
            || matches!(
                self.model.ambiguity,
                Ambiguity::Kl | Ambiguity::KlPenalty | Ambiguity::Burg
            );
        let n_states = self.model.n_states;
        let weight = |pos: usize| match self.model.ambiguity {
            // One weight per next state (dense kernels only): position `row * S + j` reads `j`.
            Ambiguity::WeightedL1(w) if w.len() == n_states && !self.keeps_zeros() => {
                w[pos % n_states]
            }
            Ambiguity::WeightedL1(w) => w[pos],
            _ => 1.0,
        };
        let bounds = match self.model.ambiguity {
            Ambiguity::Bounds { lower, upper } => Some((lower, upper)),
            _ => None,
        };
        match view {
            RowView::Dense(p) => {
                let n = self.model.n_states;
                let base = row * n;
                let mut add = |j: usize| {
                    if !nominal_only || p[j] > 0.0 {
                        let t = if self.trans {
                            self.model.reward_trans(self.w, base + j)
                        } else {
                            0.0
                        };
                        cand.push(j as u32, p[j], t + g * self.v[j], weight(base + j));
                        if let Some((lo, hi)) = bounds {
                            cand.push_bounds(lo[base + j], hi[base + j]);
                        }
                    }
                };
                if sorted && !self.per_row_sort {
                    self.order.iter().for_each(|&j| add(j as usize));
                } else {
                    (0..n).for_each(add);
                }
            }
            RowView::Sparse { cols, vals, lo } => {
                let z = |k: usize| {
                    let t = if self.trans {
                        self.model.reward_trans(self.w, lo + k)
                    } else {
                        0.0
                    };
                    t + g * self.v[cols[k] as usize]
                };
                let (mut bits, mut keys) = (take(&mut cand.bits), take(&mut cand.keys));
                let mut order = take(&mut cand.order);
                let mut add = |k: usize| {
                    cand.push(cols[k], vals[k], z(k), weight(lo + k));
                    if let Some((lower, upper)) = bounds {
                        cand.push_bounds(lower[lo + k], upper[lo + k]);
                    }
                };
                if sorted && !self.per_row_sort {
                    // The entries in the shared order of v, by (v, position).
                    bits.clear();
                    bits.extend(cols.iter().map(|&c| ordered_bits(self.v[c as usize])));
                    sparse_order(&bits, &mut keys, &mut order);
                    order.iter().for_each(|&k| add(k as usize));
                } else {
                    (0..cols.len()).for_each(add);
                }
                (cand.bits, cand.keys, cand.order) = (bits, keys, order);
                match self.model.ambiguity {
                    _ if nominal_only => {}
                    Ambiguity::WeightedL1(w) => self.gather_off_envelope(cols, w, cand),
                    _ => self.gather_off_pattern(cols, psi, cand),
                }
            }
        }
    }

    /// L-infinity on a sparse row with simplex support: each state off the pattern can take
    /// at most `psi`, so the cheapest `ceil(1 / psi)` of them (in the shared order of `v`, their
    /// reward part being 0) are all nature can use.
    pub(super) fn gather_off_pattern(&self, cols: &[u32], psi: f64, cand: &mut Candidates) {
        let g = self.model.gamma;
        let wanted = (1.0 / psi).ceil().min(self.model.n_states as f64) as usize;
        let extra = self
            .order
            .iter()
            .filter(|&&s| cols.binary_search(&s).is_err())
            .take(wanted);
        let off: Vec<u32> = extra.copied().collect();
        for s in off {
            cand.push(s, 0.0, g * self.v[s as usize], 1.0);
        }
        if !self.per_row_sort {
            // Merge into the sorted candidates: one more sort of a short list.
            self.sort_merged(cand);
        }
    }

    /// Weighted L1 on a sparse row with simplex support: the states off the pattern that can
    /// receive mass are those of the sweep's envelopes ([`crate::ambiguity::envelope_layers`])
    /// that the row does not store, each with its weight (the `S` weights after the stored
    /// entries', one per next state) and `z = gamma v` (their reward part is 0).
    pub(super) fn gather_off_envelope(&self, cols: &[u32], w: &[f64], cand: &mut Candidates) {
        let g = self.model.gamma;
        let off = &w[w.len() - self.model.n_states..];
        for &s in &self.off_envelope {
            if cols.binary_search(&s).is_err() {
                cand.push(s, 0.0, g * self.v[s as usize], off[s as usize]);
            }
        }
        if !self.per_row_sort {
            self.sort_merged(cand);
        }
    }

    /// Sorts the candidates (distinct states, `z = gamma v`) in the shared order of `v`:
    /// by `(v, state)`.
    pub(super) fn sort_merged(&self, cand: &mut Candidates) {
        let n = cand.states.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        idx.sort_unstable_by_key(|&k| {
            let s = cand.states[k as usize];
            (ordered_bits(self.v[s as usize]), s)
        });
        cand.permute(&idx);
    }
}
