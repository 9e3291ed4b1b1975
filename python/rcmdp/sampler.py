"""Batched, seeded trajectory sampling from a model's kernel (Rust core).

Used by the policy-gradient algorithms (paper, Algorithm 1: episodes from the worst-case
kernel ``argmin_{p in P} p^T v``). Rows are sampled by binary search in cumulative sums built
once per kernel, so a step costs O(log nnz(row)), never O(S). Episode ``i`` draws from its own
generator seeded by ``(seed, i)``: the same seed gives the same episodes for every thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ._core import Sampler as CoreSampler
from ._validate import distribution, fits_in_memory, float_array, threads_value
from .model import RCMDP


@dataclass(frozen=True)
class Episodes:
    """A batch of episodes: ``states`` (n, T+1), ``actions``, ``rewards`` (r) and ``constraint``
    (d, zeros without one) (n, T), ``lengths`` (n,) steps taken before the horizon or a terminal
    state (the rest of a row is padded with the last state, action 0 and zero rewards)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    constraint: np.ndarray
    lengths: np.ndarray


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed: expected an integer, got {seed!r}")
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed: expected 0 <= seed < 2**64, got {seed}")
    return int(seed)


def _csr_arrays(model, kernel):
    shape = (model.n_states * model.n_actions, model.n_states)
    if sp.issparse(kernel):
        if kernel.dtype != np.float64:
            raise TypeError(f"kernel: expected float64 entries, got dtype {kernel.dtype}")
        csr = sp.csr_array(kernel)
    else:
        k = float_array(kernel, "kernel")
        if k.shape != (model.n_states, model.n_actions, model.n_states):
            raise ValueError(
                f"kernel: expected shape {(model.n_states, model.n_actions, model.n_states)}"
            )
        csr = sp.csr_array(k.reshape(shape))
    if csr.shape != shape:
        raise ValueError(f"kernel: expected shape {shape}, got {csr.shape}")
    csr = csr.copy()
    csr.sum_duplicates()
    csr.sort_indices()
    return (
        csr.indptr.astype(np.uint64),
        csr.indices.astype(np.uint32),
        np.ascontiguousarray(csr.data),
    )


class Sampler:
    """Samples from ``kernel``: ``None`` for the model's nominal kernel, or a kernel in P's
    layout such as ``model.worst_case(v)``. Build one per kernel and reuse it."""

    def __init__(self, model, kernel=None):
        if not isinstance(model, RCMDP):
            raise TypeError(f"model: expected an rcmdp.RCMDP, got {type(model).__name__}")
        self.model = model
        arrays = None if kernel is None else _csr_arrays(model, kernel)
        self._sampler = CoreSampler(model.core_model, arrays)

    def episodes(self, policy, horizon, n_episodes, seed, p0=None, terminal=None, threads=None):
        """``n_episodes`` episodes of at most ``horizon`` steps under ``policy`` (deterministic
        ``(S,)`` actions or ``(S, A)`` probabilities), starting from ``p0`` (default: the
        model's), stopping early in states where the boolean ``terminal`` mask is True."""
        m = self.model
        pol = m.core_policy(policy)
        if pol.dtype == np.uint32:
            pi = np.zeros((m.n_states, m.n_actions))
            pi[np.arange(m.n_states), pol] = 1.0
            pol = pi.reshape(-1)
        p0 = m.p0 if p0 is None else distribution(p0, "p0", m.n_states)
        for name, x in (("horizon", horizon), ("n_episodes", n_episodes)):
            if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not 0 <= x < 2**63:
                raise ValueError(f"{name}: expected an integer in [0, 2**63), got {x!r}")
        # one episode's states: numpy refuses such a shape even for zero episodes
        fits_in_memory(horizon, "horizon", int(horizon) + 1)
        mask = None
        if terminal is not None:
            mask = np.ascontiguousarray(terminal)
            if mask.dtype != np.bool_ or mask.shape != (m.n_states,):
                raise ValueError(f"terminal: expected a boolean mask of shape ({m.n_states},)")
        states, actions, rewards, constraint, lengths = self._sampler.episodes(
            pol, p0, int(horizon), int(n_episodes), mask, _seed(seed), threads_value(threads)
        )
        n, t = int(n_episodes), int(horizon)
        return Episodes(
            states=states.reshape(n, t + 1).astype(np.int64),
            actions=actions.reshape(n, t).astype(np.int64),
            rewards=rewards.reshape(n, t),
            constraint=constraint.reshape(n, t),
            lengths=lengths.astype(np.int64),
        )

    def step(self, states, actions, seed, threads=None) -> np.ndarray:
        """Next states for arrays of states and actions (one draw each, stream ``i`` of
        ``seed`` for entry ``i``)."""
        return self.transitions(states, actions, seed, threads)[0]

    def transitions(self, states, actions, seed, threads=None):
        """Like :meth:`step`, plus the transitions' rewards: ``(next, r, d)`` (``d`` zeros
        without a constraint reward; rewards include the model's shaping)."""
        m = self.model
        s = np.asarray(states)
        a = np.asarray(actions)
        for name, x, hi in (("states", s, m.n_states), ("actions", a, m.n_actions)):
            if x.ndim != 1 or not np.issubdtype(x.dtype, np.integer):
                raise TypeError(f"{name}: expected a 1-D integer array")
            if x.size and (x.min() < 0 or x.max() >= hi):
                raise ValueError(f"{name}: entries must be in 0..{hi - 1}")
        if s.shape != a.shape:
            raise ValueError(f"actions: expected shape {s.shape} (that of states), got {a.shape}")
        nxt, r, d = self._sampler.steps(
            s.astype(np.uint32), a.astype(np.uint32), _seed(seed), threads_value(threads)
        )
        return nxt.astype(np.int64), r, d
