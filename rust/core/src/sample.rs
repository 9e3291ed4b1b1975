//! Batched trajectory sampling from a kernel (the nominal one, or a worst case).
//!
//! Rows are sampled by binary search in precomputed cumulative sums (O(log nnz) per step,
//! never O(S)); build a [`RowSampler`] once per kernel and reuse it. Every episode draws from
//! its own generator, seeded from `(seed, episode index)`, so the episodes do not depend on the
//! thread count or on how the batch is split.
use crate::csr::Csr;
use crate::error::{zeroed, Error, Result};
use crate::exec::Exec;
use crate::model::{Kernel, Model, Weights};
use rayon::prelude::*;

/// xoshiro256** seeded through splitmix64 (Blackman & Vigna): small, fast, reproducible.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator for stream `stream` of `seed` (e.g. one stream per episode).
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut x = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let mut next = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Rng {
            s: [next(), next(), next(), next()],
        }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// Cumulative sums of the rows of a stochastic matrix, for O(log nnz) sampling.
#[derive(Clone, Debug)]
pub struct RowSampler {
    indptr: Vec<u64>,
    indices: Vec<u32>,
    cum: Vec<f64>,
}

impl RowSampler {
    /// From a CSR matrix whose rows are distributions.
    pub fn from_csr(k: &Csr) -> Self {
        Self::build(&k.indptr, &k.indices, &k.data)
    }

    /// From the model's nominal kernel (dense rows keep their nonzero entries only).
    pub fn from_model(m: &Model<'_>) -> Self {
        match m.kernel {
            Kernel::Sparse {
                indptr,
                indices,
                data,
            } => Self::build(indptr, indices, data),
            Kernel::Dense(p) => {
                let n = m.n_states;
                let (mut indptr, mut indices, mut data) = (vec![0u64], vec![], vec![]);
                for row in p.chunks_exact(n) {
                    for (j, &x) in row.iter().enumerate() {
                        if x > 0.0 {
                            indices.push(j as u32);
                            data.push(x);
                        }
                    }
                    indptr.push(indices.len() as u64);
                }
                Self::build(&indptr, &indices, &data)
            }
        }
    }

    fn build(indptr: &[u64], indices: &[u32], data: &[f64]) -> Self {
        let mut cum = Vec::with_capacity(data.len());
        for w in indptr.windows(2) {
            let mut acc = 0.0;
            for &x in &data[w[0] as usize..w[1] as usize] {
                acc += x;
                cum.push(acc);
            }
        }
        RowSampler {
            indptr: indptr.to_vec(),
            indices: indices.to_vec(),
            cum,
        }
    }

    pub fn n_rows(&self) -> usize {
        self.indptr.len() - 1
    }

    /// The next state of `row` for the uniform draw `u` in [0, 1).
    #[inline]
    pub fn sample(&self, row: usize, u: f64) -> u32 {
        let (lo, hi) = (self.indptr[row] as usize, self.indptr[row + 1] as usize);
        let cum = &self.cum[lo..hi];
        // Scale by the row's own total so that rounding in the sums never loses the last state.
        let target = u * cum[cum.len() - 1];
        let k = cum.partition_point(|&c| c <= target).min(cum.len() - 1);
        self.indices[lo + k]
    }
}

/// Cumulative sums of a categorical distribution (a policy row or `p0`).
fn cumulative(p: &[f64]) -> Vec<f64> {
    let mut acc = 0.0;
    p.iter()
        .map(|&x| {
            acc += x;
            acc
        })
        .collect()
}

#[inline]
fn draw(cum: &[f64], u: f64) -> usize {
    let target = u * cum[cum.len() - 1];
    cum.partition_point(|&c| c <= target).min(cum.len() - 1)
}

/// A batch of episodes, row-major `(n_episodes, horizon)` (states: `horizon + 1`).
#[derive(Clone, Debug, Default)]
pub struct Episodes {
    pub n_episodes: usize,
    pub horizon: usize,
    pub states: Vec<u32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f64>,
    /// Constraint rewards (zeros when the model has no `d`).
    pub constraint: Vec<f64>,
    /// Steps taken before the horizon or a terminal state.
    pub lengths: Vec<u32>,
}

/// Samples `n_episodes` episodes of at most `horizon` steps under the randomized `policy`
/// (`(S, A)` rows), next states from `kernel`, start states from `p0`. An episode stops when it
/// enters a state where `terminal` is true; the rest of its row is padded with that state,
/// action 0 and zero rewards.
#[allow(clippy::too_many_arguments)]
pub fn sample_episodes(
    model: &Model<'_>,
    kernel: &RowSampler,
    policy: &[f64],
    p0: &[f64],
    horizon: usize,
    n_episodes: usize,
    terminal: Option<&[bool]>,
    seed: u64,
    exec: &Exec<'_>,
) -> Result<Episodes> {
    let (s_n, a_n) = (model.n_states, model.n_actions);
    crate::policy::Policy::Randomized(policy).validate(s_n, a_n)?;
    crate::validate::check_distribution("p0", p0)?;
    if p0.len() != s_n {
        return Err(Error::invalid("p0", format!("expected {s_n} entries")));
    }
    if kernel.n_rows() != s_n * a_n {
        return Err(Error::invalid("kernel", "expected S * A rows"));
    }
    if terminal.is_some_and(|t| t.len() != s_n) {
        return Err(Error::invalid(
            "terminal",
            format!("expected {s_n} entries"),
        ));
    }
    let pi_cum: Vec<f64> = policy.chunks_exact(a_n).flat_map(cumulative).collect();
    let p0_cum = cumulative(p0);
    let t_n = horizon;
    // At least one slot per episode, so that the zipped chunks below are never empty (with
    // horizon 0 they are trimmed back afterwards).
    let steps = n_episodes.checked_mul(t_n.max(1));
    let cells = t_n.checked_add(1).and_then(|t| t.checked_mul(n_episodes));
    let mut out = Episodes {
        n_episodes,
        horizon,
        states: zeroed(cells, "n_episodes")?,
        actions: zeroed(steps, "n_episodes")?,
        rewards: zeroed(steps, "n_episodes")?,
        constraint: zeroed(steps, "n_episodes")?,
        lengths: zeroed(Some(n_episodes), "n_episodes")?,
    };
    exec.run(|| {
        out.states
            .par_chunks_mut(t_n + 1)
            .zip(out.actions.par_chunks_mut(t_n.max(1)))
            .zip(out.rewards.par_chunks_mut(t_n.max(1)))
            .zip(out.constraint.par_chunks_mut(t_n.max(1)))
            .zip(out.lengths.par_iter_mut())
            .enumerate()
            .for_each(|(e, ((((st, ac), rw), cs), len))| {
                let mut rng = Rng::new(seed, e as u64);
                let mut s = draw(&p0_cum, rng.uniform());
                st[0] = s as u32;
                let mut t = 0;
                while t < t_n && !terminal.is_some_and(|m| m[s]) {
                    let a = draw(&pi_cum[s * a_n..(s + 1) * a_n], rng.uniform());
                    let row = s * a_n + a;
                    let next = kernel.sample(row, rng.uniform());
                    ac[t] = a as u32;
                    rw[t] = model.reward_at(Weights::reward(), row, next);
                    if model.d.is_some() {
                        cs[t] = model.reward_at(Weights::constraint(), row, next);
                    }
                    s = next as usize;
                    t += 1;
                    st[t] = next;
                }
                for pad in st.iter_mut().skip(t + 1) {
                    *pad = s as u32;
                }
                *len = t as u32;
            });
    });
    // With horizon 0 the zipped chunks above had length one; trim them back.
    if t_n == 0 {
        out.actions.clear();
        out.rewards.clear();
        out.constraint.clear();
    }
    Ok(out)
}

/// One step for every `(states[i], actions[i])`: next states drawn with stream `i` of `seed`,
/// with the transitions' rewards `r` and constraint rewards `d` (zeros without `d`).
pub fn sample_steps(
    model: &Model<'_>,
    kernel: &RowSampler,
    states: &[u32],
    actions: &[u32],
    seed: u64,
    exec: &Exec<'_>,
) -> Result<(Vec<u32>, Vec<f64>, Vec<f64>)> {
    if states.len() != actions.len() {
        return Err(Error::invalid(
            "actions",
            "expected as many actions as states",
        ));
    }
    if let Some(i) = states.iter().position(|&s| s as usize >= model.n_states) {
        return Err(Error::invalid(
            "states",
            format!("entry {i} is not a state"),
        ));
    }
    if let Some(i) = actions.iter().position(|&a| a as usize >= model.n_actions) {
        return Err(Error::invalid(
            "actions",
            format!("entry {i} is not an action"),
        ));
    }
    let a_n = model.n_actions;
    let has_d = model.d.is_some();
    let steps: Vec<(u32, f64, f64)> = exec.run(|| {
        states
            .par_iter()
            .zip(actions)
            .enumerate()
            .map(|(i, (&s, &a))| {
                let mut rng = Rng::new(seed, i as u64);
                let row = s as usize * a_n + a as usize;
                let next = kernel.sample(row, rng.uniform());
                let r = model.reward_at(Weights::reward(), row, next);
                let d = if has_d {
                    model.reward_at(Weights::constraint(), row, next)
                } else {
                    0.0
                };
                (next, r, d)
            })
            .collect()
    });
    let mut out = (
        Vec::with_capacity(steps.len()),
        Vec::with_capacity(steps.len()),
        Vec::with_capacity(steps.len()),
    );
    for (n, r, d) in steps {
        out.0.push(n);
        out.1.push(r);
        out.2.push(d);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::Rng;

    #[test]
    fn xoshiro256starstar_matches_the_reference_outputs() {
        // The first outputs of the reference C implementation (Blackman & Vigna) from the state
        // (1, 2, 3, 4): every step of the state update shows in them.
        let mut rng = Rng { s: [1, 2, 3, 4] };
        let want = [
            11520,
            0,
            1509978240,
            1215971899390074240,
            1216172134540287360,
            607988272756665600,
        ];
        for w in want {
            assert_eq!(rng.next_u64(), w);
        }
    }
}
