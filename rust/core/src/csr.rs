//! Owned sparse matrices in CSR form (nature's and the policy's kernels, the solvers'
//! matrices): assembly from rows, transpose, products.
use rayon::prelude::*;

/// A sparse matrix in CSR form, owned.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Csr {
    pub n_rows: usize,
    pub n_cols: usize,
    pub indptr: Vec<u64>,
    pub indices: Vec<u32>,
    pub data: Vec<f64>,
}

impl Csr {
    pub(crate) fn from_rows(n_cols: usize, rows: Vec<Vec<(u32, f64)>>) -> Self {
        let nnz = rows.iter().map(Vec::len).sum();
        let mut out = Csr {
            n_rows: rows.len(),
            n_cols,
            indptr: Vec::with_capacity(rows.len() + 1),
            indices: Vec::with_capacity(nnz),
            data: Vec::with_capacity(nnz),
        };
        out.indptr.push(0);
        for row in rows {
            for (c, x) in row {
                out.indices.push(c);
                out.data.push(x);
            }
            out.indptr.push(out.indices.len() as u64);
        }
        out
    }

    /// The transpose (sorted indices), by a counting pass over the columns.
    pub fn transpose(&self) -> Csr {
        let mut count = vec![0u64; self.n_cols + 1];
        for &c in &self.indices {
            count[c as usize + 1] += 1;
        }
        for j in 0..self.n_cols {
            count[j + 1] += count[j];
        }
        let indptr = count.clone();
        let mut next = count;
        let mut indices = vec![0u32; self.indices.len()];
        let mut data = vec![0.0; self.data.len()];
        for i in 0..self.n_rows {
            let (lo, hi) = (self.indptr[i] as usize, self.indptr[i + 1] as usize);
            for (&c, &x) in self.indices[lo..hi].iter().zip(&self.data[lo..hi]) {
                let at = next[c as usize] as usize;
                indices[at] = i as u32;
                data[at] = x;
                next[c as usize] += 1;
            }
        }
        Csr {
            n_rows: self.n_cols,
            n_cols: self.n_rows,
            indptr,
            indices,
            data,
        }
    }

    /// `y = self * x`, rows in parallel (each row summed in order: thread-count independent).
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        y.par_iter_mut().enumerate().for_each(|(i, yi)| {
            let (lo, hi) = (self.indptr[i] as usize, self.indptr[i + 1] as usize);
            *yi = self.indices[lo..hi]
                .iter()
                .zip(&self.data[lo..hi])
                .map(|(&c, &p)| p * x[c as usize])
                .sum();
        });
    }
}
