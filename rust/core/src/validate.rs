//! Validators shared by the model, the sets and the solvers: each names the argument at
//! fault. A leaf: it uses nothing of the crate but its errors.
use crate::error::{Error, Result};

/// Rows of `pbar` (and policies, `p0`) must sum to one within this tolerance.
pub const ROW_SUM_TOL: f64 = 1e-9;

/// A probability vector: finite, nonnegative entries summing to one within [`ROW_SUM_TOL`].
pub fn check_distribution(arg: &'static str, p: &[f64]) -> Result<()> {
    if let Some(j) = p.iter().position(|x| !x.is_finite()) {
        return Err(Error::invalid(arg, format!("entry {j} is not finite")));
    }
    if let Some(j) = p.iter().position(|&x| x < 0.0) {
        return Err(Error::invalid(
            arg,
            format!("entry {j} is negative ({})", p[j]),
        ));
    }
    let sum: f64 = p.iter().sum();
    if (sum - 1.0).abs() > ROW_SUM_TOL {
        return Err(Error::invalid(
            arg,
            format!("expected a distribution summing to 1, got sum {sum}"),
        ));
    }
    Ok(())
}

/// Every entry finite.
pub fn check_finite(arg: &'static str, x: &[f64]) -> Result<()> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(j) => Err(Error::invalid(
            arg,
            format!("entry {j} is not finite ({})", x[j]),
        )),
        None => Ok(()),
    }
}

/// `got == want` entries.
pub fn check_len(arg: &'static str, got: usize, want: usize, what: &str) -> Result<()> {
    if got != want {
        return Err(Error::invalid(
            arg,
            format!("expected {want} entries ({what}), got {got}"),
        ));
    }
    Ok(())
}

/// A kernel row (the message without the argument, which the caller names with the row).
pub fn check_row(p: &[f64]) -> std::result::Result<(), String> {
    let mut sum = 0.0;
    for (j, &x) in p.iter().enumerate() {
        if !x.is_finite() {
            return Err(format!("entry {j} is not finite ({x})"));
        }
        if x < 0.0 {
            return Err(format!("entry {j} is negative ({x})"));
        }
        sum += x;
    }
    if (sum - 1.0).abs() > ROW_SUM_TOL {
        return Err(format!(
            "probabilities sum to {sum}, expected 1 (within {ROW_SUM_TOL})"
        ));
    }
    Ok(())
}

/// Weighted-L1 weights: finite and positive (a zero weight leaves a transition free of the
/// budget, so the budget would no longer bound the set).
pub fn check_l1_weights(w: &[f64], want: usize) -> Result<()> {
    if w.len() != want {
        return Err(Error::invalid(
            "weights",
            format!("expected {want} entries, got {}", w.len()),
        ));
    }
    if let Some(j) = w.iter().position(|x| !x.is_finite()) {
        return Err(Error::invalid(
            "weights",
            format!("entry {j} is not finite"),
        ));
    }
    if let Some(j) = w.iter().position(|&x| x <= 0.0) {
        return Err(Error::invalid(
            "weights",
            format!(
                "entry {j} is {} but weights must be > 0 (a zero weight would leave that transition outside the budget)",
                w[j]
            ),
        ));
    }
    Ok(())
}
