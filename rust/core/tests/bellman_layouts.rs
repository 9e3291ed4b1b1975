//! The Bellman sweep in every layout the core accepts (dense and CSR kernels, rewards per pair
//! and per transition, budgets uniform and per pair, both supports, the L1, weighted L1 and
//! L-infinity sets, shaping, the Lagrangian weights) against a row-by-row brute force: each
//! q-value is the minimum of `p . z` over the vertices of the row's set (tests/common), with
//! `z` built here from the raw arrays. Then the operators built on the rows: the optimality
//! sweep, the evaluation of a randomised policy, the worst-case kernels (distributions in the
//! set, in the support, attaining the q-value) and the policy kernel.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::model::Target;
use rcmdp_core::{
    Ambiguity, Budget, Csr, Exec, Kernel, Model, Policy, Reward, Support, Sweep, Weights,
};

mod common;
use common::{interval_min, weighted_l1_min, Rng};

/// One random model in dense form, and what the test makes of it.
struct Case {
    s: usize,
    a: usize,
    p: Vec<f64>,       // (S*A) x S
    r_sa: Vec<f64>,    // S*A
    d_sa: Vec<f64>,    // S*A
    r_tr: Vec<f64>,    // S*A*S, dense layout
    d_tr: Vec<f64>,    // S*A*S
    budget: Vec<f64>,  // S*A
    weights: Vec<f64>, // S*A*S, weighted L1
    /// Weighted L1 on a dense kernel with one weight per next state, `(S,)` (every row of
    /// `weights` is then the same).
    per_state_weights: bool,
    phi: Vec<f64>, // S, shaping potential
    v: Vec<f64>,   // S
    pi: Vec<f64>,  // S*A, a randomised policy
    sparse: bool,
    transition: bool, // rewards per transition
    uniform: bool,    // one budget for every pair
    support: Support,
    set: u8,              // 0 L1, 1 weighted L1, 2 L-infinity
    shaping: Option<f64>, // the next-state coefficient of r's shaping
    gamma: f64,
}

fn grid(rng: &mut Rng, lo: f64, steps: f64) -> f64 {
    lo + (rng.next() * steps).floor() * 0.5
}

fn case(seed: u64) -> Case {
    let mut rng = Rng(seed * 7919 + 1);
    let s = 1 + (seed % 3) as usize;
    let a = 1 + (seed / 3 % 3) as usize;
    let rows = s * a;
    let mut p = Vec::with_capacity(rows * s);
    for _ in 0..rows {
        p.extend(rng.distribution(s, 0.4));
    }
    let budgets = [0.0, 0.05, 0.3, 0.8, 2.5];
    let pick = |rng: &mut Rng| budgets[(rng.next() * 5.0) as usize % 5];
    let set = (seed / 9 % 3) as u8;
    let sparse = seed / 27 % 2 == 1;
    let support = if seed / 54 % 2 == 1 || (sparse && set == 1) {
        Support::Nominal // weighted L1 on a CSR kernel lives on its pattern
    } else {
        Support::Simplex
    };
    let per_state_weights = !sparse && set == 1 && seed >= 108;
    let mut c = Case {
        s,
        a,
        r_sa: (0..rows).map(|_| grid(&mut rng, -1.0, 5.0)).collect(),
        d_sa: (0..rows).map(|_| grid(&mut rng, -2.0, 4.0)).collect(),
        r_tr: (0..rows * s).map(|_| grid(&mut rng, -1.0, 5.0)).collect(),
        d_tr: (0..rows * s).map(|_| grid(&mut rng, -2.0, 4.0)).collect(),
        budget: (0..rows).map(|_| pick(&mut rng)).collect(),
        weights: (0..rows * s)
            .map(|_| [0.5, 1.0, 2.0][(rng.next() * 3.0) as usize % 3])
            .collect(),
        phi: (0..s).map(|_| grid(&mut rng, -1.0, 4.0)).collect(),
        v: rng.z(s).iter().map(|x| 3.0 * x).collect(),
        pi: (0..s).flat_map(|_| rng.distribution(a, 0.3)).collect(),
        p,
        sparse,
        transition: seed % 2 == 1,
        uniform: seed / 5 % 4 == 0,
        support,
        set,
        shaping: [None, Some(0.9), Some(1.0)][(seed / 2 % 3) as usize],
        gamma: 0.9,
        per_state_weights,
    };
    if per_state_weights {
        let first: Vec<f64> = c.weights[..s].to_vec();
        for row in c.weights.chunks_exact_mut(s) {
            row.copy_from_slice(&first);
        }
    }
    c
}

/// The CSR form of the dense kernel (zeros dropped) and the map from (row, column) to its
/// storage position.
fn csr(c: &Case) -> (Vec<u64>, Vec<u32>, Vec<f64>, Vec<Option<usize>>) {
    let (mut indptr, mut indices, mut data) = (vec![0u64], vec![], vec![]);
    let mut pos = vec![None; c.p.len()];
    for row in 0..c.s * c.a {
        for j in 0..c.s {
            let x = c.p[row * c.s + j];
            if x != 0.0 {
                pos[row * c.s + j] = Some(indices.len());
                indices.push(j as u32);
                data.push(x);
            }
        }
        indptr.push(indices.len() as u64);
    }
    (indptr, indices, data, pos)
}

/// Arrays in the kernel's per-transition layout (CSR: the stored entries only).
fn in_layout(x: &[f64], pos: &[Option<usize>], sparse: bool) -> Vec<f64> {
    if !sparse {
        return x.to_vec();
    }
    let mut out = vec![0.0; pos.iter().flatten().count()];
    for (i, p) in pos.iter().enumerate() {
        if let Some(k) = p {
            out[*k] = x[i];
        }
    }
    out
}

/// `z_j = r'(s, a, j) + gamma v_j` of one row, computed from the raw arrays: per-transition
/// entries off a CSR pattern earn 0, shaping adds `phi(s) - next phi(j)` to `r`.
fn row_z(c: &Case, w: Weights, row: usize) -> Vec<f64> {
    let s = row / c.a;
    (0..c.s)
        .map(|j| {
            let stored = !c.sparse || c.p[row * c.s + j] != 0.0;
            let tr = |x: &[f64]| if stored { x[row * c.s + j] } else { 0.0 };
            let (mut r, d) = if c.transition {
                (tr(&c.r_tr), tr(&c.d_tr))
            } else {
                (c.r_sa[row], c.d_sa[row])
            };
            if let Some(next) = c.shaping {
                r += c.phi[s] - next * c.phi[j];
            }
            w.w_r * r + w.w_d * d + c.gamma * c.v[j]
        })
        .collect()
}

fn allowed(c: &Case, row: usize) -> Vec<bool> {
    (0..c.s)
        .map(|j| c.support == Support::Simplex || c.p[row * c.s + j] != 0.0)
        .collect()
}

fn psi(c: &Case, row: usize) -> f64 {
    if c.uniform {
        c.budget[0]
    } else {
        c.budget[row]
    }
}

/// The brute-force q-value of one row.
fn reference_q(c: &Case, w: Weights, row: usize) -> f64 {
    let z = row_z(c, w, row);
    let pbar = &c.p[row * c.s..(row + 1) * c.s];
    let ok = allowed(c, row);
    let psi = psi(c, row);
    match c.set {
        0 => weighted_l1_min(pbar, &z, &vec![1.0; c.s], psi, &ok),
        1 => weighted_l1_min(pbar, &z, &c.weights[row * c.s..(row + 1) * c.s], psi, &ok),
        _ => {
            let lower: Vec<f64> = pbar.iter().map(|x| (x - psi).max(0.0)).collect();
            let upper: Vec<f64> = (0..c.s)
                .map(|j| if ok[j] { (pbar[j] + psi).min(1.0) } else { 0.0 })
                .collect();
            interval_min(&z, &lower, &upper)
        }
    }
}

/// The distance of `p` from `pbar` in the set's own norm, compared with the budget.
fn in_set(c: &Case, row: usize, p: &[f64]) -> bool {
    let pbar = &c.p[row * c.s..(row + 1) * c.s];
    let psi = psi(c, row);
    let tol = 1e-12;
    match c.set {
        0 => (0..c.s).map(|j| (p[j] - pbar[j]).abs()).sum::<f64>() <= psi + tol,
        1 => {
            let w = &c.weights[row * c.s..(row + 1) * c.s];
            (0..c.s).map(|j| w[j] * (p[j] - pbar[j]).abs()).sum::<f64>() <= psi + tol
        }
        _ => (0..c.s).all(|j| (p[j] - pbar[j]).abs() <= psi + tol),
    }
}

/// Row `row` of a kernel, dense; its stored states must increase (the kernels' CSR contract).
fn dense_row(k: &Csr, row: usize) -> Vec<f64> {
    let (lo, hi) = (k.indptr[row] as usize, k.indptr[row + 1] as usize);
    assert!(
        k.indices[lo..hi].windows(2).all(|w| w[0] < w[1]),
        "row {row}: states {:?} not increasing",
        &k.indices[lo..hi]
    );
    let mut out = vec![0.0; k.n_cols];
    for e in lo..hi {
        out[k.indices[e] as usize] += k.data[e];
    }
    out
}

fn close(got: f64, want: f64) -> bool {
    (got - want).abs() <= 1e-9 * (1.0 + want.abs())
}

/// Builds the case's model (in its layout) and checks every operator against the reference.
fn check(c: &Case, seed: u64) {
    let (indptr, indices, data, pos) = csr(c);
    let kernel = if c.sparse {
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        }
    } else {
        Kernel::Dense(&c.p)
    };
    let (r_tr, d_tr) = (
        in_layout(&c.r_tr, &pos, c.sparse),
        in_layout(&c.d_tr, &pos, c.sparse),
    );
    let (r, d) = if c.transition {
        (Reward::Transition(&r_tr), Reward::Transition(&d_tr))
    } else {
        (Reward::StateAction(&c.r_sa), Reward::StateAction(&c.d_sa))
    };
    let budget = if c.uniform {
        Budget::Uniform(c.budget[0])
    } else {
        Budget::PerStateAction(&c.budget)
    };
    let weights = if c.per_state_weights {
        c.weights[..c.s].to_vec()
    } else {
        in_layout(&c.weights, &pos, c.sparse)
    };
    let set = match c.set {
        0 => Ambiguity::L1,
        1 => Ambiguity::WeightedL1(&weights),
        _ => Ambiguity::Linf,
    };
    let mut m = Model::new(c.s, c.a, kernel, r, Some(d), budget, c.gamma, c.support)
        .and_then(|m| m.with_ambiguity(set))
        .unwrap();
    if let Some(next) = c.shaping {
        m = m.with_shaping(Target::Reward, &c.phi, next).unwrap();
    }
    let exec = Exec::default();
    let tag = format!(
        "seed {seed} (S={}, A={}, sparse {}, transition {}, set {}, support {:?}, shaping {:?})",
        c.s, c.a, c.sparse, c.transition, c.set, c.support, c.shaping
    );
    for w in [
        Weights::reward(),
        Weights::constraint(),
        Weights::lagrangian(0.7),
    ] {
        let sweep = Sweep::new(m, w, &c.v, &exec).unwrap();
        let q = sweep.q_values(&exec);
        let want: Vec<f64> = (0..c.s * c.a).map(|row| reference_q(c, w, row)).collect();
        for row in 0..c.s * c.a {
            assert!(
                close(q[row], want[row]),
                "{tag}, {w:?}: q {q:?} != {want:?}"
            );
        }
        // the optimality sweep: the largest q of each state and its first maximiser
        let (tv, greedy) = sweep.optimality(&exec);
        for s in 0..c.s {
            let best = (0..c.a)
                .map(|a| want[s * c.a + a])
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(close(tv[s], best), "{tag}: T v {tv:?}");
            // the documented tie rule: the first maximiser
            let first = (0..c.a).find(|&a| q[s * c.a + a] == tv[s]);
            assert_eq!(first, Some(greedy[s] as usize), "{tag}: greedy {greedy:?}");
        }
        // a randomised policy: each state's own weights
        let policy = Policy::Randomized(&c.pi);
        let ev = sweep.evaluation(&policy, &exec);
        for s in 0..c.s {
            let mix: f64 = (0..c.a)
                .map(|a| c.pi[s * c.a + a] * want[s * c.a + a])
                .sum();
            assert!(close(ev[s], mix), "{tag}: T_pi v {ev:?}");
        }
        // nature's rows: distributions in the set and the support that attain q
        let k = sweep.worst_case_kernel(&exec);
        assert_eq!((k.n_rows, k.n_cols), (c.s * c.a, c.s));
        for row in 0..c.s * c.a {
            let p = dense_row(&k, row);
            assert!(
                (p.iter().sum::<f64>() - 1.0).abs() < 1e-12,
                "{tag}: row {row} {p:?}"
            );
            if c.sparse && c.set == 0 {
                // A sparse L1 row stores P's entries, and nature's destination off P's
                // pattern only when it gives it mass.
                for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                    let j = k.indices[e] as usize;
                    assert!(
                        c.p[row * c.s + j] > 0.0 || k.data[e] > 0.0,
                        "{tag}: row {row} stores an empty state {j} off the pattern"
                    );
                }
            }
            let ok = allowed(c, row);
            for j in 0..c.s {
                assert!(
                    p[j] >= 0.0 && (ok[j] || p[j] == 0.0),
                    "{tag}: row {row} {p:?}"
                );
            }
            assert!(in_set(c, row, &p), "{tag}: row {row} {p:?} outside the set");
            let z = row_z(c, w, row);
            let value: f64 = p.iter().zip(&z).map(|(a, b)| a * b).sum();
            assert!(
                close(value, want[row]),
                "{tag}: row {row} attains {value} != {}",
                want[row]
            );
        }
        // the policy's kernel mixes those rows by pi, and T_pi v comes with it
        let (kp, tpv) = sweep.policy_kernel(&policy, &exec);
        assert_eq!((kp.n_rows, kp.n_cols), (c.s, c.s));
        for s in 0..c.s {
            assert!(close(tpv[s], ev[s]), "{tag}: policy kernel T_pi v {tpv:?}");
            let got = dense_row(&kp, s);
            for j in 0..c.s {
                let mix: f64 = (0..c.a)
                    .map(|a| c.pi[s * c.a + a] * dense_row(&k, s * c.a + a)[j])
                    .sum();
                assert!(
                    (got[j] - mix).abs() < 1e-12,
                    "{tag}: policy kernel row {s} {got:?}"
                );
            }
        }
    }
}

#[test]
fn sweeps_match_the_row_by_row_brute_force_in_every_layout() {
    // seeds cycle through S (3), A (3), the set (3), the kernel's storage (2) and the support
    // (2): 108 combinations, with rewards, budgets and shaping varying within them; the second
    // 108 give the dense weighted-L1 cases one weight per next state
    for seed in 0..216 {
        check(&case(seed), seed);
    }
}

#[test]
fn deterministic_policies_pick_their_action_row() {
    for seed in [4, 13, 40, 77, 101] {
        let c = case(seed);
        let mut pi = vec![0.0; c.s * c.a];
        let actions: Vec<u32> = (0..c.s)
            .map(|s| ((s + seed as usize) % c.a) as u32)
            .collect();
        for s in 0..c.s {
            pi[s * c.a + actions[s] as usize] = 1.0;
        }
        let m = Model::new(
            c.s,
            c.a,
            Kernel::Dense(&c.p),
            Reward::StateAction(&c.r_sa),
            None,
            Budget::PerStateAction(&c.budget),
            c.gamma,
            c.support,
        )
        .unwrap();
        let exec = Exec::default();
        let sweep = Sweep::new(m, Weights::reward(), &c.v, &exec).unwrap();
        let det = sweep.evaluation(&Policy::Deterministic(&actions), &exec);
        let one_hot = sweep.evaluation(&Policy::Randomized(&pi), &exec);
        let q = sweep.q_values(&exec);
        for s in 0..c.s {
            assert_eq!(det[s], q[s * c.a + actions[s] as usize]);
            assert!(close(one_hot[s], det[s]));
        }
    }
}
