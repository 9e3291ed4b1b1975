"""Safe navigation on an N x N grid with hazards (in the spirit of Chow et al. 2018's GridNav).

Cells ``(i, j)`` are states ``i * N + j``. Four moves (up, down, left, right); the intended move
happens with probability ``1 - slip``, each other move with ``slip / 3``; moves into a wall stay
put. The goal (the corner ``(N-1, N-1)``) is absorbing with reward 0; every other step earns
``step_reward``. A random set of hazard cells (seeded) carries constraint reward ``d = -1`` per
step spent there (``d = -cost``). The kernel is sparse: at most 4 next states per row.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..model import RCMDP

MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])


def navigation(
    n: int = 10,
    slip: float = 0.1,
    hazard_fraction: float = 0.1,
    step_reward: float = -1.0,
    gamma: float = 0.99,
    budget: float = 0.0,
    seed: int = 0,
) -> RCMDP:
    """The true navigation model as a sparse :class:`RCMDP`; starts uniform over non-goal cells."""
    if n < 2:
        raise ValueError(f"n: expected a grid of at least 2 x 2, got {n}")
    if not (0.0 <= slip <= 1.0):
        raise ValueError(f"slip: expected a probability, got {slip}")
    n_states, n_actions = n * n, len(MOVES)
    goal = n_states - 1
    i, j = np.divmod(np.arange(n_states), n)
    rows, cols, probs = [], [], []
    for a in range(n_actions):
        for b, (di, dj) in enumerate(MOVES):
            p = 1.0 - slip if a == b else slip / 3.0
            if p == 0.0:
                continue
            ni, nj = np.clip(i + di, 0, n - 1), np.clip(j + dj, 0, n - 1)
            nxt = np.where(np.arange(n_states) == goal, goal, ni * n + nj)
            rows.append(np.arange(n_states) * n_actions + a)
            cols.append(nxt)
            probs.append(np.full(n_states, p))
    # coo -> csr sums the duplicate entries that walls create.
    P = sp.coo_array(
        (np.concatenate(probs), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n_states * n_actions, n_states),
    ).tocsr()
    rng = np.random.default_rng(seed)
    hazard = rng.random(n_states) < hazard_fraction
    hazard[[0, goal]] = False
    r = np.full((n_states, n_actions), float(step_reward))
    r[goal] = 0.0
    d = np.where(hazard, -1.0, 0.0)[:, None].repeat(n_actions, axis=1)
    p0 = np.full(n_states, 1.0 / (n_states - 1))
    p0[goal] = 0.0
    return RCMDP(P, r, gamma, budget, d=d, p0=p0)
