//! The exact worst case over an s,a-rectangular L1 ball intersected with the simplex:
//!
//! `min { p . z : p in simplex, ||p - pbar||_1 <= psi }`.
//!
//! The minimiser moves `eps = min(psi / 2, 1 - pbar[k])` onto the state `k` with the smallest
//! `z` and takes the same mass away from the states with the largest `z`, largest first
//! (Petrik & Subramanian 2014; craam2's `worstcase_l1`). Every kernel of the crate calls
//! [`take_from_top`] for that greedy step, so the rule lives here once.
//!
//! Ties are broken by state index (the order is `(z, index)`), which makes the returned kernel
//! deterministic whatever the thread count.
use crate::error::{Error, Result};

/// Mass moved onto the destination: half the budget, at most what the destination lacks.
#[inline]
pub fn moved_mass(psi: f64, pbar_dest: f64) -> f64 {
    (0.5 * psi).min(1.0 - pbar_dest).max(0.0)
}

/// Greedy removal of `eps` mass from the states met in `top_down` order (largest `z` first),
/// skipping `dest`. Calls `take(position, amount)` for every state that loses mass.
#[inline]
pub fn take_from_top<I>(eps: f64, dest: usize, top_down: I, mut take: impl FnMut(usize, f64))
where
    I: Iterator<Item = (usize, f64)>,
{
    let mut rest = eps;
    let mut top_down = top_down;
    // `rest` is checked before the next state is asked for: short sparse rows find each
    // state by a scan of the row.
    while rest > 0.0 {
        let Some((pos, mass)) = top_down.next() else {
            break;
        };
        if pos == dest || mass <= 0.0 {
            continue;
        }
        // `take(pos, mass.min(rest))`, with the last state met taking the rest: as a branch,
        // the loop's carried dependence is one subtraction, not a minimum and a subtraction.
        if mass < rest {
            take(pos, mass);
            rest -= mass;
        } else {
            take(pos, rest);
            break;
        }
    }
}

/// The exact worst case for one dense row: returns the minimising distribution and its value.
///
/// `mask`, when given, restricts the support: nature may put mass only where `mask` is true
/// (states with `pbar > 0` must be inside the mask).
pub fn worst_case_l1(
    pbar: &[f64],
    z: &[f64],
    psi: f64,
    mask: Option<&[bool]>,
) -> Result<(Vec<f64>, f64)> {
    validate_row(pbar, z, psi, mask)?;
    let n = pbar.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&i, &j| z[i].total_cmp(&z[j]).then(i.cmp(&j)));
    let allowed = |j: usize| mask.is_none_or(|m| m[j]);
    let dest = *order
        .iter()
        .find(|&&j| allowed(j))
        .expect("validated: the mask allows at least one state");
    let mut p = pbar.to_vec();
    let eps = moved_mass(psi, pbar[dest]);
    p[dest] += eps;
    take_from_top(
        eps,
        dest,
        order.iter().rev().map(|&j| (j, pbar[j])),
        |j, amount| p[j] -= amount,
    );
    let value = p.iter().zip(z).map(|(pj, zj)| pj * zj).sum();
    Ok((p, value))
}

pub(crate) fn validate_row(pbar: &[f64], z: &[f64], psi: f64, mask: Option<&[bool]>) -> Result<()> {
    if pbar.is_empty() {
        return Err(Error::invalid("pbar", "expected at least one state"));
    }
    if z.len() != pbar.len() {
        return Err(Error::invalid(
            "z",
            format!(
                "expected length {} (that of pbar), got {}",
                pbar.len(),
                z.len()
            ),
        ));
    }
    crate::validate::check_distribution("pbar", pbar)?;
    if let Some(j) = z.iter().position(|x| !x.is_finite()) {
        return Err(Error::invalid("z", format!("entry {j} is not finite")));
    }
    if !(psi.is_finite() && psi >= 0.0) {
        return Err(Error::invalid(
            "budget",
            format!("expected a finite number >= 0, got {psi}"),
        ));
    }
    if let Some(m) = mask {
        if m.len() != pbar.len() {
            return Err(Error::invalid(
                "support",
                format!("expected length {}, got {}", pbar.len(), m.len()),
            ));
        }
        if let Some(j) = (0..m.len()).find(|&j| !m[j] && pbar[j] > 0.0) {
            return Err(Error::invalid(
                "support",
                format!("state {j} has pbar > 0 but lies outside the support mask"),
            ));
        }
    }
    Ok(())
}
