//! Running core kernels without the GIL on our thread pool, Ctrl-C between sweeps, and the
//! mapping of core errors to Python exceptions.
use crate::pool;
use pyo3::exceptions::{PyKeyboardInterrupt, PyValueError};
use pyo3::prelude::*;
use rcmdp_core as core;
use rcmdp_core::Exec;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub(crate) fn to_py_err(e: core::Error) -> PyErr {
    match e {
        core::Error::InvalidArgument { .. } => PyValueError::new_err(e.to_string()),
        core::Error::Interrupted => PyKeyboardInterrupt::new_err("interrupted"),
    }
}

/// Polls Python's signal handlers at most every 20 ms; keeps the raised error to re-raise it.
struct Interrupt {
    last: Mutex<Instant>,
    err: Mutex<Option<PyErr>>,
}

impl Interrupt {
    fn new() -> Self {
        Interrupt {
            last: Mutex::new(Instant::now()),
            err: Mutex::new(None),
        }
    }

    fn poll(&self) -> bool {
        let mut last = self.last.lock().unwrap();
        if last.elapsed() < Duration::from_millis(20) {
            return false;
        }
        *last = Instant::now();
        match Python::attach(|py| py.check_signals()) {
            Ok(()) => false,
            Err(e) => {
                *self.err.lock().unwrap() = Some(e);
                true
            }
        }
    }

    fn map(&self, e: core::Error) -> PyErr {
        match (e, self.err.lock().unwrap().take()) {
            (core::Error::Interrupted, Some(err)) => err,
            (e, _) => to_py_err(e),
        }
    }
}

/// Runs `f(exec)` without the GIL on the requested number of threads.
pub(crate) fn run_detached<T: Send>(
    py: Python<'_>,
    threads: Option<usize>,
    f: impl FnOnce(&Exec<'_>) -> core::Result<T> + Send,
) -> PyResult<T> {
    let pool: Arc<rayon::ThreadPool> = pool::get(threads).map_err(PyValueError::new_err)?;
    let interrupt = Interrupt::new();
    let result = py.detach(|| {
        let check = || interrupt.poll();
        let exec = Exec::new(Some(&pool), Some(&check));
        f(&exec)
    });
    result.map_err(|e| interrupt.map(e))
}
