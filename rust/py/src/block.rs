//! The `BlockModel` class: the model of one shard (every action's row of the states
//! `[lo, hi)`, columns over all `S`; see `rcmdp_core::block`) and its part of each operator,
//! given the whole `v`. The arrays keep the whole model's layout (`rcmdp.distributed` pads
//! them); only the block's rows are read.
use crate::detach::to_py_err;
use crate::model::{slice, Model};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use rcmdp_core as core;
use rcmdp_core::block::Block;
use rcmdp_core::Weights;

#[pyclass(frozen, module = "rcmdp._core")]
pub(crate) struct BlockModel {
    inner: Model,
    block: Block,
}

/// A policy given as uint32 actions `(S,)` or float64 probabilities `(S*A,)`.
enum PolicyArg<'py> {
    Deterministic(PyReadonlyArray1<'py, u32>),
    Randomized(PyReadonlyArray1<'py, f64>),
}

impl<'py> PolicyArg<'py> {
    fn extract(policy: &Bound<'py, PyAny>) -> PyResult<Self> {
        if let Ok(det) = policy.extract::<PyReadonlyArray1<'py, u32>>() {
            return Ok(PolicyArg::Deterministic(det));
        }
        if let Ok(rand) = policy.extract::<PyReadonlyArray1<'py, f64>>() {
            return Ok(PolicyArg::Randomized(rand));
        }
        Err(PyTypeError::new_err(
            "policy: expected uint32 actions (S,) or float64 probabilities (S*A,)",
        ))
    }

    fn policy(&self) -> PyResult<core::Policy<'_>> {
        Ok(match self {
            PolicyArg::Deterministic(a) => core::Policy::Deterministic(slice(a, "policy")?),
            PolicyArg::Randomized(p) => core::Policy::Randomized(slice(p, "policy")?),
        })
    }
}

type Kernel<'py> = (
    Bound<'py, PyArray1<u64>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<f64>>,
);

fn kernel_arrays(py: Python<'_>, k: core::Csr) -> Kernel<'_> {
    (
        k.indptr.into_pyarray(py),
        k.indices.into_pyarray(py),
        k.data.into_pyarray(py),
    )
}

#[pymethods]
impl BlockModel {
    #[new]
    #[pyo3(signature = (lo, hi, n_states, n_actions, p, indptr, indices, r, r_kind, d, d_kind, budget, gamma, support, shaping_r=None, shaping_d=None, ambiguity="l1", weights=None, rectangular="sa", bounds=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        lo: usize,
        hi: usize,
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
    ) -> PyResult<Self> {
        let block = Block { lo, hi };
        let inner = Model::build(
            py,
            n_states,
            n_actions,
            p,
            indptr,
            indices,
            r,
            r_kind,
            d,
            d_kind,
            budget,
            gamma,
            support,
            shaping_r,
            shaping_d,
            ambiguity,
            weights,
            rectangular,
            bounds,
            Some(block),
        )?;
        Ok(BlockModel { inner, block })
    }

    #[getter]
    fn lo(&self) -> usize {
        self.block.lo
    }

    #[getter]
    fn hi(&self) -> usize {
        self.block.hi
    }

    /// The block's part of one robust Bellman optimality sweep: `(T v, greedy policy,
    /// randomized)` on its states; `randomized` the flat optimal policy of s-rectangular
    /// models (else None).
    #[pyo3(signature = (v, w_r, w_d, threads=None))]
    fn bellman<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<u32>>,
        Option<Bound<'py, PyArray1<f64>>>,
    )> {
        let block = self.block;
        let (tv, policy, pi) =
            self.inner
                .with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
                    sw.block_optimality(block, ex)
                })?;
        Ok((
            tv.into_pyarray(py),
            policy.into_pyarray(py),
            pi.map(|p| p.into_pyarray(py)),
        ))
    }

    /// The block's robust q-values, flat `((hi - lo) * A,)`, and the flat optimal randomised
    /// policy they answer (s-rectangular models; else None).
    #[pyo3(signature = (v, w_r, w_d, threads=None))]
    fn q<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Option<Bound<'py, PyArray1<f64>>>)> {
        let block = self.block;
        let (q, pi) = self
            .inner
            .with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
                sw.block_q_values(block, ex)
            })?;
        Ok((q.into_pyarray(py), pi.map(|p| p.into_pyarray(py))))
    }

    /// `(T_pi v)(s)` on the block's states (`policy` over all states).
    #[pyo3(signature = (v, policy, w_r, w_d, threads=None))]
    fn evaluation<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        policy: &Bound<'py, PyAny>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let arg = PolicyArg::extract(policy)?;
        let policy = arg.policy()?;
        policy
            .validate(self.inner.n_states, self.inner.n_actions)
            .map_err(to_py_err)?;
        let block = self.block;
        let tv = self
            .inner
            .with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
                sw.block_evaluation(&policy, block, ex)
            })?;
        Ok(tv.into_pyarray(py))
    }

    /// The block's rows of the worst-case kernel against `v`: CSR `(indptr, indices, data)`
    /// of shape `((hi - lo) * A, S)`. s-rectangular models answer `policy` (flat
    /// probabilities) when given, else the optimal randomised policy of `v`.
    #[pyo3(signature = (v, w_r, w_d, threads=None, policy=None))]
    fn worst_case<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
        policy: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Kernel<'py>> {
        let given = match &policy {
            Some(p) => {
                let pi = core::Policy::Randomized(slice(p, "policy")?);
                pi.validate(self.inner.n_states, self.inner.n_actions)
                    .map_err(to_py_err)?;
                Some(pi)
            }
            None => None,
        };
        let block = self.block;
        let k = self
            .inner
            .with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
                sw.block_worst_case_kernel(block, given.as_ref(), ex)
            })?;
        Ok(kernel_arrays(py, k))
    }

    /// The block's rows of the policy's worst-case kernel (`(hi - lo, S)` CSR) and `T_pi v`
    /// there: `(indptr, indices, data, values)`.
    #[pyo3(signature = (v, policy, w_r, w_d, threads=None))]
    fn policy_kernel<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        policy: &Bound<'py, PyAny>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<(
        Bound<'py, PyArray1<u64>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
    )> {
        let arg = PolicyArg::extract(policy)?;
        let policy = arg.policy()?;
        policy
            .validate(self.inner.n_states, self.inner.n_actions)
            .map_err(to_py_err)?;
        let block = self.block;
        let (k, values) =
            self.inner
                .with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
                    sw.block_policy_kernel(&policy, block, ex)
                })?;
        let (indptr, indices, data) = kernel_arrays(py, k);
        Ok((indptr, indices, data, values.into_pyarray(py)))
    }
}
