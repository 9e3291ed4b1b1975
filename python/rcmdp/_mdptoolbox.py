"""pymdptoolbox arrays in our layout (the implementation of :mod:`rcmdp.adapters.mdptoolbox`,
which documents the conventions; this module never builds a model)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def _float(x, name: str) -> np.ndarray:
    """A float64 copy-if-needed of ``x`` (integers and bools accepted, unlike RCMDP itself)."""
    try:
        return np.asarray(x.toarray() if sp.issparse(x) else x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected real numbers ({exc})") from None


def _matrix_list(x) -> bool:
    """True for their "cell array" form: a list / tuple / object array of 2-D matrices."""
    if isinstance(x, np.ndarray) and x.dtype != object:
        return False
    if not isinstance(x, (list, tuple, np.ndarray)) or len(x) == 0:
        return False
    return all(sp.issparse(m) or np.ndim(m) == 2 for m in x)


def _transitions(P):
    """``(S, A, dense (S, A, S) or None, sparse triplets or None)``.

    The triplets ``(a, s, s', p)`` are those of the canonical CSR of each ``P[a]`` (duplicates
    summed), so that per-transition rewards can be read off at exactly these entries.
    """
    if _matrix_list(P) and any(sp.issparse(m) for m in P):
        mats = [sp.csr_array(m, dtype=np.float64, copy=True) for m in P]
        S = mats[0].shape[0]
        if any(m.shape != (S, S) for m in mats):
            shapes = sorted({m.shape for m in mats})
            raise ValueError(f"P: expected A matrices of shape (S, S), got shapes {shapes}")
        for m in mats:
            m.sum_duplicates()  # on our copy
        coo = [m.tocoo() for m in mats]
        a = np.concatenate([np.full(c.nnz, i) for i, c in enumerate(coo)])
        s = np.concatenate([c.row for c in coo]).astype(np.int64)
        t = np.concatenate([c.col for c in coo]).astype(np.int64)
        p = np.concatenate([c.data for c in coo])
        return S, len(mats), None, (a, s, t, p)
    if _matrix_list(P) and len({np.shape(m) for m in P}) > 1:
        raise ValueError(f"P: expected A matrices of shape (S, S), got {[np.shape(m) for m in P]}")
    dense = _float(np.stack([_float(m, "P") for m in P]) if _matrix_list(P) else P, "P")
    if dense.ndim != 3 or dense.shape[1] != dense.shape[2] or 0 in dense.shape:
        raise ValueError(f"P: expected shape (A, S, S) or A matrices (S, S), got {dense.shape}")
    return dense.shape[1], dense.shape[0], dense.transpose(1, 0, 2), None


def _rewards(R, S: int, A: int, triplets):
    """Rewards in our layout: (S, A) dense, (S, A, S) dense, or a CSR with P's pattern."""
    if _matrix_list(R):
        if len(R) != A:
            raise ValueError(f"R: expected {A} matrices of shape ({S}, {S}), got {len(R)}")
        if any(np.shape(m) != (S, S) for m in R):
            raise ValueError(f"R: expected {A} matrices of shape ({S}, {S})")
        per_action = R
    else:
        arr = _float(R, "R")
        if arr.shape == (S,):
            return np.repeat(arr[:, None], A, axis=1)
        if arr.shape == (S, A):
            return arr
        if arr.shape != (A, S, S):
            raise ValueError(
                f"R: expected shape ({S},), ({S}, {A}), ({A}, {S}, {S}) or {A} matrices "
                f"({S}, {S}), got {arr.shape}"
            )
        per_action = arr
    if triplets is None:  # dense P: a dense (S, A, S) reward
        return np.stack([_float(m, "R") for m in per_action], axis=1)
    a, s, t, _ = triplets
    vals = np.empty(a.size)
    for i in range(A):  # read R[a][s, s'] at P[a]'s entries, without densifying a sparse R[a]
        k = np.flatnonzero(a == i)
        m = per_action[i]
        m = sp.csr_array(m) if sp.issparse(m) else np.asarray(m)
        vals[k] = _float(m[s[k], t[k]], "R").ravel()
    return sp.csr_array((vals, (s * A + a, t)), shape=(S * A, S))


def mdptoolbox_arrays(P, R):
    """``(kernel, r)`` in our layout from pymdptoolbox's ``P`` and ``R`` (conventions:
    :mod:`rcmdp.adapters.mdptoolbox`): the ``P`` and ``r`` of :class:`rcmdp.RCMDP`."""
    S, A, dense, triplets = _transitions(P)
    r = _rewards(R, S, A, triplets)
    if dense is not None:
        kernel = np.ascontiguousarray(dense)
    else:
        a, s, t, p = triplets
        kernel = sp.csr_array((p, (s * A + a, t)), shape=(S * A, S))
    if not sp.issparse(r):
        r = np.ascontiguousarray(r)
    return kernel, r
