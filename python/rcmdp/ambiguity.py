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

from ._validate import fits_in_memory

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
    if c.ndim != 3 or c.shape[0] != c.shape[2] or c.size == 0:
        raise ValueError(f"counts: expected shape (S, A, S) with S, A >= 1, got {c.shape}")
    if not (np.issubdtype(c.dtype, np.integer) or np.issubdtype(c.dtype, np.floating)):
        raise TypeError(f"counts: expected integer or float counts, got dtype {c.dtype}")
    if c.size and (not np.all(np.isfinite(c)) or c.min() < 0):
        raise ValueError("counts: entries must be finite and >= 0")
    if c.shape[0] == 0 or c.shape[1] == 0:
        raise ValueError(f"counts: expected S >= 1 states and A >= 1 actions, got shape {c.shape}")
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


def _bayes_options(delta, prior, samples, seed):
    if isinstance(delta, bool) or not isinstance(delta, (int, float, np.floating)):
        raise TypeError(f"delta: expected a number in (0, 1), got {delta!r}")
    if not (0.0 < float(delta) < 1.0):
        raise ValueError(f"delta: expected 0 < delta < 1, got {delta}")
    if isinstance(prior, bool) or not isinstance(prior, (int, float, np.floating)):
        raise TypeError(f"prior: expected a number > 0, got {prior!r}")
    if not (math.isfinite(prior) and prior > 0):
        raise ValueError(f"prior: expected a finite Dirichlet concentration > 0, got {prior}")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples: expected a positive integer, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed: expected an integer, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed}")


def _posterior_rows(counts, prior):
    """Per row ``s*A + a``: (next states, Dirichlet parameters) of the posterior, and (S, A).

    Dense counts: a symmetric ``prior`` on every next state. Sparse counts: on the row's stored
    entries only (the support the data admit; rows without stored entries get none).
    """
    if sp.issparse(counts):
        c = sp.csr_array(counts, dtype=np.float64)
        c.sum_duplicates()
        c.sort_indices()
        n_rows, n_states = c.shape
        rows = [
            (
                c.indices[c.indptr[i] : c.indptr[i + 1]],
                c.data[c.indptr[i] : c.indptr[i + 1]] + prior,
            )
            for i in range(n_rows)
        ]
        return rows, n_states, n_rows // n_states
    c = np.asarray(counts, dtype=np.float64)
    cols = np.arange(c.shape[2])
    return [(cols, row + prior) for row in c.reshape(-1, c.shape[2])], c.shape[0], c.shape[1]


def _row_budget(alpha, w, level, samples, rng):
    draws = rng.dirichlet(alpha, size=samples)
    mean = alpha / alpha.sum()
    dist = np.abs(draws - mean) @ w
    return float(np.quantile(dist, level, method="higher")), mean


def bayesian_budget(counts, delta, *, prior=1.0, samples=2000, seed=0, weights=None):
    """Bayesian L1 budgets ``psi`` of shape ``(S, A)`` (Russel & Petrik, NeurIPS 2019, "Beyond
    Confidence Regions: Tight Bayesian Ambiguity Sets for Robust MDPs").

    Each row's posterior is Dirichlet(``counts + prior``); ``samples`` draws (seeded by ``seed``)
    give the distances ``||p_k - pbar||_1`` (weighted by ``weights``, ``(S,)``, when given) to the
    posterior mean ``pbar``, and ``psi[s, a]`` is their ``1 - delta / (S A)`` quantile (the
    union bound over pairs gives joint posterior confidence ``1 - delta``). The set is centred on
    the posterior mean (``RCMDP.from_counts(..., method="bayes")``), not on the frequencies.
    ``samples`` should exceed ``S A / delta`` for the quantile to be resolved; the upper sample
    quantile is used, so small ``samples`` err on the large side. Sparse counts put the prior
    on each row's stored entries; a row without any gets budget 2. Clipped to 2.
    """
    return bayes_budgets(counts, delta, prior, samples, seed, weights)[1]


def bayes_budgets(counts, delta, prior, samples, seed, weights):
    """``(posterior-mean rows, psi (S, A))``: the Bayesian model of :meth:`rcmdp.RCMDP.from_counts`
    (``method="bayes"``); the arguments as for :func:`bayesian_budget`."""
    _bayes_options(delta, prior, samples, seed)
    n, n_states, n_actions = _visit_counts(counts)
    fits_in_memory(samples, "samples", samples * n_states)  # one row's draws
    rows, _, _ = _posterior_rows(counts, float(prior))
    w_all = np.ones(n_states)
    if weights is not None:
        from ._convert import row_weights

        w_all = row_weights(weights, "l1w", n_states)
    level = 1.0 - float(delta) / (n_states * n_actions)
    rng = np.random.default_rng(seed)
    psi = np.full(n_states * n_actions, MAX_BUDGET)
    means = []
    for i, (cols, alpha) in enumerate(rows):
        if cols.size == 0:
            means.append((cols, alpha))
            continue
        psi[i], mean = _row_budget(alpha, w_all[cols], level, int(samples), rng)
        means.append((cols, mean))
    cap = MAX_BUDGET * w_all.max()
    return means, np.minimum(psi, cap).reshape(n_states, n_actions)


def posterior_mean_kernel(means, n_states, n_actions, sparse):
    """The nominal kernel of a Bayesian model from ``bayes_budgets``'s rows (a self-loop for a row
    without support), dense ``(S, A, S)`` or CSR ``(S*A, S)``."""
    if not sparse:
        P = np.stack([m for _, m in means]).reshape(n_states, n_actions, n_states)
        return np.ascontiguousarray(P)
    indptr, indices, data = [0], [], []
    for i, (cols, mean) in enumerate(means):
        if cols.size == 0:
            cols, mean = np.array([i // n_actions]), np.array([1.0])
        indices.append(cols)
        data.append(mean)
        indptr.append(indptr[-1] + cols.size)
    return sp.csr_array(
        (np.concatenate(data), np.concatenate(indices), np.array(indptr)),
        shape=(n_states * n_actions, n_states),
    )
