//! Sparse L1 rows of every length (1 to 40 stored entries: the short rows held on the stack
//! and the longer ones sorted), with ties in `v`, both supports and budgets up to 2.5, against
//! the LP dual of the row's problem in closed form.
//!
//! The dual of `min { p . z : p >= 0, sum p = 1, ||p - pbar||_1 <= psi, p_j = 0 off the
//! allowed states }` is `max_{lam >= 0} zmin + lam (1 - psi) + sum_j pbar_j min(z_j - zmin -
//! lam, lam)` (the free multiplier of `sum p = 1` sits at `zmin + lam`, the best it can be, as
//! moving along the other direction only loses `psi`). It is concave and piecewise linear in
//! `lam`, so its maximum is at `lam = 0` or at a kink `(z_j - zmin) / 2`: a finite enumeration
//! that shares no code with the greedy of the sweep. The worst-case kernels must also equal
//! those of the dense layout of the same model, entry for entry: both break ties in `v` by
//! state index (the shared order), whichever way a row is stored.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::{Budget, Exec, Kernel, Model, Reward, Support, Sweep, Weights};

mod common;
use common::{kl_dual_max, weighted_l1_dual, Rng};

fn dual_value(pbar: &[f64], z: &[f64], allowed: &[bool], psi: f64) -> f64 {
    let zmin = (0..z.len())
        .filter(|&j| allowed[j])
        .map(|j| z[j])
        .fold(f64::INFINITY, f64::min);
    let at = |lam: f64| {
        zmin + lam * (1.0 - psi)
            + (0..z.len())
                .map(|j| pbar[j] * (z[j] - zmin - lam).min(lam))
                .sum::<f64>()
    };
    let kinks = (0..z.len())
        .filter(|&j| allowed[j])
        .map(|j| 0.5 * (z[j] - zmin));
    std::iter::once(0.0)
        .chain(kinks)
        .map(at)
        .fold(f64::NEG_INFINITY, f64::max)
}
/// `n_rows` random rows over `s_n` states, row `i` with `len(i)` distinct sorted columns and
/// positive probabilities: the CSR arrays `(indptr, indices, data)` and the same rows dense.
fn random_rows(
    rng: &mut Rng,
    s_n: usize,
    n_rows: usize,
    len: impl Fn(usize) -> usize,
) -> (Vec<u64>, Vec<u32>, Vec<f64>, Vec<f64>) {
    let (mut indptr, mut indices, mut data) = (vec![0u64], vec![], vec![]);
    let mut dense = vec![0.0; n_rows * s_n];
    for row in 0..n_rows {
        let len = len(row);
        let mut cols: Vec<u32> = Vec::new();
        while cols.len() < len {
            let c = (rng.next() * s_n as f64) as u32 % s_n as u32;
            if !cols.contains(&c) {
                cols.push(c);
            }
        }
        cols.sort_unstable();
        let w: Vec<f64> = (0..len).map(|_| 0.05 + rng.next()).collect();
        let total: f64 = w.iter().sum();
        for (c, x) in cols.iter().zip(&w) {
            indices.push(*c);
            data.push(x / total);
            dense[row * s_n + *c as usize] = x / total;
        }
        indptr.push(indices.len() as u64);
    }
    (indptr, indices, data, dense)
}

/// A CSR model of `s_n` states and `a_n` actions with rewards and budgets per pair, in `set`.
#[allow(clippy::too_many_arguments)]
fn sparse_model<'a>(
    s_n: usize,
    a_n: usize,
    (indptr, indices, data): (&'a [u64], &'a [u32], &'a [f64]),
    r: &'a [f64],
    psi: &'a [f64],
    gamma: f64,
    support: Support,
    set: rcmdp_core::Ambiguity<'a>,
) -> Model<'a> {
    let kernel = Kernel::Sparse {
        indptr,
        indices,
        data,
    };
    let budget = Budget::PerStateAction(psi);
    Model::new(
        s_n,
        a_n,
        kernel,
        Reward::StateAction(r),
        None,
        budget,
        gamma,
        support,
    )
    .and_then(|m| m.with_ambiguity(set))
    .unwrap()
}

#[test]
fn sparse_l1_rows_of_every_length_match_the_lp_dual() {
    let (s_n, a_n, gamma) = (60usize, 2usize, 0.9);
    let exec = Exec::default();
    let mut checked_long = 0;
    for seed in 0..24u64 {
        let mut rng = Rng(seed * 104_729 + 11);
        let support = if seed % 2 == 0 {
            Support::Nominal
        } else {
            Support::Simplex
        };
        let psi = [0.05, 0.3, 1.0, 2.5][(seed / 2 % 4) as usize];
        // Row lengths 1..=40, each row's columns distinct and sorted.
        let (indptr, indices, data, dense) = random_rows(&mut rng, s_n, s_n * a_n, |row| {
            1 + (row + seed as usize) % 40
        });
        let r: Vec<f64> = (0..s_n * a_n).map(|_| rng.next()).collect();
        // Values on a coarse grid: many ties, which the sweep breaks by state index.
        let v = rng.z(s_n);
        let kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let budget = Budget::Uniform(psi);
        let m = Model::new(
            s_n,
            a_n,
            kernel,
            Reward::StateAction(&r),
            None,
            budget,
            gamma,
            support,
        )
        .unwrap();
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = sweep.q_values(&exec);
        let k = sweep.worst_case_kernel(&exec);
        let as_dense = Model::new(
            s_n,
            a_n,
            Kernel::Dense(&dense),
            Reward::StateAction(&r),
            None,
            budget,
            gamma,
            support,
        )
        .unwrap();
        let k_dense = Sweep::new(as_dense, Weights::reward(), &v, &exec)
            .unwrap()
            .worst_case_kernel(&exec);
        for row in 0..s_n * a_n {
            let pbar = &dense[row * s_n..(row + 1) * s_n];
            let z: Vec<f64> = v.iter().map(|x| gamma * x).collect();
            let allowed: Vec<bool> = match support {
                Support::Nominal => pbar.iter().map(|&x| x > 0.0).collect(),
                Support::Simplex => vec![true; s_n],
            };
            let want = r[row] + dual_value(pbar, &z, &allowed, psi);
            let tag = format!("seed {seed}, row {row}, {support:?}, psi {psi}");
            assert!(
                (q[row] - want).abs() <= 1e-12,
                "{tag}: q {} != dual {want}",
                q[row]
            );
            // The worst-case distribution: in the set, allowed, and attaining q.
            let (lo, hi) = (k.indptr[row] as usize, k.indptr[row + 1] as usize);
            let mut p = vec![0.0; s_n];
            for e in lo..hi {
                p[k.indices[e] as usize] += k.data[e];
            }
            let mass: f64 = p.iter().sum();
            let dist: f64 = p.iter().zip(pbar).map(|(a, b)| (a - b).abs()).sum();
            let value: f64 = p.iter().zip(&z).map(|(a, b)| a * b).sum();
            assert!((mass - 1.0).abs() <= 1e-12, "{tag}: mass {mass}");
            assert!(
                dist <= psi + 1e-12,
                "{tag}: ||p - pbar||_1 = {dist} > {psi}"
            );
            assert!(p.iter().all(|&x| x >= 0.0), "{tag}: negative entry");
            assert!(
                (0..s_n).all(|j| allowed[j] || p[j] == 0.0),
                "{tag}: mass outside the support"
            );
            assert!(
                (r[row] + value - q[row]).abs() <= 1e-12,
                "{tag}: p . z != q"
            );
            let mut p_dense = vec![0.0; s_n];
            for e in k_dense.indptr[row] as usize..k_dense.indptr[row + 1] as usize {
                p_dense[k_dense.indices[e] as usize] += k_dense.data[e];
            }
            let gap = (0..s_n)
                .map(|j| (p[j] - p_dense[j]).abs())
                .fold(0.0, f64::max);
            assert!(
                gap <= 1e-15,
                "{tag}: sparse and dense kernels differ by {gap}"
            );
            if hi - lo > 16 {
                checked_long += 1;
            }
        }
    }
    assert!(checked_long > 500, "long rows checked: {checked_long}");
}

/// `max_mu mu + sum_j (z_j - mu) (lower_j if z_j >= mu else upper_j)`: the dual of the box
/// `lower <= p <= upper` in the simplex, concave and piecewise linear, so its maximum sits at
/// some `mu = z_k`.
fn interval_dual(z: &[f64], lower: &[f64], upper: &[f64]) -> f64 {
    let g = |mu: f64| {
        mu + (0..z.len())
            .map(|j| (z[j] - mu) * if z[j] >= mu { lower[j] } else { upper[j] })
            .sum::<f64>()
    };
    z.iter().map(|&mu| g(mu)).fold(f64::NEG_INFINITY, f64::max)
}

/// The sets other than L1 on sparse rows of every length (1 to 40 stored entries: the short
/// rows ordered by counting, the longer ones sorted), with ties in `v`: L-infinity in both
/// supports, weighted L1 and explicit bounds in nominal support, and s-rectangular L1 and
/// L-infinity. Each q-value against the set's dual in closed form (s,a-rectangular sets), and
/// the worst-case kernel against the dense layout of the same model entry for entry (both
/// order a row's candidates by `(v, state)`, the sparse rows without the shared sort).
#[test]
fn sparse_set_rows_of_every_length_match_their_duals_and_the_dense_layout() {
    use rcmdp_core::model::Rectangular;
    use rcmdp_core::Ambiguity;
    let (s_n, a_n, gamma) = (50usize, 2usize, 0.9);
    let exec = Exec::default();
    let mut checked_long = 0;
    for seed in 0..36u64 {
        let mut rng = Rng(seed * 7_919 + 3);
        let kind = seed % 6;
        let support = if kind == 1 {
            Support::Simplex
        } else {
            Support::Nominal
        };
        let psi = [0.02, 0.15, 0.6, 1.5][(seed / 6 % 4) as usize];
        let (indptr, indices, data, dense) = random_rows(&mut rng, s_n, s_n * a_n, |row| {
            1 + (row * 7 + seed as usize) % 40
        });
        let nnz = data.len();
        // Weights and bounds per stored entry, and the same at the dense positions.
        let weights: Vec<f64> = (0..nnz)
            .map(|_| [0.5, 1.0, 2.0, 0.3 + rng.next()][(rng.next() * 4.0) as usize % 4])
            .collect();
        let lower: Vec<f64> = data.iter().map(|&x| x * rng.next()).collect();
        let upper: Vec<f64> = data
            .iter()
            .map(|&x| (x + 0.3 * rng.next()).min(1.0))
            .collect();
        let spread = |x: &[f64], fill: f64| {
            let mut out = vec![fill; s_n * a_n * s_n];
            for row in 0..s_n * a_n {
                for e in indptr[row] as usize..indptr[row + 1] as usize {
                    out[row * s_n + indices[e] as usize] = x[e];
                }
            }
            out
        };
        let (dense_w, dense_lo, dense_hi) = (
            spread(&weights, 1.0),
            spread(&lower, 0.0),
            spread(&upper, 0.0),
        );
        let set = |sparse: bool| match kind {
            2 if sparse => Ambiguity::WeightedL1(&weights),
            2 => Ambiguity::WeightedL1(&dense_w),
            3 if sparse => Ambiguity::Bounds {
                lower: &lower,
                upper: &upper,
            },
            3 => Ambiguity::Bounds {
                lower: &dense_lo,
                upper: &dense_hi,
            },
            4 => Ambiguity::L1,
            _ => Ambiguity::Linf,
        };
        let rect = if kind >= 4 {
            Rectangular::State
        } else {
            Rectangular::StateAction
        };
        let r: Vec<f64> = (0..s_n * a_n).map(|_| rng.next()).collect();
        let v = rng.z(s_n);
        let budget = Budget::Uniform(psi);
        let sparse_kernel = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let build = |kernel, sparse| {
            Model::new(
                s_n,
                a_n,
                kernel,
                Reward::StateAction(&r),
                None,
                budget,
                gamma,
                support,
            )
            .and_then(|m| m.with_ambiguity(set(sparse)))
            .and_then(|m| m.with_rectangular(rect))
            .unwrap()
        };
        let m = build(sparse_kernel, true);
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let (q, k) = (sweep.q_values(&exec), sweep.worst_case_kernel(&exec));
        let md = build(Kernel::Dense(&dense), false);
        let sweep_d = Sweep::new(md, Weights::reward(), &v, &exec).unwrap();
        let (q_d, k_d) = (sweep_d.q_values(&exec), sweep_d.worst_case_kernel(&exec));
        let z: Vec<f64> = v.iter().map(|x| gamma * x).collect();
        for row in 0..s_n * a_n {
            let pbar = &dense[row * s_n..(row + 1) * s_n];
            let tag = format!("seed {seed}, kind {kind}, row {row}, {support:?}, psi {psi}");
            let allowed: Vec<bool> = match support {
                Support::Nominal => pbar.iter().map(|&x| x > 0.0).collect(),
                Support::Simplex => vec![true; s_n],
            };
            let at = |x: &[f64]| x[row * s_n..(row + 1) * s_n].to_vec();
            let want = match kind {
                0 | 1 => {
                    let lo: Vec<f64> = pbar.iter().map(|&x| (x - psi).max(0.0)).collect();
                    let hi: Vec<f64> = (0..s_n)
                        .map(|j| {
                            if allowed[j] {
                                (pbar[j] + psi).min(1.0)
                            } else {
                                0.0
                            }
                        })
                        .collect();
                    Some(interval_dual(&z, &lo, &hi))
                }
                2 => Some(weighted_l1_dual(pbar, &z, &at(&dense_w), psi, &allowed)),
                3 => Some(interval_dual(&z, &at(&dense_lo), &at(&dense_hi))),
                _ => None,
            };
            if let Some(want) = want {
                assert!(
                    (q[row] - r[row] - want).abs() <= 1e-9,
                    "{tag}: q {} != dual {}",
                    q[row],
                    r[row] + want
                );
            }
            assert!(
                (q[row] - q_d[row]).abs() <= 1e-12,
                "{tag}: sparse q {} != dense q {}",
                q[row],
                q_d[row]
            );
            let densify = |k: &rcmdp_core::Csr| {
                let mut p = vec![0.0; s_n];
                for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                    p[k.indices[e] as usize] += k.data[e];
                }
                p
            };
            let (p, p_d) = (densify(&k), densify(&k_d));
            let mass: f64 = p.iter().sum();
            assert!((mass - 1.0).abs() <= 1e-12, "{tag}: mass {mass}");
            assert!(p.iter().all(|&x| x >= 0.0), "{tag}: negative entry");
            assert!(
                (0..s_n).all(|j| allowed[j] || p[j] == 0.0),
                "{tag}: mass outside the support"
            );
            let gap = (0..s_n).map(|j| (p[j] - p_d[j]).abs()).fold(0.0, f64::max);
            assert!(
                gap <= 1e-15,
                "{tag}: sparse and dense kernels differ by {gap}"
            );
            if indptr[row + 1] - indptr[row] > 16 {
                checked_long += 1;
            }
        }
    }
    assert!(checked_long > 1000, "long rows checked: {checked_long}");
}

/// `Sweep::optimality` against the per-row `q_values`: each state's value and action are the
/// maximum and first maximiser of its rows' q-values, bit for bit. Returns the q-values.
fn optimality_equals_its_rows(sweep: &Sweep<'_, '_>, exec: &Exec<'_>) -> Vec<f64> {
    let (s_n, a_n) = (sweep.model.n_states, sweep.model.n_actions);
    let (tv, policy) = sweep.optimality(exec);
    let q = sweep.q_values(exec);
    for s in 0..s_n {
        let qs = &q[s * a_n..(s + 1) * a_n];
        let best = (0..a_n).fold(0, |b, a| if qs[a] > qs[b] { a } else { b });
        let tag = format!("A {a_n}, state {s}");
        assert_eq!(
            tv[s].to_bits(),
            qs[best].to_bits(),
            "{tag}: {} vs {}",
            tv[s],
            qs[best]
        );
        assert_eq!(policy[s] as usize, best, "{tag}");
    }
    q
}

/// Weighted L1 on sparse rows in nominal support: a sweep solves rows side by side (eight
/// rows at a time, two states' actions where a state has four; rows of up to 16 entries,
/// budgets above 0); every other row one by one, whatever the rest of its group takes. The optimality sweep must give the per-row q-values' maximum and first maximiser
/// bit for bit, for every number of actions (a last, partial group of lanes), mixed row
/// lengths (short rows padded, long rows taking the row path) and budgets with zeros among
/// them, and the q-values must match the set's dual (golden-section search, no shared code).
#[test]
fn weighted_l1_states_solved_side_by_side_equal_their_rows() {
    use rcmdp_core::Ambiguity;
    let (s_n, gamma) = (40usize, 0.9);
    let exec = Exec::default();
    let mut side_by_side = 0;
    for (seed, a_n) in [1usize, 2, 3, 4, 5, 7, 8, 9].into_iter().enumerate() {
        let mut rng = Rng(seed as u64 * 6_271 + 17);
        let rows = s_n * a_n;
        let (indptr, indices, data, dense) =
            random_rows(&mut rng, s_n, rows, |row| 1 + (row * 5 + seed) % 20);
        let weights: Vec<f64> = (0..data.len())
            .map(|_| [0.5, 1.0, 2.0, 0.3 + rng.next()][(rng.next() * 4.0) as usize % 4])
            .collect();
        // Budgets per pair: zeros (the row path), small, and past the vertex.
        let psi: Vec<f64> = (0..rows)
            .map(|row| [0.0, 0.05, 0.4, 1.2, 3.0][(row * 3 + seed) % 5])
            .collect();
        let r: Vec<f64> = (0..rows).map(|_| rng.next()).collect();
        let v = rng.z(s_n);
        let m = sparse_model(
            s_n,
            a_n,
            (&indptr, &indices, &data),
            &r,
            &psi,
            gamma,
            Support::Nominal,
            Ambiguity::WeightedL1(&weights),
        );
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = optimality_equals_its_rows(&sweep, &exec);
        let z: Vec<f64> = v.iter().map(|x| gamma * x).collect();
        for s in 0..s_n {
            let qs = &q[s * a_n..(s + 1) * a_n];
            let tag = format!("A {a_n}, state {s}");
            let short = (0..a_n).filter(|&a| {
                let row = s * a_n + a;
                psi[row] > 0.0 && indptr[row + 1] - indptr[row] <= 16
            });
            if a_n > 1 && short.count() == a_n {
                side_by_side += 1;
            }
            for a in 0..a_n {
                let row = s * a_n + a;
                let pbar = &dense[row * s_n..(row + 1) * s_n];
                let allowed: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
                let mut w = vec![1.0; s_n];
                for e in indptr[row] as usize..indptr[row + 1] as usize {
                    w[indices[e] as usize] = weights[e];
                }
                let want = r[row] + weighted_l1_dual(pbar, &z, &w, psi[row], &allowed);
                assert!(
                    (qs[a] - want).abs() <= 1e-9,
                    "{tag}, action {a}: {} vs {want}",
                    qs[a]
                );
            }
        }
    }
    // Some states have every action on the side-by-side path (the rest mix in the row path).
    assert!(side_by_side > 0, "no state solved side by side");
}

/// KL on sparse rows (any support: KL keeps `pbar`'s): the optimality sweep solves a state's
/// short rows side by side and must give the per-row q-values' maximum and first maximiser bit
/// for bit, for every number of actions, mixed lengths (rows over 16 entries take the
/// row-by-row solve), zeros among the budgets, and q-values that match the 1-D dual.
#[test]
fn kl_states_solved_side_by_side_equal_their_rows() {
    use rcmdp_core::Ambiguity;
    let (s_n, gamma) = (40usize, 0.9);
    let exec = Exec::default();
    for (seed, a_n) in [1usize, 2, 3, 4, 5, 7, 8, 9].into_iter().enumerate() {
        let mut rng = Rng(seed as u64 * 7_919 + 29);
        let rows = s_n * a_n;
        let (indptr, indices, data, _) =
            random_rows(&mut rng, s_n, rows, |row| 1 + (row * 5 + seed) % 20);
        let psi: Vec<f64> = (0..rows)
            .map(|row| [0.0, 0.01, 0.1, 0.8, 4.0][(row * 3 + seed) % 5])
            .collect();
        let r: Vec<f64> = (0..rows).map(|_| rng.next()).collect();
        let v = rng.z(s_n);
        let support = [Support::Nominal, Support::Simplex][seed % 2];
        let m = sparse_model(
            s_n,
            a_n,
            (&indptr, &indices, &data),
            &r,
            &psi,
            gamma,
            support,
            Ambiguity::Kl,
        );
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = optimality_equals_its_rows(&sweep, &exec);
        let z: Vec<f64> = v.iter().map(|x| gamma * x).collect();
        for s in 0..s_n {
            let qs = &q[s * a_n..(s + 1) * a_n];
            let tag = format!("A {a_n}, state {s}");
            for a in 0..a_n {
                let row = s * a_n + a;
                let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                let pbar: Vec<f64> = data[lo..hi].to_vec();
                let zr: Vec<f64> = indices[lo..hi].iter().map(|&c| z[c as usize]).collect();
                let want = r[row] + kl_dual_max(&pbar, &zr, psi[row]);
                assert!(
                    (qs[a] - want).abs() <= 1e-8,
                    "{tag}, action {a}: {} vs {want}",
                    qs[a]
                );
            }
        }
    }
}

/// L-infinity on sparse rows in nominal support: a sweep takes a state's short rows side by
/// side (the dual at its breakpoints, `interval_values`) and must give the per-row q-values'
/// maximum and first maximiser bit for bit, for every number of actions, mixed lengths (rows
/// over 16 entries take the greedy), zeros in `pbar` (stored entries, which nature may raise)
/// and zeros among the budgets; the q-values match the greedy written out here, and the
/// worst-case kernel (the greedy's minimiser) attains them.
#[test]
fn linf_states_solved_side_by_side_equal_their_rows() {
    use rcmdp_core::Ambiguity;
    let (s_n, gamma) = (40usize, 0.9);
    let exec = Exec::default();
    let mut side_by_side = 0;
    for (seed, a_n) in [1usize, 2, 3, 4, 5, 7, 8, 9].into_iter().enumerate() {
        let mut rng = Rng(seed as u64 * 3_571 + 11);
        let rows = s_n * a_n;
        let (indptr, indices, mut data, _) =
            random_rows(&mut rng, s_n, rows, |row| 1 + (row * 5 + seed) % 20);
        // stored zeros: every third entry of rows with three or more (renormalised)
        for row in 0..rows {
            let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
            if hi - lo >= 3 {
                for e in (lo..hi).step_by(3) {
                    data[e] = 0.0;
                }
                let total: f64 = data[lo..hi].iter().sum();
                data[lo..hi].iter_mut().for_each(|x| *x /= total);
            }
        }
        let psi: Vec<f64> = (0..rows)
            .map(|row| [0.0, 0.02, 0.1, 0.6, 2.0][(row * 3 + seed) % 5])
            .collect();
        let r: Vec<f64> = (0..rows).map(|_| rng.next()).collect();
        let v: Vec<f64> = (0..s_n).map(|_| rng.z(1)[0] + 0.5 * rng.next()).collect();
        let m = sparse_model(
            s_n,
            a_n,
            (&indptr, &indices, &data),
            &r,
            &psi,
            gamma,
            Support::Nominal,
            Ambiguity::Linf,
        );
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = optimality_equals_its_rows(&sweep, &exec);
        let kernel = sweep.worst_case_kernel(&exec);
        side_by_side += (0..s_n)
            .filter(|s| {
                a_n > 1
                    && (s * a_n..(s + 1) * a_n)
                        .all(|row| psi[row] > 0.0 && indptr[row + 1] - indptr[row] <= 16)
            })
            .count();
        let z: Vec<f64> = v.iter().map(|x| gamma * x).collect();
        for row in 0..rows {
            let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
            let (pbar, cols) = (&data[lo..hi], &indices[lo..hi]);
            let zr: Vec<f64> = cols.iter().map(|&c| z[c as usize]).collect();
            let mut order: Vec<usize> = (0..zr.len()).collect();
            order.sort_by(|&i, &j| zr[i].total_cmp(&zr[j]));
            let lower: Vec<f64> = pbar.iter().map(|&x| (x - psi[row]).max(0.0)).collect();
            let mut rest = 1.0 - lower.iter().sum::<f64>();
            let mut want = r[row] + lower.iter().zip(&zr).map(|(l, z)| l * z).sum::<f64>();
            for j in order {
                let add = ((pbar[j] + psi[row]).min(1.0) - lower[j]).min(rest.max(0.0));
                want += add * zr[j];
                rest -= add;
            }
            let tag = format!("A {a_n}, row {row}");
            assert!(
                (q[row] - want).abs() <= 1e-12,
                "{tag}: {} vs {want}",
                q[row]
            );
            let (klo, khi) = (kernel.indptr[row] as usize, kernel.indptr[row + 1] as usize);
            let attained = r[row]
                + (klo..khi)
                    .map(|e| kernel.data[e] * z[kernel.indices[e] as usize])
                    .sum::<f64>();
            assert!(
                (attained - q[row]).abs() <= 1e-12,
                "{tag}: kernel {attained} vs {}",
                q[row]
            );
        }
    }
    // Some states have every action on the side-by-side path (the rest mix in the rows).
    assert!(side_by_side > 0, "no state solved side by side");
}
