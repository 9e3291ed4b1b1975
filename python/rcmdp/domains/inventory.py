"""Inventory management, the classic robust-MDP benchmark (after the CRAAM benchmarks).

State: stock ``s`` in ``0..capacity``. Action: order ``o`` in ``0..max_order``; stock after the
order is ``avail = min(s + o, capacity)``. Demand ``D ~ Poisson(mean_demand)`` truncated to
``0..max_demand`` and renormalised; next stock ``s' = max(avail - D, 0)``, so the units sold are
``avail - s'``. Reward on the transition:

    4.99 * (avail - s') - 2.49 * o - 0.49 * [o > 0] - 0.05 * s'

(sale price, unit cost, fixed order cost, holding cost on the stock carried over).
"""

from __future__ import annotations

import math

import numpy as np

from ..model import RCMDP


def _demand(mean: float, max_demand: int) -> np.ndarray:
    k = np.arange(max_demand + 1)
    logp = k * math.log(mean) - mean - np.array([math.lgamma(i + 1) for i in k])
    p = np.exp(logp)
    return p / p.sum()


def inventory(
    capacity: int = 20,
    max_order: int = 10,
    mean_demand: float = 10.0,
    max_demand: int = 30,
    gamma: float = 0.95,
    budget: float = 0.0,
) -> RCMDP:
    """The true inventory model as an :class:`RCMDP` (dense, ``r`` per transition)."""
    n_states, n_actions = capacity + 1, max_order + 1
    demand = _demand(mean_demand, max_demand)
    P = np.zeros((n_states, n_actions, n_states))
    r = np.zeros((n_states, n_actions, n_states))
    nxt = np.arange(n_states)
    for s in range(n_states):
        for o in range(n_actions):
            avail = min(s + o, capacity)
            for dem, p in enumerate(demand):
                P[s, o, max(avail - dem, 0)] += p
            r[s, o] = 4.99 * np.maximum(avail - nxt, 0) - 2.49 * o - 0.49 * (o > 0) - 0.05 * nxt
    return RCMDP(P, r, gamma, budget)
