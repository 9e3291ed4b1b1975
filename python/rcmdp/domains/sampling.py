"""Sampling transition data from a true model: the first step of the paper's data-driven pipeline."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def sample_counts(model, n_per_pair: int, seed: int) -> np.ndarray:
    """Counts ``(S, A, S)`` of ``n_per_pair`` next states drawn from every row of ``model.P``.

    Multinomial draws with ``numpy.random.default_rng(seed)``: the same seed, the same counts.
    """
    if isinstance(n_per_pair, bool) or not isinstance(n_per_pair, (int, np.integer)):
        raise TypeError(f"n_per_pair: expected an integer, got {n_per_pair!r}")
    if n_per_pair < 0:
        raise ValueError(f"n_per_pair: expected >= 0, got {n_per_pair}")
    rng = np.random.default_rng(seed)
    P = model.P
    if sp.issparse(P):
        P = P.toarray().reshape(model.n_states, model.n_actions, model.n_states)
    flat = P.reshape(-1, model.n_states)
    # Renormalise in extended precision: multinomial rejects sums above 1 by rounding.
    flat = flat / flat.sum(axis=1, keepdims=True)
    counts = rng.multinomial(n_per_pair, flat)
    return counts.reshape(model.n_states, model.n_actions, model.n_states)
