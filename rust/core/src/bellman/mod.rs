//! Robust and RCMDP Bellman operators (paper, eq. "rcmdp_bellman" and
//! "rcmdp_bellman_optimality"): for the reward `r' = w_r * r + w_d * d` (the Lagrangian
//! `r + lam * d`),
//!
//! `q(s, a) = min_{p in P_sa} sum_s' p(s') (r'(s, a, s') + gamma v(s'))`.
//!
//! When `r'` does not depend on `s'`, the order of `z = r' + gamma v` over next states is the
//! order of `v` for every row, so a sweep sorts once ([`Sweep::new`]) and each row pays its
//! nonzeros plus the greedy walk. Rows whose reward depends on `s'` sort on their own.
use crate::ambiguity::{
    envelope_layers, SharedKl, SharedTilt, SharedWeightedL1, DUAL_LANES, WIDE_LANES,
};
use crate::error::{Error, Result};
use crate::exec::Exec;
use crate::kernels::dot;
use crate::kernels::ordered_bits;
#[cfg(target_arch = "x86_64")]
use crate::kernels::prefetch_read;
use crate::model::{Ambiguity, Budget, Kernel, Model, RowView, Support, Weights};
use rayon::prelude::*;
use std::borrow::Cow;

mod assembly;
mod block;
mod l1_rows;
mod operators;
mod set_rows;
mod shared_order;
mod srows;
mod srows_smooth;
mod walk;

/// Per-thread scratch of a sweep.
#[derive(Default)]
pub struct Scratch {
    order: Vec<u32>,
    pos: Vec<u32>,
    keys: Vec<u64>,
    /// Sort keys (v, position) of a long sparse L1 row.
    wide_keys: Vec<u128>,
    /// A sparse row's z, one per stored entry.
    z: Vec<f64>,
    /// Filled by [`Sweep::row`] when asked to record: how the L1 greedy changed `pbar`.
    moves: Moves,
    /// Sets other than L1: the row's candidates (state, pbar, z, weight), in increasing z
    /// when the set reads the order.
    cand: Candidates,
    /// Filled when recording a set other than L1: the minimiser's entries (state, p).
    minimiser: Vec<(u32, f64)>,
    /// s-rectangular models: the responses, policy and allocation of one state.
    state: srows::StateScratch,
    /// s-rectangular KL and L2 states: their rows.
    smooth: srows_smooth::SmoothScratch,
    /// [`merge_run`]'s output before it is copied back.
    merged: Vec<(u32, f64)>,
    /// Rows solved side by side ([`Sweep::dual_rows`]): `pbar`, `z` and `w`, entry-major.
    lanes: [[[f64; DUAL_LANES]; SHORT_ROW]; 3],
    /// The same for [`WIDE_LANES`] rows (weighted L1).
    wide: [[[f64; WIDE_LANES]; SHORT_ROW]; 3],
    /// The order that the current state's rows share, if they do.
    shared: SharedOrder,
}

#[derive(Default)]
struct Candidates {
    states: Vec<u32>,
    pbar: Vec<f64>,
    z: Vec<f64>,
    w: Vec<f64>,
    /// Explicit bounds of each candidate ([`Ambiguity::Bounds`] only, else empty).
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// `0..n`: the candidates are stored in increasing z, so this is their order.
    iota: Vec<u32>,
    /// A sparse row's `ordered_bits(v)` per entry, scratch for [`sparse_order`], and the
    /// positions in that order.
    bits: Vec<u64>,
    keys: Vec<u128>,
    order: Vec<u32>,
    p: Vec<f64>,
}

impl Candidates {
    fn clear(&mut self) {
        self.states.clear();
        self.pbar.clear();
        self.z.clear();
        self.w.clear();
        self.lower.clear();
        self.upper.clear();
    }

    fn push(&mut self, state: u32, pbar: f64, z: f64, w: f64) {
        self.states.push(state);
        self.pbar.push(pbar);
        self.z.push(z);
        self.w.push(w);
    }

    fn push_bounds(&mut self, lower: f64, upper: f64) {
        self.lower.push(lower);
        self.upper.push(upper);
    }

    /// Reorders every candidate field by `idx` (candidate `k` moves to where `idx` names it).
    fn permute(&mut self, idx: &[u32]) {
        let take = |x: &[f64]| idx.iter().map(|&k| x[k as usize]).collect::<Vec<f64>>();
        let (pbar, z, w) = (take(&self.pbar), take(&self.z), take(&self.w));
        if !self.lower.is_empty() {
            (self.lower, self.upper) = (take(&self.lower), take(&self.upper));
        }
        self.states = idx.iter().map(|&k| self.states[k as usize]).collect();
        (self.pbar, self.z, self.w) = (pbar, z, w);
    }

    /// Sorts the candidates by `(z, state)` (rows whose reward depends on the next state).
    fn sort_by_z(&mut self) {
        let n = self.states.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        idx.sort_unstable_by(|&i, &j| {
            let (i, j) = (i as usize, j as usize);
            self.z[i]
                .total_cmp(&self.z[j])
                .then(self.states[i].cmp(&self.states[j]))
        });
        self.permute(&idx);
    }
}

/// One sweep's shared state: the value it is applied to and the shared order of `v`.
///
/// With shaping (`r + phi(s) - next * phi(s')`, weighted by `w_r`; the same for `d`) the sweep
/// works on the effective value `u = v - (w_r next / gamma) phi`, so that `z = r' + gamma u`
/// keeps one shared order, and adds `w_r phi(s)` to every row of state `s`.
pub struct Sweep<'m, 'v> {
    pub model: Model<'m>,
    pub w: Weights,
    /// The effective value `u` (`v` itself without shaping).
    pub v: Cow<'v, [f64]>,
    /// Per-state reward offset `w_r phi_r(s) + w_d phi_d(s)` (empty without shaping).
    offset: Vec<f64>,
    robust: bool,
    /// The weighted reward has a per-transition part.
    trans: bool,
    per_row_sort: bool,
    /// States sorted by `(v, index)` ascending: built for dense kernels and for sparse rows
    /// in simplex support that look off their pattern (empty otherwise: sparse rows in
    /// nominal support order their few entries by [`sparse_order`], and KL reads no order).
    order: Vec<u32>,
    /// The first state of the shared order (robust models; also when `order` is not built).
    lowest: u32,
    /// `gamma u`, the `z` of every dense row whose reward does not depend on the next state
    /// (sets other than L1 only; empty otherwise).
    gz: Vec<f64>,
    /// `0 + gamma u` of the states in `order`, position by position: the `z` of L1's greedy
    /// walk on dense rows whose reward does not depend on the next state (empty otherwise, and
    /// for the other sets).
    z_in_order: Vec<f64>,
    /// Weighted L1 with one weight per next state on dense rows in simplex support: the
    /// homotopy's events, shared by every row (see [`SharedWeightedL1`]).
    shared_l1w: Option<SharedWeightedL1>,
    /// KL on dense rows: the exponentials of the shared `z` (see [`SharedKl`]).
    shared_kl: Option<SharedKl>,
    /// The penalised KL nature on dense rows at one temperature: the tilt's exponentials of
    /// the shared `z` (see [`SharedTilt`]).
    shared_tilt: Option<SharedTilt>,
    /// Sparse rows of weighted L1 or L-infinity (nominal support) or KL, whose values the
    /// optimality sweeps may solve side by side ([`Sweep::dual_rows`]).
    side_by_side: bool,
    /// Weighted L1 on sparse rows in simplex support: the states that can receive mass off a
    /// row's pattern, sorted (the first envelopes of [`envelope_layers`], one more than the
    /// longest row stores; empty otherwise).
    off_envelope: Vec<u32>,
}

/// States per parallel task of a sweep of dense rows.
const DENSE_STATES_PER_TASK: usize = 4;

/// How many rows ahead a sparse sweep prefetches `v` (a few rows' worth of random reads in
/// flight).
const PREFETCH_AHEAD: usize = 4;

/// The values and order that a state's short rows share ([`Sweep::shared_short_order`]).
#[derive(Default)]
struct SharedOrder {
    n: usize,
    /// The lowest position (the first of equal values).
    first: usize,
    /// `gamma v` at the simplex support's destination where it is off the pattern.
    off_pattern: Option<f64>,
    /// `v` at the stored states.
    x: [f64; SHORT_ROW],
    /// The positions by decreasing value.
    top_down: [u8; SHORT_ROW],
}

/// Sparse rows up to this length are held on the stack and scanned, not sorted.
const SHORT_ROW: usize = 16;

/// A sparse row's entry `k` with value `x = v[s']`: keys order like the shared sort of v.
#[inline]
fn v_key(x: f64, k: usize) -> u128 {
    ((ordered_bits(x) as u128) << 32) | k as u128
}

/// Writes into `out` the positions of a sparse row's entries in the shared order of `v`, from
/// `bits[k] = ordered_bits(v[s'_k])`: by `(bits, position)`, which is the shared sort's rule as
/// a row's columns are sorted. Short rows count each entry's rank (branch-free compares that
/// vectorise; insertion sort mispredicts on random keys); longer ones sort [`v_key`]s in
/// `wide`.
fn sparse_order(bits: &[u64], wide: &mut Vec<u128>, out: &mut Vec<u32>) {
    let n = bits.len();
    out.clear();
    if n <= SHORT_ROW {
        let mut order = [0u32; SHORT_ROW];
        for (k, &b) in bits.iter().enumerate() {
            // Entries before k come first when not greater, those after it when smaller.
            let before = bits[..k].iter().map(|&x| (x <= b) as u32).sum::<u32>();
            let after = bits[k + 1..].iter().map(|&x| (x < b) as u32).sum::<u32>();
            order[(before + after) as usize] = k as u32;
        }
        out.extend_from_slice(&order[..n]);
    } else {
        wide.clear();
        wide.extend(
            bits.iter()
                .enumerate()
                .map(|(k, &b)| ((b as u128) << 32) | k as u128),
        );
        wide.sort_unstable();
        out.extend(wide.iter().map(|&key| key as u32));
    }
}

/// A sparse row for the L1 greedy: its entries, the z of entry `k`, and the position of the
/// smallest z.
struct RowGreedy<'a, Z> {
    cols: &'a [u32],
    vals: &'a [f64],
    z: Z,
    first: usize,
    psi: f64,
}

impl<'a, Z: Fn(usize) -> f64> RowGreedy<'a, Z> {
    fn new(cols: &'a [u32], vals: &'a [f64], z: Z, first: usize, psi: f64) -> Self {
        RowGreedy {
            cols,
            vals,
            z,
            first,
            psi,
        }
    }
}

/// The L1 greedy's change to `pbar`: the mass taken, as (state, amount), and the state that
/// received it, with how much.
#[derive(Default)]
struct Moves {
    removed: Vec<(u32, f64)>,
    dest: (u32, f64),
}

/// Where the L1 greedy moves its mass: a stored position (`usize::MAX` for a state off the
/// row's pattern), the state, its nominal mass and its z.
#[derive(Clone, Copy)]
struct Dest {
    pos: usize,
    state: u32,
    mass: f64,
    z: f64,
}

impl<'m, 'v> Sweep<'m, 'v> {
    /// Prepares a sweep against `v` (sorting it once when the model is robust).
    pub fn new(model: Model<'m>, w: Weights, v: &'v [f64], exec: &Exec<'_>) -> Result<Self> {
        if v.len() != model.n_states {
            return Err(Error::invalid(
                "v",
                format!(
                    "expected {} values (one per state), got {}",
                    model.n_states,
                    v.len()
                ),
            ));
        }
        if let Some(s) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::invalid("v", format!("entry {s} is not finite")));
        }
        model.check_weights(w)?;
        let (v, offset) = match model.weighted_shaping(w) {
            Some((offset, next)) => {
                // z = r' + offset(s) + gamma v(s') - next(s') = r' + offset(s) + gamma u(s').
                let g = model.gamma;
                let u: Vec<f64> = v
                    .iter()
                    .zip(&next)
                    .map(|(x, nx)| if *nx == 0.0 { *x } else { x - nx / g })
                    .collect();
                if let Some(s) = u.iter().position(|x| !x.is_finite()) {
                    return Err(Error::invalid(
                        "potential",
                        format!("state {s}: the shaped value overflows"),
                    ));
                }
                (Cow::Owned(u), offset)
            }
            None => (Cow::Borrowed(v), Vec::new()),
        };
        let robust = !model.is_nominal();
        let trans = model.depends_on_next_state(w);
        let per_row_sort = robust && trans;
        let other_set =
            robust && (!matches!(model.ambiguity, Ambiguity::L1) || model.is_s_rectangular());
        let dense = matches!(model.kernel, Kernel::Dense(_));
        // Sparse rows compare their few entries by v itself ([`sparse_order`], the shared order's
        // rule); only rows in simplex support look off their pattern in the shared order:
        // the sets other than L1, and L1 rows whose reward depends on s' (the other L1 rows
        // read its first state alone). KL reads no order at all.
        let kl = matches!(
            model.ambiguity,
            Ambiguity::Kl | Ambiguity::KlPenalty | Ambiguity::L2 | Ambiguity::Burg
        );
        let simplex = model.support == Support::Simplex;
        let shared_order = robust && !kl && (dense || (simplex && (other_set || per_row_sort)));
        let mut order = Vec::new();
        let mut lowest = 0;
        if shared_order {
            // Sorting (key, index) pairs in place beats an indirect comparator on v; the keys
            // order like `f64::total_cmp` and the index breaks ties, so the order is unique.
            order = exec.run(|| {
                let mut keyed: Vec<(u64, u32)> = v
                    .par_iter()
                    .enumerate()
                    .map(|(i, &x)| (ordered_bits(x), i as u32))
                    .collect();
                keyed.par_sort_unstable();
                keyed.into_par_iter().map(|(_, i)| i).collect()
            });
            lowest = order[0];
        } else if robust && !kl {
            // The first state of the shared order: the minimum of (v, index), unique.
            lowest = exec.run(|| {
                v.par_iter()
                    .enumerate()
                    .map(|(i, &x)| (ordered_bits(x), i as u32))
                    .min()
                    .map_or(0, |(_, i)| i)
            });
        }
        let gz = if other_set && dense && !trans {
            v.iter().map(|x| model.gamma * x).collect()
        } else {
            Vec::new()
        };
        // Only L1 rows walk it (other sets reach `dense_row` at budget 0 alone, before any walk).
        let z_in_order =
            if dense && shared_order && !trans && matches!(model.ambiguity, Ambiguity::L1) {
                let g = model.gamma;
                order.iter().map(|&j| 0.0 + g * v[j as usize]).collect()
            } else {
                Vec::new()
            };
        let shared_l1w = match model.ambiguity {
            Ambiguity::WeightedL1(weights)
                if !gz.is_empty()
                    && weights.len() == model.n_states
                    && model.support == Support::Simplex
                    && !model.is_s_rectangular() =>
            {
                Some(SharedWeightedL1::new(&gz, weights, &order))
            }
            _ => None,
        };
        let shared_kl = match model.ambiguity {
            Ambiguity::Kl if !gz.is_empty() => SharedKl::new(&gz).map(|mut kl| {
                // A few rows spread over the model set where the others start.
                let rows = model.n_rows();
                let sample = (0..8).map(|k| k * rows / 8).filter_map(|row| {
                    let psi = model.psi(row);
                    match model.row_view(row) {
                        RowView::Dense(p) if psi > 0.0 => Some((p, psi)),
                        _ => None,
                    }
                });
                kl.hint(sample);
                kl
            }),
            _ => None,
        };
        let shared_tilt = match (model.ambiguity, model.budget) {
            // Rows take the temperature `gamma tau` on `z = gamma v` (see `Sweep::kl_penalty`).
            (Ambiguity::KlPenalty, Budget::Uniform(tau)) if !gz.is_empty() => {
                SharedTilt::new(&gz, model.gamma * tau)
            }
            _ => None,
        };
        let off_envelope = match (model.ambiguity, model.kernel) {
            (Ambiguity::WeightedL1(w), Kernel::Sparse { indptr, data, .. })
                if robust && simplex =>
            {
                let longest = indptr.windows(2).map(|x| x[1] - x[0]).max().unwrap_or(0);
                // Off the pattern z is 0 + gamma u, the states' own part of every row's z.
                let z: Vec<f64> = v.iter().map(|x| 0.0 + model.gamma * x).collect();
                envelope_layers(&z, &w[data.len()..], &order, longest as usize + 1)
            }
            _ => Vec::new(),
        };
        let side_by_side = robust
            && !per_row_sort
            && matches!(model.kernel, Kernel::Sparse { .. })
            && match model.ambiguity {
                Ambiguity::Kl => true,
                Ambiguity::WeightedL1(_) | Ambiguity::Linf => model.support == Support::Nominal,
                _ => false,
            };
        Ok(Sweep {
            model,
            w,
            v,
            offset,
            robust,
            trans,
            per_row_sort,
            order,
            lowest,
            gz,
            z_in_order,
            shared_l1w,
            shared_kl,
            shared_tilt,
            side_by_side,
            off_envelope,
        })
    }

    /// The robust q-value of row `row = s*A + a`: `r'_sa + min_p p . (r'_sas' + gamma v)`.
    /// With `record`, `scr.moves.dest` and `scr.moves.removed` describe the minimiser's change to `pbar`.
    pub fn row(&self, row: usize, scr: &mut Scratch, record: bool) -> f64 {
        self.row_at(row, self.model.psi(row), scr, record)
    }

    /// [`Sweep::row`] with the budget `psi` (s-rectangular rows take their allocated share).
    fn row_at(&self, row: usize, psi: f64, scr: &mut Scratch, record: bool) -> f64 {
        // Cleared first: callers that record read these even on the nominal fast path.
        scr.moves.removed.clear();
        scr.moves.dest = (0, 0.0);
        let mut c = self.model.reward_sa(self.w, row);
        if !self.offset.is_empty() {
            c += self.offset[row / self.model.n_actions];
        }
        let view = self.model.row_view(row);
        self.prefetch_row(row + PREFETCH_AHEAD);
        if !self.robust && !self.trans {
            // Nominal fast path: the expectation of gamma v under pbar, nothing to record.
            let g = self.model.gamma;
            return c + g * match view {
                RowView::Dense(p) => dot(p, &self.v),
                RowView::Sparse { cols, vals, .. } => cols
                    .iter()
                    .zip(vals)
                    .map(|(&c, &p)| p * self.v[c as usize])
                    .sum::<f64>(),
            };
        }
        let psi = if self.robust { psi } else { 0.0 };
        if self.uses_set(psi) {
            return c + self.set_row(view, row, psi, scr, record);
        }
        c + match view {
            RowView::Dense(p) => self.dense_row(p, dot(p, &self.v), row, psi, scr, record),
            RowView::Sparse { cols, vals, lo } => self.sparse_row(cols, vals, lo, psi, scr, record),
        }
    }

    /// Asks the cache for `v` at the columns of a later sparse row: on large models each entry
    /// of a row is a random read of `v`, and these reads, not arithmetic, bound the sweep.
    #[inline]
    fn prefetch_row(&self, row: usize) {
        #[cfg(target_arch = "x86_64")]
        if let Kernel::Sparse {
            indptr, indices, ..
        } = self.model.kernel
        {
            if row + 1 < indptr.len() {
                let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                for &c in &indices[lo..hi] {
                    prefetch_read(self.v.as_ptr().wrapping_add(c as usize));
                }
            }
        }
    }

    /// Does a row at budget `psi` solve its set's own inner problem (rather than L1's greedy,
    /// or nothing at budget 0)? Explicit bounds define the set whatever the budget.
    fn uses_set(&self, psi: f64) -> bool {
        self.robust
            && match self.model.ambiguity {
                Ambiguity::L1 => false,
                // Bounds define the set whatever the budget; a temperature of 0 is the plain
                // minimum over the support, not the nominal row.
                Ambiguity::Bounds { .. } | Ambiguity::KlPenalty => true,
                _ => psi > 0.0,
            }
    }
}

#[cfg(test)]
mod tests {
    use super::assembly::{merge_duplicates, merge_run};
    use super::*;
    use crate::model::{Budget, Kernel, Reward, Support};
    use crate::policy::Policy;

    /// A xorshift generator: reproducible test data without a dependency.
    fn xorshift(mut x: u64) -> impl FnMut() -> u64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        }
    }

    /// Where a state's actions store the same states, the sweep orders their values once for
    /// all its rows: the same bits as each row on its own (`Sweep::row`), whose values the LP
    /// tests cover. 3000 states in blocks; rows of 1 to 17 entries (17 takes the long-row
    /// path), tied values, both supports, and some states whose actions differ.
    #[test]
    fn rows_sharing_their_states_give_each_rows_own_bits() {
        let (n, a_n, gamma) = (3000usize, 3usize, 0.9);
        let mut next = xorshift(0x2545_f491_4f6c_dd1du64);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for s in 0..n {
            let mut cols: Vec<u32> = (0..1 + s % 17)
                .map(|_| (next() % n as u64) as u32)
                .collect();
            cols.sort_unstable();
            cols.dedup();
            for a in 0..a_n {
                if s % 11 == 0 && a == 1 {
                    cols.push((cols[cols.len() - 1] + 1) % n as u32);
                    cols.sort_unstable();
                    cols.dedup();
                }
                let w: Vec<f64> = cols.iter().map(|_| (next() % 7) as f64).collect();
                let total: f64 = w.iter().sum::<f64>() + 1.0;
                indices.extend(&cols);
                data.extend(
                    w.iter()
                        .enumerate()
                        .map(|(k, w)| (w + (k == 0) as u8 as f64) / total),
                );
                indptr.push(indices.len() as u64);
            }
        }
        let r: Vec<f64> = (0..n * a_n)
            .map(|_| (next() % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let v: Vec<f64> = (0..n).map(|_| (next() % 50) as f64 / 7.0).collect();
        let exec = Exec::default();
        for (psi, support) in [
            (0.1, Support::Nominal),
            (0.7, Support::Simplex),
            (2.5, Support::Simplex),
            (0.3, Support::Nominal),
        ] {
            let kernel = Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            };
            let reward = Reward::StateAction(&r);
            let model = Model::new(
                n,
                a_n,
                kernel,
                reward,
                None,
                Budget::Uniform(psi),
                gamma,
                support,
            );
            let model = model.unwrap();
            let sweep = Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
            let (values, policy) = sweep.optimality(&exec);
            let mut scr = Scratch::default();
            let mut shared = 0;
            for s in 0..n {
                let q: Vec<f64> = (0..a_n)
                    .map(|a| sweep.row(s * a_n + a, &mut scr, false))
                    .collect();
                let best = (0..a_n).fold(0, |b, a| if q[a] > q[b] { a } else { b });
                assert_eq!(
                    values[s].to_bits(),
                    q[best].to_bits(),
                    "state {s} psi {psi}"
                );
                assert_eq!(policy[s] as usize, best, "state {s} psi {psi}");
                shared += sweep.shared_short_order(s, &mut SharedOrder::default()) as usize;
            }
            assert!(shared > n / 2, "only {shared} states shared their order");
            // A randomised policy's rows (some actions left out): T_pi v against each row's
            // own bits, and the kernel's rows reproduce those values (r_pi + gamma K v).
            let pi: Vec<f64> = (0..n * a_n)
                .map(|i| {
                    ((next() % 4) as f64) * (i % 5 != 0) as u8 as f64 + (i % 3 == 0) as u8 as f64
                })
                .collect();
            let pi: Vec<f64> = pi
                .chunks(a_n)
                .flat_map(|c| {
                    let t: f64 = c.iter().sum();
                    c.iter().map(move |x| x / t)
                })
                .collect();
            let policy = Policy::Randomized(&pi);
            let tv = sweep.evaluation(&policy, &exec);
            let (k, tk) = sweep.policy_kernel(&policy, &exec);
            let mut kv = vec![0.0; n];
            k.matvec(&v, &mut kv);
            for s in 0..n {
                let mut own = 0.0;
                policy.for_actions(s, a_n, |a, w| {
                    own += w * sweep.row(s * a_n + a, &mut scr, false)
                });
                assert_eq!(tv[s].to_bits(), own.to_bits(), "state {s} psi {psi}");
                assert_eq!(tk[s].to_bits(), own.to_bits(), "state {s} psi {psi}");
                let r_pi: f64 = (0..a_n).map(|a| pi[s * a_n + a] * r[s * a_n + a]).sum();
                let from_kernel = r_pi + gamma * kv[s];
                assert!(
                    (from_kernel - own).abs() <= 1e-12 * (1.0 + own.abs()),
                    "state {s}"
                );
            }
            // Each state's row is the policy's mixture of its actions' worst cases, as the
            // kernels of deterministic policies give them one row at a time.
            let mut mixed = vec![vec![0.0; n]; n];
            for a in 0..a_n {
                let actions = vec![a as u32; n];
                let (ka, _) = sweep.policy_kernel(&Policy::Deterministic(&actions), &exec);
                for (s, row) in mixed.iter_mut().enumerate() {
                    for e in ka.indptr[s] as usize..ka.indptr[s + 1] as usize {
                        row[ka.indices[e] as usize] += pi[s * a_n + a] * ka.data[e];
                    }
                }
            }
            for (s, row) in mixed.iter().enumerate() {
                let (lo, hi) = (k.indptr[s] as usize, k.indptr[s + 1] as usize);
                let cols = &k.indices[lo..hi];
                assert!(cols.windows(2).all(|w| w[0] < w[1]), "state {s}: columns");
                let mut dense = vec![0.0; n];
                for (&c, &x) in cols.iter().zip(&k.data[lo..hi]) {
                    dense[c as usize] = x;
                }
                for (c, (&got, &want)) in dense.iter().zip(row).enumerate() {
                    assert!(
                        (got - want).abs() <= 1e-15,
                        "state {s} column {c}: {got} {want}"
                    );
                }
            }
        }
    }

    /// A nominal model's kernel of a deterministic policy (copied straight from P) holds the
    /// policy's rows of P and their values `r + gamma P v`, written out here, and equals bit
    /// for bit the general assembly's kernel of the same policy given as probabilities; for
    /// 3000 states (three blocks of rows), rows of 0 to 5 entries.
    #[test]
    fn nominal_kernel_of_a_deterministic_policy_is_p_rows_and_their_values() {
        let (n, a_n, gamma) = (3000usize, 3usize, 0.9);
        let mut next = xorshift(0x51_7cc1_b727_220au64);
        let (mut indptr, mut indices, mut data) = (vec![0u64], Vec::new(), Vec::new());
        for row in 0..n * a_n {
            let mut cols: Vec<u32> = (0..1 + row % 5)
                .map(|_| (next() % n as u64) as u32)
                .collect();
            cols.sort_unstable();
            cols.dedup();
            let w: Vec<f64> = cols.iter().map(|_| 1.0 + (next() % 7) as f64).collect();
            let total: f64 = w.iter().sum();
            indices.extend(&cols);
            data.extend(w.iter().map(|w| w / total));
            indptr.push(indices.len() as u64);
        }
        let r: Vec<f64> = (0..n * a_n)
            .map(|_| (next() % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let (reward, budget) = (Reward::StateAction(&r), Budget::Uniform(0.0));
        let model = Model::new(
            n,
            a_n,
            kernel,
            reward,
            None,
            budget,
            gamma,
            Support::Nominal,
        );
        let model = model.unwrap();
        let v: Vec<f64> = (0..n).map(|_| (next() % 10_000) as f64 / 77.0).collect();
        let actions: Vec<u32> = (0..n).map(|_| (next() % a_n as u64) as u32).collect();
        let exec = Exec::default();
        let sweep = Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
        let (k, tv) = sweep.policy_kernel(&Policy::Deterministic(&actions), &exec);
        for s in 0..n {
            let row = s * a_n + actions[s] as usize;
            let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
            let (klo, khi) = (k.indptr[s] as usize, k.indptr[s + 1] as usize);
            assert_eq!(&k.indices[klo..khi], &indices[lo..hi], "state {s}");
            assert_eq!(&k.data[klo..khi], &data[lo..hi], "state {s}");
            let pv: f64 = (lo..hi).map(|e| data[e] * v[indices[e] as usize]).sum();
            assert!((tv[s] - (r[row] + gamma * pv)).abs() <= 1e-12, "state {s}");
        }
        let mut one_hot = vec![0.0; n * a_n];
        for (s, &a) in actions.iter().enumerate() {
            one_hot[s * a_n + a as usize] = 1.0;
        }
        let (k2, tv2) = sweep.policy_kernel(&Policy::Randomized(&one_hot), &exec);
        assert_eq!(k, k2);
        let bits = |x: &[f64]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&tv), bits(&tv2));
    }

    /// Rows merged run by run equal the sort-then-add of all the runs, bit for bit: the same
    /// states in order, each sum taken in the order the runs were appended.
    #[test]
    fn merged_runs_equal_one_stable_sort_and_the_sums_in_order() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for case in 0..2000 {
            let (n_runs, span) = (1 + case % 5, 1 + case % 23);
            let prefix: Vec<(u32, f64)> = (0..case % 3).map(|k| (k as u32, 7.0)).collect();
            let (mut merged, mut buf) = (prefix.clone(), Vec::new());
            let mut all = prefix.clone();
            let start = prefix.len();
            for _ in 0..n_runs {
                let mut states: Vec<u32> = (0..span as u32).filter(|_| next() % 3 > 0).collect();
                if next() % 4 == 0 {
                    states.reverse(); // a run out of order: sorted first
                }
                let run: Vec<(u32, f64)> = states
                    .iter()
                    .map(|&c| (c, (next() >> 11) as f64 / (1u64 << 53) as f64 * 1e-3))
                    .collect();
                let at = merged.len();
                merged.extend_from_slice(&run);
                merge_run(&mut merged, start, at, &mut buf);
                all.extend_from_slice(&run);
            }
            merge_duplicates(&mut all, start);
            let bits =
                |r: &[(u32, f64)]| r.iter().map(|e| (e.0, e.1.to_bits())).collect::<Vec<_>>();
            assert_eq!(bits(&merged), bits(&all), "case {case}");
        }
    }
}
