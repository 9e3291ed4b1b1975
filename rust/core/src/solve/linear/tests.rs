//! The linear solves against direct ones, on slowly and fast mixing chains.
use super::gauss_seidel::{Half, SPLIT_BLOCK};
use super::*;

/// A conveyor of `n` states towards the absorbing state `n - 1`: forward with 0.8, stay
/// with 0.1, back with 0.1 (state 0 stays instead). Slowly mixing for gamma near 1.
fn conveyor(n: usize) -> Csr {
    let rows = (0..n)
        .map(|s| match s {
            0 => vec![(0, 0.2), (1, 0.8)],
            s if s == n - 1 => vec![(s as u32, 1.0)],
            s => vec![(s as u32 - 1, 0.1), (s as u32, 0.1), (s as u32 + 1, 0.8)],
        })
        .collect();
    Csr::from_rows(n, rows)
}

/// The Thomas algorithm for the tridiagonal `(I - gamma K) x = b`: an independent direct
/// solve.
fn thomas(k: &Csr, gamma: f64, b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let (mut lo, mut di, mut up) = (vec![0.0; n], vec![1.0; n], vec![0.0; n]);
    for i in 0..n {
        let (a, z) = (k.indptr[i] as usize, k.indptr[i + 1] as usize);
        for (&c, &p) in k.indices[a..z].iter().zip(&k.data[a..z]) {
            match c as usize {
                j if j == i => di[i] -= gamma * p,
                j if j + 1 == i => lo[i] = -gamma * p,
                _ => up[i] = -gamma * p,
            }
        }
    }
    let (mut c, mut d) = (vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        let m = di[i] - if i > 0 { lo[i] * c[i - 1] } else { 0.0 };
        c[i] = up[i] / m;
        d[i] = (b[i] - if i > 0 { lo[i] * d[i - 1] } else { 0.0 }) / m;
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = d[i] - if i + 1 < n { c[i] * x[i + 1] } else { 0.0 };
    }
    x
}

fn sup_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Rewards -1 except at the absorbing end; a guess of the right shape but off by a lot.
fn problem(n: usize) -> (Vec<f64>, Vec<f64>) {
    let b: Vec<f64> = (0..n)
        .map(|s| if s == n - 1 { 0.0 } else { -1.0 })
        .collect();
    let guess: Vec<f64> = (0..n).map(|s| -((n - 1 - s) as f64).min(500.0)).collect();
    (b, guess)
}

/// A policy on an `m x m` grid that walks right, then down, to the absorbing corner, and
/// slips to each of the three other moves with `0.1 / 3` (a wall keeps the state): the
/// navigation domain's slowly mixing structure.
fn walk(m: usize) -> Csr {
    let cell = |i: usize, j: usize| (i * m + j) as u32;
    let rows = (0..m * m)
        .map(|s| {
            let (i, j) = (s / m, s % m);
            if s == m * m - 1 {
                return vec![(s as u32, 1.0)];
            }
            let moves = [
                cell(i, (j + 1).min(m - 1)),
                cell((i + 1).min(m - 1), j),
                cell(i, j.saturating_sub(1)),
                cell(i.saturating_sub(1), j),
            ];
            let intended = if j + 1 < m { 0 } else { 1 };
            let mut row: Vec<(u32, f64)> = moves
                .iter()
                .enumerate()
                .map(|(b, &c)| (c, if b == intended { 0.9 } else { 0.1 / 3.0 }))
                .collect();
            row.sort_by_key(|e| e.0);
            row.dedup_by(|later, kept| {
                let same = later.0 == kept.0;
                if same {
                    kept.1 += later.1;
                }
                same
            });
            row
        })
        .collect();
    Csr::from_rows(m * m, rows)
}

/// `||b - (I - gamma K) x||_inf / (1 - gamma)`: a bound on the error of `x`.
fn error_bound(k: &Csr, gamma: f64, b: &[f64], x: &[f64]) -> f64 {
    let mut kx = vec![0.0; x.len()];
    k.matvec(x, &mut kx);
    let res = (0..x.len())
        .map(|i| (b[i] - x[i] + gamma * kx[i]).abs())
        .fold(0.0, f64::max);
    res / (1.0 - gamma)
}

#[test]
fn slow_mixing_grid_is_preconditioned_and_needs_few_products() {
    // The pathology of issue 12 at a size the suite affords: the probe sees plain GMRES
    // converge slowly and switches the preconditioner on, which needs fewer products.
    let (m, gamma, tol) = (80, 0.999, 1e-8);
    let k = walk(m);
    let n = m * m;
    let b: Vec<f64> = (0..n)
        .map(|s| if s == n - 1 { 0.0 } else { -1.0 })
        .collect();
    // A guess of the right shape (minus the distance to the corner), as policy iteration's.
    let guess: Vec<f64> = (0..n)
        .map(|s| -((2 * m - 2 - s / m - s % m) as f64))
        .collect();
    let exec = Exec::default();
    let mut adaptive = LinearSolver::default();
    let x = adaptive
        .solve(&k, gamma, &b, guess.clone(), tol, None, &exec)
        .unwrap();
    assert_eq!(adaptive.mode, Mode::Preconditioned);
    assert!(error_bound(&k, gamma, &b, &x) <= tol);
    let mut plain = LinearSolver {
        mode: Mode::Plain,
        ..LinearSolver::default()
    };
    let y = plain.solve(&k, gamma, &b, guess, tol, None, &exec).unwrap();
    assert!(error_bound(&k, gamma, &b, &y) <= tol);
    assert!(sup_gap(&x, &y) <= 2.0 * tol);
    assert!(
        3 * adaptive.matvecs < 2 * plain.matvecs,
        "preconditioned {} vs plain {} products",
        adaptive.matvecs,
        plain.matvecs
    );
}

/// The Gauss-Seidel order and splitting do not depend on the order an earlier solve
/// leaves behind (keys are unique), and each position's two halves are, as sets, the row's
/// entries towards earlier and towards later positions, the diagonal apart.
#[test]
fn gauss_seidel_split_is_the_same_from_any_previous_order() {
    let (k, gamma) = (walk(70), 0.97); // two blocks of positions
    let n = k.n_rows;
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let priority: Vec<f64> = (0..n)
        .map(|s| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Ties in one state of three (broken by the state index), the index order
            // (neighbours next to each other) in one of three, random values otherwise.
            match s % 3 {
                0 => -1.0,
                1 => -(s as f64),
                _ => -((x >> 40) as f64),
            }
        })
        .collect();
    let fresh = GaussSeidel::new(&k, gamma, &priority, &[], &[], Vec::new());
    let reversed: Vec<u32> = (0..n as u32).rev().collect();
    let halves = |m: &GaussSeidel| {
        m.blocks
            .iter()
            .map(|b| {
                let bits = |h: &Half| {
                    let c: Vec<u64> = h.coef.iter().map(|g| g.to_bits()).collect();
                    (h.states.clone(), c, h.ends.clone())
                };
                let d: Vec<u64> = b.inv_diag.iter().map(|g| g.to_bits()).collect();
                (bits(&b.lower), bits(&b.upper), d)
            })
            .collect::<Vec<_>>()
    };
    for previous in [&reversed, &fresh.order] {
        let again = GaussSeidel::new(&k, gamma, &priority, &[], previous, Vec::new());
        assert_eq!(again.order, fresh.order);
        assert_eq!(halves(&again), halves(&fresh));
    }
    // Nor on the allocations it reuses: those of a splitting in another order, and too
    // many or too few blocks of them.
    let other: Vec<f64> = priority.iter().map(|p| -p).collect();
    for blocks in [3, 1] {
        let mut spare = GaussSeidel::new(&k, gamma, &other, &[], &[], Vec::new()).blocks;
        spare.resize_with(blocks, Split::default);
        let reused = GaussSeidel::new(&k, gamma, &priority, &[], &fresh.order, spare);
        assert_eq!(reused.order, fresh.order);
        assert_eq!(halves(&reused), halves(&fresh));
    }
    // The order: priority descending, ties by state.
    for w in fresh.order.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        assert!(priority[a] > priority[b] || (priority[a] == priority[b] && a < b));
    }
    // With ranks, equal priorities are ordered by rank, then by state, from any start.
    let ranks: Vec<u32> = (0..n as u32).map(|s| (s * 7) % 5).collect();
    let ranked = GaussSeidel::new(&k, gamma, &priority, &ranks, &[], Vec::new());
    let again = GaussSeidel::new(&k, gamma, &priority, &ranks, &fresh.order, Vec::new());
    assert_eq!(again.order, ranked.order);
    assert_ne!(ranked.order, fresh.order);
    for w in ranked.order.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        let key = |s: usize| (-priority[s], ranks[s], s);
        assert!(key(a) < key(b), "{:?} before {:?}", key(a), key(b));
    }
    let mut pos = vec![0; n];
    for (i, &s) in fresh.order.iter().enumerate() {
        pos[s as usize] = i;
    }
    for (i, &s) in fresh.order.iter().enumerate() {
        let (b, o) = (i / SPLIT_BLOCK, i % SPLIT_BLOCK);
        let part = &fresh.blocks[b];
        let side = |h: &Half| {
            let (lo, hi) = (
                if o == 0 { 0 } else { h.ends[o - 1] as usize },
                h.ends[o] as usize,
            );
            let mut e: Vec<u32> = h.states[lo..hi].to_vec();
            e.sort_unstable();
            e
        };
        let (lo, hi) = (
            k.indptr[s as usize] as usize,
            k.indptr[s as usize + 1] as usize,
        );
        let row = &k.indices[lo..hi];
        let want = |earlier: bool| -> Vec<u32> {
            let mut e: Vec<u32> = row
                .iter()
                .copied()
                .filter(|&c| c != s && (pos[c as usize] < i) == earlier)
                .collect();
            e.sort_unstable();
            e
        };
        assert_eq!(side(&part.lower), want(true), "position {i}");
        assert_eq!(side(&part.upper), want(false), "position {i}");
        let self_p: f64 = row
            .iter()
            .zip(&k.data[lo..hi])
            .filter(|e| *e.0 == s)
            .map(|e| *e.1)
            .sum();
        assert_eq!(part.inv_diag[o], 1.0 / (1.0 - gamma * self_p));
    }
}

#[test]
fn both_modes_match_the_tridiagonal_direct_solve() {
    let (n, gamma, tol) = (3000, 0.999, 1e-9);
    let k = conveyor(n);
    let (b, guess) = problem(n);
    let exact = thomas(&k, gamma, &b);
    for mode in [Mode::Plain, Mode::Preconditioned] {
        let mut solver = LinearSolver {
            mode,
            ..LinearSolver::default()
        };
        let x = solver.solve(&k, gamma, &b, guess.clone(), tol, None, &Exec::default());
        let gap = sup_gap(&x.unwrap(), &exact);
        assert!(gap <= tol, "{mode:?}: gap {gap}");
    }
}

#[test]
fn fast_mixing_system_stays_plain() {
    // Every row spreads over ten pseudo-random states: mixes in a few steps.
    let n = 3000;
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as usize
    };
    let rows = (0..n)
        .map(|_| {
            let mut cols: Vec<u32> = (0..10).map(|_| (next() % n) as u32).collect();
            cols.sort_unstable();
            cols.dedup();
            let p = 1.0 / cols.len() as f64;
            cols.into_iter().map(|c| (c, p)).collect()
        })
        .collect();
    let k = Csr::from_rows(n, rows);
    let b: Vec<f64> = (0..n).map(|s| (s % 7) as f64).collect();
    let gamma = 0.99;
    let mut solver = LinearSolver::default();
    let x = solver
        .solve(&k, gamma, &b, vec![0.0; n], 1e-9, None, &Exec::default())
        .unwrap();
    assert_eq!(solver.mode, Mode::Plain);
    assert!(error_bound(&k, gamma, &b, &x) <= 1e-9);
}

#[test]
fn preconditioned_solve_does_not_depend_on_the_thread_count() {
    let gamma = 0.99;
    let k = walk(64);
    let b: Vec<f64> = (0..k.n_rows).map(|s| -((s % 5) as f64)).collect();
    let guess = b.clone();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let exec = Exec::new(Some(&pool), None);
        let mut solver = LinearSolver::default();
        let x = solver.solve(&k, gamma, &b, guess.clone(), 1e-10, None, &exec);
        (x.unwrap(), solver.mode)
    };
    let (one, mode) = run(1);
    assert_eq!(mode, Mode::Preconditioned);
    let two = run(2);
    assert_eq!(one, two.0);
    assert!(error_bound(&k, gamma, &b, &one) <= 1e-10);
}

#[test]
fn small_systems_through_gmres_match_the_dense_lu() {
    // The sparse path forced on a small system, against the dense LU of the same system.
    let n = 300;
    let k = conveyor(n);
    let (b, guess) = problem(n);
    let mut solver = LinearSolver {
        dense_max: 0,
        ..LinearSolver::default()
    };
    let x = solver
        .solve(&k, 0.95, &b, guess, 1e-10, None, &Exec::default())
        .unwrap();
    assert!(solver.matvecs > 0);
    assert!(sup_gap(&x, &dense_lu(&k, 0.95, &b)) <= 1e-10);
}
