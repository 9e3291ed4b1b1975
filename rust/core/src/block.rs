//! Blocks of rows: a model that stores every action's row of the states `[lo, hi)` and no other
//! row, with columns over all `S` states (one shard of a model spread over machines).
//!
//! Its arrays keep the whole model's layout, so every row keeps its global index: sparse rows
//! outside the block are empty (their `indptr` entries repeat), dense rows outside it are zero
//! (or hold a copy of the model's row), and state-action arrays are zero there. A sweep of
//! such a model, read only on the block's rows ([`crate::bellman::Sweep::block_optimality`]
//! and its siblings), does each row's arithmetic as the sweep of the whole model does: it sees
//! the same `v`, hence the same shared order. Blocks put together give the whole model's bits.
use crate::error::{Error, Result};
use crate::model::{Ambiguity, Budget, Kernel, Model, Rectangular, Reward, Support};
use crate::validate::{check_finite, check_len, check_row};

/// The states `[lo, hi)` of a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    pub lo: usize,
    pub hi: usize,
}

impl Block {
    /// The block's rows `[lo * A, hi * A)`.
    pub fn rows(&self, n_actions: usize) -> std::ops::Range<usize> {
        self.lo * n_actions..self.hi * n_actions
    }

    /// Its number of states.
    pub fn len(&self) -> usize {
        self.hi - self.lo
    }

    pub fn is_empty(&self) -> bool {
        self.hi == self.lo
    }
}

impl<'a> Model<'a> {
    /// Validates and builds the model of one block (see the module's documentation): the
    /// block's rows as [`Model::new`] checks them, the other rows empty (sparse) or zero or
    /// distributions (dense). Set options are added by [`Model::with_ambiguity`] and the
    /// others as for a whole model. Errors name the offending argument (and row).
    #[allow(clippy::too_many_arguments)]
    pub fn block(
        n_states: usize,
        n_actions: usize,
        kernel: Kernel<'a>,
        r: Reward<'a>,
        d: Option<Reward<'a>>,
        budget: Budget<'a>,
        gamma: f64,
        support: Support,
        block: Block,
    ) -> Result<Self> {
        if n_states == 0 || n_actions == 0 {
            return Err(Error::invalid(
                "P",
                "expected at least one state and one action",
            ));
        }
        if n_states > u32::MAX as usize {
            return Err(Error::invalid("P", "at most 2^32 - 1 states are supported"));
        }
        if !(block.lo < block.hi && block.hi <= n_states) {
            return Err(Error::invalid(
                "block",
                format!(
                    "expected 0 <= lo < hi <= S = {n_states}, got [{}, {})",
                    block.lo, block.hi
                ),
            ));
        }
        let rows = n_states
            .checked_mul(n_actions)
            .ok_or_else(|| Error::invalid("P", "S * A overflows"))?;
        if !(0.0..=1.0).contains(&gamma) {
            return Err(Error::invalid(
                "gamma",
                format!("expected 0 <= gamma <= 1, got {gamma}"),
            ));
        }
        check_block_kernel(kernel, n_states, n_actions, rows, block)?;
        let data_len = match kernel {
            Kernel::Dense(p) => p.len(),
            Kernel::Sparse { data, .. } => data.len(),
        };
        for (arg, rw) in [("r", Some(r)), ("d", d)] {
            match rw {
                Some(Reward::StateAction(x)) => {
                    check_len(arg, x.len(), rows, "S * A")?;
                    check_finite(arg, x)?;
                }
                Some(Reward::Transition(x)) => {
                    check_len(arg, x.len(), data_len, "one per transition, in P's layout")?;
                    check_finite(arg, x)?;
                }
                None => {}
            }
        }
        check_budget(budget, n_states, n_actions)?;
        Ok(Model {
            n_states,
            n_actions,
            kernel,
            r,
            d,
            budget,
            gamma,
            support,
            ambiguity: Ambiguity::L1,
            rectangular: Rectangular::StateAction,
            shaping_r: None,
            shaping_d: None,
        })
    }
}

/// The kernel of a block: its rows distributions with sorted, unique columns below `S`; the
/// other rows empty (sparse) or, dense, zero or distributions.
fn check_block_kernel(
    kernel: Kernel<'_>,
    n_states: usize,
    n_actions: usize,
    rows: usize,
    block: Block,
) -> Result<()> {
    let row_err = |row: usize, msg: String| {
        Error::invalid(
            "P",
            format!("row (s={}, a={}): {msg}", row / n_actions, row % n_actions),
        )
    };
    let own = block.rows(n_actions);
    match kernel {
        Kernel::Dense(p) => {
            let cells = rows
                .checked_mul(n_states)
                .ok_or_else(|| Error::invalid("P", "S * A * S overflows"))?;
            check_len("P", p.len(), cells, "S * A * S")?;
            for (row, pr) in p.chunks_exact(n_states).enumerate() {
                if !own.contains(&row) && pr.iter().all(|&x| x == 0.0) {
                    continue;
                }
                check_row(pr).map_err(|m| row_err(row, m))?;
            }
        }
        Kernel::Sparse {
            indptr,
            indices,
            data,
        } => {
            check_len("P", indptr.len(), rows + 1, "CSR indptr, S * A + 1")?;
            if indptr.windows(2).any(|w| w[1] < w[0]) {
                return Err(Error::invalid("P", "CSR indptr must be non-decreasing"));
            }
            let nnz = indptr[rows] as usize;
            check_len("P", indices.len(), nnz, "CSR indices, indptr[-1]")?;
            check_len("P", data.len(), nnz, "CSR data, indptr[-1]")?;
            if indptr[own.start] != 0 || indptr[own.end] as usize != nnz {
                return Err(Error::invalid(
                    "P",
                    format!(
                        "a block's CSR stores the rows of states [{}, {}) only",
                        block.lo, block.hi
                    ),
                ));
            }
            for row in own {
                let (lo, hi) = (indptr[row] as usize, indptr[row + 1] as usize);
                let cols = &indices[lo..hi];
                if let Some(&c) = cols.iter().find(|&&c| c as usize >= n_states) {
                    return Err(row_err(row, format!("column index {c} >= S = {n_states}")));
                }
                if cols.windows(2).any(|w| w[1] <= w[0]) {
                    return Err(row_err(
                        row,
                        "column indices must be sorted and unique (canonical CSR)".into(),
                    ));
                }
                check_row(&data[lo..hi]).map_err(|m| row_err(row, m))?;
            }
        }
    }
    Ok(())
}

/// [`Model::new`]'s checks of a budget.
fn check_budget(budget: Budget<'_>, n_states: usize, n_actions: usize) -> Result<()> {
    match budget {
        Budget::Uniform(psi) if !(psi.is_finite() && psi >= 0.0) => Err(Error::invalid(
            "budget",
            format!("expected a finite number >= 0, got {psi}"),
        )),
        Budget::Uniform(_) => Ok(()),
        Budget::PerStateAction(psi) => {
            check_len(
                "budget",
                psi.len(),
                n_states * n_actions,
                "one per state-action pair",
            )?;
            check_finite("budget", psi)?;
            match psi.iter().position(|&x| x < 0.0) {
                Some(j) => Err(Error::invalid(
                    "budget",
                    format!(
                        "entry (s={}, a={}) is negative",
                        j / n_actions,
                        j % n_actions
                    ),
                )),
                None => Ok(()),
            }
        }
        Budget::PerState(psi) => {
            check_len("budget", psi.len(), n_states, "one per state")?;
            check_finite("budget", psi)?;
            match psi.iter().position(|&x| x < 0.0) {
                Some(s) => Err(Error::invalid("budget", format!("entry {s} is negative"))),
                None => Ok(()),
            }
        }
    }
}
