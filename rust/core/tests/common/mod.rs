//! Helpers shared by the integration tests: a seeded generator and brute-force references
//! (vertex enumeration of polytopes inside the simplex).
#![allow(dead_code, clippy::needless_range_loop)]

pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn distribution(&mut self, n: usize, zero_prob: f64) -> Vec<f64> {
        let mut p: Vec<f64> = (0..n)
            .map(|_| {
                if self.next() < zero_prob {
                    0.0
                } else {
                    self.next()
                }
            })
            .collect();
        if p.iter().all(|&x| x == 0.0) {
            p[(self.next() * n as f64) as usize % n] = 1.0;
        }
        let s: f64 = p.iter().sum();
        p.iter_mut().for_each(|x| *x /= s);
        p
    }
    /// Values on a coarse grid, so that ties are common.
    pub fn z(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| (self.next() * 4.0).floor() - 1.0).collect()
    }
}

/// Solves the square system `m x = b` (Gauss-Jordan, partial pivoting); None if singular.
pub fn solve_linear(mut m: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let piv = (c..n).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[piv][c].abs() < 1e-12 {
            return None;
        }
        m.swap(c, piv);
        b.swap(c, piv);
        for r in 0..n {
            if r != c {
                let f = m[r][c] / m[c][c];
                for k in c..n {
                    m[r][k] -= f * m[c][k];
                }
                b[r] -= f * b[c];
            }
        }
    }
    Some((0..n).map(|i| b[i] / m[i][i]).collect())
}

/// `min c.x` over `{ a x <= b, sum x = 1 }` (bounded), by enumerating vertices.
pub fn vertex_min(c: &[f64], a: &[Vec<f64>], b: &[f64]) -> f64 {
    let n = c.len();
    let mut best = f64::INFINITY;
    let m = a.len();
    let mut pick = vec![0usize; n - 1];
    fn next_combo(pick: &mut [usize], m: usize) -> bool {
        let k = pick.len();
        for i in (0..k).rev() {
            if pick[i] < m - k + i {
                pick[i] += 1;
                for j in i + 1..k {
                    pick[j] = pick[j - 1] + 1;
                }
                return true;
            }
        }
        false
    }
    for (i, x) in pick.iter_mut().enumerate() {
        *x = i;
    }
    loop {
        let mut rows: Vec<Vec<f64>> = pick.iter().map(|&i| a[i].clone()).collect();
        let mut rhs: Vec<f64> = pick.iter().map(|&i| b[i]).collect();
        rows.push(vec![1.0; n]);
        rhs.push(1.0);
        if let Some(x) = solve_linear(rows, rhs) {
            let feasible = a
                .iter()
                .zip(b)
                .all(|(ai, bi)| ai.iter().zip(&x).map(|(p, q)| p * q).sum::<f64>() <= bi + 1e-9);
            if feasible {
                best = best.min(c.iter().zip(&x).map(|(p, q)| p * q).sum());
            }
        }
        if !next_combo(&mut pick, m) {
            return best;
        }
    }
}

/// The weighted-L1 ball split into orthants (sign patterns of `p - pbar`): each is a polytope.
pub fn weighted_l1_min(pbar: &[f64], z: &[f64], w: &[f64], psi: f64, allowed: &[bool]) -> f64 {
    let n = pbar.len();
    let mut best = f64::INFINITY;
    for signs in 0..(1u32 << n) {
        let sigma = |j: usize| if signs >> j & 1 == 1 { 1.0 } else { -1.0 };
        let mut a = Vec::new();
        let mut b = Vec::new();
        for j in 0..n {
            let mut row = vec![0.0; n];
            row[j] = -1.0; // p_j >= 0
            a.push(row.clone());
            b.push(0.0);
            if !allowed[j] {
                row[j] = 1.0;
                a.push(row);
                b.push(0.0);
                continue;
            }
            row[j] = -sigma(j); // sigma_j (p_j - pbar_j) >= 0
            a.push(row);
            b.push(-sigma(j) * pbar[j]);
        }
        a.push((0..n).map(|j| w[j] * sigma(j)).collect());
        b.push(psi + (0..n).map(|j| w[j] * sigma(j) * pbar[j]).sum::<f64>());
        best = best.min(vertex_min(z, &a, &b));
    }
    best
}

pub fn interval_min(z: &[f64], lower: &[f64], upper: &[f64]) -> f64 {
    let n = z.len();
    let mut a = Vec::new();
    let mut b = Vec::new();
    for j in 0..n {
        let mut row = vec![0.0; n];
        row[j] = -1.0;
        a.push(row.clone());
        b.push(-lower[j]);
        row[j] = 1.0;
        a.push(row);
        b.push(upper[j]);
    }
    vertex_min(z, &a, &b)
}

/// `g(lam) = -lam psi + e(lam) + sum_j pbar_j min(lam w_j, z_j - e(lam))`,
/// `e(lam) = min_{allowed j} z_j + lam w_j` (concave: golden section on a bracket holding
/// every donor threshold).
pub fn weighted_l1_dual(pbar: &[f64], z: &[f64], w: &[f64], psi: f64, allowed: &[bool]) -> f64 {
    let env = |lam: f64| {
        (0..z.len())
            .filter(|&j| allowed[j])
            .map(|j| z[j] + lam * w[j])
            .fold(f64::INFINITY, f64::min)
    };
    let g = |lam: f64| {
        let e = env(lam);
        let inner: f64 = (0..z.len())
            .map(|j| pbar[j] * (lam * w[j]).min(z[j] - e))
            .sum();
        -lam * psi + e + inner
    };
    let spread = z.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b)) - env(0.0);
    let wmin = w.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    g(golden_max(&g, 0.0, spread / (2.0 * wmin) + 1.0)).max(g(0.0))
}

/// `KL(p || q)`.
pub fn kl(p: &[f64], q: &[f64]) -> f64 {
    p.iter()
        .zip(q)
        .filter(|e| *e.0 > 0.0)
        .map(|(a, b)| a * (a / b).ln())
        .sum()
}

/// `max_lam -lam psi - lam log sum pbar exp(-z / lam)` on a log grid, refined by golden section.
pub fn kl_dual_max(pbar: &[f64], z: &[f64], psi: f64) -> f64 {
    let zmin = z
        .iter()
        .zip(pbar)
        .filter(|e| *e.1 > 0.0)
        .map(|e| *e.0)
        .fold(f64::INFINITY, f64::min);
    let g = |lam: f64| {
        let s: f64 = pbar
            .iter()
            .zip(z)
            .filter(|e| *e.0 > 0.0)
            .map(|(p, x)| p * (-(x - zmin) / lam).exp())
            .sum();
        zmin - lam * psi - lam * s.ln()
    };
    let grid: Vec<f64> = (0..=2000)
        .map(|k| 10f64.powf(-8.0 + 12.0 * k as f64 / 2000.0))
        .collect();
    let k = (0..grid.len())
        .max_by(|&i, &j| g(grid[i]).total_cmp(&g(grid[j])))
        .unwrap();
    let lam = golden_max(
        &g,
        grid[k.saturating_sub(1)],
        grid[(k + 1).min(grid.len() - 1)],
    );
    // The limits lam -> 0 (min z) and, for psi = 0, lam -> infinity (pbar . z) are lower
    // bounds too.
    let limit = if psi == 0.0 {
        pbar.iter().zip(z).map(|(p, x)| p * x).sum()
    } else {
        zmin
    };
    g(lam).max(zmin).max(limit)
}

/// The maximiser of a concave `g` on `[a, b]`: 200 golden-section steps.
pub fn golden_max(g: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let r = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..200 {
        let (c, d) = (b - r * (b - a), a + r * (b - a));
        if g(c) > g(d) {
            b = d;
        } else {
            a = c;
        }
    }
    0.5 * (a + b)
}

/// The CSR of a dense row-major matrix of `n_cols` columns: its nonzero entries, row by row.
pub fn dense_to_csr(p: &[f64], n_cols: usize) -> (Vec<u64>, Vec<u32>, Vec<f64>) {
    let (mut indptr, mut indices, mut data) = (vec![0u64], vec![], vec![]);
    for row in p.chunks_exact(n_cols) {
        for (j, &x) in row.iter().enumerate() {
            if x != 0.0 {
                indices.push(j as u32);
                data.push(x);
            }
        }
        indptr.push(indices.len() as u64);
    }
    (indptr, indices, data)
}
