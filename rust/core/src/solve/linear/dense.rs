//! The exact solve of small systems: faer's partial-pivoting LU, sequential (so the result
//! does not depend on the thread count).
use crate::csr::Csr;
use faer::linalg::solvers::Solve;
use faer::Mat;

/// `(I - gamma K)^{-1} b` by a dense LU of `I - gamma K`.
pub(super) fn dense_lu(k: &Csr, gamma: f64, b: &[f64]) -> Vec<f64> {
    let n = k.n_rows;
    let mut a = Mat::<f64>::identity(n, n);
    for i in 0..n {
        let (lo, hi) = (k.indptr[i] as usize, k.indptr[i + 1] as usize);
        for (&c, &p) in k.indices[lo..hi].iter().zip(&k.data[lo..hi]) {
            a[(i, c as usize)] -= gamma * p;
        }
    }
    let lu = a.partial_piv_lu();
    let mut x = Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
    lu.solve_in_place(x.as_mut());
    (0..n).map(|i| x[(i, 0)]).collect()
}
