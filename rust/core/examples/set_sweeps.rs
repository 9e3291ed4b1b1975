//! Times one Bellman optimality sweep per ambiguity set on the layouts of
//! `benches/bench_python.py --only sets` (dense S = 2000, A = 8, simplex support; weights per
//! next state from {0.5, 1, 2}), for profiling: `cargo run --release --example set_sweeps --
//! [set] [reps] [sparse]` with `set` one of l1, l1w, l1w_full, linf, kl, nominal; `sparse`: S =
//! 10^5, A = 4, ten next states per row, support nominal.
use rcmdp_core::{Ambiguity, Budget, Exec, Kernel, Model, Reward, Support, Sweep, Weights};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("kl");
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let sparse = args.get(3).is_some_and(|s| s == "sparse");
    let (n, a_n) = if sparse {
        (100_000usize, 4usize)
    } else {
        (2000, 8)
    };
    let mut s = 1u64;
    let mut next = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut p, mut indptr, mut indices) = (Vec::new(), vec![0u64], Vec::new());
    if sparse {
        // Ten distinct random next states per row.
        for _ in 0..n * a_n {
            let mut cols: Vec<u32> = (0..10).map(|_| (next() * n as f64) as u32).collect();
            cols.sort_unstable();
            cols.dedup();
            let vals: Vec<f64> = cols.iter().map(|_| next()).collect();
            let t: f64 = vals.iter().sum();
            p.extend(vals.iter().map(|x| x / t));
            indices.extend(cols);
            indptr.push(indices.len() as u64);
        }
    } else {
        p = (0..n * a_n * n).map(|_| next()).collect();
        for row in p.chunks_exact_mut(n) {
            let t: f64 = row.iter().sum();
            row.iter_mut().for_each(|x| *x /= t);
        }
    }
    let r: Vec<f64> = (0..n * a_n).map(|_| next()).collect();
    let v: Vec<f64> = (0..n).map(|_| next()).collect();
    let w_state: Vec<f64> = (0..n)
        .map(|_| [0.5, 1.0, 2.0][(next() * 3.0) as usize % 3])
        .collect();
    let w_full: Vec<f64> = if sparse {
        indices.iter().map(|&c| w_state[c as usize]).collect()
    } else {
        (0..n * a_n).flat_map(|_| w_state.iter().copied()).collect()
    };
    let psi = if which == "nominal" { 0.0 } else { 0.1 };
    let kernel = if sparse {
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &p,
        }
    } else {
        Kernel::Dense(&p)
    };
    let support = if sparse {
        Support::Nominal
    } else {
        Support::Simplex
    };
    let m = Model::new(
        n,
        a_n,
        kernel,
        Reward::StateAction(&r),
        None,
        Budget::Uniform(psi),
        0.95,
        support,
    )
    .unwrap();
    let amb = match which {
        "l1w" if !sparse => Ambiguity::WeightedL1(&w_state),
        "l1w" | "l1w_full" => Ambiguity::WeightedL1(&w_full),
        "linf" => Ambiguity::Linf,
        "kl" => Ambiguity::Kl,
        _ => Ambiguity::L1,
    };
    let m = m.with_ambiguity(amb).unwrap();
    let exec = Exec::default();
    let mut best = f64::INFINITY;
    let mut check = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        let (tv, _) = Sweep::new(m, Weights::reward(), &v, &exec)
            .unwrap()
            .optimality(&exec);
        best = best.min(t.elapsed().as_secs_f64());
        check = tv.iter().sum::<f64>();
    }
    println!(
        "{which}: best {:.2} ms (sum T v = {check:.15e})",
        best * 1e3
    );
}
