//! Seeded, parallel sampling of episodes and steps from a model's kernel.
use crate::detach::{run_detached, to_py_err};
use crate::model::{slice, Model};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use rcmdp_core as core;

/// Row samplers of one kernel (the model's nominal one, or a CSR kernel such as a worst case),
/// built once and reused for every batch.
#[pyclass(frozen, module = "rcmdp._core")]
pub(crate) struct Sampler {
    model: Py<Model>,
    rows: core::sample::RowSampler,
}

#[pymethods]
impl Sampler {
    #[new]
    #[pyo3(signature = (model, kernel=None))]
    fn new(
        py: Python<'_>,
        model: Py<Model>,
        kernel: Option<(
            PyReadonlyArray1<'_, u64>,
            PyReadonlyArray1<'_, u32>,
            PyReadonlyArray1<'_, f64>,
        )>,
    ) -> PyResult<Self> {
        let m_ref = model.get();
        let (s_n, a_n) = (m_ref.n_states, m_ref.n_actions);
        let rows = match kernel {
            None => {
                let views = m_ref.views(py);
                let m = m_ref.core(&views)?;
                core::sample::RowSampler::from_model(&m)
            }
            Some((indptr, indices, data)) => {
                let csr = core::Csr {
                    n_rows: s_n * a_n,
                    n_cols: s_n,
                    indptr: slice(&indptr, "kernel")?.to_vec(),
                    indices: slice(&indices, "kernel")?.to_vec(),
                    data: slice(&data, "kernel")?.to_vec(),
                };
                validate_kernel(&csr).map_err(to_py_err)?;
                core::sample::RowSampler::from_csr(&csr)
            }
        };
        Ok(Sampler { model, rows })
    }

    /// Episodes: `(states (n, T+1), actions (n, T), rewards, constraint, lengths)`, flat.
    #[pyo3(signature = (policy, p0, horizon, n_episodes, terminal, seed, threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn episodes<'py>(
        &self,
        py: Python<'py>,
        policy: PyReadonlyArray1<'py, f64>,
        p0: PyReadonlyArray1<'py, f64>,
        horizon: usize,
        n_episodes: usize,
        terminal: Option<PyReadonlyArray1<'py, bool>>,
        seed: u64,
        threads: Option<usize>,
    ) -> PyResult<(
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<u32>>,
    )> {
        let m_ref = self.model.get();
        let views = m_ref.views(py);
        let m = m_ref.core(&views)?;
        let policy = slice(&policy, "policy")?;
        let p0 = slice(&p0, "p0")?;
        let terminal = match &terminal {
            Some(t) => Some(slice(t, "terminal")?),
            None => None,
        };
        let rows = &self.rows;
        let ep = run_detached(py, threads, |exec| {
            core::sample::sample_episodes(
                &m, rows, policy, p0, horizon, n_episodes, terminal, seed, exec,
            )
        })?;
        Ok((
            ep.states.into_pyarray(py),
            ep.actions.into_pyarray(py),
            ep.rewards.into_pyarray(py),
            ep.constraint.into_pyarray(py),
            ep.lengths.into_pyarray(py),
        ))
    }

    /// One step for each `(states[i], actions[i])`: `(next states, r, d)`.
    #[pyo3(signature = (states, actions, seed, threads=None))]
    fn steps<'py>(
        &self,
        py: Python<'py>,
        states: PyReadonlyArray1<'py, u32>,
        actions: PyReadonlyArray1<'py, u32>,
        seed: u64,
        threads: Option<usize>,
    ) -> PyResult<(
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
    )> {
        let m_ref = self.model.get();
        let views = m_ref.views(py);
        let m = m_ref.core(&views)?;
        let (states, actions) = (slice(&states, "states")?, slice(&actions, "actions")?);
        let rows = &self.rows;
        let (next, r, d) = run_detached(py, threads, |exec| {
            core::sample::sample_steps(&m, rows, states, actions, seed, exec)
        })?;
        Ok((
            next.into_pyarray(py),
            r.into_pyarray(py),
            d.into_pyarray(py),
        ))
    }
}

/// A CSR kernel given to [`Sampler`] must have stochastic rows.
fn validate_kernel(k: &core::Csr) -> core::Result<()> {
    let bad = |msg: String| core::Error::invalid("kernel", msg);
    if k.indptr.len() != k.n_rows + 1 || k.indptr[0] != 0 {
        return Err(bad(format!("expected {} rows", k.n_rows)));
    }
    let nnz = k.indptr[k.n_rows] as usize;
    if k.indices.len() != nnz || k.data.len() != nnz || k.indptr.windows(2).any(|w| w[1] < w[0]) {
        return Err(bad("inconsistent CSR arrays".into()));
    }
    for row in 0..k.n_rows {
        let (lo, hi) = (k.indptr[row] as usize, k.indptr[row + 1] as usize);
        if k.indices[lo..hi].iter().any(|&c| c as usize >= k.n_cols) {
            return Err(bad(format!("row {row}: column index out of range")));
        }
        let vals = &k.data[lo..hi];
        if vals.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err(bad(format!("row {row}: entries must be finite and >= 0")));
        }
        let sum: f64 = vals.iter().sum();
        if (sum - 1.0).abs() > core::validate::ROW_SUM_TOL {
            return Err(bad(format!("row {row}: probabilities sum to {sum}")));
        }
    }
    Ok(())
}
