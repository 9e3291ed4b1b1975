//! CSR assembly from rows built in parallel, and the merge of a row's duplicate entries.
use super::Scratch;
use crate::csr::Csr;
use crate::exec::Exec;
use rayon::prelude::*;

/// Rows this many at a time share one buffer in [`assemble`].
pub(super) const ASSEMBLY_BLOCK: usize = 1024;

/// A CSR of `n_rows` rows and every row's value: `fill(row, scratch, out)` appends the row's
/// entries (sorted by state) to `out` and returns its value. Blocks of rows are built in
/// parallel, each into one buffer, and copied in parallel into the final arrays: a vector per
/// row and a sequential join cost about as much as the sweep itself on sparse rows, and a
/// sequential copy of the blocks a large part of a policy kernel.
pub(crate) fn assemble<F>(n_rows: usize, n_cols: usize, exec: &Exec<'_>, fill: F) -> (Csr, Vec<f64>)
where
    F: Fn(usize, &mut Scratch, &mut Vec<(u32, f64)>) -> f64 + Sync,
{
    let blocks: Vec<Block> = exec.run(|| {
        (0..n_rows.div_ceil(ASSEMBLY_BLOCK))
            .into_par_iter()
            .map_init(Scratch::default, |scr, blk| {
                let rows = blk * ASSEMBLY_BLOCK..((blk + 1) * ASSEMBLY_BLOCK).min(n_rows);
                let mut block: Block = (Vec::new(), Vec::with_capacity(rows.len()), Vec::new());
                block.2.reserve_exact(rows.len());
                for (i, row) in rows.clone().enumerate() {
                    block.2.push(fill(row, scr, &mut block.0));
                    block.1.push(block.0.len() as u64);
                    if i == 0 {
                        // Rows of a kernel are alike in length: room for the block at once
                        // saves the buffer's doublings (and their copies).
                        block.0.reserve(block.0.len() * rows.len() + rows.len());
                    }
                }
                block
            })
            .collect()
    });
    join_blocks(n_rows, n_cols, blocks, exec)
}

/// A block of [`assemble`]'s rows: their entries, each row's end within them, their values.
type Block = (Vec<(u32, f64)>, Vec<u64>, Vec<f64>);

/// The CSR and the values of [`assemble`]'s blocks, in order, each block copied by its own task.
pub(super) fn join_blocks(
    n_rows: usize,
    n_cols: usize,
    blocks: Vec<Block>,
    exec: &Exec<'_>,
) -> (Csr, Vec<f64>) {
    let nnz: usize = blocks.iter().map(|b| b.0.len()).sum();
    let mut csr = Csr {
        n_rows,
        n_cols,
        indptr: vec![0; n_rows + 1],
        indices: vec![0; nnz],
        data: vec![0.0; nnz],
    };
    let mut values = vec![0.0; n_rows];
    // Disjoint parts of the outputs, one per block: `(indptr, indices, data, values, base)`.
    let rows = || blocks.iter().map(|b| b.1.len());
    let entries = || blocks.iter().map(|b| b.0.len());
    let bases = entries().scan(0u64, |base, len| {
        *base += len as u64;
        Some(*base - len as u64)
    });
    let parts = cut(&mut csr.indptr[1..], rows())
        .into_iter()
        .zip(cut(&mut csr.indices, entries()))
        .zip(cut(&mut csr.data, entries()))
        .zip(cut(&mut values, rows()))
        .zip(bases)
        .map(|((((p, i), d), v), base)| (p, i, d, v, base))
        .collect::<Vec<_>>();
    exec.run(|| {
        parts.into_par_iter().zip(blocks.par_iter()).for_each(
            |((p, i, d, v, base), (entries, ends, vals))| {
                p.iter_mut().zip(ends).for_each(|(p, e)| *p = base + e);
                i.iter_mut().zip(entries).for_each(|(i, e)| *i = e.0);
                d.iter_mut().zip(entries).for_each(|(d, e)| *d = e.1);
                v.copy_from_slice(vals);
            },
        )
    });
    (csr, values)
}

/// `slice` cut into consecutive disjoint parts of the given lengths, in order (the parallel
/// tasks of one output array).
pub(super) fn cut<T>(mut slice: &mut [T], lens: impl IntoIterator<Item = usize>) -> Vec<&mut [T]> {
    lens.into_iter()
        .map(|len| {
            let (part, rest) = std::mem::take(&mut slice).split_at_mut(len);
            slice = rest;
            part
        })
        .collect()
}

/// Merges the row just appended, `row[run..]`, into the merged rows `row[start..run]` (sorted
/// by state, one entry a state), adding up the entries of the same state in the order they
/// were appended: the bits of [`merge_duplicates`] (a stable sort, then the sums in order) in
/// a linear pass instead of a sort of all the actions' entries, where each run names a state
/// at most once (as every kernel row does; a run with repeats is summed on its own first).
pub(super) fn merge_run(
    row: &mut Vec<(u32, f64)>,
    start: usize,
    run: usize,
    buf: &mut Vec<(u32, f64)>,
) {
    let increasing = |r: &[(u32, f64)]| r.windows(2).all(|e| e[0].0 < e[1].0);
    if !increasing(&row[run..]) {
        merge_duplicates(row, run);
    }
    if run == start {
        return;
    }
    buf.clear();
    let (mut i, mut j) = (start, run);
    while i < run && j < row.len() {
        let (a, b) = (row[i], row[j]);
        if a.0 < b.0 {
            buf.push(a);
            i += 1;
        } else if b.0 < a.0 {
            buf.push(b);
            j += 1;
        } else {
            buf.push((a.0, a.1 + b.1));
            i += 1;
            j += 1;
        }
    }
    buf.extend_from_slice(&row[i..run]);
    buf.extend_from_slice(&row[j..]);
    row.truncate(start);
    row.extend_from_slice(buf);
}

/// Sorts `row[start..]` by state and adds up the entries of the same state.
pub(super) fn merge_duplicates(row: &mut Vec<(u32, f64)>, start: usize) {
    row[start..].sort_by_key(|e| e.0);
    let mut kept = start;
    for k in start..row.len() {
        if kept > start && row[kept - 1].0 == row[k].0 {
            row[kept - 1].1 += row[k].1;
        } else {
            row[kept] = row[k];
            kept += 1;
        }
    }
    row.truncate(kept);
}
