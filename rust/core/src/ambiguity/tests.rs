//! The sets' kernels against their references: the portable builds, the row-by-row solves.
use super::kl::*;
use super::kl_shared::*;
use super::row_passes::*;
use super::weighted_l1::*;
use super::*;
use crate::kernels::{dot, power_sums, power_sums_portable};

/// Random row data of length `n`, some probabilities zero.
fn row(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let pbar: Vec<f64> = (0..n)
        .map(|_| if next() < 0.2 { 0.0 } else { next() })
        .collect();
    let z = (0..n).map(|_| next() * 3.0 - 1.0).collect();
    (pbar, z)
}

#[test]
fn dispatched_kernels_equal_the_portable_ones_bit_for_bit() {
    for n in [1, 7, 8, 9, 1003] {
        let (pbar, z) = row(n, n as u64);
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        let zmin = -1.0;
        assert_eq!(
            tilt(&pbar, &z, zmin, 1.7, &mut a),
            tilt_portable(&pbar, &z, zmin, 1.7, &mut b)
        );
        assert_eq!(a, b);
        assert_eq!(
            retilt(&z, zmin, 1e-9, &mut a),
            retilt_portable(&z, zmin, 1e-9, &mut b)
        );
        assert_eq!(a, b);
        assert_eq!(
            normalise_dot(&z, 3.0, &mut a),
            normalise_dot_portable(&z, 3.0, &mut b)
        );
        assert_eq!(a, b);
        assert_eq!(moments(&pbar, &z, zmin), moments_portable(&pbar, &z, zmin));
        assert_eq!(support_range(&pbar, &z), support_range_portable(&pbar, &z));
        assert_eq!(
            copy_dot_min(&pbar, &z, &z, &mut a),
            copy_dot_min_portable(&pbar, &z, &z, &mut b)
        );
        assert_eq!(a, b);
        assert_eq!(
            floor(&pbar, &z, None, 0.1, &mut a),
            floor_portable(&pbar, &z, None, 0.1, &mut b)
        );
        assert_eq!(a, b);
        let u: Vec<f64> = z.iter().map(|x| x / 4.0).collect();
        assert_eq!(
            power_sums::<KL_POWERS>(&pbar, None, &u),
            power_sums_portable::<KL_POWERS>(&pbar, None, &u)
        );
        assert_eq!(
            power_sums::<KL_POWERS>(&pbar, Some(&z), &u),
            power_sums_portable::<KL_POWERS>(&pbar, Some(&z), &u)
        );
    }
}

#[test]
fn kl_series_rows_agree_with_the_halley_solve() {
    // Rows long enough for the series passes: the same root as the Halley solve on the
    // row's tilts (up to a KL error of 1e-15 times d value / d psi), the value the same
    // bits whether the minimiser is written or not.
    let mut taken = 0;
    for (case, n) in [64, 65, 100, 501, 2000].into_iter().enumerate() {
        for zeros in [0.0, 0.5, 0.9] {
            let (mut pbar, mut z) = row(n, 100 + case as u64);
            if zeros > 0.0 {
                let (mask, _) = row(n, 200 + case as u64);
                for j in 0..n {
                    if mask[j] < zeros {
                        pbar[j] = 0.0;
                    }
                }
            }
            if case % 2 == 1 {
                z.iter_mut().for_each(|x| *x = (*x * 2.0).floor()); // ties
            }
            let total: f64 = pbar.iter().sum();
            pbar.iter_mut().for_each(|x| *x /= total);
            for psi in [1e-6, 1e-3, 0.1, 0.7, 3.0, 40.0] {
                let set = Kl { psi };
                let (mut p, mut q) = (vec![0.0; n], vec![0.0; n]);
                let halley = |psi: f64, q: &mut [f64]| Kl { psi }.solve_per_row(&pbar, &z, q);
                let want = halley(psi, &mut q);
                let got = set.solve(&pbar, &z, &[], &mut p);
                assert_eq!(got.to_bits(), set.value(&pbar, &z, &mut q).to_bits());
                if kl_series_row(psi, &pbar, &z, None).is_none() {
                    continue;
                }
                taken += 1;
                let slope = (halley(psi * 1.001, &mut q) - want) / (0.001 * psi);
                assert!(
                    (got - want).abs() <= 1e-12 + 1e-15 * slope.abs(),
                    "n {n} zeros {zeros} psi {psi}: {got} vs {want}"
                );
                let kl: f64 = (0..n)
                    .filter(|&j| p[j] > 0.0)
                    .map(|j| p[j] * (p[j] / pbar[j]).ln())
                    .sum();
                assert!(
                    (kl - psi).abs() <= 1e-12 * psi.max(1.0),
                    "kl {kl} psi {psi}"
                );
                assert!((dot(&p, &z) - got).abs() <= 1e-12);
            }
        }
    }
    assert!(taken >= 40, "taken {taken}");
}

#[test]
fn weighted_l1_scan_rounds_agree_with_a_full_scan() {
    // Budgets whose crossing falls after the first, second and later scan rounds give the
    // same answer as a walk over every event at once (floor = -inf): the early stop is
    // exact.
    let n = 500;
    let (pbar, z) = row(n, 3);
    let w: Vec<f64> = (0..n).map(|j| [0.5, 1.0, 2.0][j % 3]).collect();
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
    for psi in [1e-4, 0.01, 0.05, 0.2, 0.8, 1.5, 3.0] {
        let set = WeightedL1 { psi, w: &w };
        let mut p = vec![0.0; n];
        let value = set.solve(&pbar, &z, &order, &mut p);
        // Every event, one walk.
        let (nominal, wmin) = copy_dot_min(&pbar, &z, &w, &mut vec![0.0; n]);
        let (mut lines, mut starts) = (Vec::new(), Vec::new());
        lower_envelope(&z, &w, &order, wmin, &mut lines, &mut starts);
        let mut events: Vec<(f64, Event)> = (1..lines.len())
            .map(|k| (starts[k], Event::Receiver(k)))
            .collect();
        for (i, &pi) in pbar.iter().enumerate() {
            let lam = set.threshold(&z, &lines, &starts, i);
            if pi > 0.0 && lam > 0.0 {
                events.push((lam, Event::Donor(i)));
            }
        }
        let walk = Walk {
            set: &set,
            pbar: &pbar,
            z: &z,
            lines: &lines,
            floor: f64::NEG_INFINITY,
        };
        let mut q = pbar.clone();
        let Outcome::Value(full) = walk.run(&mut events, nominal, &mut q) else {
            panic!("a walk over every event ends in a value");
        };
        assert!(
            (value - full).abs() <= 1e-13,
            "psi {psi}: {value} vs {full}"
        );
        for j in 0..n {
            assert!((p[j] - q[j]).abs() <= 1e-15, "psi {psi}, entry {j}");
        }
    }
}

#[test]
fn kl_penalty_rows_match_the_naive_log_sum_exp() {
    for n in [1, 3, 7, 8, 9, 64, 1003] {
        let (mut pbar, mut z) = row(n, 7 * n as u64 + 1);
        if pbar.iter().all(|&x| x == 0.0) {
            pbar[0] = 1.0;
        }
        let mass: f64 = pbar.iter().sum();
        // Ties: a few entries share the row's smallest z.
        for j in (0..n).step_by(5) {
            z[j] = -1.0;
        }
        let zmin = (0..n)
            .filter(|&j| pbar[j] > 0.0)
            .map(|j| z[j])
            .fold(f64::INFINITY, f64::min);
        let order: Vec<u32> = (0..n as u32).collect();
        for tau in [0.0, 1e-300, 1e-6, 1e-3, 0.1, 1.0, 100.0] {
            let mut p = vec![0.0; n];
            let value = KlPenalty { tau }.solve(&pbar, &z, &order, &mut p);
            let reference = if tau == 0.0 {
                zmin
            } else {
                let s: f64 = (0..n)
                    .filter(|&j| pbar[j] > 0.0)
                    .map(|j| pbar[j] / mass * (-(z[j] - zmin) / tau).exp())
                    .sum();
                zmin - tau * s.ln()
            };
            assert!(
                (value - reference).abs() <= 1e-12 * (1.0 + reference.abs()),
                "n {n} tau {tau}: {value} vs {reference}"
            );
            assert!((p.iter().sum::<f64>() - 1.0).abs() <= 1e-12);
            assert!((0..n).all(|j| pbar[j] > 0.0 || p[j] == 0.0));
            // The returned kernel reproduces the penalised value.
            let kl: f64 = (0..n)
                .filter(|&j| p[j] > 0.0)
                .map(|j| p[j] * (p[j] * mass / pbar[j]).ln())
                .sum();
            let penalised = dot(&p, &z) + if tau == 0.0 { 0.0 } else { tau * kl };
            assert!(
                (penalised - value).abs() <= 1e-9 * (1.0 + value.abs()),
                "n {n} tau {tau}: {penalised} vs {value}"
            );
        }
    }
}

/// `min p . z` over the L2 ball by bisection on the projection path (a reference).
fn l2_by_bisection(pbar: &[f64], z: &[f64], psi: f64) -> f64 {
    let proj = |t: f64| {
        let y: Vec<f64> = pbar.iter().zip(z).map(|(p, z)| p - t * z).collect();
        let mut u = y.clone();
        u.sort_by(|a, b| b.total_cmp(a));
        let (mut sum, mut mu) = (0.0, 0.0);
        for (i, &x) in u.iter().enumerate() {
            sum += x;
            if x - (sum - 1.0) / (i + 1) as f64 > 0.0 {
                mu = (sum - 1.0) / (i + 1) as f64;
            }
        }
        y.iter().map(|x| (x - mu).max(0.0)).collect::<Vec<f64>>()
    };
    let dist = |p: &[f64]| {
        p.iter()
            .zip(pbar)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt()
    };
    // The end of the path: pbar projected onto the simplex over argmin z.
    let zmin = z.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    let arg: Vec<bool> = z.iter().map(|&x| x == zmin).collect();
    let k = arg.iter().filter(|&&a| a).count() as f64;
    let m: f64 = (0..z.len()).filter(|&j| arg[j]).map(|j| pbar[j]).sum();
    let end: Vec<f64> = (0..z.len())
        .map(|j| if arg[j] { pbar[j] + (1.0 - m) / k } else { 0.0 })
        .collect();
    if dist(&end) <= psi {
        return zmin;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    while dist(&proj(hi)) < psi {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if dist(&proj(mid)) < psi {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    dot(&proj(hi), z)
}

#[test]
fn l2_rows_match_the_path_bisection() {
    for n in [1, 2, 5, 9, 64, 300] {
        let (mut pbar, mut z) = row(n, 3 * n as u64 + 5);
        if pbar.iter().all(|&x| x == 0.0) {
            pbar[0] = 1.0;
        }
        let mass: f64 = pbar.iter().sum();
        pbar.iter_mut().for_each(|x| *x /= mass);
        for j in (0..n).step_by(4) {
            z[j] = (z[j] * 2.0).round() / 2.0;
        }
        let order: Vec<u32> = (0..n as u32).collect();
        for psi in [0.0, 1e-9, 1e-4, 0.05, 0.3, 1.0, 2.0] {
            let mut p = vec![0.0; n];
            let value = L2 { psi }.solve(&pbar, &z, &order, &mut p);
            let reference = l2_by_bisection(&pbar, &z, psi);
            assert!(
                (value - reference).abs() <= 1e-9 * (1.0 + reference.abs()),
                "n {n} psi {psi}: {value} vs {reference}"
            );
            let d: f64 = p.iter().zip(&pbar).map(|(a, b)| (a - b) * (a - b)).sum();
            assert!(d.sqrt() <= psi * (1.0 + 1e-9) + 1e-15, "n {n} psi {psi}");
            assert!((p.iter().sum::<f64>() - 1.0).abs() <= 1e-12);
            assert!(p.iter().all(|&x| x >= 0.0));
            assert!((dot(&p, &z) - value).abs() <= 1e-12 * (1.0 + value.abs()));
        }
    }
}

#[test]
fn shared_tilt_rows_match_the_row_solve() {
    let n = 300;
    let (_, z) = row(n, 11);
    for tau in [1e-3, 0.05, 1.0, 100.0] {
        let shared = SharedTilt::new(&z, tau).unwrap();
        for seed in 0..20 {
            let (mut pbar, _) = row(n, 100 + seed);
            let mass: f64 = pbar.iter().sum();
            pbar.iter_mut().for_each(|x| *x /= mass);
            let order: Vec<u32> = (0..n as u32).collect();
            let (mut p, mut q) = (vec![0.0; n], vec![0.0; n]);
            let alone = KlPenalty { tau }.solve(&pbar, &z, &order, &mut p);
            let Some(value) = shared.solve(&pbar, Some(&mut q)) else {
                continue;
            };
            assert!(
                (value - alone).abs() <= 1e-12 * (1.0 + alone.abs()),
                "tau {tau} seed {seed}: {value} vs {alone}"
            );
            assert!(p.iter().zip(&q).all(|(a, b)| (a - b).abs() <= 1e-12));
        }
    }
    assert!(SharedTilt::new(&z, 0.0).is_none());
}

/// The states of [`envelope_layers`] that a row does not store give, for every multiplier,
/// the same cheapest receiver cost `min_j z_j + lam w_j` as all the states the row does not
/// store (brute force over a grid of multipliers and the lines' own crossings), on points with
/// tied values and tied weights, rows storing up to `layers - 1` states.
#[test]
fn envelope_layers_hold_every_cheapest_receiver_off_a_row() {
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move |m: u64| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s % m
    };
    for case in 0..400 {
        let n = 2 + (case % 40) as usize;
        let z: Vec<f64> = (0..n).map(|_| next(6) as f64 * 0.5).collect();
        let w: Vec<f64> = (0..n)
            .map(|_| [0.25, 0.5, 1.0, 2.0][next(4) as usize])
            .collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by(|&a, &b| z[a as usize].total_cmp(&z[b as usize]).then(a.cmp(&b)));
        let layers = 1 + (case % 5) as usize;
        let kept = envelope_layers(&z, &w, &order, layers);
        assert!(
            kept.windows(2).all(|x| x[0] < x[1]),
            "case {case}: sorted, distinct"
        );
        let stored: Vec<u32> = (0..n as u32)
            .filter(|_| next(3) == 0)
            .take(layers - 1)
            .collect();
        let off = |j: &u32| !stored.contains(j);
        let mut lams = vec![0.0, 1e-3, 0.1, 1.0, 10.0, 1e6];
        for i in 0..n {
            for j in 0..n {
                if w[i] != w[j] {
                    lams.push(((z[j] - z[i]) / (w[i] - w[j])).abs());
                }
            }
        }
        for lam in lams {
            let cost = |j: &u32| z[*j as usize] + lam * w[*j as usize];
            let all = (0..n as u32)
                .filter(off)
                .map(|j| cost(&j))
                .fold(f64::INFINITY, f64::min);
            let ours = kept
                .iter()
                .filter(|j| off(j))
                .map(cost)
                .fold(f64::INFINITY, f64::min);
            if all.is_finite() {
                assert_eq!(ours, all, "case {case} lam {lam}: stored {stored:?}");
            }
        }
    }
}
