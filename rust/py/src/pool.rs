//! Thread pools owned by the binding, one per thread count, rebuilt after `fork()`.
//!
//! rayon's global pool is configured once (`RAYON_NUM_THREADS` is read once) and its worker
//! threads do not survive `fork()`: a child that used an inherited pool would wait forever.
//! So we keep our own pools, tagged with the pid that built them; a forked child sees a
//! different pid and builds fresh ones (the parent's pools are leaked, never joined: their
//! threads do not exist in the child).
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

struct Pools {
    pid: u32,
    default_threads: Option<usize>,
    pools: HashMap<usize, Arc<ThreadPool>>,
}

static POOLS: Mutex<Option<Pools>> = Mutex::new(None);

fn with_pools<T>(f: impl FnOnce(&mut Pools) -> T) -> T {
    let mut guard = POOLS.lock().unwrap_or_else(|p| p.into_inner());
    let pid = std::process::id();
    if guard.as_ref().is_none_or(|p| p.pid != pid) {
        let default_threads = guard.as_ref().and_then(|p| p.default_threads);
        if let Some(old) = guard.take() {
            std::mem::forget(old.pools);
        }
        *guard = Some(Pools {
            pid,
            default_threads,
            pools: HashMap::new(),
        });
    }
    f(guard.as_mut().expect("initialised above"))
}

/// More threads than this is a typo, not a request: each is an OS thread kept in a pool.
pub const MAX_THREADS: usize = 1024;

fn check(threads: Option<usize>) -> Result<(), String> {
    match threads {
        Some(n) if n == 0 || n > MAX_THREADS => Err(format!(
            "threads: expected 1 <= threads <= {MAX_THREADS}, got {n}"
        )),
        _ => Ok(()),
    }
}

fn hardware_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

pub fn default_threads() -> usize {
    with_pools(|p| p.default_threads.unwrap_or_else(hardware_threads))
}

pub fn set_default(n: usize) -> Result<(), String> {
    check(Some(n))?;
    with_pools(|p| p.default_threads = Some(n));
    Ok(())
}

/// The pool for `threads` (the default count when `None`).
pub fn get(threads: Option<usize>) -> Result<Arc<ThreadPool>, String> {
    check(threads)?;
    with_pools(|p| {
        let n = threads
            .or(p.default_threads)
            .unwrap_or_else(hardware_threads);
        if let Some(pool) = p.pools.get(&n) {
            return Ok(pool.clone());
        }
        let pool = ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("rcmdp-{i}"))
            .build()
            .map_err(|e| format!("threads: could not start {n} threads: {e}"))?;
        let pool = Arc::new(pool);
        p.pools.insert(n, pool.clone());
        Ok(pool)
    })
}
