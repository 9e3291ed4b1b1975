//! Core tests against independent references: brute force over a grid of the simplex, closed
//! forms at the budget's edges, and a hand-written Gauss-Jordan solve for policy values.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::oracle::worst_case_l1;
use rcmdp_core::{
    evaluate, solve, Budget, Error, Exec, Kernel, Method, Model, Options, Policy, Reward, Support,
    Sweep, Weights,
};

mod common;
use common::{dense_to_csr, Rng};

/// Minimum of p . z over a grid of the 3-simplex intersected with the ball.
fn grid_min(pbar: &[f64], z: &[f64], psi: f64, steps: usize) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..=steps {
        for j in 0..=steps - i {
            let p = [
                i as f64 / steps as f64,
                j as f64 / steps as f64,
                (steps - i - j) as f64 / steps as f64,
            ];
            let l1: f64 = p.iter().zip(pbar).map(|(a, b)| (a - b).abs()).sum();
            if l1 <= psi + 1e-12 {
                best = best.min(p.iter().zip(z).map(|(a, b)| a * b).sum());
            }
        }
    }
    best
}

#[test]
fn oracle_matches_brute_force_on_three_states() {
    let mut rng = Rng(1);
    for _ in 0..300 {
        // pbar on the grid too, so that the grid contains the exact optimum's neighbourhood.
        let steps = 60;
        let a = (rng.next() * steps as f64) as usize;
        let b = (rng.next() * (steps - a) as f64) as usize;
        let pbar = [
            a as f64 / steps as f64,
            b as f64 / steps as f64,
            (steps - a - b) as f64 / steps as f64,
        ];
        let z: Vec<f64> = (0..3).map(|_| (rng.next() * 4.0).floor()).collect();
        let psi = (rng.next() * 2.5 * steps as f64).floor() / steps as f64;
        let (p, value) = worst_case_l1(&pbar, &z, psi, None).unwrap();
        let l1: f64 = p.iter().zip(&pbar).map(|(x, y)| (x - y).abs()).sum();
        assert!(l1 <= psi + 1e-12, "outside the ball: {l1} > {psi}");
        assert!(p.iter().all(|&x| x >= -1e-15));
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // With pbar, psi on a 1/60 grid the optimum (a vertex) lies on the 1/120 grid.
        let brute = grid_min(&pbar, &z, psi, 2 * steps);
        assert!(
            (value - brute).abs() < 1e-9,
            "{value} vs brute force {brute}"
        );
    }
}

#[test]
fn oracle_edges_of_the_budget() {
    let mut rng = Rng(2);
    for n in 1..8 {
        let pbar = rng.distribution(n, 0.4);
        let z: Vec<f64> = (0..n).map(|_| rng.next()).collect();
        let nominal: f64 = pbar.iter().zip(&z).map(|(a, b)| a * b).sum();
        assert!((worst_case_l1(&pbar, &z, 0.0, None).unwrap().1 - nominal).abs() < 1e-14);
        let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
        for psi in [2.0, 3.5] {
            assert!((worst_case_l1(&pbar, &z, psi, None).unwrap().1 - zmin).abs() < 1e-14);
        }
        // Mask = nominal support: at budget 2 the minimum over the support.
        let mask: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
        let smin = (0..n)
            .filter(|&j| mask[j])
            .map(|j| z[j])
            .fold(f64::INFINITY, f64::min);
        let (p, v) = worst_case_l1(&pbar, &z, 2.0, Some(&mask)).unwrap();
        assert!((v - smin).abs() < 1e-14);
        assert!(p.iter().zip(&mask).all(|(&x, &m)| m || x == 0.0));
    }
}

#[test]
fn oracle_rejects_bad_rows() {
    let e = worst_case_l1(&[0.5, 0.6], &[0.0, 1.0], 0.1, None).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument { arg: "pbar", .. }));
    let e = worst_case_l1(&[0.5, 0.5], &[0.0, f64::NAN], 0.1, None).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument { arg: "z", .. }));
    let e = worst_case_l1(&[0.5, 0.5], &[0.0, 1.0], -0.1, None).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument { arg: "budget", .. }));
    let e = worst_case_l1(&[0.5, 0.5], &[0.0, 1.0], 0.1, Some(&[true, false])).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument { arg: "support", .. }));
}

struct Data {
    s: usize,
    a: usize,
    p: Vec<f64>,
    r: Vec<f64>,
}

fn random_model(seed: u64, s: usize, a: usize, zero_prob: f64) -> Data {
    let mut rng = Rng(seed);
    let p = (0..s * a)
        .flat_map(|_| rng.distribution(s, zero_prob))
        .collect();
    let r = (0..s * a).map(|_| rng.next()).collect();
    Data { s, a, p, r }
}

fn dense<'a>(d: &'a Data, psi: f64, gamma: f64, support: Support) -> Model<'a> {
    Model::new(
        d.s,
        d.a,
        Kernel::Dense(&d.p),
        Reward::StateAction(&d.r),
        None,
        Budget::Uniform(psi),
        gamma,
        support,
    )
    .unwrap()
}

/// Solves `(I - gamma P_pi) v = r_pi` by Gauss-Jordan with partial pivoting.
fn policy_value(d: &Data, policy: &[u32], gamma: f64) -> Vec<f64> {
    let n = d.s;
    let mut m = vec![vec![0.0; n + 1]; n];
    for s in 0..n {
        let row = s * d.a + policy[s] as usize;
        for t in 0..n {
            m[s][t] = if s == t { 1.0 } else { 0.0 } - gamma * d.p[row * n + t];
        }
        m[s][n] = d.r[row];
    }
    for c in 0..n {
        let piv = (c..n)
            .max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))
            .unwrap();
        m.swap(c, piv);
        for i in 0..n {
            if i != c {
                let f = m[i][c] / m[c][c];
                for k in c..=n {
                    m[i][k] -= f * m[c][k];
                }
            }
        }
    }
    (0..n).map(|i| m[i][n] / m[i][i]).collect()
}

#[test]
fn nominal_solutions_match_a_direct_solve() {
    let d = random_model(3, 25, 3, 0.5);
    let model = dense(&d, 0.0, 0.9, Support::Simplex);
    let exec = Exec::default();
    for method in [Method::ValueIteration, Method::PolicyIteration] {
        let sol = solve(
            &model,
            Weights::reward(),
            method,
            Options {
                tol: 1e-10,
                max_iter: None,
            },
            &exec,
        )
        .unwrap();
        assert!(sol.converged);
        let exact = policy_value(&d, &sol.policy, 0.9);
        let err = sol
            .v
            .iter()
            .zip(&exact)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "{method:?}: {err}");
        // Optimality: no action improves on the direct solve's q by more than the tolerance.
        let q = Sweep::new(model, Weights::reward(), &exact, &exec)
            .unwrap()
            .q_values(&exec);
        for s in 0..d.s {
            let best = q[s * d.a..(s + 1) * d.a]
                .iter()
                .cloned()
                .fold(f64::MIN, f64::max);
            assert!(best <= exact[s] + 1e-9);
        }
    }
}

#[test]
fn robust_vi_and_pi_agree_and_evaluation_is_consistent() {
    for (seed, support) in [(4, Support::Simplex), (5, Support::Nominal)] {
        let d = random_model(seed, 40, 4, 0.6);
        let model = dense(&d, 0.4, 0.95, support);
        let exec = Exec::default();
        let opts = Options {
            tol: 1e-9,
            max_iter: None,
        };
        let vi = solve(
            &model,
            Weights::reward(),
            Method::ValueIteration,
            opts,
            &exec,
        )
        .unwrap();
        let pi = solve(
            &model,
            Weights::reward(),
            Method::PolicyIteration,
            opts,
            &exec,
        )
        .unwrap();
        let gap =
            vi.v.iter()
                .zip(&pi.v)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
        assert!(gap < 2e-9, "vi vs pi: {gap}");
        let ev = evaluate(
            &model,
            Weights::reward(),
            &Policy::Deterministic(&pi.policy),
            opts,
            &exec,
        )
        .unwrap();
        let gap =
            ev.v.iter()
                .zip(&pi.v)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
        assert!(gap < 2e-9, "evaluate(optimal) vs v*: {gap}");
        // Robust never exceeds nominal.
        let nominal = policy_value(&d, &pi.policy, 0.95);
        assert!(ev.v.iter().zip(&nominal).all(|(a, b)| *a <= b + 1e-9));
    }
}

#[test]
fn sparse_equals_dense() {
    let d = random_model(6, 30, 3, 0.7);
    let (indptr, indices, data) = dense_to_csr(&d.p, d.s);
    let exec = Exec::default();
    let opts = Options {
        tol: 1e-10,
        max_iter: None,
    };
    for support in [Support::Simplex, Support::Nominal] {
        let m_dense = dense(&d, 0.3, 0.9, support);
        let m_sparse = Model::new(
            d.s,
            d.a,
            Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &data,
            },
            Reward::StateAction(&d.r),
            None,
            Budget::Uniform(0.3),
            0.9,
            support,
        )
        .unwrap();
        let a = solve(
            &m_dense,
            Weights::reward(),
            Method::ValueIteration,
            opts,
            &exec,
        )
        .unwrap();
        let b = solve(
            &m_sparse,
            Weights::reward(),
            Method::ValueIteration,
            opts,
            &exec,
        )
        .unwrap();
        let gap =
            a.v.iter()
                .zip(&b.v)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
        assert!(gap < 1e-12, "{support:?}: {gap}");
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let d = random_model(7, 300, 4, 0.9);
    let model = dense(&d, 0.2, 0.95, Support::Simplex);
    let opts = Options {
        tol: 1e-8,
        max_iter: None,
    };
    let run = |threads: usize, method: Method| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let exec = Exec::new(Some(&pool), None);
        solve(&model, Weights::reward(), method, opts, &exec)
            .unwrap()
            .v
    };
    for method in [Method::ValueIteration, Method::PolicyIteration] {
        assert_eq!(run(1, method), run(2, method));
        assert_eq!(run(1, method), run(3, method));
    }
}

#[test]
fn model_validation_names_the_argument() {
    let d = random_model(8, 3, 2, 0.0);
    let arg = |res: Result<Model<'_>, Error>| match res.unwrap_err() {
        Error::InvalidArgument { arg, .. } => arg,
        e => panic!("{e:?}"),
    };
    let mut bad_p = d.p.clone();
    bad_p[0] += 0.01;
    let make = |p: &[f64], r: &[f64], psi: f64, gamma: f64| {
        arg(Model::new(
            3,
            2,
            Kernel::Dense(p),
            Reward::StateAction(r),
            None,
            Budget::Uniform(psi),
            gamma,
            Support::Simplex,
        ))
    };
    assert_eq!(make(&bad_p, &d.r, 0.1, 0.9), "P");
    assert_eq!(make(&d.p[1..], &d.r, 0.1, 0.9), "P");
    assert_eq!(make(&d.p, &d.r[1..], 0.1, 0.9), "r");
    assert_eq!(make(&d.p, &d.r, -0.1, 0.9), "budget");
    assert_eq!(make(&d.p, &d.r, f64::NAN, 0.9), "budget");
    assert_eq!(make(&d.p, &d.r, 0.1, 1.5), "gamma");
    // gamma = 1 builds (finite horizon) but infinite-horizon solves refuse it.
    let undiscounted = Model::new(
        3,
        2,
        Kernel::Dense(&d.p),
        Reward::StateAction(&d.r),
        None,
        Budget::Uniform(0.1),
        1.0,
        Support::Simplex,
    )
    .unwrap();
    let exec = Exec::default();
    let err = solve(
        &undiscounted,
        Weights::reward(),
        Method::ValueIteration,
        Options::default(),
        &exec,
    );
    assert_eq!(arg(err.map(|_| undiscounted)), "gamma");
    let fh = rcmdp_core::solve::finite_horizon(&undiscounted, Weights::reward(), 3, None, &exec)
        .unwrap();
    assert_eq!(fh.v.len(), 4 * 3);
    let mut nan_r = d.r.clone();
    nan_r[2] = f64::INFINITY;
    assert_eq!(make(&d.p, &nan_r, 0.1, 0.9), "r");
}

#[test]
fn max_iter_reports_non_convergence() {
    let d = random_model(9, 20, 2, 0.3);
    let model = dense(&d, 0.2, 0.99, Support::Simplex);
    let sol = solve(
        &model,
        Weights::reward(),
        Method::ValueIteration,
        Options {
            tol: 1e-12,
            max_iter: Some(3),
        },
        &Exec::default(),
    )
    .unwrap();
    assert!(!sol.converged);
    assert_eq!(sol.iterations, 3);
    assert!(sol.residual > 1e-12);
}

#[test]
fn interrupt_stops_a_solve() {
    let d = random_model(10, 20, 2, 0.3);
    let model = dense(&d, 0.2, 0.999, Support::Simplex);
    let stop = || true;
    let exec = Exec::new(None, Some(&stop));
    let res = solve(
        &model,
        Weights::reward(),
        Method::ValueIteration,
        Options::default(),
        &exec,
    );
    assert_eq!(res.unwrap_err(), Error::Interrupted);
}

#[test]
fn sampler_is_reproducible_and_follows_the_kernel() {
    use rcmdp_core::sample::{sample_episodes, sample_steps, RowSampler};
    let d = random_model(11, 6, 2, 0.4);
    let model = dense(&d, 0.0, 0.9, Support::Simplex);
    let rows = RowSampler::from_model(&model);
    let policy = vec![0.5; 12];
    let p0 = vec![1.0 / 6.0; 6];
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let exec = Exec::new(Some(&pool), None);
        sample_episodes(&model, &rows, &policy, &p0, 20, 500, None, 42, &exec).unwrap()
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.states, b.states);
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.rewards, b.rewards);
    // Frequencies of one row against pbar: every count within 5 standard deviations.
    let n = 60_000;
    let (next, _, _) =
        sample_steps(&model, &rows, &vec![2; n], &vec![1; n], 7, &Exec::default()).unwrap();
    let row = &d.p[(2 * 2 + 1) * 6..(2 * 2 + 2) * 6];
    for (j, &p) in row.iter().enumerate() {
        let count = next.iter().filter(|&&s| s as usize == j).count() as f64;
        let sd = (n as f64 * p * (1.0 - p)).sqrt();
        assert!(
            (count - n as f64 * p).abs() <= 5.0 * sd + 1e-9,
            "state {j}: {count} vs {}",
            n as f64 * p
        );
    }
}

/// Regression (cargo fuzz, `fuzz/regressions/model-timeout-huge-rewards`): with rewards of
/// 1e300 the bracket's rounding noise exceeded its floor and nature's policy iteration ran to
/// its cap (10^4 iterations per evaluation); it now stops once nature's kernel repeats.
#[test]
fn huge_rewards_do_not_run_nature_to_its_cap() {
    let third = 1.0 / 3.0;
    let p = [0.0, 0.0, 1.0, third, third, third, third, third, third];
    let r = [
        0.0,
        0.0,
        -1.0,
        2.0,
        2.078431344609342,
        1e300,
        1e-300,
        1e-300,
        -1e12,
    ];
    let psi = [2.0, 2.0, 2.0];
    let model = Model::new(
        3,
        1,
        Kernel::Dense(&p),
        Reward::Transition(&r),
        None,
        Budget::PerStateAction(&psi),
        0.99,
        Support::Nominal,
    )
    .unwrap();
    let exec = Exec::default();
    let opts = Options {
        tol: 1e-6,
        max_iter: None,
    };
    let ev = evaluate(
        &model,
        Weights::reward(),
        &Policy::Deterministic(&[0, 0, 0]),
        opts,
        &exec,
    )
    .unwrap();
    assert!(ev.iterations <= 20, "{} nature iterations", ev.iterations);
    assert!(ev.v.iter().all(|x| x.is_finite()));
    let pi = solve(
        &model,
        Weights::reward(),
        Method::PolicyIteration,
        Options {
            tol: 1e-6,
            max_iter: Some(50),
        },
        &exec,
    )
    .unwrap();
    assert!(pi.v.iter().all(|x| x.is_finite()));
}

/// Regression (cargo fuzz, `fuzz/regressions/model-timeout-pi-stall`): rewards of 1e300 on
/// transitions of probability 1e-300, where rounding kept nature's bracket from shrinking
/// without its kernel repeating exactly; each robust evaluation ran 10^4 iterations. Nature's
/// policy iteration now stops after a few iterations without a smaller bound.
#[test]
fn rounding_stall_stops_nature_early() {
    let t = 1e-300;
    let q = 2.559843758940151e-298;
    let p = [
        0.0, 0.0, 0.0, 1.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5, t, 1.0, t, t, t, 0.2, 0.2, 0.2, 0.2, 0.2,
        q, q, q, 1.0, 0.0,
    ];
    let big = 1e300;
    let r = [
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        -9.842963083610629,
        0.0,
        0.0,
        big,
        -2.0,
        0.0,
        big,
        big,
        t,
        t,
        t,
        t,
        2.0,
    ];
    let psi = [2.0, 2.0, 0.01568627450980392, 2.0, 2.0];
    let model = Model::new(
        5,
        1,
        Kernel::Dense(&p),
        Reward::Transition(&r),
        None,
        Budget::PerStateAction(&psi),
        0.9,
        Support::Simplex,
    )
    .unwrap();
    let exec = Exec::default();
    let opts = Options {
        tol: 1e-6,
        max_iter: None,
    };
    let ev = evaluate(
        &model,
        Weights::reward(),
        &Policy::Deterministic(&[0; 5]),
        opts,
        &exec,
    )
    .unwrap();
    assert!(ev.iterations <= 50, "{} nature iterations", ev.iterations);
    assert!(ev.v.iter().all(|x| x.is_finite()));
}

/// The documented arithmetic of `dot`, written out: eight accumulators over blocks of eight,
/// summed in order, then the tail's products (what every machine computes, vectors or not).
fn eight_accumulator_dot(x: &[f64], y: &[f64]) -> f64 {
    let body = x.len() / 8 * 8;
    let mut acc = [0.0f64; 8];
    for i in 0..body {
        acc[i % 8] += x[i] * y[i];
    }
    let tail: f64 = (body..x.len()).map(|i| x[i] * y[i]).sum();
    acc.iter().sum::<f64>() + tail
}

#[test]
fn dot_is_the_eight_accumulator_sum_written_out() {
    use rcmdp_core::kernels::dot;
    let mut rng = Rng(17);
    // lengths below, at and above the eight-entry blocks, and rows long enough to prefetch
    for n in [0, 1, 7, 8, 9, 15, 16, 17, 63, 64, 65, 200, 1001] {
        // real values of mixed signs and scales, whose sums round differently in another order
        let mut draw = |n: usize| -> Vec<f64> {
            (0..n)
                .map(|_| (rng.next() - 0.4) * 10f64.powi((rng.next() * 6.0) as i32 - 3))
                .collect()
        };
        let b: Vec<f64> = draw(n);
        for r in 0..4 {
            let row = draw(n);
            let own = dot(&row, &b);
            let written_out = eight_accumulator_dot(&row, &b);
            assert_eq!(own.to_bits(), written_out.to_bits(), "n {n}, row {r}");
            // and against the plain sum, to rounding
            let plain: f64 = row.iter().zip(&b).map(|(x, y)| x * y).sum();
            let scale: f64 = row.iter().zip(&b).map(|(x, y)| (x * y).abs()).sum();
            assert!(
                (own - plain).abs() <= 1e-13 * scale,
                "n {n}: {own} vs {plain}"
            );
        }
    }
}

#[test]
fn dense_optimality_sweep_equals_the_oracle_row_by_row() {
    // rows taken four at a time whatever A (tails of groups, of states, of the blocks of `dot`)
    let exec = Exec::default();
    for (seed, (s, a)) in [(37, 3), (50, 1), (21, 8), (9, 5), (1, 2)]
        .into_iter()
        .enumerate()
    {
        let d = random_model(40 + seed as u64, s, a, 0.3);
        let v: Vec<f64> = Rng(90 + seed as u64).z(s);
        for support in [Support::Simplex, Support::Nominal] {
            for psi in [0.0, 0.2, 2.5] {
                let model = dense(&d, psi, 0.9, support);
                let sweep = Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
                let (tv, greedy) = sweep.optimality(&exec);
                let q = sweep.q_values(&exec); // one row at a time
                let z: Vec<f64> = v.iter().map(|x| 0.9 * x).collect();
                for st in 0..s {
                    let rows = st * a..(st + 1) * a;
                    let best = rows
                        .clone()
                        .map(|row| q[row])
                        .fold(f64::NEG_INFINITY, f64::max);
                    assert_eq!(
                        tv[st].to_bits(),
                        best.to_bits(),
                        "S {s} A {a} {support:?} {psi}"
                    );
                    let first = rows.clone().position(|row| q[row] == best).unwrap();
                    assert_eq!(greedy[st] as usize, first);
                    for row in rows {
                        let p = &d.p[row * s..(row + 1) * s];
                        let mask: Vec<bool> = p.iter().map(|&x| x > 0.0).collect();
                        let mask = (support == Support::Nominal).then_some(&mask[..]);
                        let want = d.r[row] + worst_case_l1(p, &z, psi, mask).unwrap().1;
                        assert!(
                            (q[row] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                            "S {s} A {a} {support:?} psi {psi} row {row}: {} vs {want}",
                            q[row]
                        );
                    }
                }
            }
        }
    }
}
