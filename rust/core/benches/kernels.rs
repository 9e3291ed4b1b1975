//! Criterion benchmarks of the core kernels: the L1 oracle, one robust / nominal Bellman
//! optimality sweep on dense and CSR kernels, one sweep per other ambiguity set, and the two
//! solvers on a small sparse model.
//!
//! Run with `cargo bench -p rcmdp-core` (add `-- --quick` for a fast pass, or a filter such as
//! `-- sweep_sparse`). Sweeps and solves run on rayon's global pool (`Exec::default()`), so set
//! `RAYON_NUM_THREADS` to pin the thread count.
//!
//! Throughput is reported in elements: entries of the row for the oracle, stored kernel
//! entries (`S*A*S` dense, `nnz` sparse) for a sweep. `robust_prepare_only` times `Sweep::new`
//! alone (the once-per-sweep sort of `v`, which the `robust` sweep includes); its throughput
//! counts states.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rcmdp_core::oracle::worst_case_l1;
use rcmdp_core::{
    solve, Budget, Exec, Kernel, Method, Model, Options, Reward, Support, Sweep, Weights,
};
use std::hint::black_box;
use std::time::Duration;

/// Robust budget used throughout (an L1 radius of 0.1 around every nominal row).
const PSI: f64 = 0.1;
const GAMMA: f64 = 0.95;

/// SplitMix64: a tiny, seedable generator, enough for benchmark data.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `0..n` (the modulo bias is irrelevant here).
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    fn uniform_vec(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| self.uniform()).collect()
    }
}

/// Scales `row` so that it sums to one.
fn normalise(row: &mut [f64]) {
    let sum: f64 = row.iter().sum();
    row.iter_mut().for_each(|x| *x /= sum);
}

/// A random distribution over `n` states (strictly positive entries).
fn random_distribution(rng: &mut SplitMix64, n: usize) -> Vec<f64> {
    let mut p: Vec<f64> = (0..n).map(|_| 0.01 + rng.uniform()).collect();
    normalise(&mut p);
    p
}

/// Dense `(S*A) x S` kernel, row-major, every row a random distribution.
fn dense_kernel(rng: &mut SplitMix64, n_states: usize, n_actions: usize) -> Vec<f64> {
    let rows = n_states * n_actions;
    let mut p = Vec::with_capacity(rows * n_states);
    for _ in 0..rows {
        p.extend(random_distribution(rng, n_states));
    }
    p
}

/// CSR `(S*A) x S` kernel with `nnz` distinct, sorted random columns per row.
struct SparseKernel {
    indptr: Vec<u64>,
    indices: Vec<u32>,
    data: Vec<f64>,
}

impl SparseKernel {
    fn random(rng: &mut SplitMix64, n_states: usize, n_actions: usize, nnz: usize) -> Self {
        assert!(nnz <= n_states);
        let rows = n_states * n_actions;
        let mut indptr = Vec::with_capacity(rows + 1);
        let mut indices = Vec::with_capacity(rows * nnz);
        let mut data = Vec::with_capacity(rows * nnz);
        indptr.push(0u64);
        let mut cols: Vec<u32> = Vec::with_capacity(nnz);
        for _ in 0..rows {
            cols.clear();
            while cols.len() < nnz {
                let c = rng.below(n_states) as u32;
                if !cols.contains(&c) {
                    cols.push(c);
                }
            }
            cols.sort_unstable();
            indices.extend_from_slice(&cols);
            data.extend(random_distribution(rng, nnz));
            indptr.push(indices.len() as u64);
        }
        SparseKernel {
            indptr,
            indices,
            data,
        }
    }

    fn kernel(&self) -> Kernel<'_> {
        Kernel::Sparse {
            indptr: &self.indptr,
            indices: &self.indices,
            data: &self.data,
        }
    }

    fn nnz(&self) -> usize {
        self.data.len()
    }
}

fn model<'a>(
    n_states: usize,
    n_actions: usize,
    kernel: Kernel<'a>,
    r: &'a [f64],
    psi: f64,
) -> Model<'a> {
    Model::new(
        n_states,
        n_actions,
        kernel,
        Reward::StateAction(r),
        None,
        Budget::Uniform(psi),
        GAMMA,
        Support::Simplex,
    )
    .expect("benchmark model is valid")
}

/// One Bellman optimality sweep, as value iteration runs it: sort `v` (robust only), then
/// `max_a q(s, a)` for every state.
fn sweep(model: Model<'_>, v: &[f64], exec: &Exec<'_>) -> (Vec<f64>, Vec<u32>) {
    prepare(model, v, exec).optimality(exec)
}

/// Only the per-sweep preparation, `Sweep::new` (the shared sort of `v`, plus the rank table
/// for CSR kernels), to split a robust sweep's cost into preparation and rows.
fn prepare<'m, 'v>(model: Model<'m>, v: &'v [f64], exec: &Exec<'_>) -> Sweep<'m, 'v> {
    Sweep::new(model, Weights::reward(), v, exec).expect("valid sweep")
}

fn bench_oracle(c: &mut Criterion) {
    let mut group = c.benchmark_group("oracle");
    let mut rng = SplitMix64(1);
    for n in [10usize, 100, 1000] {
        let pbar = random_distribution(&mut rng, n);
        let z = rng.uniform_vec(n);
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::new("worst_case_l1", n), &n, |b, _| {
            b.iter(|| {
                worst_case_l1(black_box(&pbar), black_box(&z), black_box(PSI), None)
                    .expect("valid row")
            })
        });
    }
    group.finish();
}

fn bench_sweep_dense(c: &mut Criterion) {
    let mut group = c.benchmark_group("sweep_dense");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let exec = Exec::default();
    let n_actions = 8;
    let mut rng = SplitMix64(2);
    for n_states in [500usize, 2000] {
        let p = dense_kernel(&mut rng, n_states, n_actions);
        let r = rng.uniform_vec(n_states * n_actions);
        let v = rng.uniform_vec(n_states);
        group.throughput(Throughput::Elements(p.len() as u64));
        for (name, psi) in [("robust", PSI), ("nominal", 0.0)] {
            let m = model(n_states, n_actions, Kernel::Dense(&p), &r, psi);
            let id = BenchmarkId::new(name, format!("S{n_states}_A{n_actions}"));
            group.bench_function(id, |b| b.iter(|| sweep(m, black_box(&v), &exec)));
        }
        // Preparation sorts the `S` values of `v`: count states, not kernel entries.
        group.throughput(Throughput::Elements(n_states as u64));
        let m = model(n_states, n_actions, Kernel::Dense(&p), &r, PSI);
        let id = BenchmarkId::new("robust_prepare_only", format!("S{n_states}_A{n_actions}"));
        group.bench_function(id, |b| b.iter(|| prepare(m, black_box(&v), &exec)));
    }
    group.finish();
}

fn bench_sweep_sparse(c: &mut Criterion) {
    let mut group = c.benchmark_group("sweep_sparse");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let exec = Exec::default();
    let (n_states, n_actions, nnz) = (100_000usize, 4usize, 10usize);
    let mut rng = SplitMix64(3);
    let k = SparseKernel::random(&mut rng, n_states, n_actions, nnz);
    let r = rng.uniform_vec(n_states * n_actions);
    let v = rng.uniform_vec(n_states);
    group.throughput(Throughput::Elements(k.nnz() as u64));
    for (name, psi) in [("robust", PSI), ("nominal", 0.0)] {
        let m = model(n_states, n_actions, k.kernel(), &r, psi);
        let id = BenchmarkId::new(name, format!("S{n_states}_A{n_actions}_nnz{nnz}"));
        group.bench_function(id, |b| b.iter(|| sweep(m, black_box(&v), &exec)));
    }
    group.throughput(Throughput::Elements(n_states as u64));
    let m = model(n_states, n_actions, k.kernel(), &r, PSI);
    let id = BenchmarkId::new(
        "robust_prepare_only",
        format!("S{n_states}_A{n_actions}_nnz{nnz}"),
    );
    group.bench_function(id, |b| b.iter(|| prepare(m, black_box(&v), &exec)));
    group.finish();
}

fn bench_solve(c: &mut Criterion) {
    let mut group = c.benchmark_group("solve");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8));
    let exec = Exec::default();
    let (n_states, n_actions, nnz) = (5000usize, 4usize, 10usize);
    let mut rng = SplitMix64(4);
    let k = SparseKernel::random(&mut rng, n_states, n_actions, nnz);
    let r = rng.uniform_vec(n_states * n_actions);
    let m = model(n_states, n_actions, k.kernel(), &r, PSI);
    let opts = Options {
        tol: 1e-6,
        max_iter: None,
    };
    for (name, method) in [
        ("value_iteration", Method::ValueIteration),
        ("policy_iteration", Method::PolicyIteration),
    ] {
        // One untimed solve to check that it converges and to report its iteration count.
        let sol = solve(&m, Weights::reward(), method, opts, &exec).expect("solve succeeds");
        assert!(sol.converged, "{name} did not converge");
        eprintln!(
            "solve/{name}: {} iterations, certified residual {:.3e}",
            sol.iterations, sol.residual
        );
        let id = BenchmarkId::new(name, format!("S{n_states}_A{n_actions}_nnz{nnz}"));
        group.bench_function(id, |b| {
            b.iter(|| solve(black_box(&m), Weights::reward(), method, opts, &exec).expect("solve"))
        });
    }
    group.finish();
}

/// Weighted L1's value by its dual on rows of ten entries (a sparse sweep's rows), one row at
/// a time against four side by side (`weighted_l1_values`, as a sweep solves a state's
/// actions); throughput counts rows.
fn bench_weighted_l1_rows(c: &mut Criterion) {
    use rcmdp_core::ambiguity::{weighted_l1_values, WeightedL1, DUAL_LANES};
    let mut group = c.benchmark_group("weighted_l1_rows");
    let (rows, n) = (4096usize, 10usize);
    let mut rng = SplitMix64(7);
    let levels = [0.5, 1.0, 2.0];
    let data: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = (0..rows)
        .map(|_| {
            let w = (0..n).map(|_| levels[rng.below(3)]).collect();
            (random_distribution(&mut rng, n), rng.uniform_vec(n), w)
        })
        .collect();
    let batches: Vec<[Vec<[f64; DUAL_LANES]>; 3]> = data
        .chunks_exact(DUAL_LANES)
        .map(|b| {
            std::array::from_fn(|k| {
                (0..n)
                    .map(|j| std::array::from_fn(|l| [&b[l].0, &b[l].1, &b[l].2][k][j]))
                    .collect()
            })
        })
        .collect();
    group.throughput(Throughput::Elements(rows as u64));
    group.bench_function("one_by_one", |b| {
        b.iter(|| {
            data.iter()
                .map(|(pbar, z, w)| {
                    WeightedL1 { psi: PSI, w }
                        .value(black_box(pbar), z)
                        .unwrap()
                })
                .sum::<f64>()
        })
    });
    group.bench_function("side_by_side", |b| {
        b.iter(|| {
            batches
                .iter()
                .map(|[pbar, z, w]| {
                    let v = weighted_l1_values([PSI; DUAL_LANES], black_box(pbar), z, w);
                    v.iter().map(|x| x.unwrap()).sum::<f64>()
                })
                .sum::<f64>()
        })
    });
    group.finish();
}

/// One Bellman optimality sweep per ambiguity set other than L1 (the layouts of
/// `examples/set_sweeps.rs`, smaller): sparse rows of ten entries, which the lane solves take
/// side by side (KL, L-infinity, weighted L1 with one weight per stored entry), and dense rows
/// that share `z`, which take the shared passes (KL, weighted L1 with one weight per next
/// state); throughput counts stored kernel entries.
fn bench_sweep_sets(c: &mut Criterion) {
    use rcmdp_core::Ambiguity;
    let mut group = c.benchmark_group("sweep_sets");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let exec = Exec::default();
    let levels = [0.5, 1.0, 2.0];
    let (n_states, n_actions, nnz) = (20_000usize, 4usize, 10usize);
    let mut rng = SplitMix64(5);
    let k = SparseKernel::random(&mut rng, n_states, n_actions, nnz);
    let r = rng.uniform_vec(n_states * n_actions);
    let v = rng.uniform_vec(n_states);
    let w: Vec<f64> = (0..k.nnz()).map(|_| levels[rng.below(3)]).collect();
    group.throughput(Throughput::Elements(k.nnz() as u64));
    for (name, amb) in [
        ("kl", Ambiguity::Kl),
        ("linf", Ambiguity::Linf),
        ("weighted_l1", Ambiguity::WeightedL1(&w)),
    ] {
        // Nature moves mass within the stored entries (the weights are given on them).
        let m = Model::new(
            n_states,
            n_actions,
            k.kernel(),
            Reward::StateAction(&r),
            None,
            Budget::Uniform(PSI),
            GAMMA,
            Support::Nominal,
        )
        .and_then(|m| m.with_ambiguity(amb))
        .expect("valid set");
        let id = BenchmarkId::new(name, format!("S{n_states}_A{n_actions}_nnz{nnz}"));
        group.bench_function(id, |b| b.iter(|| sweep(m, black_box(&v), &exec)));
    }
    let (n_states, n_actions) = (500usize, 8usize);
    let p = dense_kernel(&mut rng, n_states, n_actions);
    let r = rng.uniform_vec(n_states * n_actions);
    let v = rng.uniform_vec(n_states);
    let w: Vec<f64> = (0..n_states).map(|_| levels[rng.below(3)]).collect();
    group.throughput(Throughput::Elements(p.len() as u64));
    for (name, amb) in [
        ("kl", Ambiguity::Kl),
        ("weighted_l1", Ambiguity::WeightedL1(&w)),
    ] {
        let m = model(n_states, n_actions, Kernel::Dense(&p), &r, PSI)
            .with_ambiguity(amb)
            .expect("valid set");
        let id = BenchmarkId::new(name, format!("S{n_states}_A{n_actions}_dense"));
        group.bench_function(id, |b| b.iter(|| sweep(m, black_box(&v), &exec)));
    }
    group.finish();
}

criterion_group!(
    benches,
    bench_oracle,
    bench_weighted_l1_rows,
    bench_sweep_dense,
    bench_sweep_sparse,
    bench_sweep_sets,
    bench_solve
);
criterion_main!(benches);
