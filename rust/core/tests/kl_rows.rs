//! KL sets (`Ambiguity::Kl`) in the Bellman sweep, in every row layout the sweep has for them:
//! dense rows against the shared tabulation (rewards per pair), dense rows solved one by one
//! (rewards per transition), and sparse rows of 10 and of 70 stored entries (the short rows by
//! the per-row solve, the long ones by the series passes). Each q-value against the dual
//! `max_lam -lam psi - lam log E_pbar exp(-z / lam)` on a fine grid refined by golden section,
//! and each row of the worst-case kernel: a distribution on pbar's support, inside the ball
//! `KL(p || pbar) <= psi`, that attains q.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::{Ambiguity, Budget, Exec, Kernel, Model, Reward, Support, Sweep, Weights};

mod common;
use common::{kl, kl_dual_max, Rng};

const S: usize = 80;
const A: usize = 2;
const GAMMA: f64 = 0.9;

struct Layout {
    sparse: bool,
    transition: bool,
    /// `v` has one huge entry, at a state half of the rows do not reach: the sweep's shared
    /// tabulation spans that range, too coarse for those rows, which then take the row's own
    /// solve.
    outlier: bool,
}

/// Row `row`'s stored length in the sparse layout: short and long rows alternate.
fn stored(row: usize) -> usize {
    if row % 2 == 0 {
        10
    } else {
        70
    }
}

#[test]
fn kl_rows_of_every_layout_match_the_dual_and_stay_in_the_ball() {
    let exec = Exec::default();
    for (case, layout) in [
        (false, false, false),
        (false, true, false),
        (true, false, false),
        (true, true, false),
        (false, false, true),
    ]
    .into_iter()
    .map(|(sparse, transition, outlier)| Layout {
        sparse,
        transition,
        outlier,
    })
    .enumerate()
    {
        let mut rng = Rng(40 + case as u64);
        // Dense rows with zeros; sparse rows keep `stored(row)` random columns of them.
        let mut p = vec![0.0; S * A * S];
        for row in 0..S * A {
            let keep: Vec<usize> = if layout.sparse {
                let mut cols: Vec<usize> = Vec::new();
                while cols.len() < stored(row) {
                    let c = (rng.next() * S as f64) as usize % S;
                    if !cols.contains(&c) {
                        cols.push(c);
                    }
                }
                cols
            } else {
                let skip_first = layout.outlier && row % 2 == 0;
                (0..S)
                    .filter(|&j| rng.next() > 0.2 && !(skip_first && j == 0))
                    .collect()
            };
            let w: Vec<f64> = keep.iter().map(|_| 0.05 + rng.next()).collect();
            let total: f64 = w.iter().sum();
            for (&c, x) in keep.iter().zip(&w) {
                p[row * S + c] = x / total;
            }
        }
        let r_sa: Vec<f64> = (0..S * A).map(|_| rng.next() - 0.5).collect();
        let r_tr: Vec<f64> = (0..S * A * S).map(|_| rng.next() - 0.5).collect();
        let budget: Vec<f64> = (0..S * A).map(|k| [0.01, 0.1, 0.6][k % 3]).collect();
        let mut v: Vec<f64> = (0..S).map(|_| 4.0 * rng.next() - 2.0).collect();
        if layout.outlier {
            v[0] = 1e4;
        }
        let (mut indptr, mut indices, mut data, mut r_csr) = (vec![0u64], vec![], vec![], vec![]);
        for row in 0..S * A {
            for j in 0..S {
                if p[row * S + j] > 0.0 {
                    indices.push(j as u32);
                    data.push(p[row * S + j]);
                    r_csr.push(r_tr[row * S + j]);
                }
            }
            indptr.push(indices.len() as u64);
        }
        let kernel = if layout.sparse {
            Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            }
        } else {
            Kernel::Dense(&p)
        };
        let reward = match (layout.transition, layout.sparse) {
            (true, true) => Reward::Transition(&r_csr),
            (true, false) => Reward::Transition(&r_tr),
            _ => Reward::StateAction(&r_sa),
        };
        let budget = Budget::PerStateAction(&budget[..]);
        let m = Model::new(S, A, kernel, reward, None, budget, GAMMA, Support::Simplex)
            .and_then(|m| m.with_ambiguity(Ambiguity::Kl))
            .unwrap();
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = sweep.q_values(&exec);
        let k = sweep.worst_case_kernel(&exec);
        for row in 0..S * A {
            let pbar = &p[row * S..(row + 1) * S];
            let z: Vec<f64> = (0..S)
                .map(|j| {
                    let r = if layout.transition {
                        r_tr[row * S + j]
                    } else {
                        0.0
                    };
                    r + GAMMA * v[j]
                })
                .collect();
            let r_row = if layout.transition { 0.0 } else { r_sa[row] };
            let psi = [0.01, 0.1, 0.6][row % 3];
            let want = r_row + kl_dual_max(pbar, &z, psi);
            let tag = format!("case {case} row {row} (psi {psi})");
            assert!(
                (q[row] - want).abs() <= 1e-8 * (1.0 + want.abs()),
                "{tag}: {} vs {want}",
                q[row]
            );
            let mut dist = vec![0.0; S];
            for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                dist[k.indices[e] as usize] += k.data[e];
            }
            let total: f64 = dist.iter().sum();
            assert!((total - 1.0).abs() < 1e-12, "{tag}: sums to {total}");
            for j in 0..S {
                assert!(
                    dist[j] >= 0.0 && (pbar[j] > 0.0 || dist[j] == 0.0),
                    "{tag}: {dist:?}"
                );
            }
            assert!(
                kl(&dist, pbar) <= psi * (1.0 + 1e-9) + 1e-12,
                "{tag}: outside the ball"
            );
            let value = r_row + dist.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
            assert!(
                (value - q[row]).abs() <= 1e-9 * (1.0 + q[row].abs()),
                "{tag}: kernel value {value}"
            );
        }
    }
}
