//! Thin PyO3 binding of `rcmdp-core`: array conversion, error mapping, the GIL released
//! around every kernel, a thread pool we own, Ctrl-C between sweeps. No algorithm lives here.
//!
//! - `model`: the `Model` class, conversion of arrays into a borrowed core model.
//! - `block`: the `BlockModel` class, one shard's rows and its part of each operator.
//! - `solves`: `Model`'s methods (Bellman operators, solves, evaluation).
//! - `gradients`: policy gradients.
//! - `sampling`: the `Sampler` class.
//! - `functions`: module-level functions.
//! - `detach`: GIL release, interrupts, error mapping; `pool`: the thread pools.
// Python functions return tuples of arrays; naming each tuple type would only obscure them.
#![allow(clippy::type_complexity)]
use pyo3::prelude::*;

mod block;
mod detach;
mod functions;
mod gradients;
mod model;
mod pool;
mod sampling;
mod solves;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<model::Model>()?;
    m.add_class::<block::BlockModel>()?;
    m.add_class::<sampling::Sampler>()?;
    m.add_function(wrap_pyfunction!(functions::worst_case_l1, m)?)?;
    m.add_function(wrap_pyfunction!(functions::worst_case, m)?)?;
    m.add_function(wrap_pyfunction!(functions::project_simplex, m)?)?;
    m.add_function(wrap_pyfunction!(functions::polyak_step, m)?)?;
    m.add_function(wrap_pyfunction!(functions::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(functions::get_num_threads, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
