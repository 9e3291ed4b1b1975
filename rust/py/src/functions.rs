//! Module-level functions: one-row worst cases and the thread settings.
use crate::detach::to_py_err;
use crate::model::slice;
use crate::pool;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rcmdp_core as core;

/// The exact L1 worst case of one row: `(p, value)`.
#[pyfunction]
#[pyo3(signature = (pbar, z, budget, mask=None))]
pub(crate) fn worst_case_l1<'py>(
    py: Python<'py>,
    pbar: PyReadonlyArray1<'py, f64>,
    z: PyReadonlyArray1<'py, f64>,
    budget: f64,
    mask: Option<PyReadonlyArray1<'py, bool>>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
    let pbar_s = slice(&pbar, "pbar")?;
    let z_s = slice(&z, "z")?;
    let mask_s = match &mask {
        Some(m) => Some(slice(m, "support")?),
        None => None,
    };
    let (p, value) = core::oracle::worst_case_l1(pbar_s, z_s, budget, mask_s).map_err(to_py_err)?;
    Ok((p.into_pyarray(py), value))
}

/// Sets the default number of threads of every later call (`threads=None`).
#[pyfunction]
pub(crate) fn set_num_threads(n: usize) -> PyResult<()> {
    pool::set_default(n).map_err(PyValueError::new_err)
}

/// The default number of threads.
#[pyfunction]
pub(crate) fn get_num_threads() -> usize {
    pool::default_threads()
}

/// The exact worst case of one row under `ambiguity` (`"l1"`, `"l1w"`, `"linf"`, `"kl"`,
/// `"kl_penalty"`, `"l2"`, `"burg"`; `"kl_penalty"`'s value is the penalised minimum `p . z + budget KL(p || pbar)`):
/// `(p, value)`.
#[pyfunction]
#[pyo3(signature = (pbar, z, budget, ambiguity, weights=None, mask=None))]
pub(crate) fn worst_case<'py>(
    py: Python<'py>,
    pbar: PyReadonlyArray1<'py, f64>,
    z: PyReadonlyArray1<'py, f64>,
    budget: f64,
    ambiguity: &str,
    weights: Option<PyReadonlyArray1<'py, f64>>,
    mask: Option<PyReadonlyArray1<'py, bool>>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
    let weights = match &weights {
        Some(w) => Some(slice(w, "weights")?),
        None => None,
    };
    let set = match (ambiguity, weights) {
        ("l1", _) => core::ambiguity::RowSet::L1,
        ("l1w", Some(w)) => core::ambiguity::RowSet::WeightedL1(w),
        ("l1w", None) => {
            return Err(PyValueError::new_err(
                "weights: ambiguity='l1w' needs weights",
            ))
        }
        ("linf", _) => core::ambiguity::RowSet::Linf,
        ("kl", _) => core::ambiguity::RowSet::Kl,
        ("kl_penalty", _) => core::ambiguity::RowSet::KlPenalty,
        ("l2", _) => core::ambiguity::RowSet::L2,
        ("burg", _) => core::ambiguity::RowSet::Burg,
        _ => {
            return Err(PyValueError::new_err(format!(
                "ambiguity: expected 'l1', 'l1w', 'linf', 'kl', 'kl_penalty', 'l2' or 'burg', got {ambiguity:?}"
            )))
        }
    };
    let mask = match &mask {
        Some(m) => Some(slice(m, "support")?),
        None => None,
    };
    let (p, value) =
        core::ambiguity::worst_case(slice(&pbar, "pbar")?, slice(&z, "z")?, budget, set, mask)
            .map_err(to_py_err)?;
    Ok((p.into_pyarray(py), value))
}

/// Every row (of `a` entries) of the flat `y` projected on the probability simplex.
#[pyfunction]
pub(crate) fn project_simplex<'py>(
    py: Python<'py>,
    y: PyReadonlyArray1<'py, f64>,
    a: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let p = core::simplex::project_simplex(slice(&y, "y")?, a).map_err(to_py_err)?;
    Ok(p.into_pyarray(py))
}

/// The Polyak-sized projected step of the epigraph method (flat `S x a` policies):
/// `core::simplex::PolyakStep::solve`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub(crate) fn polyak_step<'py>(
    py: Python<'py>,
    pi: PyReadonlyArray1<'py, f64>,
    direction: PyReadonlyArray1<'py, f64>,
    x: PyReadonlyArray1<'py, f64>,
    q: PyReadonlyArray1<'py, f64>,
    a: usize,
    target: f64,
    alpha_max: f64,
    iterations: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let step = core::simplex::PolyakStep {
        pi: slice(&pi, "pi")?,
        direction: slice(&direction, "direction")?,
        x: slice(&x, "x")?,
        q: slice(&q, "q")?,
        a,
    };
    let p = step
        .solve(target, alpha_max, iterations)
        .map_err(to_py_err)?;
    Ok(p.into_pyarray(py))
}
