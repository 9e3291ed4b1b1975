//! The penalised KL nature (`Ambiguity::KlPenalty`, budget the temperature `tau`) in the
//! Bellman sweep, dense and sparse rows, rewards per pair and per transition, both supports:
//! each q-value against `r + gamma (-tau log sum_j pbar_j exp(-v_j / tau))` (rewards per
//! transition: `-(gamma tau) log sum_j pbar_j exp(-(r_j + gamma v_j) / (gamma tau))`), the
//! plain minimum over pbar's support at `tau = 0`, and each row of the worst-case kernel
//! against the Gibbs tilt.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::{Ambiguity, Budget, Exec, Kernel, Model, Reward, Support, Sweep, Weights};

mod common;
use common::Rng;

const S: usize = 40;
const A: usize = 2;
const GAMMA: f64 = 0.9;
const TAUS: [f64; 4] = [0.0, 0.01, 0.5, 50.0];

#[test]
fn kl_penalty_rows_of_every_layout_match_the_closed_form() {
    let exec = Exec::default();
    for case in 0..8 {
        let (sparse, transition) = (case & 1 == 1, case & 2 == 2);
        let support = if case & 4 == 4 {
            Support::Nominal
        } else {
            Support::Simplex
        };
        let mut rng = Rng(90 + case as u64);
        let mut p = vec![0.0; S * A * S];
        for row in 0..S * A {
            let keep: Vec<usize> = (0..S)
                .filter(|&j| j == row % S || rng.next() > 0.6)
                .collect();
            let w: Vec<f64> = keep.iter().map(|_| 0.05 + rng.next()).collect();
            let total: f64 = w.iter().sum();
            for (&c, x) in keep.iter().zip(&w) {
                p[row * S + c] = x / total;
            }
        }
        let r_sa: Vec<f64> = (0..S * A).map(|_| rng.next() - 0.5).collect();
        let r_tr: Vec<f64> = (0..S * A * S).map(|_| rng.next() - 0.5).collect();
        let budget: Vec<f64> = (0..S * A).map(|k| TAUS[k % 4]).collect();
        // Ties: v on a coarse grid.
        let v: Vec<f64> = (0..S).map(|_| (8.0 * rng.next()).floor() - 4.0).collect();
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
        let kernel = if sparse {
            Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            }
        } else {
            Kernel::Dense(&p)
        };
        let reward = match (transition, sparse) {
            (true, true) => Reward::Transition(&r_csr),
            (true, false) => Reward::Transition(&r_tr),
            _ => Reward::StateAction(&r_sa),
        };
        let budget = Budget::PerStateAction(&budget[..]);
        let m = Model::new(S, A, kernel, reward, None, budget, GAMMA, support)
            .and_then(|m| m.with_ambiguity(Ambiguity::KlPenalty))
            .unwrap();
        assert!(!m.is_nominal());
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = sweep.q_values(&exec);
        let k = sweep.worst_case_kernel(&exec);
        for row in 0..S * A {
            let pbar = &p[row * S..(row + 1) * S];
            let z: Vec<f64> = (0..S)
                .map(|j| if transition { r_tr[row * S + j] } else { 0.0 } + GAMMA * v[j])
                .collect();
            let r_row = if transition { 0.0 } else { r_sa[row] };
            let tau = GAMMA * TAUS[row % 4];
            let on: Vec<usize> = (0..S).filter(|&j| pbar[j] > 0.0).collect();
            let zmin = on.iter().map(|&j| z[j]).fold(f64::INFINITY, f64::min);
            let mut tilt = vec![0.0; S];
            let want = if tau == 0.0 {
                let arg: f64 = on.iter().filter(|&&j| z[j] == zmin).map(|&j| pbar[j]).sum();
                for &j in on.iter().filter(|&&j| z[j] == zmin) {
                    tilt[j] = pbar[j] / arg;
                }
                r_row + zmin
            } else {
                let mut s = 0.0;
                for &j in &on {
                    tilt[j] = pbar[j] * (-(z[j] - zmin) / tau).exp();
                    s += tilt[j];
                }
                tilt.iter_mut().for_each(|x| *x /= s);
                r_row + zmin - tau * s.ln()
            };
            let tag = format!("case {case} row {row} (tau {tau})");
            assert!(
                (q[row] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                "{tag}: {} vs {want}",
                q[row]
            );
            let mut dist = vec![0.0; S];
            for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                dist[k.indices[e] as usize] += k.data[e];
            }
            for j in 0..S {
                assert!((dist[j] - tilt[j]).abs() <= 1e-12, "{tag}: entry {j}");
            }
        }
    }
}
