//! # rcmdp-core
//!
//! Robust and robust-constrained dynamic programming on tabular MDPs with s,a-rectangular L1
//! ambiguity sets, after Russel, Benosman, Van Baar, Corcodel, "Lyapunov Robust
//! Constrained-MDPs". Pure Rust: the Python package `rcmdp` is a thin binding over it.
//!
//! - [`kernels`]: the bottom layer and the one SIMD layer, arithmetic kernels that import
//!   nothing of the crate, with the determinism rule every SIMD build keeps.
//! - [`oracle`]: the exact L1 worst case `min { p . z : p in simplex, ||p - pbar||_1 <= psi }`.
//! - [`ambiguity`]: the inner problems of every set (L1, weighted L1, L-infinity, KL).
//! - [`srect`]: s-rectangular sets (one budget per state): exact piecewise-linear responses,
//!   the randomised optimal policy of a state, nature's allocation against a policy.
//! - [`srect_smooth`]: s-rectangular KL and L2 sets: smooth responses read along each
//!   set's path, the same saddle point by a level search.
//! - [`validate`]: the shared validators (distributions, finite entries, lengths, L1 weights).
//! - [`policy`], [`csr`]: policies as the core reads them; owned CSR matrices.
//! - [`model`]: borrowed, validated views of a model (dense or CSR kernels).
//! - [`block`]: models of a block of states' rows (the shards of a model spread over machines).
//! - [`bellman`]: robust / RCMDP Bellman operators, sharing one sort per sweep.
//! - [`solve`]: certified value iteration, partial policy iteration, robust policy evaluation,
//!   finite-horizon backward induction.
//! - [`gradient`]: exact (robust) policy gradients of softmax policies.
//! - [`sample`]: seeded, parallel episode and step sampling.
//! - [`simplex`]: projection on the simplex and the epigraph method's projected step.
pub mod ambiguity;
pub mod bellman;
pub mod block;
pub mod csr;
pub mod error;
pub mod exec;
pub mod gradient;
pub mod kernels;
mod memory;
pub mod model;
pub mod oracle;
pub mod policy;
pub mod sample;
pub mod simplex;
pub mod solve;
pub mod srect;
pub mod srect_smooth;
#[cfg(test)]
mod testing;
pub mod validate;

pub use bellman::Sweep;
pub use csr::Csr;
pub use error::{Error, Result};
pub use exec::Exec;
pub use model::{Ambiguity, Budget, Kernel, Model, Reward, Support, Weights};
pub use policy::Policy;
pub use solve::{evaluate, evaluate_from, solve, Method, Options, Solution};
