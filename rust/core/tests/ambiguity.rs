//! Inner problems of the ambiguity sets against independent references: vertex enumeration
//! of the polytope (every basis of active constraints solved by Gauss-Jordan) for the
//! polyhedral sets, and a fine grid plus golden-section search of the 1-D dual for KL.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::ambiguity::{
    worst_case, InnerProblem, Interval, RowSet, SharedKl, SharedWeightedL1,
};

mod common;
use common::{interval_min, kl, kl_dual_max, weighted_l1_dual, weighted_l1_min, Rng};

fn l1_dist(p: &[f64], q: &[f64], w: &[f64]) -> f64 {
    p.iter()
        .zip(q)
        .zip(w)
        .map(|((a, b), c)| c * (a - b).abs())
        .sum()
}

fn check_distribution(p: &[f64], allowed: &[bool]) {
    assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12, "sum {:?}", p);
    for j in 0..p.len() {
        assert!(p[j] >= -1e-15, "negative {:?}", p);
        if !allowed[j] {
            assert_eq!(p[j], 0.0);
        }
    }
}

fn dot(p: &[f64], z: &[f64]) -> f64 {
    p.iter().zip(z).map(|(a, b)| a * b).sum()
}

#[test]
fn polyhedral_sets_match_vertex_enumeration() {
    let mut rng = Rng(7);
    for case in 0..3000 {
        let n = 1 + case % 4;
        let pbar = rng.distribution(n, 0.3);
        let z = rng.z(n);
        let psi = match case % 5 {
            0 => 0.0,
            1 => 5.0, // reaches a vertex
            _ => rng.next() * 1.5,
        };
        let nominal = case % 3 == 0;
        let allowed: Vec<bool> = (0..n).map(|j| !nominal || pbar[j] > 0.0).collect();
        let mask = nominal.then_some(allowed.as_slice());
        let w: Vec<f64> = (0..n)
            .map(|_| 0.2 + 2.0 * (rng.next() * 3.0).floor())
            .collect();
        let ones = vec![1.0; n];
        for (set, weights) in [(RowSet::L1, &ones), (RowSet::WeightedL1(&w), &w)] {
            let (p, value) = worst_case(&pbar, &z, psi, set, mask).unwrap();
            check_distribution(&p, &allowed);
            assert!((dot(&p, &z) - value).abs() < 1e-12);
            assert!(l1_dist(&p, &pbar, weights) <= psi + 1e-9, "case {case}");
            let want = weighted_l1_min(&pbar, &z, weights, psi, &allowed);
            assert!(
                (value - want).abs() < 1e-9,
                "case {case}: {value} vs {want} ({set:?})"
            );
        }
        let (p, value) = worst_case(&pbar, &z, psi, RowSet::Linf, mask).unwrap();
        check_distribution(&p, &allowed);
        assert!((dot(&p, &z) - value).abs() < 1e-12);
        let lower: Vec<f64> = pbar.iter().map(|&x| (x - psi).max(0.0)).collect();
        let upper: Vec<f64> = (0..n)
            .map(|j| {
                if allowed[j] {
                    (pbar[j] + psi).min(1.0)
                } else {
                    0.0
                }
            })
            .collect();
        for j in 0..n {
            assert!(p[j] >= lower[j] - 1e-12 && p[j] <= upper[j] + 1e-12);
        }
        let want = interval_min(&z, &lower, &upper);
        assert!(
            (value - want).abs() < 1e-9,
            "case {case}: linf {value} vs {want}"
        );
    }
}

#[test]
fn explicit_interval_bounds_match_vertex_enumeration() {
    let mut rng = Rng(11);
    for case in 0..1000 {
        let n = 1 + case % 4;
        let pbar = rng.distribution(n, 0.2);
        let z = rng.z(n);
        let lower: Vec<f64> = pbar.iter().map(|&x| x * rng.next()).collect();
        let upper: Vec<f64> = pbar
            .iter()
            .map(|&x| (x + rng.next() * 0.5).min(1.0))
            .collect();
        let set = Interval::Bounds {
            lower: &lower,
            upper: &upper,
        };
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
        let mut p = vec![0.0; n];
        let value = set.solve(&pbar, &z, &order, &mut p);
        assert!((dot(&p, &z) - value).abs() < 1e-12);
        for j in 0..n {
            assert!(p[j] >= lower[j] - 1e-15 && p[j] <= upper[j] + 1e-15);
        }
        let want = interval_min(&z, &lower, &upper);
        assert!(
            (value - want).abs() < 1e-9,
            "case {case}: {value} vs {want}"
        );
    }
}

#[test]
fn kl_matches_its_dual_and_stays_in_the_set() {
    let mut rng = Rng(3);
    for case in 0..3000 {
        let n = 1 + case % 6;
        let pbar = rng.distribution(n, 0.3);
        let z = rng.z(n);
        let psi = match case % 5 {
            0 => 0.0,
            1 => 10.0,
            _ => rng.next() * rng.next() * 2.0,
        };
        let (p, value) = worst_case(&pbar, &z, psi, RowSet::Kl, None).unwrap();
        let support: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
        check_distribution(&p, &support); // zeros of pbar stay zero
        assert!((dot(&p, &z) - value).abs() < 1e-12);
        assert!(
            kl(&p, &pbar) <= psi + 1e-9,
            "case {case}: kl {} > {psi}",
            kl(&p, &pbar)
        );
        // p is feasible, so value >= the minimum = the dual maximum.
        let dual = kl_dual_max(&pbar, &z, psi);
        assert!(
            value <= dual + 1e-8,
            "case {case}: {value} vs dual {dual} pbar {pbar:?} z {z:?} psi {psi} kl {}",
            kl(&p, &pbar)
        );
        assert!(value >= dual - 1e-8, "case {case}: {value} vs dual {dual}");
    }
}

#[test]
fn bad_rows_are_rejected() {
    let pbar = [0.5, 0.5];
    let z = [0.0, 1.0];
    let err = worst_case(&pbar, &z, 0.1, RowSet::WeightedL1(&[1.0, 0.0]), None).unwrap_err();
    assert!(err.to_string().starts_with("weights"), "{err}");
    let err = worst_case(&pbar, &z, 0.1, RowSet::WeightedL1(&[1.0]), None).unwrap_err();
    assert!(err.to_string().starts_with("weights"), "{err}");
    let err = worst_case(&pbar, &z, 0.1, RowSet::WeightedL1(&[1.0, f64::NAN]), None).unwrap_err();
    assert!(err.to_string().starts_with("weights"), "{err}");
    let err = worst_case(&pbar, &z, f64::INFINITY, RowSet::Kl, None).unwrap_err();
    assert!(err.to_string().starts_with("budget"), "{err}");
}

// ---- Long rows: the early-stopping scans of the fast kernels, checked by duality ----------
//
// Vertex enumeration is out of reach beyond a handful of entries, so long rows are checked by
// weak duality instead: a feasible p (checked) has p . z >= OPT >= g(lam) for every dual point,
// so `value` within 1e-9 of the best dual bound found is optimal.

/// Long rows of every kind the sweeps meet: dense or with zeros, z with many ties or none.
fn long_rows() -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut rng = Rng(21);
    let mut rows = Vec::new();
    for case in 0..24 {
        let n = [1, 2, 37, 200, 1000, 2000][case % 6];
        let pbar = rng.distribution(n, [0.0, 0.5, 0.9][case % 3]);
        let z: Vec<f64> = if case % 4 == 1 {
            rng.z(n) // coarse grid: ties everywhere
        } else {
            (0..n).map(|_| rng.next() * 20.0 - 5.0).collect()
        };
        rows.push((pbar, z));
    }
    rows
}

/// Budgets from none through small (early stop after a few entries) to vertex-reaching.
const LONG_BUDGETS: [f64; 6] = [0.0, 1e-6, 0.01, 0.1, 0.7, 40.0];

/// `max_lam g(lam)` for weighted L1 with `mu` eliminated:
#[test]
fn weighted_l1_on_long_rows_meets_its_dual_bound() {
    let mut rng = Rng(5);
    for (case, (pbar, z)) in long_rows().into_iter().enumerate() {
        let n = pbar.len();
        let nominal = case % 2 == 0;
        let allowed: Vec<bool> = (0..n).map(|j| !nominal || pbar[j] > 0.0).collect();
        let mask = nominal.then_some(allowed.as_slice());
        let w: Vec<f64> = (0..n)
            .map(|_| [0.5, 1.0, 2.0, 0.3 + rng.next()][(rng.next() * 4.0) as usize])
            .collect();
        for psi in LONG_BUDGETS {
            let (p, value) = worst_case(&pbar, &z, psi, RowSet::WeightedL1(&w), mask).unwrap();
            check_distribution(&p, &allowed);
            assert!((dot(&p, &z) - value).abs() < 1e-11);
            assert!(
                l1_dist(&p, &pbar, &w) <= psi + 1e-9,
                "case {case} psi {psi}"
            );
            let dual = weighted_l1_dual(&pbar, &z, &w, psi, &allowed);
            assert!(
                (value - dual).abs() < 1e-9,
                "case {case} n {n} psi {psi}: {value} vs dual {dual}"
            );
        }
    }
}

/// `max_mu mu + sum_j (z_j - mu) (lower_j if z_j >= mu else upper_j)`: concave and piecewise
/// linear, so its maximum sits at some `mu = z_k`.
fn interval_dual(z: &[f64], lower: &[f64], upper: &[f64]) -> f64 {
    let g = |mu: f64| {
        mu + (0..z.len())
            .map(|j| (z[j] - mu) * if z[j] >= mu { lower[j] } else { upper[j] })
            .sum::<f64>()
    };
    z.iter().map(|&mu| g(mu)).fold(f64::NEG_INFINITY, f64::max)
}

#[test]
fn linf_on_long_rows_meets_its_dual_bound() {
    for (case, (pbar, z)) in long_rows().into_iter().enumerate() {
        let n = pbar.len();
        let nominal = case % 2 == 1;
        let allowed: Vec<bool> = (0..n).map(|j| !nominal || pbar[j] > 0.0).collect();
        let mask = nominal.then_some(allowed.as_slice());
        for psi in LONG_BUDGETS {
            let (p, value) = worst_case(&pbar, &z, psi, RowSet::Linf, mask).unwrap();
            check_distribution(&p, &allowed);
            assert!((dot(&p, &z) - value).abs() < 1e-11);
            let lower: Vec<f64> = pbar.iter().map(|&x| (x - psi).max(0.0)).collect();
            let upper: Vec<f64> = (0..n)
                .map(|j| {
                    if allowed[j] {
                        (pbar[j] + psi).min(1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            for j in 0..n {
                assert!(p[j] >= lower[j] - 1e-15 && p[j] <= upper[j] + 1e-15);
            }
            let dual = interval_dual(&z, &lower, &upper);
            assert!(
                (value - dual).abs() < 1e-9,
                "case {case} n {n} psi {psi}: {value} vs dual {dual}"
            );
        }
    }
}

#[test]
fn kl_on_long_rows_meets_its_dual_and_spends_the_budget() {
    for (case, (pbar, z)) in long_rows().into_iter().enumerate() {
        for psi in LONG_BUDGETS {
            let (p, value) = worst_case(&pbar, &z, psi, RowSet::Kl, None).unwrap();
            let support: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
            check_distribution(&p, &support);
            assert!((dot(&p, &z) - value).abs() < 1e-11);
            let zmin = (0..z.len())
                .filter(|&j| support[j])
                .map(|j| z[j])
                .fold(f64::INFINITY, f64::min);
            let argmin: f64 = (0..z.len())
                .filter(|&j| support[j] && z[j] == zmin)
                .map(|j| pbar[j])
                .sum();
            let d = kl(&p, &pbar);
            if psi < -argmin.ln() {
                // Inside the simplex the constraint is active: the root is found to rounding.
                assert!(
                    (d - psi).abs() <= 1e-12 * psi.max(1.0),
                    "case {case} psi {psi}: kl {d}"
                );
            } else {
                assert!(d <= psi + 1e-12);
            }
            let dual = kl_dual_max(&pbar, &z, psi);
            assert!(
                (value - dual).abs() < 1e-8,
                "case {case} psi {psi}: {value} vs dual {dual}"
            );
        }
    }
}

#[test]
fn one_state_rows_stay_put() {
    for psi in [0.0, 0.3, 5.0] {
        for set in [
            RowSet::L1,
            RowSet::WeightedL1(&[2.0]),
            RowSet::Linf,
            RowSet::Kl,
        ] {
            let (p, value) = worst_case(&[1.0], &[3.5], psi, set, None).unwrap();
            assert_eq!((p, value), (vec![1.0], 3.5), "{set:?} psi {psi}");
        }
    }
}

/// The increasing `(z, position)` order of `z`.
fn order_of(z: &[f64]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..z.len() as u32).collect();
    order.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
    order
}

/// Checks the shared weighted-L1 walk on one row against `want` (an independent reference)
/// and the per-row homotopy; returns nothing, panics with `what` on a mismatch.
fn check_shared_weighted_l1(
    shared: &SharedWeightedL1,
    (pbar, z, w): (&[f64], &[f64], &[f64]),
    psi: f64,
    want: f64,
    what: &str,
) {
    let n = pbar.len();
    let mut p = vec![f64::NAN; n];
    let value = shared.solve(psi, pbar, z, w, Some(&mut p));
    assert_eq!(
        shared.solve(psi, pbar, z, w, None).to_bits(),
        value.to_bits(),
        "{what}: the value does not depend on writing p"
    );
    check_distribution(&p, &vec![true; n]);
    assert!((dot(&p, z) - value).abs() < 1e-11, "{what}");
    assert!(l1_dist(&p, pbar, w) <= psi + 1e-9, "{what}");
    assert!((value - want).abs() < 1e-9, "{what}: {value} vs {want}");
    let (_, homotopy) = worst_case(pbar, z, psi, RowSet::WeightedL1(w), None).unwrap();
    assert!(
        (value - homotopy).abs() < 1e-11,
        "{what}: {value} vs the per-row homotopy {homotopy}"
    );
}

#[test]
fn shared_weighted_l1_matches_vertex_enumeration() {
    // Rows sharing z and the weights (ties in both, zeros in pbar), budgets from 0 to vertex.
    let mut rng = Rng(17);
    for case in 0..600 {
        let n = 1 + case % 4;
        let z = rng.z(n);
        let w: Vec<f64> = (0..n)
            .map(|_| [0.5, 1.0, 2.0, 0.3 + rng.next()][(rng.next() * 4.0) as usize])
            .collect();
        let shared = SharedWeightedL1::new(&z, &w, &order_of(&z));
        for row in 0..4 {
            let pbar = rng.distribution(n, 0.3);
            for psi in [0.0, 1e-3, rng.next() * 1.5, 5.0] {
                let want = weighted_l1_min(&pbar, &z, &w, psi, &vec![true; n]);
                let what = format!("case {case} row {row} psi {psi}");
                check_shared_weighted_l1(&shared, (&pbar, &z, &w), psi, want, &what);
            }
        }
    }
}

#[test]
fn shared_weighted_l1_on_long_rows_meets_its_dual_bound() {
    let mut rng = Rng(23);
    for (case, (pbar, z)) in long_rows().into_iter().enumerate() {
        let n = pbar.len();
        let w: Vec<f64> = (0..n)
            .map(|_| [0.5, 1.0, 2.0, 0.3 + rng.next()][(rng.next() * 4.0) as usize])
            .collect();
        let shared = SharedWeightedL1::new(&z, &w, &order_of(&z));
        for psi in LONG_BUDGETS {
            let dual = weighted_l1_dual(&pbar, &z, &w, psi, &vec![true; n]);
            let what = format!("case {case} n {n} psi {psi}");
            check_shared_weighted_l1(&shared, (&pbar, &z, &w), psi, dual, &what);
        }
    }
}

#[test]
fn shared_kl_matches_the_per_row_solve_and_its_dual() {
    // Rows sharing z (continuous, or a coarse grid with ties), zeros in pbar, budgets from tiny
    // (the root in the first cell) through several cells out to past the vertex (declined).
    let mut rng = Rng(29);
    let (mut taken, mut declined) = (0, 0);
    for case in 0..16 {
        let n = [2, 5, 37, 200, 1000, 2000, 3, 64][case % 8];
        let z: Vec<f64> = if case % 3 == 1 {
            rng.z(n)
        } else {
            (0..n).map(|_| rng.next() * 20.0 - 5.0).collect()
        };
        let Some(mut shared) = SharedKl::new(&z) else {
            assert!(
                z.iter().all(|&x| x == z[0]),
                "only a constant z is declined"
            );
            continue;
        };
        let rows: Vec<Vec<f64>> = (0..6)
            .map(|k| rng.distribution(n, [0.0, 0.3, 0.9][k % 3]))
            .collect();
        for round in 0..2 {
            if round == 1 {
                // Rows then start from the sample's grid point: same answers.
                shared.hint(rows.iter().map(|p| (p.as_slice(), 0.1)));
            }
            for (k, pbar) in rows.iter().enumerate() {
                for psi in [1e-6, 1e-4, 0.01, 0.1, 0.7, 3.0, 40.0] {
                    let what = format!("case {case} n {n} row {k} psi {psi} round {round}");
                    let mut p = vec![f64::NAN; n];
                    let zmin = (0..n)
                        .filter(|&j| pbar[j] > 0.0)
                        .map(|j| z[j])
                        .fold(f64::INFINITY, f64::min);
                    let argmin: f64 = (0..n).filter(|&j| z[j] == zmin).map(|j| pbar[j]).sum();
                    let inside = psi < -argmin.ln();
                    let Some(value) = shared.solve(psi, pbar, &z, Some(&mut p)) else {
                        // The vertex, or (large budgets) a root far out.
                        assert!(!inside || psi > 0.7, "{what}: declined");
                        declined += 1;
                        continue;
                    };
                    assert!(inside, "{what}: taken at the vertex");
                    taken += 1;
                    let again = shared.solve(psi, pbar, &z, None).unwrap();
                    assert_eq!(again.to_bits(), value.to_bits(), "{what}");
                    let support: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
                    check_distribution(&p, &support);
                    assert!((dot(&p, &z) - value).abs() < 1e-11, "{what}");
                    // Taken rows lie inside the simplex: the constraint is active.
                    let d = kl(&p, pbar);
                    assert!((d - psi).abs() <= 1e-12 * psi.max(1.0), "{what}: kl {d}");
                    // Both find the root of a KL evaluated to about 1e-16 (ln of a mass near
                    // 1): equal up to that error times d value / d psi (= -1 / t, large at
                    // tiny budgets), taken by a finite difference.
                    let per_row = |psi: f64| worst_case(pbar, &z, psi, RowSet::Kl, None).unwrap().1;
                    let slope = (per_row(psi * 1.001) - per_row(psi)) / (0.001 * psi);
                    assert!(
                        (value - per_row(psi)).abs() <= 1e-12 + 1e-15 * slope.abs(),
                        "{what}: {value} vs per-row {} (slope {slope})",
                        per_row(psi)
                    );
                    let dual = kl_dual_max(pbar, &z, psi);
                    assert!(
                        (value - dual).abs() < 1e-8,
                        "{what}: {value} vs dual {dual}"
                    );
                }
            }
        }
    }
    assert!(taken > declined, "taken {taken}, declined {declined}");
}

/// Rows of 2 to 63 entries (the per-row Halley solve, ended by the fifth-order step and a
/// Taylor move of the tilt) with continuous `z` and budgets from tiny to near the vertex: the
/// constraint is met to rounding and the value is the dual's.
#[test]
fn kl_on_short_rows_spends_the_budget_to_rounding() {
    let mut rng = Rng(77);
    for case in 0..4000 {
        let n = 2 + case % 62;
        let pbar = rng.distribution(n, [0.0, 0.3][case % 2]);
        let scale = [0.1, 1.0, 30.0][case % 3];
        let z: Vec<f64> = (0..n).map(|_| scale * (rng.next() * 2.0 - 1.0)).collect();
        let psi = [1e-8, 1e-4, 0.01, 0.1, 0.5, 2.0][case % 6] * (0.5 + rng.next());
        let (p, value) = worst_case(&pbar, &z, psi, RowSet::Kl, None).unwrap();
        let support: Vec<bool> = pbar.iter().map(|&x| x > 0.0).collect();
        check_distribution(&p, &support);
        assert!((dot(&p, &z) - value).abs() <= 1e-12 * scale);
        let zmin = (0..n)
            .filter(|&j| support[j])
            .map(|j| z[j])
            .fold(f64::INFINITY, f64::min);
        let argmin: f64 = (0..n)
            .filter(|&j| support[j] && z[j] == zmin)
            .map(|j| pbar[j])
            .sum();
        let d = kl(&p, &pbar);
        if psi < -argmin.ln() {
            assert!(
                (d - psi).abs() <= 1e-12 * psi.max(1.0),
                "case {case} n {n} psi {psi}: kl {d}"
            );
        } else {
            assert!(d <= psi + 1e-12);
        }
        let dual = kl_dual_max(&pbar, &z, psi);
        assert!(
            (value - dual).abs() <= 1e-8 * scale,
            "case {case} psi {psi}: {value} vs dual {dual}"
        );
    }
}

/// A random weighted-L1 row for case `case`: `z` with ties (integers) or without, weights
/// equal, from a few levels or spread, budgets 0, past the vertex, small or moderate.
fn weighted_case(rng: &mut Rng, n: usize, case: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>, f64) {
    let pbar = rng.distribution(n, 0.3);
    let z: Vec<f64> = if case % 2 == 0 {
        rng.z(n)
    } else {
        (0..n).map(|_| rng.next() * 10.0 - 5.0).collect()
    };
    let psi = match case % 6 {
        0 => 0.0,
        1 => 20.0,
        2 => rng.next() * 0.05,
        _ => rng.next() * 3.0,
    };
    let w: Vec<f64> = match case % 3 {
        0 => vec![1.0; n],
        1 => (0..n)
            .map(|_| 0.2 + 2.0 * (rng.next() * 3.0).floor())
            .collect(),
        _ => (0..n).map(|_| 0.1 + 4.0 * rng.next()).collect(),
    };
    (pbar, z, w, psi)
}

/// Positions in increasing `(z, position)`: the homotopy's `order`.
fn z_order(z: &[f64]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..z.len() as u32).collect();
    order.sort_by(|&i, &j| z[i as usize].total_cmp(&z[j as usize]).then(i.cmp(&j)));
    order
}

/// The value-only dual of weighted L1 (sparse rows of a sweep) against vertex enumeration of
/// the polytope and against the homotopy (which also returns the minimiser).
#[test]
fn weighted_l1_value_by_dual_matches_vertex_enumeration() {
    use rcmdp_core::ambiguity::WeightedL1;
    let mut rng = Rng(29);
    let mut deferred = 0;
    for case in 0..6000 {
        let n = 1 + case % 4;
        let (pbar, z, w, psi) = weighted_case(&mut rng, n, case);
        let set = WeightedL1 { psi, w: &w };
        let Some(value) = set.value(&pbar, &z) else {
            deferred += 1;
            continue;
        };
        let want = weighted_l1_min(&pbar, &z, &w, psi, &vec![true; n]);
        assert!(
            (value - want).abs() < 1e-9,
            "case {case}: {value} vs {want}"
        );
        let mut p = vec![0.0; n];
        let homotopy = set.solve(&pbar, &z, &z_order(&z), &mut p);
        assert!(
            (value - homotopy).abs() <= 1e-12 * (1.0 + want.abs()),
            "case {case}"
        );
    }
    // Deferring to the homotopy is for rounding stalls, not the rule.
    assert!(deferred <= 6, "{deferred} rows deferred");
}

/// The same dual on rows of 5 to 40 entries (beyond vertex enumeration) against the homotopy,
/// whose minimiser is checked to attain its value within the budget.
#[test]
fn weighted_l1_value_by_dual_matches_the_homotopy_on_long_rows() {
    use rcmdp_core::ambiguity::WeightedL1;
    let mut rng = Rng(31);
    let mut deferred = 0;
    for case in 0..4000 {
        let n = 5 + case % 36;
        let (pbar, z, w, psi) = weighted_case(&mut rng, n, case);
        let set = WeightedL1 { psi, w: &w };
        let mut p = vec![0.0; n];
        let homotopy = set.solve(&pbar, &z, &z_order(&z), &mut p);
        assert!((dot(&p, &z) - homotopy).abs() < 1e-12);
        assert!(l1_dist(&p, &pbar, &w) <= psi + 1e-9);
        match set.value(&pbar, &z) {
            Some(value) => assert!(
                (value - homotopy).abs() <= 1e-12 * (1.0 + homotopy.abs()),
                "case {case}: {value} vs {homotopy}"
            ),
            None => deferred += 1,
        }
    }
    assert!(deferred <= 4, "{deferred} rows deferred");
}

/// A weighted-L1 row at an extreme scale for case `case`: values up to 1e300, weights down to
/// 1e-300, and every fifth case one nearly free entry (the bracket reaches far beyond the
/// answer).
fn extreme_weighted_case(rng: &mut Rng, case: usize) -> WeightedRow {
    let n = 2 + case % 9;
    let pbar = rng.distribution(n, 0.2);
    let zscale = [1.0, 1e-200, 1e150, 1e300][case % 4];
    let wscale = [1.0, 1e-300, 1e-8, 1e8][(case / 4) % 4];
    let z: Vec<f64> = (0..n).map(|_| (rng.next() - 0.5) * zscale).collect();
    let mut w: Vec<f64> = (0..n).map(|_| (0.5 + rng.next()) * wscale).collect();
    let mut psi = [0.1, 1.0, 1e-12][(case / 16) % 3] * wscale.min(1.0);
    if case % 5 == 0 {
        w = (0..n).map(|_| 0.5 + rng.next()).collect();
        w[case % n] = 1e-9;
        psi = 0.05 + 0.5 * rng.next();
    }
    (pbar, z, w, psi)
}

/// Extreme scales: weights down to 1e-300 and values up to 1e300 make the dual's bracket
/// overflow or its rounding coarse; the value must then still be right (deferring to the
/// homotopy is allowed) and never a loose or non-finite number.
#[test]
fn weighted_l1_value_by_dual_survives_extreme_scales() {
    use rcmdp_core::ambiguity::WeightedL1;
    let mut rng = Rng(37);
    for case in 0..2000 {
        let (pbar, z, w, psi) = extreme_weighted_case(&mut rng, case);
        let n = pbar.len();
        let set = WeightedL1 { psi, w: &w };
        let mut p = vec![0.0; n];
        let homotopy = set.solve(&pbar, &z, &z_order(&z), &mut p);
        if let Some(value) = set.value(&pbar, &z) {
            assert!(value.is_finite(), "case {case}");
            let scale = z.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(
                (value - homotopy).abs() <= 1e-12 * scale,
                "case {case}: {value} vs {homotopy} pbar {pbar:?} z {z:?} w {w:?} psi {psi:?} p {p:?}"
            );
        }
    }
}

use rcmdp_core::ambiguity::{Lanes, DUAL_LANES, WIDE_LANES};

/// A weighted-L1 row: `(pbar, z, w, psi)`.
type WeightedRow = (Vec<f64>, Vec<f64>, Vec<f64>, f64);

/// `L` rows in the lane layout of `weighted_l1_values`: entry `j` of lane `l` at `[j][l]`,
/// each row padded to the longest with its first entry's `z` and `w` and `pbar = 0`.
type InLanes<const L: usize> = (Vec<[f64; L]>, Vec<[f64; L]>, Vec<[f64; L]>, [f64; L]);

fn to_lanes<const L: usize>(rows: &[WeightedRow]) -> InLanes<L> {
    let n = rows.iter().map(|r| r.0.len()).max().unwrap();
    let lanes = vec![[0.0; L]; n];
    let (mut pbar, mut z, mut w) = (lanes.clone(), lanes.clone(), lanes);
    for (l, (p, zl, wl, _)) in rows.iter().enumerate() {
        for j in 0..n {
            let at = if j < p.len() { j } else { 0 };
            pbar[j][l] = if j < p.len() { p[j] } else { 0.0 };
            z[j][l] = zl[at];
            w[j][l] = wl[at];
        }
    }
    (pbar, z, w, std::array::from_fn(|l| rows[l].3))
}

/// `weighted_l1_values` on `rows` side by side, each lane checked bit for bit against the row's
/// own `WeightedL1::value`; returns the lanes' values.
fn side_by_side_equals_own_solves<const L: usize>(
    rows: &[WeightedRow],
    batch: usize,
) -> Vec<Option<f64>> {
    use rcmdp_core::ambiguity::{weighted_l1_values, WeightedL1};
    let (pbar, z, w, psi) = to_lanes::<L>(rows);
    let got = weighted_l1_values(psi, &pbar, &z, &w);
    for (l, (p, zl, wl, psi)) in rows.iter().enumerate() {
        let own = WeightedL1 { psi: *psi, w: wl }.value(p, zl);
        assert_eq!(
            got[l].map(f64::to_bits),
            own.map(f64::to_bits),
            "batch {batch} lane {l}: {:?} vs {own:?}",
            got[l]
        );
    }
    got.to_vec()
}

/// `L` rows solved side by side (a sweep's actions, of one state or two) give each row's
/// scalar dual value bit for bit, whatever the other lanes hold and however rows of different
/// lengths are padded; on rows of up to four entries the values also match vertex
/// enumeration.
fn side_by_side_equal_each_rows_own_solve<const L: usize>() {
    let mut rng = Rng(41);
    let (mut compared, mut enumerated) = (0, 0);
    for batch in 0..3000 {
        let rows: Vec<_> = (0..L)
            .map(|l| {
                let case = batch * L + l;
                // Mixed lengths in a batch (1 to 16 entries), or all short for enumeration.
                let n = if batch % 3 == 0 {
                    1 + (case * 7) % 4
                } else {
                    1 + (case * 5 + batch) % 16
                };
                weighted_case(&mut rng, n, case)
            })
            .collect();
        let got = side_by_side_equals_own_solves::<L>(&rows, batch);
        for (l, (p, zl, wl, psi)) in rows.iter().enumerate() {
            compared += 1;
            if let (Some(value), true) = (got[l], p.len() <= 4) {
                let want = weighted_l1_min(p, zl, wl, *psi, &vec![true; p.len()]);
                assert!((value - want).abs() < 1e-9, "batch {batch} lane {l}");
                enumerated += 1;
            }
        }
    }
    assert!(
        compared == 3000 * L && enumerated > 3000,
        "{enumerated} enumerated"
    );
}

#[test]
fn weighted_l1_values_side_by_side_equal_each_rows_own_solve() {
    side_by_side_equal_each_rows_own_solve::<DUAL_LANES>();
}

#[test]
fn weighted_l1_values_in_wide_lanes_equal_each_rows_own_solve() {
    side_by_side_equal_each_rows_own_solve::<WIDE_LANES>();
}

/// The same at extreme scales (bracket overflow, near-free weights): lanes whose scalar solve
/// defers defer too, and the others still agree bit for bit.
fn side_by_side_at_extreme_scales<const L: usize>() {
    let mut rng = Rng(43);
    let mut deferred = 0;
    for batch in 0..800 {
        let rows: Vec<_> = (0..L)
            .map(|l| extreme_weighted_case(&mut rng, batch * L + l))
            .collect();
        let got = side_by_side_equals_own_solves::<L>(&rows, batch);
        for value in got {
            deferred += usize::from(value.is_none());
        }
    }
    // The scales make some rows defer (the point of this test), not most.
    assert!((1..400 * L).contains(&deferred), "{deferred} deferred");
}

#[test]
fn weighted_l1_values_side_by_side_at_extreme_scales() {
    side_by_side_at_extreme_scales::<DUAL_LANES>();
}

#[test]
fn weighted_l1_values_in_wide_lanes_at_extreme_scales() {
    side_by_side_at_extreme_scales::<WIDE_LANES>();
}

/// KL rows solved side by side (`kl_values`, a sweep's short rows): each lane's value and
/// minimiser are the bits of the row solved alone, whatever the other lanes hold and however
/// the rows are padded (zeros of `pbar` at a copy of the first `z`), and match the dual.
#[test]
fn kl_values_side_by_side_equal_each_rows_own_solve() {
    use rcmdp_core::ambiguity::{kl_values, Kl};
    let mut rng = Rng(47);
    for batch in 0..800 {
        let rows: Vec<(Vec<f64>, Vec<f64>, f64)> = (0..DUAL_LANES)
            .map(|l| {
                let case = batch * DUAL_LANES + l;
                let n = 1 + (case * 5 + batch) % 16;
                let pbar = rng.distribution(n, [0.0, 0.3][case % 2]);
                let z = if case % 3 == 0 {
                    rng.z(n) // ties
                } else {
                    let scale = [0.1, 30.0][case % 2];
                    (0..n).map(|_| scale * (rng.next() * 2.0 - 1.0)).collect()
                };
                let psi = [0.0, 1e-6, 0.02, 0.1, 0.7, 5.0][(case / 2) % 6] * (0.5 + rng.next());
                (pbar, z, psi)
            })
            .collect();
        let n = rows.iter().map(|r| r.0.len()).max().unwrap();
        let (mut pbar, mut z) = (vec![[0.0; DUAL_LANES]; n], vec![[0.0; DUAL_LANES]; n]);
        for (l, (p, zl, _)) in rows.iter().enumerate() {
            for j in 0..n {
                pbar[j][l] = if j < p.len() { p[j] } else { 0.0 };
                z[j][l] = zl[if j < p.len() { j } else { 0 }];
            }
        }
        let mut p = vec![[0.0; DUAL_LANES]; n];
        let psi: Lanes = std::array::from_fn(|l| rows[l].2);
        let values = kl_values(psi, &pbar, &z, Some(&mut p));
        for (l, (pb, zl, psi)) in rows.iter().enumerate() {
            let tag = format!("batch {batch} lane {l} n {} psi {psi}", pb.len());
            let alone = Kl { psi: *psi }.value(pb, zl, &mut vec![0.0; pb.len()]);
            assert_eq!(
                values[l].to_bits(),
                alone.to_bits(),
                "{tag}: {} vs {alone}",
                values[l]
            );
            let (q, v1) = worst_case(pb, zl, *psi, RowSet::Kl, None).unwrap();
            assert_eq!(v1.to_bits(), alone.to_bits(), "{tag}");
            for j in 0..n {
                let want = if j < pb.len() { q[j] } else { 0.0 };
                assert_eq!(p[j][l].to_bits(), want.to_bits(), "{tag}, entry {j}");
            }
            let dual = kl_dual_max(pb, zl, *psi);
            let scale = zl.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            assert!(
                (values[l] - dual).abs() <= 1e-8 * scale,
                "{tag}: {} vs {dual}",
                values[l]
            );
            assert!(kl(&q, pb) <= psi + 1e-12 * psi.max(1.0), "{tag}");
        }
    }
}

/// The interval set's value in closed form, written out here: fill from the lower bounds in
/// increasing `z` (ties in either order give the same value) up to the upper bounds.
fn interval_greedy(pbar: &[f64], z: &[f64], psi: f64) -> f64 {
    let lo: Vec<f64> = pbar.iter().map(|&p| (p - psi).max(0.0)).collect();
    let up: Vec<f64> = pbar.iter().map(|&p| (p + psi).min(1.0)).collect();
    let mut order: Vec<usize> = (0..z.len()).collect();
    order.sort_by(|&i, &j| z[i].total_cmp(&z[j]));
    let mut rest = 1.0 - lo.iter().sum::<f64>();
    let mut value: f64 = lo.iter().zip(z).map(|(l, z)| l * z).sum();
    for j in order {
        let add = (up[j] - lo[j]).min(rest.max(0.0));
        value += add * z[j];
        rest -= add;
    }
    value
}

/// `interval_values` (the dual's largest value at a breakpoint) on four rows of mixed lengths
/// side by side: each lane against the greedy written out above, against vertex enumeration on
/// short rows, and bit for bit against the same row alone in every lane (no padding).
#[test]
fn interval_values_match_the_greedy_and_vertex_enumeration() {
    use rcmdp_core::ambiguity::{interval_values, INTERVAL_LANE_ROW};
    let mut rng = Rng(4_447);
    let budgets = [0.01, 0.05, 0.3, 1.0, 2.5];
    for case in 0..3000 {
        let rows: Vec<(Vec<f64>, Vec<f64>, f64)> = (0..DUAL_LANES)
            .map(|l| {
                let n = 1 + (case * 7 + l * 5) % INTERVAL_LANE_ROW;
                // zeros in pbar, ties in z (a coarse grid) and scales far from 1
                let pbar = rng.distribution(n, 0.3);
                let scale = [1.0, 1e-3, 1e4][(case + l) % 3];
                let z: Vec<f64> = rng
                    .z(n)
                    .iter()
                    .map(|x| scale * (x + 0.25 * rng.next()))
                    .collect();
                let z = if case % 4 == 0 { rng.z(n) } else { z };
                (pbar, z, budgets[(case + 2 * l) % 5])
            })
            .collect();
        let n = rows.iter().map(|r| r.0.len()).max().unwrap();
        let mut pbar = vec![[0.0; DUAL_LANES]; n];
        let (mut z, mut live) = (pbar.clone(), pbar.clone());
        for (l, (p, zl, _)) in rows.iter().enumerate() {
            for j in 0..n {
                let real = j < p.len();
                (pbar[j][l], z[j][l], live[j][l]) = if real {
                    (p[j], zl[j], 1.0)
                } else {
                    (0.0, zl[0], 0.0)
                };
            }
        }
        let psi: Lanes = std::array::from_fn(|l| rows[l].2);
        let got = interval_values(psi, &pbar, &z, &live);
        for (l, (p, zl, psi)) in rows.iter().enumerate() {
            let want = interval_greedy(p, zl, *psi);
            let scale = zl.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            let tag = format!("case {case}, lane {l}: {p:?} {zl:?} {psi}");
            assert!(
                (got[l] - want).abs() <= 1e-13 * scale,
                "{tag}: {} vs {want}",
                got[l]
            );
            if p.len() <= 5 {
                let lower: Vec<f64> = p.iter().map(|&x| (x - psi).max(0.0)).collect();
                let upper: Vec<f64> = p.iter().map(|&x| (x + psi).min(1.0)).collect();
                let vertex = interval_min(zl, &lower, &upper);
                assert!(
                    (got[l] - vertex).abs() <= 1e-12 * scale,
                    "{tag}: {} vs {vertex}",
                    got[l]
                );
            }
            let alone: Vec<Lanes> = p.iter().map(|&x| [x; DUAL_LANES]).collect();
            let z_alone: Vec<Lanes> = zl.iter().map(|&x| [x; DUAL_LANES]).collect();
            let own = interval_values(
                [*psi; DUAL_LANES],
                &alone,
                &z_alone,
                &vec![[1.0; DUAL_LANES]; p.len()],
            );
            assert_eq!(got[l].to_bits(), own[0].to_bits(), "{tag}");
        }
    }
}
