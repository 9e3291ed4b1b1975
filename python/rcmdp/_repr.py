"""Short, readable ``repr`` for result types: a name and ``key=value`` fields, arrays summarised.

``fields_repr("Solution", S=200, converged=True, v=v)`` gives
``Solution(S=200, converged=True, v=(200,) float64 in [10.2, 12.5])``: scalars in 4 significant
digits, small vectors (at most :data:`SMALL` entries, e.g. one multiplier per constraint)
listed, every other array by shape, dtype and range, sparse matrices by shape and ``nnz``. A
field whose value is ``None`` is left out. Never prints a whole array.
"""

from __future__ import annotations

import numbers

import numpy as np

#: Vectors with at most this many entries are listed in full (a multiplier per constraint).
SMALL = 6


def _number(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, numbers.Integral):
        return str(int(x))
    return f"{float(x):.4g}"


def _range(a: np.ndarray) -> str:
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
    if finite.size == 0:
        return ""
    return f" in [{_number(finite.min())}, {_number(finite.max())}]"


def summarize(value) -> str:
    """One short string for ``value``: a number, a small vector listed, an array summarised."""
    if hasattr(value, "nnz") and hasattr(value, "shape"):  # scipy.sparse, without importing it
        return f"sparse {value.shape} nnz={value.nnz}"
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return _number(value[()])
        numeric = value.dtype.kind in "biuf"
        if value.ndim == 1 and value.size <= SMALL and numeric:
            return "[" + ", ".join(_number(x) for x in value) + "]"
        return f"{value.shape} {value.dtype}" + (_range(value) if numeric and value.size else "")
    if isinstance(value, (numbers.Number, np.bool_)):
        return _number(value)
    if isinstance(value, str):
        return repr(value)
    return type(value).__name__


def fields_repr(name: str, /, **fields) -> str:
    """``name(key=value, ...)`` with every value through :func:`summarize`; ``None`` omitted."""
    parts = [f"{key}={summarize(value)}" for key, value in fields.items() if value is not None]
    return f"{name}({', '.join(parts)})"
