//! Exact (robust) softmax policy gradients.
use crate::detach::run_detached;
use crate::model::{slice, Model};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use rcmdp_core as core;
use rcmdp_core::Weights;

/// `(grad, v, q, occupancy, (indptr, indices, data) of nature's kernel)`.
pub(crate) type GradientArrays<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    (
        Bound<'py, PyArray1<u64>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f64>>,
    ),
);

impl Model {
    /// The body of `Model.gradient` (see its docstring in solves.rs).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn softmax_gradient<'py>(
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
        let views = self.views(py);
        let m = self.core(&views)?;
        let (pi, p0) = (slice(&pi, "policy")?, slice(&p0, "p0")?);
        let nature = match nature {
            None => core::gradient::Nature::Nominal,
            Some((w_r, w_d)) => core::gradient::Nature::WorstCase(Weights { w_r, w_d }),
        };
        let g = run_detached(py, threads, |exec| {
            core::gradient::softmax_gradient(&m, Weights { w_r, w_d }, nature, pi, p0, tol, exec)
        })?;
        let k = g.kernel;
        Ok((
            g.grad.into_pyarray(py),
            g.v.into_pyarray(py),
            g.q.into_pyarray(py),
            g.occupancy.into_pyarray(py),
            (
                k.indptr.into_pyarray(py),
                k.indices.into_pyarray(py),
                k.data.into_pyarray(py),
            ),
        ))
    }
}
