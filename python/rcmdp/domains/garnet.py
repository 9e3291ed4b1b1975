"""Random constrained MDPs ("garnets"): dense or sparse kernels, one or several constraints whose
thresholds are active and robustly feasible by construction. Used to choose and check the
learning algorithms' defaults (``benches/bench_algorithms.py --only defaults``) and in tests."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..model import RCMDP


def random_cmdp(
    n_states: int = 30,
    n_actions: int = 4,
    *,
    n_constraints: int = 1,
    budget: float = 0.0,
    gamma: float = 0.9,
    sparse: bool = False,
    branching: int = 4,
    tightness: float = 0.5,
    seed: int = 0,
) -> RCMDP:
    """A random CMDP with rewards ``r ~ U(0, 1)`` and costs ``d_k = -U(0, 1)`` per pair.

    Rows of the kernel are Dirichlet(0.5) over all states (dense) or over ``branching`` random
    next states (``sparse=True``: a CSR kernel). Each threshold ``beta_k`` lies ``tightness`` of
    the way from the robust constraint value of the robust reward-optimal policy to the best
    robust value of ``d_k`` alone: with ``0 < tightness < 1`` every constraint is feasible on
    its own and active. With several constraints (returned as a list, ``beta`` (K,)) the joint
    problem can still be infeasible for large ``tightness``. ``p0`` is uniform.
    """
    rng = np.random.default_rng(seed)
    S, A = n_states, n_actions
    P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    if sparse:
        keep = np.zeros((S, A, S), dtype=bool)
        idx = np.argsort(rng.random((S, A, S)), axis=2)[:, :, : max(1, min(branching, S))]
        np.put_along_axis(keep, idx, True, axis=2)
        P = np.where(keep, P, 0.0)
        P /= P.sum(axis=2, keepdims=True)
    r = rng.uniform(0.0, 1.0, (S, A))
    d = -rng.uniform(0.0, 1.0, (n_constraints, S, A))
    kernel = sp.csr_array(P.reshape(S * A, S)) if sparse else P
    p0 = np.full(S, 1.0 / S)
    unconstrained = RCMDP(kernel, r, gamma, budget, p0=p0).solve(method="pi").policy
    beta = np.empty(n_constraints)
    for k in range(n_constraints):
        single = RCMDP(kernel, r, gamma, budget, d=d[k], p0=p0)
        worst = single.robust_return(unconstrained, reward="d")
        best = p0 @ RCMDP(kernel, d[k], gamma, budget, p0=p0).solve(method="pi").v
        beta[k] = worst + tightness * (best - worst)
    if n_constraints == 1:
        return RCMDP(kernel, r, gamma, budget, d=d[0], beta=float(beta[0]), p0=p0)
    return RCMDP(kernel, r, gamma, budget, d=list(d), beta=beta, p0=p0)
