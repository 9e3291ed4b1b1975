//! Models with explicit interval bounds (`Ambiguity::Bounds`, the interval-MDP convention):
//! the sweep's q-values and worst-case kernels on random dense (simplex support) and CSR
//! (nominal support) models, budget 0, against the vertex enumeration of each row's box in the
//! simplex (tests/common); and the validation of the bounds.
#![allow(clippy::needless_range_loop)]
use rcmdp_core::model::Rectangular;
use rcmdp_core::{Ambiguity, Budget, Error, Exec, Kernel, Model, Reward, Support, Sweep, Weights};

mod common;
use common::{interval_min, Rng};

const S: usize = 5;
const A: usize = 2;
const GAMMA: f64 = 0.9;

/// A random kernel `(S*A) x S` with zeros and bounds `lower <= pbar <= upper`, some pinned.
fn random_case(rng: &mut Rng) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let p: Vec<f64> = (0..S * A).flat_map(|_| rng.distribution(S, 0.4)).collect();
    let mut lower = vec![0.0; p.len()];
    let mut upper = vec![0.0; p.len()];
    for k in 0..p.len() {
        let pin = rng.next() < 0.2;
        lower[k] = if pin { p[k] } else { p[k] * rng.next() };
        upper[k] = if pin {
            p[k]
        } else {
            p[k] + (1.0 - p[k]) * rng.next()
        };
    }
    (p, lower, upper)
}

fn close(got: f64, want: f64) -> bool {
    (got - want).abs() <= 1e-9 * (1.0 + want.abs())
}

/// The stored entries (`p > 0`) of a dense kernel as CSR, with the bounds on them.
fn to_csr(p: &[f64], b: &[&[f64]]) -> (Vec<u64>, Vec<u32>, Vec<Vec<f64>>) {
    let (mut indptr, mut indices) = (vec![0u64], Vec::new());
    let mut vals = vec![Vec::new(); b.len() + 1];
    for row in 0..S * A {
        for j in 0..S {
            let k = row * S + j;
            if p[k] > 0.0 {
                indices.push(j as u32);
                vals[0].push(p[k]);
                for (i, x) in b.iter().enumerate() {
                    vals[i + 1].push(x[k]);
                }
            }
        }
        indptr.push(indices.len() as u64);
    }
    (indptr, indices, vals)
}

#[test]
fn sweep_rows_match_vertex_enumeration_of_the_box() {
    let exec = Exec::default();
    for seed in 0..40u64 {
        let mut rng = Rng(seed);
        let (p, lower, mut upper) = random_case(&mut rng);
        let r: Vec<f64> = (0..S * A).map(|_| rng.next() - 0.5).collect();
        let v = rng.z(S);
        let sparse = seed % 2 == 1;
        // Dense rows in nominal support gather their candidates (pbar > 0) with their bounds.
        let dense_nominal = !sparse && seed / 2 % 2 == 1;
        // Sparse rows with rewards per transition sort their gathered candidates by z.
        let transition = sparse && seed / 2 % 2 == 1;
        let r_tr: Vec<f64> = (0..S * A * S).map(|_| rng.next() - 0.5).collect();
        if sparse || dense_nominal {
            // Off the pattern nature has no room: the reference box is [0, 0] there.
            for k in 0..p.len() {
                if p[k] == 0.0 {
                    upper[k] = 0.0;
                }
            }
        }
        let (indptr, indices, vals) = to_csr(&p, &[&lower, &upper, &r_tr]);
        let (kernel, set, support) = if sparse {
            let kernel = Kernel::Sparse {
                indptr: &indptr,
                indices: &indices,
                data: &vals[0],
            };
            let set = Ambiguity::Bounds {
                lower: &vals[1],
                upper: &vals[2],
            };
            (kernel, set, Support::Nominal)
        } else {
            let set = Ambiguity::Bounds {
                lower: &lower,
                upper: &upper,
            };
            let support = if dense_nominal {
                Support::Nominal
            } else {
                Support::Simplex
            };
            (Kernel::Dense(&p), set, support)
        };
        let reward = if transition {
            Reward::Transition(&vals[3])
        } else {
            Reward::StateAction(&r)
        };
        let m = Model::new(
            S,
            A,
            kernel,
            reward,
            None,
            Budget::Uniform(0.0),
            GAMMA,
            support,
        )
        .and_then(|m| m.with_ambiguity(set))
        .unwrap();
        assert!(!m.is_nominal(), "bounds make the model robust at budget 0");
        let sweep = Sweep::new(m, Weights::reward(), &v, &exec).unwrap();
        let q = sweep.q_values(&exec);
        let k = sweep.worst_case_kernel(&exec);
        for row in 0..S * A {
            let span = row * S..(row + 1) * S;
            let z: Vec<f64> = (0..S)
                .map(|j| if transition { r_tr[row * S + j] } else { 0.0 } + GAMMA * v[j])
                .collect();
            let r_row = if transition { 0.0 } else { r[row] };
            let want = r_row + interval_min(&z, &lower[span.clone()], &upper[span.clone()]);
            assert!(
                close(q[row], want),
                "seed {seed} row {row}: {} != {want}",
                q[row]
            );
            let mut dist = vec![0.0; S];
            for e in k.indptr[row] as usize..k.indptr[row + 1] as usize {
                dist[k.indices[e] as usize] += k.data[e];
            }
            for j in 0..S {
                let (lo, hi) = (lower[row * S + j], upper[row * S + j]);
                assert!(
                    dist[j] >= lo - 1e-12 && dist[j] <= hi + 1e-12,
                    "seed {seed} {dist:?}"
                );
            }
            let value: f64 = r_row + dist.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
            assert!(
                close(value, q[row]),
                "seed {seed} row {row}: kernel value {value}"
            );
        }
    }
}

fn arg_of(e: Error) -> &'static str {
    match e {
        Error::InvalidArgument { arg, .. } => arg,
        Error::Interrupted => "interrupted",
    }
}

#[test]
fn bad_bounds_are_refused_naming_bounds() {
    let p = [0.5, 0.5, 1.0, 0.0];
    let r = [0.0, 0.0];
    let model = |support| {
        Model::new(
            2,
            1,
            Kernel::Dense(&p),
            Reward::StateAction(&r),
            None,
            Budget::Uniform(0.0),
            GAMMA,
            support,
        )
        .unwrap()
    };
    let ones = [1.0; 4];
    let zeros = [0.0; 4];
    let cases: [(&[f64], &[f64]); 6] = [
        (&zeros[..3], &ones),
        (&[f64::NAN, 0.0, 0.0, 0.0], &ones),
        (&[-0.1, 0.0, 0.0, 0.0], &ones),
        (&zeros, &[1.5, 1.0, 1.0, 1.0]),
        (&[0.6, 0.0, 0.0, 0.0], &ones),
        (&zeros, &[1.0, 1.0, 0.9, 1.0]),
    ];
    for (lower, upper) in cases {
        let err = model(Support::Simplex)
            .with_ambiguity(Ambiguity::Bounds { lower, upper })
            .unwrap_err();
        assert_eq!(arg_of(err), "bounds", "{lower:?} {upper:?}");
    }
    let ok = model(Support::Simplex)
        .with_ambiguity(Ambiguity::Bounds {
            lower: &zeros,
            upper: &ones,
        })
        .unwrap();
    let err = ok.with_rectangular(Rectangular::State).unwrap_err();
    assert_eq!(arg_of(err), "bounds");
    // A sparse P has bounds on its stored entries only: nominal support is required.
    let (indptr, indices, data) = ([0u64, 2, 3], [0u32, 1, 0], [0.5, 0.5, 1.0]);
    let sparse = Model::new(
        2,
        1,
        Kernel::Sparse {
            indptr: &indptr,
            indices: &indices,
            data: &data,
        },
        Reward::StateAction(&r),
        None,
        Budget::Uniform(0.0),
        GAMMA,
        Support::Simplex,
    )
    .unwrap();
    let err = sparse
        .with_ambiguity(Ambiguity::Bounds {
            lower: &zeros[..3],
            upper: &ones[..3],
        })
        .unwrap_err();
    assert_eq!(arg_of(err), "support");
}
