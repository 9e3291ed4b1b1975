//! s-rectangular L1 sets (`Rectangular::State`) seen through a fixed policy: `Sweep::evaluation`
//! (`T_pi v`) and `Sweep::policy_kernel` (nature's `S x S` answer to the policy, which policy
//! evaluation solves with), on dense and sparse kernels, both supports, randomised and
//! deterministic policies.
//!
//! The reference is independent of the s-rectangular code (`srect.rs`): with two actions,
//! nature's problem for policy `pi` in state `s` is
//! `min_{x in [0, kappa]} pi_0 f_0(x) + pi_1 f_1(kappa - x)`, where `f_a(x)` is the
//! s,a-rectangular worst case of row `(s, a)` with budget `x` (the dense oracle
//! `oracle::worst_case_l1`, checked against vertex enumeration in `tests/core.rs`). Each
//! `f_a` is convex in `x`, so golden section finds the minimum. The kernel's rows must be
//! distributions, stay on the played rows' support (nominal support), lie within `kappa` of the
//! policy's nominal row in L1, and reproduce `T_pi v` as `r_pi + gamma K_pi v`.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::model::Rectangular;
use rcmdp_core::oracle::worst_case_l1;
use rcmdp_core::{Budget, Exec, Kernel, Model, Policy, Reward, Support, Sweep, Weights};

mod common;
use common::{dense_to_csr, golden_max, Rng};

const S: usize = 12;
const A: usize = 2;
const GAMMA: f64 = 0.9;

/// `r + gamma * min { p.v : ||p - pbar||_1 <= x }`, on pbar's support when `nominal`.
fn sa_worst(pbar: &[f64], v: &[f64], r: f64, x: f64, nominal: bool) -> f64 {
    let mask: Vec<bool> = pbar.iter().map(|&p| p > 0.0).collect();
    let mask = if nominal { Some(&mask[..]) } else { None };
    r + GAMMA * worst_case_l1(pbar, v, x, mask).unwrap().1
}

#[test]
fn s_rectangular_policy_kernels_match_the_budget_split_and_reproduce_t_pi() {
    let exec = Exec::default();
    let mut case = 0;
    for sparse in [false, true] {
        for support in [Support::Nominal, Support::Simplex] {
            for kappa in [0.05, 0.4, 2.5] {
                for deterministic in [false, true] {
                    case += 1;
                    check_case(case, sparse, support, kappa, deterministic, &exec);
                }
            }
        }
    }
}

fn check_case(
    case: u64,
    sparse: bool,
    support: Support,
    kappa: f64,
    deterministic: bool,
    exec: &Exec<'_>,
) {
    let mut rng = Rng(500 + case);
    let p: Vec<f64> = (0..S * A).flat_map(|_| rng.distribution(S, 0.4)).collect();
    let r: Vec<f64> = (0..S * A).map(|_| rng.next() - 0.5).collect();
    let v: Vec<f64> = (0..S).map(|_| 4.0 * rng.next() - 2.0).collect();
    let actions: Vec<u32> = (0..S).map(|s| (s % A) as u32).collect();
    // Randomised rows include pure ones (a played action next to one of weight 0).
    let pi: Vec<f64> = (0..S)
        .flat_map(|s| {
            let w = if s % 4 == 3 { 1.0 } else { rng.next() };
            [w, 1.0 - w]
        })
        .collect();
    let policy = if deterministic {
        Policy::Deterministic(&actions)
    } else {
        Policy::Randomized(&pi)
    };
    let weight = |s: usize, a: usize| {
        if deterministic {
            f64::from(u8::from(actions[s] as usize == a))
        } else {
            pi[s * A + a]
        }
    };
    let (indptr, indices, data) = dense_to_csr(&p, S);
    let kernel = if sparse {
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        }
    } else {
        Kernel::Dense(&p)
    };
    let model = Model::new(
        S,
        A,
        kernel,
        Reward::StateAction(&r),
        None,
        Budget::Uniform(kappa),
        GAMMA,
        support,
    )
    .and_then(|m| m.with_rectangular(Rectangular::State))
    .unwrap();
    assert!(model.is_s_rectangular());
    let sweep = Sweep::new(model, Weights::reward(), &v, exec).unwrap();
    let tv = sweep.evaluation(&policy, exec);
    let (k, tv_k) = sweep.policy_kernel(&policy, exec);
    assert_eq!(
        k.indptr.len(),
        S + 1,
        "case {case}: one kernel row per state"
    );
    let nominal = support == Support::Nominal;
    for s in 0..S {
        let tag = format!(
            "case {case} (sparse {sparse}, {support:?}, kappa {kappa}, deterministic {deterministic}), state {s}"
        );
        let row = |a: usize| &p[(s * A + a) * S..(s * A + a + 1) * S];
        let (w0, w1) = (weight(s, 0), weight(s, 1));
        let split = |x: f64| {
            -(w0 * sa_worst(row(0), &v, r[s * A], x, nominal)
                + w1 * sa_worst(row(1), &v, r[s * A + 1], kappa - x, nominal))
        };
        let x = golden_max(&split, 0.0, kappa);
        let want = -split(x).max(split(0.0)).max(split(kappa));
        assert!(
            (tv[s] - want).abs() <= 1e-9,
            "{tag}: T_pi v {} != budget split {want}",
            tv[s]
        );
        assert!(
            (tv_k[s] - tv[s]).abs() <= 1e-12,
            "{tag}: policy_kernel's T_pi v {} != evaluation {}",
            tv_k[s],
            tv[s]
        );
        let mut ks = [0.0; S];
        for e in k.indptr[s] as usize..k.indptr[s + 1] as usize {
            ks[k.indices[e] as usize] += k.data[e];
        }
        let mass: f64 = ks.iter().sum();
        assert!((mass - 1.0).abs() <= 1e-12, "{tag}: kernel row mass {mass}");
        assert!(ks.iter().all(|&x| x >= 0.0), "{tag}: negative kernel entry");
        let pbar_pi: Vec<f64> = (0..S).map(|j| w0 * row(0)[j] + w1 * row(1)[j]).collect();
        let moved: f64 = ks.iter().zip(&pbar_pi).map(|(a, b)| (a - b).abs()).sum();
        assert!(moved <= kappa + 1e-12, "{tag}: moved {moved} > kappa");
        if nominal {
            for j in 0..S {
                assert!(
                    ks[j] == 0.0 || pbar_pi[j] > 0.0,
                    "{tag}: mass {} at {j}, off the played rows' support",
                    ks[j]
                );
            }
        }
        let r_pi = w0 * r[s * A] + w1 * r[s * A + 1];
        let via_k = r_pi + GAMMA * ks.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>();
        assert!(
            (via_k - tv[s]).abs() <= 1e-12,
            "{tag}: r_pi + gamma K_pi v = {via_k} != T_pi v {}",
            tv[s]
        );
    }
}

/// `T v` and the optimal policy of an s-rectangular model with `a_n` actions, budget `kappa`,
/// the given kernel, rewards, support and set.
fn s_optimality(
    a_n: usize,
    kernel: Kernel<'_>,
    r: &[f64],
    kappa: f64,
    support: Support,
    ambiguity: Option<rcmdp_core::model::Ambiguity<'_>>,
    v: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let exec = Exec::default();
    let model = Model::new(
        v.len(),
        a_n,
        kernel,
        Reward::StateAction(r),
        None,
        Budget::Uniform(kappa),
        GAMMA,
        support,
    )
    .and_then(|m| match ambiguity {
        Some(set) => m.with_ambiguity(set),
        None => Ok(m),
    })
    .and_then(|m| m.with_rectangular(Rectangular::State))
    .unwrap();
    Sweep::new(model, Weights::reward(), v, &exec)
        .unwrap()
        .s_optimality(&exec)
}

/// Asserts that two sweeps' values agree to `1e-12` and their policies to `1e-9`, state by
/// state; returns how many states leave some action unplayed.
fn same_levels(
    got: &(Vec<f64>, Vec<f64>),
    every: &(Vec<f64>, Vec<f64>),
    a_n: usize,
    tag: &str,
) -> usize {
    let ((tv, pi), (tv_all, pi_all)) = (got, every);
    let mut unplayed = 0;
    for s in 0..tv.len() {
        assert!(
            (tv[s] - tv_all[s]).abs() <= 1e-12,
            "{tag} state {s}: {} vs {}",
            tv[s],
            tv_all[s]
        );
        for a in 0..a_n {
            let (x, y) = (pi[s * a_n + a], pi_all[s * a_n + a]);
            assert!(
                (x - y).abs() <= 1e-9,
                "{tag} state {s} action {a}: {x} vs {y}"
            );
        }
        unplayed += usize::from(pi[s * a_n..(s + 1) * a_n].contains(&0.0));
    }
    unplayed
}

/// Dense rows in simplex support build only the responses that can matter to the optimal
/// level (actions by decreasing nominal value, until the next one lies below the level of
/// those built). With every entry of every row positive, the nominal support is the simplex,
/// and the nominal-support sweep builds every response from the gathered candidates: the two
/// give the same values and policies, to rounding, for the three norms and budgets from small
/// to past every minimum; and in many states some action gets no weight (the actions the
/// simplex sweep leaves at their nominal value).
#[test]
fn dense_responses_built_as_needed_match_every_response() {
    use rcmdp_core::model::Ambiguity;
    const S: usize = 30;
    const A: usize = 6;
    let mut unplayed = 0;
    for (case, kappa) in [0.02, 0.3, 1.2, 6.0].into_iter().enumerate() {
        for norm in 0..3 {
            let mut rng = Rng(900 + case as u64);
            let p: Vec<f64> = (0..S * A).flat_map(|_| rng.distribution(S, 0.0)).collect();
            assert!(p.iter().all(|&x| x > 0.0));
            // Rewards spread wider than gamma v, so that some actions lie below the level.
            let r: Vec<f64> = (0..S * A).map(|_| 3.0 * rng.next()).collect();
            let v: Vec<f64> = (0..S).map(|_| rng.next()).collect();
            let w: Vec<f64> = (0..S).map(|s| [0.5, 1.0, 2.0][s % 3]).collect();
            let set = [None, Some(Ambiguity::WeightedL1(&w)), Some(Ambiguity::Linf)][norm];
            let solve = |support| s_optimality(A, Kernel::Dense(&p), &r, kappa, support, set, &v);
            let tag = format!("norm {norm} kappa {kappa}");
            unplayed += same_levels(&solve(Support::Simplex), &solve(Support::Nominal), A, &tag);
        }
    }
    assert!(
        unplayed > 100,
        "{unplayed} states with an action of weight 0"
    );
}

/// Short sparse L1 rows in nominal support skip the responses of actions whose nominal value
/// lies below the lowest value of a response already built (they can get no budget). The
/// same model with dense rows (every response built from the gathered candidates) gives the
/// same values and policies to rounding, at budgets from small to past every minimum, and
/// many states leave some action unplayed.
#[test]
fn short_sparse_responses_built_as_needed_match_every_response() {
    const S: usize = 30;
    const A: usize = 5;
    let mut unplayed = 0;
    for (case, kappa) in [0.02, 0.3, 1.2, 6.0].into_iter().enumerate() {
        let mut rng = Rng(950 + case as u64);
        // About 12 of 30 entries stored: short rows (at most 16 entries).
        let p: Vec<f64> = (0..S * A)
            .flat_map(|_| {
                let mut row = rng.distribution(S, 0.6);
                let extra: Vec<usize> = (0..S).filter(|&j| row[j] > 0.0).skip(16).collect();
                let dropped: f64 = extra.iter().map(|&j| std::mem::take(&mut row[j])).sum();
                let total = 1.0 - dropped;
                row.iter_mut().for_each(|x| *x /= total);
                row
            })
            .collect();
        let r: Vec<f64> = (0..S * A).map(|_| 3.0 * rng.next()).collect();
        let v: Vec<f64> = (0..S).map(|_| rng.next()).collect();
        let (indptr, indices, data) = dense_to_csr(&p, S);
        assert!(indptr.windows(2).all(|w| w[1] - w[0] <= 16));
        let sparse = Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        };
        let short = s_optimality(A, sparse, &r, kappa, Support::Nominal, None, &v);
        let every = s_optimality(A, Kernel::Dense(&p), &r, kappa, Support::Nominal, None, &v);
        unplayed += same_levels(&short, &every, A, &format!("kappa {kappa}"));
    }
    assert!(
        unplayed > 40,
        "{unplayed} states with an action of weight 0"
    );
}
