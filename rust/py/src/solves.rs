//! The Python methods of `Model`: construction (model.rs), robust Bellman operators, solves,
//! evaluation, and the policy gradient (gradients.rs). PyO3 allows one `#[pymethods]` block
//! per class, so it lives here and delegates.
use crate::detach::run_detached;
use crate::detach::to_py_err;
use crate::gradients::GradientArrays;
use crate::model::{parse_method, slice, Model};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use rcmdp_core as core;
use rcmdp_core::Weights;

/// `finite_horizon`'s arrays: values, greedy actions, and the s-rectangular stages' policies.
type HorizonArrays<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<u32>>,
    Option<Bound<'py, PyArray1<f64>>>,
);

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (n_states, n_actions, p, indptr, indices, r, r_kind, d, d_kind, budget, gamma, support, shaping_r=None, shaping_d=None, ambiguity="l1", weights=None, rectangular="sa", bounds=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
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
    ) -> PyResult<Self> {
        Model::build(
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
            None,
        )
    }

    /// Robust q-values of `v`, flat `(S*A,)`.
    #[pyo3(signature = (v, w_r, w_d, threads=None))]
    fn q<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let q = self.with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
            sw.q_values(ex)
        })?;
        Ok(q.into_pyarray(py))
    }

    /// One robust Bellman optimality sweep: `(T v, greedy policy)`.
    #[pyo3(signature = (v, w_r, w_d, threads=None))]
    fn bellman<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<u32>>)> {
        let (tv, policy) = self.with_sweep(py, &v, Weights { w_r, w_d }, threads, |sw, ex| {
            sw.optimality(ex)
        })?;
        Ok((tv.into_pyarray(py), policy.into_pyarray(py)))
    }

    /// Worst-case kernel against `v`: CSR `(indptr, indices, data)` of shape `(S*A, S)` and,
    /// for s-rectangular models, the flat `(S*A,)` policy it answers: `policy` (flat
    /// probabilities) when given, else the optimal randomised policy of `v` (None otherwise).
    #[pyo3(signature = (v, w_r, w_d, threads=None, policy=None))]
    #[allow(clippy::type_complexity)]
    fn worst_case<'py>(
        &self,
        py: Python<'py>,
        v: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        threads: Option<usize>,
        policy: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<(
        Bound<'py, PyArray1<u64>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        Option<Bound<'py, PyArray1<f64>>>,
    )> {
        let w = Weights { w_r, w_d };
        let given = match &policy {
            Some(p) => Some(slice(p, "policy")?),
            None => None,
        };
        let (n, a_n) = (self.n_states, self.n_actions);
        let (k, pi) = self
            .with_sweep(py, &v, w, threads, |sw, ex| {
                if !sw.model.is_s_rectangular() {
                    return Ok((sw.worst_case_kernel(ex), None));
                }
                match given {
                    Some(pi) => {
                        let policy = core::Policy::Randomized(pi);
                        policy.validate(n, a_n)?;
                        Ok((sw.s_policy_rows(&policy, ex).0, Some(pi.to_vec())))
                    }
                    None => {
                        let (pi, _, k) = sw.s_greedy(ex);
                        Ok((k, Some(pi)))
                    }
                }
            })?
            .map_err(to_py_err)?;
        Ok((
            k.indptr.into_pyarray(py),
            k.indices.into_pyarray(py),
            k.data.into_pyarray(py),
            pi.map(|p| p.into_pyarray(py)),
        ))
    }

    /// Robust optimal solution: `(v, policy, q, iterations, residual, converged, randomized)`;
    /// `randomized` is the flat `(S*A,)` optimal policy of s-rectangular models (else None).
    #[pyo3(signature = (w_r, w_d, tol, method, max_iter=None, threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn solve<'py>(
        &self,
        py: Python<'py>,
        w_r: f64,
        w_d: f64,
        tol: f64,
        method: &str,
        max_iter: Option<usize>,
        threads: Option<usize>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        usize,
        f64,
        bool,
        Option<Bound<'py, PyArray1<f64>>>,
    )> {
        let method = parse_method(method)?;
        let views = self.views(py);
        let m = self.core(&views)?;
        let opts = core::Options { tol, max_iter };
        let sol = run_detached(py, threads, |exec| {
            core::solve(&m, Weights { w_r, w_d }, method, opts, exec)
        })?;
        Ok((
            sol.v.into_pyarray(py),
            sol.policy.into_pyarray(py),
            sol.q.into_pyarray(py),
            sol.iterations,
            sol.residual,
            sol.converged,
            sol.randomized.map(|p| p.into_pyarray(py)),
        ))
    }

    /// Robust value of a policy: `(v, iterations, residual, converged)`. `policy` is a uint32
    /// array of actions `(S,)` or a flat float64 `(S*A,)` array of probabilities.
    #[pyo3(signature = (policy, w_r, w_d, tol, max_iter=None, threads=None, start=None))]
    #[allow(clippy::too_many_arguments)]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        policy: &Bound<'py, PyAny>,
        w_r: f64,
        w_d: f64,
        tol: f64,
        max_iter: Option<usize>,
        threads: Option<usize>,
        start: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, usize, f64, bool)> {
        let views = self.views(py);
        let m = self.core(&views)?;
        let opts = core::Options { tol, max_iter };
        let w = Weights { w_r, w_d };
        let zeros;
        let start: &[f64] = match &start {
            Some(s) => slice(s, "start")?,
            None => {
                zeros = vec![0.0; self.n_states];
                &zeros
            }
        };
        let eval = if let Ok(det) = policy.extract::<PyReadonlyArray1<'py, u32>>() {
            let det = slice(&det, "policy")?;
            run_detached(py, threads, |exec| {
                core::evaluate_from(&m, w, &core::Policy::Deterministic(det), start, opts, exec)
            })?
        } else if let Ok(rand) = policy.extract::<PyReadonlyArray1<'py, f64>>() {
            let rand = slice(&rand, "policy")?;
            run_detached(py, threads, |exec| {
                core::evaluate_from(&m, w, &core::Policy::Randomized(rand), start, opts, exec)
            })?
        } else {
            return Err(PyTypeError::new_err(
                "policy: expected uint32 actions (S,) or float64 probabilities (S*A,)",
            ));
        };
        Ok((
            eval.v.into_pyarray(py),
            eval.iterations,
            eval.residual,
            eval.converged,
        ))
    }

    /// Finite-horizon robust backward induction: `(v (T+1)*S, policy T*S, randomized)`, flat;
    /// `randomized` (T*S*A) holds the stages' randomised policies of s-rectangular sets.
    #[pyo3(signature = (w_r, w_d, horizon, terminal=None, threads=None))]
    fn finite_horizon<'py>(
        &self,
        py: Python<'py>,
        w_r: f64,
        w_d: f64,
        horizon: usize,
        terminal: Option<PyReadonlyArray1<'py, f64>>,
        threads: Option<usize>,
    ) -> PyResult<HorizonArrays<'py>> {
        let views = self.views(py);
        let m = self.core(&views)?;
        let terminal = match &terminal {
            Some(t) => Some(slice(t, "terminal")?),
            None => None,
        };
        let fh = run_detached(py, threads, |exec| {
            core::solve::finite_horizon(&m, Weights { w_r, w_d }, horizon, terminal, exec)
        })?;
        Ok((
            fh.v.into_pyarray(py),
            fh.policy.into_pyarray(py),
            fh.randomized.map(|pi| pi.into_pyarray(py)),
        ))
    }

    /// Exact softmax policy gradient of `w_r r + w_d d` on the nominal kernel (`nature=None`)
    /// or on nature's worst case for the weights `nature`:
    /// `(grad, v, q, occupancy, (indptr, indices, data) of the kernel)`.
    #[pyo3(signature = (pi, p0, w_r, w_d, nature, tol, threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        pi: PyReadonlyArray1<'py, f64>,
        p0: PyReadonlyArray1<'py, f64>,
        w_r: f64,
        w_d: f64,
        nature: Option<(f64, f64)>,
        tol: f64,
        threads: Option<usize>,
    ) -> PyResult<GradientArrays<'py>> {
        self.softmax_gradient(py, pi, p0, w_r, w_d, nature, tol, threads)
    }
}
