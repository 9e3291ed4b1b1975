//! The one-row API: any set's worst case of one row, validated.
use super::{Burg, InnerProblem, Interval, Kl, KlPenalty, WeightedL1, L1, L2};
use crate::error::Result;
use crate::validate::check_l1_weights;
/// Which set a one-row call uses (parameters validated by [`worst_case`]).
#[derive(Clone, Copy, Debug)]
pub enum RowSet<'a> {
    L1,
    WeightedL1(&'a [f64]),
    Linf,
    Kl,
    /// `min p . z + tau KL(p || pbar)`, `tau` the budget: the value is the penalised minimum.
    KlPenalty,
    /// `||p - pbar||_2 <= psi`.
    L2,
    /// `sum_j pbar_j log(pbar_j / p_j) <= psi`.
    Burg,
}

/// The worst case of one dense row under `set` with budget `psi`; `mask` restricts where
/// nature may put mass (it must contain `pbar`'s support). Returns `(p, value)`.
pub fn worst_case(
    pbar: &[f64],
    z: &[f64],
    psi: f64,
    set: RowSet<'_>,
    mask: Option<&[bool]>,
) -> Result<(Vec<f64>, f64)> {
    crate::oracle::validate_row(pbar, z, psi, mask)?;
    if let RowSet::WeightedL1(w) = set {
        check_l1_weights(w, pbar.len())?;
    }
    let n = pbar.len();
    let allowed: Vec<usize> = (0..n).filter(|&j| mask.is_none_or(|m| m[j])).collect();
    let pick = |x: &[f64]| allowed.iter().map(|&j| x[j]).collect::<Vec<f64>>();
    let (pb, zc) = (pick(pbar), pick(z));
    let mut order: Vec<u32> = (0..allowed.len() as u32).collect();
    order.sort_unstable_by(|&i, &j| zc[i as usize].total_cmp(&zc[j as usize]).then(i.cmp(&j)));
    let mut pc = vec![0.0; allowed.len()];
    let wc;
    let value = match set {
        RowSet::L1 => L1 { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::WeightedL1(w) => {
            wc = pick(w);
            WeightedL1 { psi, w: &wc }.solve(&pb, &zc, &order, &mut pc)
        }
        RowSet::Linf => Interval::Ball { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::Kl => Kl { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::KlPenalty => KlPenalty { tau: psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::L2 => L2 { psi }.solve(&pb, &zc, &order, &mut pc),
        RowSet::Burg => Burg { psi }.solve(&pb, &zc, &order, &mut pc),
    };
    let mut p = vec![0.0; n];
    for (k, &j) in allowed.iter().enumerate() {
        p[j] = pc[k];
    }
    Ok((p, value))
}
