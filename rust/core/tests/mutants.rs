//! Tests aimed at the mutants of the oracle, the sampler and value iteration that the older
//! tests leave alive by reading (docs/RELIABILITY.md, "Mutation testing": the bounded
//! cargo-mutants run here was too short to list survivors). Every expected value is a hand
//! computation or a closed form, never the function under test.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::oracle::{moved_mass, take_from_top, worst_case_l1};
use rcmdp_core::sample::{sample_episodes, sample_steps, Rng, RowSampler};
use rcmdp_core::{
    solve, Budget, Error, Exec, Kernel, Method, Model, Options, Reward, Support, Weights,
};

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-15, "{got:?} != {want:?}");
    }
}

fn arg_of(e: Error) -> &'static str {
    match e {
        Error::InvalidArgument { arg, .. } => arg,
        Error::Interrupted => "interrupted",
    }
}

#[test]
fn moved_mass_is_half_the_budget_capped_by_what_the_destination_lacks() {
    assert_eq!(moved_mass(0.4, 0.1), 0.2);
    assert_eq!(moved_mass(2.0, 0.75), 0.25);
    assert_eq!(moved_mass(0.4, 1.0), 0.0);
    // pbar_dest slightly above 1 by rounding: never a negative move
    assert_eq!(moved_mass(0.4, 1.0 + 1e-15), 0.0);
}

#[test]
fn take_from_top_takes_greedily_and_stops_when_done() {
    let mut calls = vec![];
    // order: state 2 (0.3), the destination 1 (0.4, skipped), an empty state 3, then 0 (0.6)
    let order = vec![(2, 0.3), (1, 0.4), (3, 0.0), (0, 0.6), (4, 0.5)];
    take_from_top(0.5, 1, order.into_iter(), |j, m| calls.push((j, m)));
    assert_eq!(calls.len(), 2);
    assert_eq!(calls[0], (2, 0.3));
    assert_eq!(calls[1].0, 0);
    assert!((calls[1].1 - 0.2).abs() < 1e-15);
    // nothing to move: no call at all
    let mut none = 0;
    take_from_top(0.0, 0, vec![(1, 0.5)].into_iter(), |_, _| none += 1);
    assert_eq!(none, 0);
}

#[test]
fn oracle_hand_cases_ties_and_masks() {
    // pbar (0.5, 0.5, 0), z (1, 0, 0): the cheapest state is 1 (tie with 2, lower index first)
    let (p, v) = worst_case_l1(&[0.5, 0.5, 0.0], &[1.0, 0.0, 0.0], 0.4, None).unwrap();
    assert_close(&p, &[0.3, 0.7, 0.0]);
    assert!((v - 0.3).abs() < 1e-15);
    // state 1 is the cheapest but outside the mask: the cheapest allowed is 2
    let (p, _) = worst_case_l1(
        &[0.5, 0.0, 0.5],
        &[1.0, -1.0, 0.0],
        0.4,
        Some(&[true, false, true]),
    )
    .unwrap(); // fmt
    assert_close(&p, &[0.3, 0.0, 0.7]);
    // budget above 2: everything moves to the cheapest state
    let (p, v) = worst_case_l1(&[0.2, 0.3, 0.5], &[3.0, 1.0, 2.0], 5.0, None).unwrap();
    assert_close(&p, &[0.0, 1.0, 0.0]);
    assert!((v - 1.0).abs() < 1e-15);
    // mass comes from the largest z first: (z = 3, then z = 2)
    let (p, _) = worst_case_l1(&[0.2, 0.3, 0.5], &[3.0, 1.0, 2.0], 0.6, None).unwrap();
    assert!((p[0] - 0.0).abs() < 1e-15 && (p[1] - 0.6).abs() < 1e-15);
    assert!((p[2] - 0.4).abs() < 1e-15);
}

#[test]
fn oracle_errors_name_the_argument() {
    let e = |r: rcmdp_core::Result<(Vec<f64>, f64)>| arg_of(r.unwrap_err());
    assert_eq!(e(worst_case_l1(&[], &[], 0.1, None)), "pbar");
    assert_eq!(e(worst_case_l1(&[1.0], &[0.0, 1.0], 0.1, None)), "z");
    assert_eq!(e(worst_case_l1(&[1.0], &[f64::NAN], 0.1, None)), "z");
    assert_eq!(e(worst_case_l1(&[1.0], &[0.0], -1e-300, None)), "budget");
    assert_eq!(
        e(worst_case_l1(&[1.0], &[0.0], f64::INFINITY, None)),
        "budget"
    );
    assert_eq!(
        e(worst_case_l1(&[0.5, 0.5], &[0.0, 1.0], 0.1, Some(&[true]))),
        "support"
    );
    assert_eq!(
        e(worst_case_l1(
            &[0.5, 0.5],
            &[0.0, 1.0],
            0.1,
            Some(&[true, false])
        )),
        "support"
    );
    assert_eq!(
        e(worst_case_l1(&[0.5, 0.6], &[0.0, 1.0], 0.1, None)),
        "pbar"
    );
    // a mask that excludes only zero-mass states is fine
    assert!(worst_case_l1(&[1.0, 0.0], &[1.0, 0.0], 0.1, Some(&[true, false])).is_ok());
}

#[test]
fn rng_is_uniform_and_streams_differ() {
    let mut a = Rng::new(7, 0);
    let mut b = Rng::new(7, 1);
    let mut c = Rng::new(8, 0);
    let (mut sum, mut sq, n) = (0.0, 0.0, 200_000);
    let mut bins = [0usize; 16];
    for _ in 0..n {
        let u = a.uniform();
        assert!((0.0..1.0).contains(&u));
        sum += u;
        sq += u * u;
        bins[(u * 16.0) as usize] += 1;
    }
    let mean = sum / n as f64;
    assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
    assert!((sq / n as f64 - 1.0 / 3.0).abs() < 0.005);
    // chi-square, 15 degrees of freedom: 99.9% quantile 37.7
    let e = n as f64 / 16.0;
    let chi: f64 = bins.iter().map(|&k| (k as f64 - e).powi(2) / e).sum();
    assert!(chi < 37.7, "chi-square {chi}");
    let xs: Vec<u64> = (0..4).map(|_| Rng::new(7, 0).next_u64()).collect();
    assert!(
        xs.iter().all(|&x| x == xs[0]),
        "same seed, same stream: same output"
    );
    let first = Rng::new(7, 0).next_u64();
    assert_ne!(first, b.next_u64());
    assert_ne!(first, c.next_u64());
    // consecutive outputs differ and use the high bits too
    let mut r = Rng::new(1, 2);
    let ys: Vec<u64> = (0..64).map(|_| r.next_u64()).collect();
    assert!(ys.windows(2).all(|w| w[0] != w[1]));
    assert!(ys.iter().any(|&y| y >> 63 == 1) && ys.iter().any(|&y| y >> 63 == 0));
    // successive pairs are not correlated (lag-1 correlation of uniforms)
    let mut r = Rng::new(3, 4);
    let us: Vec<f64> = (0..100_000).map(|_| r.uniform()).collect();
    let m = us.iter().sum::<f64>() / us.len() as f64;
    let cov: f64 = us.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>() / us.len() as f64;
    assert!(
        (cov / (1.0 / 12.0)).abs() < 0.02,
        "lag-1 correlation {}",
        cov * 12.0
    );
}

/// A 3-state, 2-action model whose nominal rows are known.
fn chain() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    #[rustfmt::skip]
    let p = vec![
        0.2, 0.0, 0.8,   1.0, 0.0, 0.0,
        0.0, 0.5, 0.5,   0.0, 0.0, 1.0,
        0.0, 0.0, 1.0,   0.25, 0.75, 0.0,
    ];
    let r = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let d = vec![-1.0, -2.0, -3.0, -4.0, -5.0, -6.0];
    (p, r, d)
}

fn model<'a>(p: &'a [f64], r: &'a [f64], d: Option<&'a [f64]>, gamma: f64) -> Model<'a> {
    Model::new(
        3,
        2,
        Kernel::Dense(p),
        Reward::StateAction(r),
        d.map(Reward::StateAction),
        Budget::Uniform(0.0),
        gamma,
        Support::Simplex,
    )
    .unwrap() // fmt
}

#[test]
fn row_sampler_inverts_the_cumulative_sums() {
    let (p, r, _) = chain();
    let m = model(&p, &r, None, 0.9);
    let k = RowSampler::from_model(&m);
    assert_eq!(k.n_rows(), 6);
    // row 0: states 0 (0.2) and 2 (0.8): zeros are skipped
    assert_eq!(k.sample(0, 0.0), 0);
    assert_eq!(k.sample(0, 0.1999), 0);
    assert_eq!(k.sample(0, 0.2), 2);
    assert_eq!(k.sample(0, 0.999_999), 2);
    // row 5: states 0 (0.25) and 1 (0.75)
    assert_eq!(k.sample(5, 0.24), 0);
    assert_eq!(k.sample(5, 0.26), 1);
    assert_eq!(k.sample(1, 0.7), 0);
    assert_eq!(k.sample(3, 0.0), 2);
}

#[test]
fn episodes_follow_the_kernel_policy_and_terminal_states() {
    let (p, r, d) = chain();
    let m = model(&p, &r, Some(&d), 0.9);
    let k = RowSampler::from_model(&m);
    let exec = Exec::default();
    // deterministic policy: action 1 everywhere (as probabilities)
    let pi = [0.0, 1.0, 0.0, 1.0, 0.0, 1.0];
    let p0 = [0.0, 1.0, 0.0];
    let e = sample_episodes(&m, &k, &pi, &p0, 4, 3, None, 11, &exec).unwrap();
    assert_eq!((e.n_episodes, e.horizon), (3, 4));
    assert_eq!(e.states.len(), 15);
    assert_eq!(e.actions.len(), 12);
    for ep in 0..3 {
        let st = &e.states[ep * 5..ep * 5 + 5];
        // 1 -a1-> 2 -a1-> {0 w.p. 1/4, 1 w.p. 3/4} ...
        assert_eq!(st[0], 1);
        assert_eq!(st[1], 2);
        assert!(st[2] == 0 || st[2] == 1);
        assert_eq!(e.lengths[ep], 4);
        for t in 0..4 {
            let s = st[t] as usize;
            assert_eq!(e.actions[ep * 4 + t], 1);
            assert_eq!(e.rewards[ep * 4 + t], r[s * 2 + 1]);
            assert_eq!(e.constraint[ep * 4 + t], d[s * 2 + 1]);
            assert!(p[(s * 2 + 1) * 3 + st[t + 1] as usize] > 0.0);
        }
    }
    // state 2 terminal: every episode stops after one step, padded with state 2
    let term = [false, false, true];
    let e = sample_episodes(&m, &k, &pi, &p0, 4, 2, Some(&term), 11, &exec).unwrap();
    assert_eq!(e.lengths, vec![1, 1]);
    assert_eq!(&e.states[..5], &[1, 2, 2, 2, 2]);
    assert_eq!(&e.rewards[..4], &[r[3], 0.0, 0.0, 0.0]);
    assert_eq!(&e.actions[..4], &[1, 0, 0, 0]);
    // a terminal start state: length 0, all padding
    let e = sample_episodes(&m, &k, &pi, &[0.0, 0.0, 1.0], 3, 1, Some(&term), 1, &exec).unwrap();
    assert_eq!(e.lengths, vec![0]);
    assert_eq!(e.states, vec![2, 2, 2, 2]);
    // horizon 0: only start states
    let e = sample_episodes(&m, &k, &pi, &p0, 0, 2, None, 1, &exec).unwrap();
    assert_eq!(e.states, vec![1, 1]);
    assert!(e.actions.is_empty() && e.rewards.is_empty() && e.constraint.is_empty());
    // without d the constraint rewards are zeros
    let m0 = model(&p, &r, None, 0.9);
    let e = sample_episodes(&m0, &k, &pi, &p0, 3, 2, None, 5, &exec).unwrap();
    assert!(e.constraint.iter().all(|&x| x == 0.0));
}

#[test]
fn episode_frequencies_match_the_policy_p0_and_kernel() {
    let (p, r, _) = chain();
    let m = model(&p, &r, None, 0.9);
    let k = RowSampler::from_model(&m);
    let exec = Exec::default();
    let pi = [0.3, 0.7, 0.5, 0.5, 0.9, 0.1];
    let p0 = [0.6, 0.4, 0.0];
    let n = 40_000;
    let e = sample_episodes(&m, &k, &pi, &p0, 1, n, None, 3, &exec).unwrap();
    let mut start = [0.0; 3];
    let mut act0 = [0.0; 2];
    let mut from0 = [0.0; 3];
    for i in 0..n {
        let s = e.states[2 * i] as usize;
        start[s] += 1.0;
        if s == 0 {
            let a = e.actions[i] as usize;
            act0[a] += 1.0;
            if a == 0 {
                from0[e.states[2 * i + 1] as usize] += 1.0;
            }
        }
    }
    let close =
        |x: f64, p: f64, m: f64| (x / m - p).abs() < 4.5 * (p * (1.0 - p) / m).sqrt() + 1e-12;
    for s in 0..3 {
        assert!(close(start[s], p0[s], n as f64), "p0 {start:?}");
    }
    assert!(close(act0[0], 0.3, start[0]), "pi {act0:?}");
    assert!(
        close(from0[0], 0.2, act0[0]) && from0[1] == 0.0,
        "kernel {from0:?}"
    );
}

#[test]
fn episodes_and_steps_do_not_depend_on_the_thread_count() {
    let (p, r, d) = chain();
    let m = model(&p, &r, Some(&d), 0.9);
    let k = RowSampler::from_model(&m);
    let pi = [0.3, 0.7, 0.5, 0.5, 0.9, 0.1];
    let p0 = [0.2, 0.3, 0.5];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let run = |pool: &rayon::ThreadPool| {
        let exec = Exec::new(Some(pool), None);
        let e = sample_episodes(&m, &k, &pi, &p0, 7, 50, None, 99, &exec).unwrap();
        let s = sample_steps(&m, &k, &[0, 1, 2, 2], &[1, 0, 1, 0], 5, &exec).unwrap();
        (e.states, e.actions, e.rewards, s)
    };
    assert_eq!(run(&one), run(&three));
    // the seed matters
    let exec = Exec::default();
    let a = sample_episodes(&m, &k, &pi, &p0, 7, 50, None, 1, &exec).unwrap();
    let b = sample_episodes(&m, &k, &pi, &p0, 7, 50, None, 2, &exec).unwrap();
    assert_ne!(a.states, b.states);
}

#[test]
fn steps_draw_from_the_rows_and_report_rewards() {
    let (p, r, d) = chain();
    let m = model(&p, &r, Some(&d), 0.9);
    let k = RowSampler::from_model(&m);
    let exec = Exec::default();
    let (next, rr, dd) = sample_steps(&m, &k, &[0, 1, 2], &[1, 1, 0], 3, &exec).unwrap();
    assert_eq!(next, vec![0, 2, 2]); // rows with one next state
    assert_eq!(rr, vec![2.0, 4.0, 5.0]);
    assert_eq!(dd, vec![-2.0, -4.0, -5.0]);
    let m0 = model(&p, &r, None, 0.9);
    let (_, _, dd) = sample_steps(&m0, &k, &[0], &[1], 3, &exec).unwrap();
    assert_eq!(dd, vec![0.0]);
    let e = |x: rcmdp_core::Result<(Vec<u32>, Vec<f64>, Vec<f64>)>| arg_of(x.unwrap_err());
    assert_eq!(e(sample_steps(&m, &k, &[0, 1], &[0], 3, &exec)), "actions");
    assert_eq!(e(sample_steps(&m, &k, &[3], &[0], 3, &exec)), "states");
    assert_eq!(e(sample_steps(&m, &k, &[0], &[2], 3, &exec)), "actions");
    assert!(sample_steps(&m, &k, &[2], &[1], 3, &exec).is_ok());
}

#[test]
fn episode_arguments_are_checked() {
    let (p, r, _) = chain();
    let m = model(&p, &r, None, 0.9);
    let k = RowSampler::from_model(&m);
    let exec = Exec::default();
    let pi = [0.5; 6];
    let e = |x: rcmdp_core::Result<rcmdp_core::sample::Episodes>| arg_of(x.unwrap_err());
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi[..4],
            &[1.0, 0.0, 0.0],
            2,
            1,
            None,
            0,
            &exec
        )),
        "policy"
    );
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi,
            &[1.0, 0.0],
            2,
            1,
            None,
            0,
            &exec
        )),
        "p0"
    );
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi,
            &[0.5, 0.0, 0.0],
            2,
            1,
            None,
            0,
            &exec
        )),
        "p0"
    );
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi,
            &[1.0, 0.0, 0.0],
            2,
            1,
            Some(&[true]),
            0,
            &exec
        )),
        "terminal"
    );
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi,
            &[1.0, 0.0, 0.0],
            1 << 40,
            1 << 40,
            None,
            0,
            &exec
        )),
        "n_episodes"
    );
    assert_eq!(
        e(sample_episodes(
            &m,
            &k,
            &pi,
            &[1.0, 0.0, 0.0],
            usize::MAX,
            2,
            None,
            0,
            &exec
        )),
        "n_episodes"
    );
    let small = [0.0, 1.0, 1.0, 0.0];
    let m2 = Model::new(
        2,
        1,
        Kernel::Dense(&small),
        Reward::StateAction(&[0.0, 0.0]),
        None,
        Budget::Uniform(0.0),
        0.9,
        Support::Simplex,
    )
    .unwrap(); // fmt
    let k2 = RowSampler::from_model(&m2);
    assert_eq!(
        e(sample_episodes(
            &m,
            &k2,
            &pi,
            &[1.0, 0.0, 0.0],
            2,
            1,
            None,
            0,
            &exec
        )),
        "kernel"
    );
}

#[test]
fn value_iteration_certificate_and_caps() {
    // Two states, one action, both rows (0, 1), rewards (1, 2), budget 0.5: nature moves
    // 0.25 onto state 0 (the lower value) in both rows, so with m = 0.25 v0 + 0.75 v1,
    // v0 = 1 + 0.9 m, v1 = 2 + 0.9 m: v1 = v0 + 1, 0.1 v0 = 1 + 0.9 * 0.75, v = (16.75, 17.75).
    let p = [0.0, 1.0, 0.0, 1.0];
    let r = [1.0, 2.0];
    let gamma = 0.9;
    let m = Model::new(
        2,
        1,
        Kernel::Dense(&p),
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.5),
        gamma,
        Support::Simplex,
    )
    .unwrap(); // fmt
    let exact = [16.75, 17.75];
    let exec = Exec::default();
    let w = Weights::reward();
    let full = solve(&m, w, Method::ValueIteration, Options::default(), &exec).unwrap();
    assert!(full.converged && full.residual <= 1e-8);
    for s in 0..2 {
        assert!(
            (full.v[s] - exact[s]).abs() <= full.residual,
            "{:?}",
            full.v
        );
    }
    // capped at one sweep: T 0 = (1, 2), bracket width 0.9 / 0.1 * 1 / 2 = 4.5, not converged
    let capped = |cap| {
        let opts = Options {
            tol: 1e-12,
            max_iter: Some(cap),
        };
        solve(&m, w, Method::ValueIteration, opts, &exec).unwrap()
    };
    let one = capped(1);
    assert_eq!(one.iterations, 1);
    assert!(!one.converged);
    assert!((one.residual - 4.5).abs() < 1e-9, "{}", one.residual);
    for s in 0..2 {
        assert!((one.v[s] - exact[s]).abs() <= one.residual * (1.0 + 1e-12));
    }
    // from the second sweep on, T v - v is constant (v1 - v0 = 1 after every sweep), so the
    // MacQueen bracket is a point: converged at sweep 2 with the exact value
    let two = capped(5);
    assert_eq!(two.iterations, 2);
    assert!(two.converged);
    for s in 0..2 {
        assert!((two.v[s] - exact[s]).abs() <= 1e-12);
    }
    // a loose tolerance stops at the first sweep whose bound (4.5) is within it
    let opts = Options {
        tol: 5.0,
        max_iter: None,
    };
    let sol = solve(&m, w, Method::ValueIteration, opts, &exec).unwrap();
    assert!(sol.converged && sol.iterations == 1 && sol.residual <= 5.0);
    assert!((sol.v[0] - exact[0]).abs() <= sol.residual);
    // a tolerance below float64 resolution stops at the floor, not at the default cap
    let opts = Options {
        tol: 1e-300,
        max_iter: None,
    };
    let sol = solve(&m, w, Method::ValueIteration, opts, &exec).unwrap();
    assert!(
        !sol.converged && sol.iterations < 10_000,
        "{} sweeps",
        sol.iterations
    );
    assert!((sol.v[1] - exact[1]).abs() <= sol.residual);
}

/// Solves the 3 x 3 system `a x = b` by Gaussian elimination with partial pivoting (the
/// reference for the evaluation below: independent of the library's solvers).
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> [f64; 3] {
    for c in 0..3 {
        let piv = (c..3)
            .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
            .unwrap();
        a.swap(c, piv);
        b.swap(c, piv);
        for i in c + 1..3 {
            let f = a[i][c] / a[c][c];
            for j in c..3 {
                a[i][j] -= f * a[c][j];
            }
            b[i] -= f * b[c];
        }
    }
    let mut x = [0.0; 3];
    for i in (0..3).rev() {
        let tail: f64 = (i + 1..3).map(|j| a[i][j] * x[j]).sum();
        x[i] = (b[i] - tail) / a[i][i];
    }
    x
}

#[test]
fn randomized_policies_weigh_each_state_by_its_own_row() {
    // budget 0: v = (I - gamma P_pi)^-1 r_pi with P_pi, r_pi mixed per state by pi(s, .)
    let (p, r, d) = chain();
    let gamma = 0.9;
    let m = model(&p, &r, Some(&d), gamma);
    let pi = [0.3, 0.7, 0.6, 0.4, 0.9, 0.1];
    let mut a = [[0.0; 3]; 3];
    let (mut br, mut bd) = ([0.0; 3], [0.0; 3]);
    for s in 0..3 {
        a[s][s] += 1.0;
        for act in 0..2 {
            let w = pi[s * 2 + act];
            br[s] += w * r[s * 2 + act];
            bd[s] += w * d[s * 2 + act];
            for t in 0..3 {
                a[s][t] -= gamma * w * p[(s * 2 + act) * 3 + t];
            }
        }
    }
    let exec = Exec::default();
    let policy = rcmdp_core::Policy::Randomized(&pi);
    let opts = Options {
        tol: 1e-12,
        max_iter: None,
    };
    for (w, b) in [(Weights::reward(), br), (Weights::constraint(), bd)] {
        let want = solve3(a, b);
        let got = rcmdp_core::evaluate(&m, w, &policy, opts, &exec).unwrap();
        for s in 0..3 {
            assert!((got.v[s] - want[s]).abs() < 1e-9, "{:?} != {want:?}", got.v);
        }
    }
}

#[test]
fn csr_transpose_and_matvec_by_hand() {
    // [[1, 0, 2],
    //  [0, 0, 3],   (an empty column 1, rows of 2, 1 and 2 entries)
    //  [4, 0, 5]]
    let m = rcmdp_core::Csr {
        n_rows: 3,
        n_cols: 3,
        indptr: vec![0, 2, 3, 5],
        indices: vec![0, 2, 2, 0, 2],
        data: vec![1.0, 2.0, 3.0, 4.0, 5.0],
    };
    let t = m.transpose();
    assert_eq!((t.n_rows, t.n_cols), (3, 3));
    assert_eq!(t.indptr, vec![0, 2, 2, 5]);
    assert_eq!(t.indices, vec![0, 2, 0, 1, 2]);
    assert_eq!(t.data, vec![1.0, 4.0, 2.0, 3.0, 5.0]);
    let mut y = vec![0.0; 3];
    m.matvec(&[1.0, 10.0, 100.0], &mut y);
    assert_eq!(y, vec![201.0, 300.0, 504.0]);
    t.matvec(&[1.0, 10.0, 100.0], &mut y);
    assert_eq!(y, vec![401.0, 0.0, 532.0]);
    // a rectangular one: 2 x 3 -> 3 x 2
    let r = rcmdp_core::Csr {
        n_rows: 2,
        n_cols: 3,
        indptr: vec![0, 1, 3],
        indices: vec![1, 0, 1],
        data: vec![7.0, 8.0, 9.0],
    };
    let rt = r.transpose();
    assert_eq!((rt.n_rows, rt.n_cols), (3, 2));
    assert_eq!(rt.indptr, vec![0, 1, 3, 3]);
    assert_eq!(rt.indices, vec![1, 0, 1]);
    assert_eq!(rt.data, vec![8.0, 7.0, 9.0]);
}

#[test]
fn policy_kernel_mixes_sparse_rows_of_different_patterns() {
    // State 0 plays both actions half and half; its rows have different CSR patterns:
    // a0 = {0: 0.2, 1: 0.3, 2: 0.5}, a1 = {0: 0.5, 3: 0.5}. With v = (3, 2, 1, 0), r = 0, budget
    // 0.2 and nominal support, nature moves 0.1 from state 0 to each row's lowest stored state
    // (2 for a0, 3 for a1): a0' = (0.1, 0.3, 0.6, 0), a1' = (0.4, 0, 0, 0.6), mixed
    // (0.25, 0.15, 0.3, 0.3). States 1-3 loop on themselves.
    let indptr: Vec<u64> = vec![0, 3, 5, 6, 7, 8, 9, 10, 11];
    let indices: Vec<u32> = vec![0, 1, 2, 0, 3, 1, 1, 2, 2, 3, 3];
    let data = vec![0.2, 0.3, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let r = vec![0.0; 8];
    let m = Model::new(
        4,
        2,
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        },
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.2),
        0.9,
        Support::Nominal,
    )
    .unwrap();
    let pi = [0.5, 0.5, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0];
    let v = [3.0, 2.0, 1.0, 0.0];
    let exec = Exec::default();
    let sweep = rcmdp_core::Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
    let (k, tv) = sweep.policy_kernel(&rcmdp_core::Policy::Randomized(&pi), &exec);
    let (lo, hi) = (k.indptr[0] as usize, k.indptr[1] as usize);
    assert_eq!(&k.indices[lo..hi], &[0, 1, 2, 3]);
    assert_close(&k.data[lo..hi], &[0.25, 0.15, 0.3, 0.3]);
    // T_pi v at state 0: 0.9 * (0.25 * 3 + 0.15 * 2 + 0.3 * 1) = 1.215
    assert!((tv[0] - 1.215).abs() < 1e-14, "{tv:?}");
    let (lo, hi) = (k.indptr[1] as usize, k.indptr[2] as usize);
    assert_eq!(
        (&k.indices[lo..hi], &k.data[lo..hi]),
        (&[1u32][..], &[1.0][..])
    );
}

#[test]
fn sparse_worst_case_kernels_keep_the_pattern_of_p_for_every_set() {
    // One action; row 0 stores states {0: 0.1, 1: 0.9}, rows 1 and 2 loop. v = (5, 0, 1), so
    // nature empties state 0 of row 0 (the set allows it: L-infinity radius 0.2, weighted L1
    // budget 0.2 with unit weights). The kernel it returns must keep P's pattern (an explicit
    // 0.0 included), because callers pass it back as a kernel in P's layout (the sampler, the
    // gradients).
    let indptr: Vec<u64> = vec![0, 2, 3, 4];
    let indices: Vec<u32> = vec![0, 1, 1, 2];
    let data = vec![0.1, 0.9, 1.0, 1.0];
    let r = vec![0.0; 3];
    let ones = vec![1.0; 4];
    let v = [5.0, 0.0, 1.0];
    let exec = Exec::default();
    let base = Model::new(
        3,
        1,
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        },
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.2),
        0.9,
        Support::Nominal,
    )
    .unwrap();
    for set in [
        rcmdp_core::Ambiguity::Linf,
        rcmdp_core::Ambiguity::WeightedL1(&ones),
    ] {
        let m = base.with_ambiguity(set).unwrap();
        let sweep = rcmdp_core::Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let k = sweep.worst_case_kernel(&exec);
        assert_eq!(k.indptr, vec![0, 2, 3, 4], "{set:?}");
        assert_eq!(k.indices, vec![0, 1, 1, 2], "{set:?}");
        // L-infinity: p0 falls to max(0.1 - 0.2, 0) = 0; weighted L1: 0.1 moved costs 0.2
        assert_close(&k.data, &[0.0, 1.0, 1.0, 1.0]);
    }
}

#[test]
fn sparse_linf_rows_in_simplex_support_spread_over_every_state_they_need() {
    // Row 0 stores states 0..10 with 0.1 each, all at v = 10; the 15 other states are cheaper
    // (v = 0, 1, ..., 14) and off its pattern. L-infinity radius 0.1 lets each stored entry
    // fall to 0 and each other state rise to 0.1, so the worst case moves all the mass to the
    // ten cheapest states (v = 0..9): q = gamma * 0.1 * (0 + 1 + ... + 9). Nature needs
    // ceil(1 / psi) = 10 states off the pattern here, no fewer.
    let n = 25;
    let mut indptr: Vec<u64> = vec![0, 10];
    let mut indices: Vec<u32> = (0..10).collect();
    let mut data = vec![0.1; 10];
    for s in 1..n {
        indices.push(s as u32); // the other rows loop
        data.push(1.0);
        indptr.push(indices.len() as u64);
    }
    let r = vec![0.0; n];
    let v: Vec<f64> = (0..n)
        .map(|s| if s < 10 { 10.0 } else { (s - 10) as f64 })
        .collect();
    let gamma = 0.9;
    let m = Model::new(
        n,
        1,
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        },
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.1),
        gamma,
        Support::Simplex,
    )
    .and_then(|m| m.with_ambiguity(rcmdp_core::Ambiguity::Linf))
    .unwrap();
    let exec = Exec::default();
    let sweep = rcmdp_core::Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
    let q = sweep.q_values(&exec);
    assert!(
        (q[0] - gamma * 4.5).abs() < 1e-12,
        "q {} != {}",
        q[0],
        gamma * 4.5
    );
    let k = sweep.worst_case_kernel(&exec);
    let mut p = vec![0.0; n];
    for e in k.indptr[0] as usize..k.indptr[1] as usize {
        p[k.indices[e] as usize] += k.data[e];
    }
    let want: Vec<f64> = (0..n)
        .map(|s| if (10..20).contains(&s) { 0.1 } else { 0.0 })
        .collect();
    assert_close(&p, &want);
}

#[test]
fn dense_worst_case_kernels_store_their_nonzeros_only() {
    // Dense rows: row 0 is (0.1, 0.9, 0), rows 1 and 2 loop; v = (5, 0, 1). With L-infinity
    // radius 0.2 (or weighted L1 budget 0.2, unit weights) in nominal support nature empties
    // state 0 and may not use state 2, so row 0's worst case is state 1 alone. A dense model's
    // kernel is built from its nonzeros (sparse kernels keep P's pattern instead, see above).
    let p = vec![0.1, 0.9, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let r = vec![0.0; 3];
    let ones = vec![1.0; 9];
    let v = [5.0, 0.0, 1.0];
    let exec = Exec::default();
    let base = Model::new(
        3,
        1,
        Kernel::Dense(&p),
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.2),
        0.9,
        Support::Nominal,
    )
    .unwrap();
    for set in [
        rcmdp_core::Ambiguity::Linf,
        rcmdp_core::Ambiguity::WeightedL1(&ones),
    ] {
        let m = base.with_ambiguity(set).unwrap();
        let sweep = rcmdp_core::Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let k = sweep.worst_case_kernel(&exec);
        assert_eq!(k.indptr, vec![0, 1, 2, 3], "{set:?}");
        assert_eq!(k.indices, vec![1, 1, 2], "{set:?}");
        assert_close(&k.data, &[1.0, 1.0, 1.0]);
    }
}

#[test]
fn row_sampler_scales_the_draw_by_the_rows_own_total() {
    // Rows may sum to 1 within 1e-9: row 0 is (0.5, 0.5 + 5e-10). The draw u is scaled by the
    // row's total (u * 1.0000000005), so u = 0.5 - 1e-10 lands at 0.50000000015: state 1.
    // Dividing instead would land at 0.49999999965: state 0.
    let p = vec![0.5, 0.5 + 5e-10, 0.0, 1.0];
    let r = vec![0.0, 0.0];
    let m = Model::new(
        2,
        1,
        Kernel::Dense(&p),
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.0),
        0.9,
        Support::Simplex,
    )
    .unwrap();
    let k = RowSampler::from_model(&m);
    assert_eq!(k.sample(0, 0.5 - 1e-10), 1);
    assert_eq!(k.sample(0, 0.5 - 6e-10), 0);
}

/// Kernels are assembled in blocks of 1024 rows built in parallel and joined in order
/// (`bellman::assemble`): with 1100 rows the second block must hold rows 1024..1100, each equal
/// to the dense oracle's worst case of its own row (continuous `v`: no ties, one minimiser).
#[test]
fn kernels_of_more_rows_than_one_assembly_block_keep_every_row_in_place() {
    const N: usize = 1100;
    let mut rng = Rng::new(7, 0);
    let (mut indptr, mut indices, mut data) = (vec![0u64], vec![], vec![]);
    let mut dense = vec![0.0; N * N];
    for row in 0..N {
        let mut cols = [row, (row * 7 + 3) % N, (row * 13 + 5) % N];
        cols.sort_unstable();
        let mut kept: Vec<usize> = cols.to_vec();
        kept.dedup();
        let w: Vec<f64> = kept.iter().map(|_| 0.1 + rng.uniform()).collect();
        let total: f64 = w.iter().sum();
        for (&c, x) in kept.iter().zip(&w) {
            indices.push(c as u32);
            data.push(x / total);
            dense[row * N + c] = x / total;
        }
        indptr.push(indices.len() as u64);
    }
    let r: Vec<f64> = (0..N).map(|s| (s % 5) as f64).collect();
    let v: Vec<f64> = (0..N).map(|_| rng.uniform()).collect();
    let (psi, gamma) = (0.3, 0.9);
    let model = Model::new(
        N,
        1,
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        },
        Reward::StateAction(&r),
        None,
        Budget::Uniform(psi),
        gamma,
        Support::Simplex,
    )
    .unwrap();
    let exec = Exec::default();
    let sweep = rcmdp_core::Sweep::new(model, Weights::reward(), &v, &exec).unwrap();
    let kernel = sweep.worst_case_kernel(&exec);
    let actions = vec![0u32; N];
    let (k_pi, tv) = sweep.policy_kernel(&rcmdp_core::Policy::Deterministic(&actions), &exec);
    for k in [&kernel, &k_pi] {
        assert_eq!(k.indptr.len(), N + 1);
        assert_eq!(k.indptr[N] as usize, k.indices.len());
    }
    for row in 0..N {
        let (want, value) = worst_case_l1(&dense[row * N..(row + 1) * N], &v, psi, None).unwrap();
        for k in [&kernel, &k_pi] {
            let mut got = vec![0.0; N];
            for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                got[k.indices[e] as usize] += k.data[e];
            }
            for j in 0..N {
                assert!((got[j] - want[j]).abs() < 1e-12, "row {row}, state {j}");
            }
        }
        let q = r[row] + gamma * value;
        assert!(
            (tv[row] - q).abs() < 1e-12,
            "row {row}: T_pi v {} != {q}",
            tv[row]
        );
    }
}
