//! The `Model` class: conversion of the caller's flat arrays into a borrowed, validated
//! `rcmdp_core::Model` (held, not copied), and the argument parsers shared by its methods.
use crate::detach::{run_detached, to_py_err};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use rcmdp_core as core;
use rcmdp_core::model::Rectangular;
use rcmdp_core::{Budget, Exec, Kernel, Reward, Support, Weights};

#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum RewardKind {
    StateAction,
    Transition,
}

pub(crate) fn reward_kind(kind: &str, arg: &str) -> PyResult<RewardKind> {
    match kind {
        "sa" => Ok(RewardKind::StateAction),
        "transition" => Ok(RewardKind::Transition),
        _ => Err(PyValueError::new_err(format!(
            "{arg}: unknown reward layout {kind:?}"
        ))),
    }
}

/// A validated model holding (not copying) the caller's flat float64 arrays.
#[pyclass(frozen, module = "rcmdp._core")]
pub(crate) struct Model {
    pub(crate) n_states: usize,
    pub(crate) n_actions: usize,
    gamma: f64,
    support: Support,
    p: Py<PyArray1<f64>>,
    indptr: Option<Py<PyArray1<u64>>>,
    indices: Option<Py<PyArray1<u32>>>,
    r: (Py<PyArray1<f64>>, RewardKind),
    d: Option<(Py<PyArray1<f64>>, RewardKind)>,
    budget_scalar: f64,
    budget: Option<Py<PyArray1<f64>>>,
    /// Potential `phi` and next-state coefficient of the shaping of `r` and of `d`.
    shaping_r: Option<(Py<PyArray1<f64>>, f64)>,
    shaping_d: Option<(Py<PyArray1<f64>>, f64)>,
    ambiguity: AmbiguityKind,
    /// Weighted-L1 weights in the kernel's layout.
    weights: Option<Py<PyArray1<f64>>>,
    /// Explicit L-infinity bounds `(lower, upper)` in the kernel's layout.
    bounds: Option<(Py<PyArray1<f64>>, Py<PyArray1<f64>>)>,
    pub(crate) rectangular: Rectangular,
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum AmbiguityKind {
    L1,
    WeightedL1,
    Linf,
    Kl,
    KlPenalty,
    L2,
    Burg,
}

pub(crate) fn parse_rectangular(s: &str) -> PyResult<Rectangular> {
    match s {
        "sa" => Ok(Rectangular::StateAction),
        "s" => Ok(Rectangular::State),
        _ => Err(PyValueError::new_err(format!(
            "rectangular: expected 'sa' or 's', got {s:?}"
        ))),
    }
}

pub(crate) fn parse_ambiguity(s: &str) -> PyResult<AmbiguityKind> {
    match s {
        "l1" => Ok(AmbiguityKind::L1),
        "l1w" => Ok(AmbiguityKind::WeightedL1),
        "linf" => Ok(AmbiguityKind::Linf),
        "kl" => Ok(AmbiguityKind::Kl),
        "kl_penalty" => Ok(AmbiguityKind::KlPenalty),
        "l2" => Ok(AmbiguityKind::L2),
        "burg" => Ok(AmbiguityKind::Burg),
        _ => Err(PyValueError::new_err(format!(
            "ambiguity: expected 'l1', 'l1w', 'linf', 'kl', 'kl_penalty', 'l2' or 'burg', got {s:?}"
        ))),
    }
}

/// Borrowed slices of a [`Model`], alive while the read-only borrows are.
pub(crate) struct Views<'py> {
    p: PyReadonlyArray1<'py, f64>,
    indptr: Option<PyReadonlyArray1<'py, u64>>,
    indices: Option<PyReadonlyArray1<'py, u32>>,
    r: PyReadonlyArray1<'py, f64>,
    d: Option<PyReadonlyArray1<'py, f64>>,
    budget: Option<PyReadonlyArray1<'py, f64>>,
    phi_r: Option<PyReadonlyArray1<'py, f64>>,
    phi_d: Option<PyReadonlyArray1<'py, f64>>,
    weights: Option<PyReadonlyArray1<'py, f64>>,
    bounds: Option<(PyReadonlyArray1<'py, f64>, PyReadonlyArray1<'py, f64>)>,
}

pub(crate) fn slice<'a, T: numpy::Element>(
    a: &'a PyReadonlyArray1<'_, T>,
    arg: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{arg}: expected a contiguous array")))
}

pub(crate) fn reward<'a>(x: &'a [f64], kind: RewardKind) -> Reward<'a> {
    match kind {
        RewardKind::StateAction => Reward::StateAction(x),
        RewardKind::Transition => Reward::Transition(x),
    }
}

impl Model {
    pub(crate) fn views<'py>(&self, py: Python<'py>) -> Views<'py> {
        Views {
            p: self.p.bind(py).readonly(),
            indptr: self.indptr.as_ref().map(|a| a.bind(py).readonly()),
            indices: self.indices.as_ref().map(|a| a.bind(py).readonly()),
            r: self.r.0.bind(py).readonly(),
            d: self.d.as_ref().map(|a| a.0.bind(py).readonly()),
            budget: self.budget.as_ref().map(|a| a.bind(py).readonly()),
            phi_r: self.shaping_r.as_ref().map(|a| a.0.bind(py).readonly()),
            phi_d: self.shaping_d.as_ref().map(|a| a.0.bind(py).readonly()),
            weights: self.weights.as_ref().map(|a| a.bind(py).readonly()),
            bounds: self
                .bounds
                .as_ref()
                .map(|(lo, hi)| (lo.bind(py).readonly(), hi.bind(py).readonly())),
        }
    }

    /// Runs `f` on a sweep against `v` for the reward `w_r r + w_d d`, without the GIL.
    pub(crate) fn with_sweep<T: Send>(
        &self,
        py: Python<'_>,
        v: &PyReadonlyArray1<'_, f64>,
        w: Weights,
        threads: Option<usize>,
        f: impl FnOnce(&core::Sweep<'_, '_>, &Exec<'_>) -> T + Send,
    ) -> PyResult<T> {
        let views = self.views(py);
        let m = self.core(&views)?;
        let v = slice(v, "v")?;
        check_v(v, self.n_states)?;
        run_detached(py, threads, |exec| {
            let sweep = core::Sweep::new(m, w, v, exec)?;
            Ok(f(&sweep, exec))
        })
    }

    /// The core model over borrowed slices (validated once, in `__new__`).
    pub(crate) fn core<'a>(&self, v: &'a Views<'_>) -> PyResult<core::Model<'a>> {
        let p = slice(&v.p, "P")?;
        let kernel = match (&v.indptr, &v.indices) {
            (Some(ip), Some(ix)) => Kernel::Sparse {
                indptr: slice(ip, "P")?,
                indices: slice(ix, "P")?,
                data: p,
            },
            _ => Kernel::Dense(p),
        };
        let budget = match (&v.budget, self.rectangular) {
            (Some(b), Rectangular::State) => Budget::PerState(slice(b, "budget")?),
            (Some(b), Rectangular::StateAction) => Budget::PerStateAction(slice(b, "budget")?),
            (None, _) => Budget::Uniform(self.budget_scalar),
        };
        Ok(core::Model {
            n_states: self.n_states,
            n_actions: self.n_actions,
            kernel,
            r: reward(slice(&v.r, "r")?, self.r.1),
            d: match (&v.d, &self.d) {
                (Some(d), Some((_, kind))) => Some(reward(slice(d, "d")?, *kind)),
                _ => None,
            },
            budget,
            gamma: self.gamma,
            support: self.support,
            ambiguity: match (self.ambiguity, &v.weights) {
                (AmbiguityKind::Linf, _) if v.bounds.is_some() => {
                    let (lo, hi) = v.bounds.as_ref().expect("checked just above");
                    core::Ambiguity::Bounds {
                        lower: slice(lo, "bounds")?,
                        upper: slice(hi, "bounds")?,
                    }
                }
                (_, _) if v.bounds.is_some() => {
                    return Err(PyValueError::new_err(
                        "bounds: only ambiguity='linf' takes bounds",
                    ))
                }
                (AmbiguityKind::L1, _) => core::Ambiguity::L1,
                (AmbiguityKind::WeightedL1, Some(w)) => {
                    core::Ambiguity::WeightedL1(slice(w, "weights")?)
                }
                (AmbiguityKind::WeightedL1, None) => {
                    return Err(PyValueError::new_err(
                        "weights: ambiguity='l1w' needs weights",
                    ))
                }
                (AmbiguityKind::Linf, _) => core::Ambiguity::Linf,
                (AmbiguityKind::Kl, _) => core::Ambiguity::Kl,
                (AmbiguityKind::KlPenalty, _) => core::Ambiguity::KlPenalty,
                (AmbiguityKind::L2, _) => core::Ambiguity::L2,
                (AmbiguityKind::Burg, _) => core::Ambiguity::Burg,
            },
            rectangular: self.rectangular,
            shaping_r: shaping(&v.phi_r, &self.shaping_r)?,
            shaping_d: shaping(&v.phi_d, &self.shaping_d)?,
        })
    }
}

pub(crate) fn shaping<'a>(
    phi: &'a Option<PyReadonlyArray1<'_, f64>>,
    spec: &Option<(Py<PyArray1<f64>>, f64)>,
) -> PyResult<Option<core::model::Shaping<'a>>> {
    Ok(match (phi, spec) {
        (Some(phi), Some((_, next))) => Some(core::model::Shaping {
            phi: slice(phi, "potential")?,
            next: *next,
        }),
        _ => None,
    })
}

pub(crate) fn parse_support(s: &str) -> PyResult<Support> {
    match s {
        "simplex" => Ok(Support::Simplex),
        "nominal" => Ok(Support::Nominal),
        _ => Err(PyValueError::new_err(format!(
            "support: expected 'simplex' or 'nominal', got {s:?}"
        ))),
    }
}

pub(crate) fn parse_method(s: &str) -> PyResult<core::Method> {
    match s {
        "vi" => Ok(core::Method::ValueIteration),
        "pi" => Ok(core::Method::PolicyIteration),
        _ => Err(PyValueError::new_err(format!(
            "method: expected 'vi' or 'pi', got {s:?}"
        ))),
    }
}

pub(crate) fn check_v(v: &[f64], n: usize) -> PyResult<()> {
    if v.len() != n {
        return Err(PyValueError::new_err(format!(
            "v: expected shape ({n},), got ({},)",
            v.len()
        )));
    }
    Ok(())
}

impl Model {
    /// Builds the model from `Model.__new__`'s arguments and validates it in full (a block's
    /// rows only, for the model of a block of states).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn build(
        py: Python<'_>,
        n_states: usize,
        n_actions: usize,
        p: Py<PyArray1<f64>>,
        indptr: Option<Py<PyArray1<u64>>>,
        indices: Option<Py<PyArray1<u32>>>,
        r: Py<PyArray1<f64>>,
        r_kind: &str,
        d: Option<Py<PyArray1<f64>>>,
        d_kind: &str,
        budget: &Bound<'_, PyAny>,
        gamma: f64,
        support: &str,
        shaping_r: Option<(Py<PyArray1<f64>>, f64)>,
        shaping_d: Option<(Py<PyArray1<f64>>, f64)>,
        ambiguity: &str,
        weights: Option<Py<PyArray1<f64>>>,
        rectangular: &str,
        bounds: Option<(Py<PyArray1<f64>>, Py<PyArray1<f64>>)>,
        block: Option<core::block::Block>,
    ) -> PyResult<Self> {
        let (budget_scalar, budget) = match budget.extract::<f64>() {
            Ok(x) => (x, None),
            Err(_) => (
                0.0,
                Some(budget.extract::<Py<PyArray1<f64>>>().map_err(|_| {
                    PyTypeError::new_err(
                        "budget: expected a float or a float64 array of shape (S, A) (rectangular='sa') or (S,) (rectangular='s')",
                    )
                })?),
            ),
        };
        let model = Model {
            n_states,
            n_actions,
            gamma,
            support: parse_support(support)?,
            p,
            indptr,
            indices,
            r: (r, reward_kind(r_kind, "r")?),
            d: match d {
                Some(d) => Some((d, reward_kind(d_kind, "d")?)),
                None => None,
            },
            budget_scalar,
            budget,
            shaping_r,
            shaping_d,
            ambiguity: parse_ambiguity(ambiguity)?,
            weights,
            bounds,
            rectangular: parse_rectangular(rectangular)?,
        };
        let views = model.views(py);
        let m = model.core(&views)?;
        // Full validation, without the GIL: O(nnz) over the arrays.
        py.detach(|| {
            let (n, a_n) = (m.n_states, m.n_actions);
            let checked = match block {
                // A shard: only the block's rows are stored (see `rcmdp_core::block`).
                Some(block) => core::Model::block(
                    n, a_n, m.kernel, m.r, m.d, m.budget, m.gamma, m.support, block,
                ),
                None => core::Model::new(n, a_n, m.kernel, m.r, m.d, m.budget, m.gamma, m.support),
            }?
            .with_ambiguity(m.ambiguity)?
            .with_rectangular(m.rectangular)?;
            let checked = match m.shaping_r {
                Some(sh) => checked.with_shaping(core::model::Target::Reward, sh.phi, sh.next)?,
                None => checked,
            };
            match m.shaping_d {
                Some(sh) => checked
                    .with_shaping(core::model::Target::Constraint, sh.phi, sh.next)
                    .map(|_| ()),
                None => Ok(()),
            }
        })
        .map_err(to_py_err)?;
        drop(views);
        Ok(model)
    }
}
