"""Transition tables and logged samples as arrays (the implementation of
:mod:`rcmdp.transitions`, which documents the conventions; this module never builds a model)."""

from __future__ import annotations

import numbers
import os
from collections.abc import Mapping

import numpy as np
import scipy.sparse as sp

from ._validate import choice, fits_in_memory, flag

COLUMNS = ("s", "a", "s_next", "p", "r", "d")
#: Other names accepted for each column (CRAAM's, and common spellings).
ALIASES = {
    "s": ("s", "state", "idstatefrom"),
    "a": ("a", "action", "idaction"),
    "s_next": ("s_next", "next_state", "idstateto"),
    "p": ("p", "probability", "prob"),
    "r": ("r", "reward"),
    "d": ("d", "constraint"),
}
REWARD_KINDS = ("auto", "sa", "transition")
#: Row sums must be within this of 1 (the model's own tolerance).
ROW_SUM_TOL = 1e-9


# -- reading a table ------------------------------------------------------------------------
def _columns(table, columns) -> dict:
    """``{canonical name: 1-D array}`` from a positional array or a table with named columns."""
    if hasattr(table, "columns") or isinstance(table, Mapping):
        names = list(table.columns if hasattr(table, "columns") else table.keys())
        out = {}
        for key in COLUMNS:
            wanted = (columns[key],) if columns and key in columns else ALIASES[key]
            found = [n for n in wanted if n in names]
            if found:
                out[key] = np.asarray(table[found[0]])
            elif key != "d" or (columns and "d" in columns):  # d is optional unless named
                raise ValueError(
                    f"table: no column {wanted[0]!r} (expected columns s, a, s_next, p, r and "
                    f"optionally d; got {names})"
                )
        return out
    arr = np.asarray(table)
    if arr.ndim != 2 or arr.shape[1] not in (5, 6):
        raise ValueError(
            f"table: expected 5 columns (s, a, s_next, p, r) or 6 (with d), got shape {arr.shape}"
        )
    return {key: arr[:, j] for j, key in enumerate(COLUMNS[: arr.shape[1]])}


def _row_label(table, i: int) -> str:
    """``row i`` (0-based position), with the label of a DataFrame's own index if it has one."""
    index = getattr(table, "index", None)
    default = type(index).__name__ == "RangeIndex" and index.start == 0 and index.step == 1
    if index is None or default or not hasattr(index, "__getitem__"):
        return f"row {i}"
    return f"row {i} (index {index[i]!r})"


def _numbers(values: np.ndarray, name: str, where) -> np.ndarray:
    """float64 copy of a column; ValueError naming the first row that is not a number."""
    if values.ndim != 1:
        raise ValueError(f"{name}: expected one value per row, got shape {values.shape}")
    if values.dtype.kind in "biuf":
        return values.astype(np.float64)
    for i, x in enumerate(values):
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
            raise ValueError(f"{name}: {where(i)} is {x!r}, expected a number")
    return values.astype(np.float64)


def _indices(values, name: str, what: str, limit, where) -> np.ndarray:
    x = _numbers(values, name, where)
    bad = np.flatnonzero(~np.isfinite(x) | (x != np.round(x)))
    if bad.size:
        raise ValueError(f"{name}: {where(bad[0])} is {x[bad[0]]}, expected an integer {what}")
    bad = np.flatnonzero((x < 0) | ((x >= limit) if limit is not None else False))
    if bad.size:
        upper = f"0..{limit - 1}" if limit is not None else ">= 0"
        raise ValueError(f"{name}: {where(bad[0])} is {x[bad[0]]:g}, expected {what} {upper}")
    return x.astype(np.int64)


def _check_next_states_have_rows(s, s_next, where) -> None:
    """Without ``n_states`` the states are those of the table; a next state that no row leaves
    is most often a typo, and the error about its missing rows would hide where it came from."""
    stray = np.flatnonzero(~np.isin(s_next, s))
    if stray.size:
        i = stray[0]
        raise ValueError(
            f"s_next: {where(i)} is {s_next[i]}, a state that no row of column s leaves (states "
            f"with rows: {s.min()}..{s.max()}); fix the index, or give that state's rows"
        )


def _count(x, name: str):
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Integral) or x < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {x!r}")
    return int(x)


def _read(table, n_states, n_actions, columns):
    """Validated ``(s, a, s_next, p, r, d or None, S, A, where)`` of a table."""
    if columns is not None and not (isinstance(columns, Mapping) and set(columns) <= set(COLUMNS)):
        raise TypeError(f"columns: expected a mapping from {COLUMNS} to the table's names")
    cols = _columns(table, columns)
    lengths = {key: len(v) for key, v in cols.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"table: columns of different lengths {lengths}")
    if lengths["s"] == 0:
        raise ValueError("table: no rows")

    def where(i):
        return _row_label(table, int(i))

    S, A = _count(n_states, "n_states"), _count(n_actions, "n_actions")
    s = _indices(cols["s"], "s", "state", S, where)
    a = _indices(cols["a"], "a", "action", A, where)
    s_next = _indices(cols["s_next"], "s_next", "state", S, where)
    if S is None:
        _check_next_states_have_rows(s, s_next, where)
    S = S if S is not None else int(max(s.max(), s_next.max())) + 1
    A = A if A is not None else int(a.max()) + 1
    p = _numbers(cols["p"], "p", where)
    bad = np.flatnonzero(~(p >= 0) | ~(p <= 1))  # NaN fails both
    if bad.size:
        raise ValueError(f"p: {where(bad[0])} is {p[bad[0]]}, expected a probability in [0, 1]")
    rewards = {}
    for key in ("r", "d"):
        if key in cols:
            x = _numbers(cols[key], key, where)
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                raise ValueError(f"{key}: {where(bad[0])} is {x[bad[0]]}, expected a finite number")
            rewards[key] = x
    return s, a, s_next, p, rewards["r"], rewards.get("d"), S, A, where


# -- merging rows into a kernel ---------------------------------------------------------------
def _merge(keys: np.ndarray, p: np.ndarray, rewards: list):
    """Unique sorted keys, summed ``p`` and probability-weighted rewards (single rows as is)."""
    uniq, first, inverse, counts = np.unique(
        keys, return_index=True, return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    p_sum = np.bincount(inverse, weights=p, minlength=uniq.size)
    merged = []
    for x in rewards:
        out = x[first].copy()  # exact for keys that occur once
        dup = counts > 1
        if dup.any():
            mass = np.bincount(inverse, weights=p * x, minlength=uniq.size)
            plain = np.bincount(inverse, weights=x, minlength=uniq.size) / counts
            weighted = np.divide(mass, p_sum, out=plain.copy(), where=p_sum > 0)
            out[dup] = weighted[dup]
        merged.append(out)
    return uniq, p_sum, merged


def _check_rows_sum_to_one(pair, p_sum, S, A, pair_of_row, where):
    """Every pair has rows, and they sum to 1 (the error names the pair's first row)."""
    present = np.zeros(S * A, dtype=bool)
    present[pair] = True
    missing = np.flatnonzero(~present)
    if missing.size:
        s, a = divmod(int(missing[0]), A)
        raise ValueError(
            f"p: no rows for (s={s}, a={a}) ({missing.size} pairs missing): every state-action "
            f"pair needs its distribution over next states"
        )
    totals = np.bincount(pair, weights=p_sum, minlength=S * A)
    bad = np.flatnonzero(np.abs(totals - 1.0) > ROW_SUM_TOL)
    if bad.size:
        k = int(bad[0])
        rows = np.flatnonzero(pair_of_row == k)
        shown = ", ".join(str(int(i)) for i in rows[:5]) + (", ..." if rows.size > 5 else "")
        raise ValueError(
            f"p: {where(rows[0])} and the other rows of (s={k // A}, a={k % A}) sum to "
            f"{totals[k]:.12g}, expected 1 within {ROW_SUM_TOL:g} (rows {shown})"
        )


def _check_sizes(S: int, A: int, s_name: str, a_name: str, dense: bool = False) -> None:
    """Refuse, naming the dominant size, a kernel whose flat keys ``(s A + a) S + s'`` overflow
    int64 or whose arrays do not fit in memory: ``(S*A + 1)`` CSR row pointers, and the
    ``(S, A, S)`` array itself when ``dense``."""
    name, value = (s_name, S) if S * S >= A else (a_name, A)
    if S * A * S >= 2**63:
        raise ValueError(f"{name}: {value} gives more than 2**63 transitions (S={S}, A={A})")
    fits_in_memory(value, name, S * A * S if dense else S * A + 1)


def _sparse_is_smaller(S: int, A: int, nnz: int, n_arrays: int) -> bool:
    """Whether CSR (values + int32/int64 indices + indptr) takes less memory than dense."""
    idx = 4 if max(nnz, S) < 2**31 else 8
    dense = 8 * S * A * S * n_arrays
    sparse = (8 * n_arrays + idx) * nnz + idx * (S * A + 1)
    return sparse < dense


def _reward_array(kind, raw, merged, pair_of_row, uniq, S, A, csr):
    """The reward column in the model's layout: (S, A), dense (S, A, S), or CSR on P's pattern."""
    if kind == "sa":
        out = np.zeros(S * A)
        out[pair_of_row] = raw  # one value per pair: the rows' own, not a weighted mean
        return out.reshape(S, A)
    if csr is not None:
        return sp.csr_array((merged, csr.indices, csr.indptr), shape=csr.shape)
    out = np.zeros(S * A * S)
    out[uniq] = merged
    return out.reshape(S, A, S)


def _kind(name, raw, pair_of_row, A, reward_kind, where) -> str:
    """'sa' or 'transition' for a reward column (see the module docstring)."""
    n_pairs = int(pair_of_row.max()) + 1
    lo = np.full(n_pairs, np.inf)
    hi = np.full(n_pairs, -np.inf)
    np.minimum.at(lo, pair_of_row, raw)
    np.maximum.at(hi, pair_of_row, raw)
    constant = bool(np.all(lo[pair_of_row] == hi[pair_of_row]))
    if reward_kind == "sa" and not constant:
        i = int(np.flatnonzero(raw != lo[pair_of_row])[0])
        s, a = divmod(int(pair_of_row[i]), A)
        raise ValueError(
            f"{name}: {where(i)} differs from another row of (s={s}, a={a}) "
            f"(reward_kind='sa' needs one value per state-action pair)"
        )
    if reward_kind == "auto":
        return "sa" if constant else "transition"
    return reward_kind


def kernel_from_transitions(table, *, n_states=None, n_actions=None, sparse=None, columns=None,
                            reward_kind="auto"):  # fmt: skip
    """``(P, r, d or None)`` of a transition table (see the module docstring)."""
    choice(reward_kind, "reward_kind", REWARD_KINDS)
    if sparse is not None and not isinstance(sparse, bool):
        raise TypeError(f"sparse: expected None, True or False, got {sparse!r}")
    if isinstance(table, (str, os.PathLike)):
        table = read_csv(table)
    s, a, s_next, p, r, d, S, A, where = _read(table, n_states, n_actions, columns)
    _check_sizes(S, A, "n_states", "n_actions")
    pair_of_row = s * A + a
    raw = [r] + ([] if d is None else [d])
    uniq, p_sum, merged = _merge(pair_of_row * S + s_next, p, raw)
    pair = uniq // S
    _check_rows_sum_to_one(pair, p_sum, S, A, pair_of_row, where)
    kinds = [_kind(name, x, pair_of_row, A, reward_kind, where) for name, x in zip("rd", raw)]
    if sparse is None:
        sparse = _sparse_is_smaller(S, A, uniq.size, 1 + kinds.count("transition"))
    csr = None
    if not sparse:
        _check_sizes(S, A, "n_states", "n_actions", dense=True)
    if sparse:
        indptr = np.zeros(S * A + 1, dtype=np.int64)
        np.cumsum(np.bincount(pair, minlength=S * A), out=indptr[1:])
        P = csr = sp.csr_array((p_sum, uniq % S, indptr), shape=(S * A, S))
    else:
        P = np.zeros(S * A * S)
        P[uniq] = p_sum
        P = P.reshape(S, A, S)
    out = [_reward_array(kind, x, m, pair_of_row, uniq, S, A, csr)
           for kind, x, m in zip(kinds, raw, merged)]  # fmt: skip
    return P, out[0], (out[1] if d is not None else None)


# -- writing a table ------------------------------------------------------------------------
def _column(x, keys, S: int, A: int) -> np.ndarray:
    """A reward view (``model.r`` / ``model.d``) at the listed transitions (flat keys)."""
    if sp.issparse(x):  # a sparse model's per-transition reward: on P's pattern, in its order
        return np.asarray(x.data, dtype=np.float64)
    x = np.asarray(x)
    if x.shape == (S, A):
        return x.reshape(-1)[keys // S]
    return x.reshape(-1)[keys]


def to_transitions(model, as_frame: bool = False):
    """The model's transition table, sorted by ``(s, a, s_next)`` (see :mod:`rcmdp.transitions`).

    A float64 array of columns ``s, a, s_next, p, r`` (and ``d`` when the model has one), or,
    with ``as_frame=True``, a pandas DataFrame with those column names (integer indices).
    """
    flag(as_frame, "as_frame")
    S, A = model.n_states, model.n_actions
    P, rewards = model.P, {"r": model.r, "d": model.d}
    if sp.issparse(P):  # every stored entry, explicit zeros included
        rows = np.repeat(np.arange(S * A, dtype=np.int64), np.diff(P.indptr))
        keys, p = rows * S + P.indices.astype(np.int64), P.data
    else:
        listed = P.reshape(-1) != 0
        for x in rewards.values():
            if x is not None and np.ndim(x) == 3:  # a reward where p = 0 is information too
                listed |= np.asarray(x).reshape(-1) != 0
        keys = np.flatnonzero(listed)
        p = P.reshape(-1)[keys]
    pair, s_next = np.divmod(keys, S)
    s, a = np.divmod(pair, A)
    columns = {"s": s, "a": a, "s_next": s_next, "p": np.asarray(p, dtype=np.float64)}
    for name, x in rewards.items():
        if x is not None:
            columns[name] = _column(x, keys, S, A)
    if not as_frame:
        return np.column_stack([np.asarray(c, dtype=np.float64) for c in columns.values()])
    try:
        import pandas as pd
    except ImportError as exc:
        raise ImportError(
            "to_transitions(as_frame=True) needs pandas, which rcmdp does not require: "
            "pip install pandas (or use the default numpy array)"
        ) from exc
    return pd.DataFrame(columns)


# -- counting logged samples ------------------------------------------------------------------
def _sample_indices(x, name: str, limit: int, what: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of {what}s, got shape {arr.shape}")
    if arr.size and arr.dtype.kind not in "iu":
        raise TypeError(f"{name}: expected integer {what}s, got dtype {arr.dtype}")
    bad = np.flatnonzero((arr < 0) | (arr >= limit))
    if bad.size:
        raise ValueError(
            f"{name}: entry {bad[0]} is {arr[bad[0]]}, expected {what} indices 0..{limit - 1}"
        )
    return arr.astype(np.int64)


def counts_from_samples(states, actions, next_states, S, A, sparse=None):
    """Transition counts ``n[s, a, s']`` of logged samples ``(states[t], actions[t], next_states[t])``.

    Returns int64 counts of shape ``(S, A, S)``, or a scipy.sparse CSR array ``(S*A, S)`` (row
    ``s*A + a``) when ``sparse`` is True or, by default, when that takes less memory (large
    ``S``, few samples per pair): the ``counts`` of :meth:`RCMDP.from_counts` and
    :func:`rcmdp.hoeffding_budget`.
    """
    for name, x in (("S", S), ("A", A)):
        if x is None:
            raise TypeError(f"{name}: expected an integer >= 1, got None")
    S, A = _count(S, "S"), _count(A, "A")
    if sparse is not None and not isinstance(sparse, bool):
        raise TypeError(f"sparse: expected None, True or False, got {sparse!r}")
    _check_sizes(S, A, "S", "A")
    s = _sample_indices(states, "states", S, "state")
    a = _sample_indices(actions, "actions", A, "action")
    s_next = _sample_indices(next_states, "next_states", S, "state")
    if not s.size == a.size == s_next.size:
        raise ValueError(
            f"next_states: states, actions and next_states must have one entry per sample, "
            f"got lengths {s.size}, {a.size}, {s_next.size}"
        )
    keys = (s * A + a) * S + s_next
    uniq, counts = np.unique(keys, return_counts=True)
    if sparse is None:
        sparse = _sparse_is_smaller(S, A, uniq.size, 1)
    if not sparse:
        _check_sizes(S, A, "S", "A", dense=True)
        out = np.zeros(S * A * S, dtype=np.int64)
        out[uniq] = counts
        return out.reshape(S, A, S)
    rows = uniq // S
    indptr = np.zeros(S * A + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=S * A), out=indptr[1:])
    return sp.csr_array((counts.astype(np.int64), uniq % S, indptr), shape=(S * A, S))


# -- files ------------------------------------------------------------------------------------
def read_csv(path):
    """A transitions table from a comma-separated file, for :func:`from_transitions`.

    With a header row (e.g. ``DataFrame.to_csv(index=False)``) the columns are found by name
    (extra columns are ignored), otherwise by position. Returns ``{name: column}`` or an array.
    """
    import csv

    with open(path, newline="") as f:
        first = next(csv.reader(f), None)
    if first is None:
        raise ValueError(f"{path}: empty file, expected a transitions table")
    try:
        [float(x) for x in first]
        names = None
    except ValueError:
        names = [x.strip() for x in first]
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1 if names else 0, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: not a numeric transitions table ({exc})") from None
    if names is None:
        return data
    if data.shape[1] != len(names):
        raise ValueError(f"{path}: {data.shape[1]} columns of numbers under {len(names)} names")
    return {name: data[:, j] for j, name in enumerate(names)}
