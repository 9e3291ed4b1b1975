"""Ambiguity-set budgets from data.

The paper (section 2, after Petrik & Russel 2019) sets the L1 radius of the s,a-rectangular set by
Hoeffding's inequality: ``psi[s, a] = sqrt(2 / n[s, a] * log(S * A * 2**S / delta))``, where
``n[s, a]`` counts the observed transitions from ``(s, a)``. With probability at least
``1 - delta`` the true kernel lies in every ball at once.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.sparse as sp

#: An L1 radius of 2 covers the whole simplex: the data tell nothing about the row.
MAX_BUDGET = 2.0


def _visit_counts(counts) -> tuple[np.ndarray, int, int]:
    """``n[s, a]`` and ``(S, A)`` from ``(S, A, S)`` dense or ``(S*A, S)`` sparse counts."""
    if sp.issparse(counts):
        n_rows, n_states = counts.shape
        if n_states == 0 or n_rows == 0 or n_rows % n_states:
            raise ValueError(f"counts: expected shape (S*A, S), got {counts.shape}")
        data = np.asarray(counts.data)
        if data.size and (not np.all(np.isfinite(data)) or data.min() < 0):
            raise ValueError("counts: entries must be finite and >= 0")
        n = np.asarray(counts.sum(axis=1), dtype=np.float64).ravel()
        return n.reshape(n_states, n_rows // n_states), n_states, n_rows // n_states
    c = np.asarray(counts)
    if c.ndim != 3 or c.shape[0] != c.shape[2]:
        raise ValueError(f"counts: expected shape (S, A, S), got {c.shape}")
    if not (np.issubdtype(c.dtype, np.integer) or np.issubdtype(c.dtype, np.floating)):
        raise TypeError(f"counts: expected integer or float counts, got dtype {c.dtype}")
    if c.size and (not np.all(np.isfinite(c)) or c.min() < 0):
        raise ValueError("counts: entries must be finite and >= 0")
    return c.sum(axis=2, dtype=np.float64), c.shape[0], c.shape[1]


def hoeffding_budget(counts, delta: float) -> np.ndarray:
    """L1 budgets ``psi`` of shape ``(S, A)`` from transition counts, by Hoeffding's bound.

    ``counts``: ``(S, A, S)`` array or ``(S*A, S)`` scipy.sparse matrix of observed transitions.
    ``delta``: confidence level in (0, 1). ``log(S A 2^S / delta)`` is evaluated as
    ``log(S) + log(A) + S log(2) - log(delta)``, so large ``S`` does not overflow. The result is
    clipped to 2 (the diameter of the simplex in L1), and is 2 where a pair was never visited.
    For large ``S`` the bound grows like ``sqrt(S / n)`` and saturates unless ``n`` is large: a
    warning says how many pairs saturate.
    """
    if isinstance(delta, bool) or not isinstance(delta, (int, float, np.floating)):
        raise TypeError(f"delta: expected a number in (0, 1), got {delta!r}")
    if not (0.0 < float(delta) < 1.0):
        raise ValueError(f"delta: expected 0 < delta < 1, got {delta}")
    n, n_states, n_actions = _visit_counts(counts)
    if n_states == 0 or n_actions == 0:
        raise ValueError(
            f"counts: expected S >= 1 states and A >= 1 actions, got S={n_states}, A={n_actions}"
        )
    log_term = math.log(n_states) + math.log(n_actions) + n_states * math.log(2.0) - math.log(delta)
    with np.errstate(divide="ignore"):
        psi = np.sqrt(2.0 * log_term / n)
    psi = np.minimum(np.where(n > 0, psi, MAX_BUDGET), MAX_BUDGET)
    saturated = int(np.count_nonzero((psi >= MAX_BUDGET) & (n > 0)))
    if saturated:
        warnings.warn(
            f"hoeffding_budget: {saturated} of {n.size} visited state-action pairs have budget 2 "
            f"(no information): Hoeffding needs n >= {math.ceil(log_term / 2)} samples per pair "
            f"at S={n_states}",
            stacklevel=2,
        )
    return np.ascontiguousarray(psi, dtype=np.float64)
