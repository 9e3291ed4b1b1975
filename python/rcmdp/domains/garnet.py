"""Random constrained MDPs ("garnets"): dense or sparse kernels, one or several constraints whose
thresholds are active and robustly feasible by construction, and Kitamura et al.'s finite
scenario-set garnet (:func:`kitamura_garnet`). Used to choose and check the
learning algorithms' defaults (``benches/bench_algorithms.py --only defaults``) and in tests."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..model import RCMDP
from ..scenario import ScenarioRCMDP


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

    Rows of the kernel are Dirichlet(0.5) over all states (dense) or Dirichlet(0.5) over
    ``branching`` distinct random next states (``sparse=True``: a CSR kernel, built without a
    dense array, so large ``S`` works). Each threshold ``beta_k`` lies ``tightness`` of
    the way from the robust constraint value of the robust reward-optimal policy to the best
    robust value of ``d_k`` alone: with ``0 < tightness < 1`` every constraint is feasible on
    its own and active. With several constraints (returned as a list, ``beta`` (K,)) the joint
    problem can still be infeasible for large ``tightness``. ``p0`` is uniform.
    """
    rng = np.random.default_rng(seed)
    S, A = n_states, n_actions
    if sparse:  # built row by row in CSR form: memory O(S A branching), never O(S^2 A)
        b = max(1, min(branching, S))
        if S <= 4096:
            cols = np.sort(np.argsort(rng.random((S * A, S)), axis=1)[:, :b], axis=1)
        else:  # b distinct states a row: redraw the (rare) rows with a repeat
            cols = np.sort(rng.integers(0, S, (S * A, b)), axis=1)
            while (bad := np.flatnonzero((np.diff(cols, axis=1) == 0).any(axis=1))).size:
                cols[bad] = np.sort(rng.integers(0, S, (bad.size, b)), axis=1)
        vals = rng.dirichlet(np.full(b, 0.5), size=S * A)
        kernel = sp.csr_array((vals.ravel(), cols.ravel(), np.arange(0, S * A * b + 1, b)),
                              shape=(S * A, S))  # fmt: skip
    else:
        kernel = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    r = rng.uniform(0.0, 1.0, (S, A))
    d = -rng.uniform(0.0, 1.0, (n_constraints, S, A))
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


def kitamura_garnet(
    n_states: int = 7,
    n_actions: int = 4,
    *,
    n_constraints: int = 5,
    n_models: int = 5,
    gamma: float = 0.995,
    slack: float = 1.01,
    seed: int = 0,
) -> ScenarioRCMDP:
    """The finite-scenario garnet benchmark of Kitamura et al. (ICLR 2025, "Near-Optimal Policy
    Identification in Robust Constrained MDPs via Epigraph Form", section 7), in rewards form.

    ``n_constraints + 1`` cost functions ``c_0 .. c_J`` (S, A) whose entries are 1 with
    probability 0.9 and 0 otherwise; ``r = -c_0`` and ``d_j = -c_j``; ``p0 ~ Dirichlet(0.5)``;
    ``n_models`` kernels whose rows are ``Dirichlet(0.1)``; thresholds ``beta_j = slack *
    rho_hat(pi_0, d_j)``, ``pi_0`` a random policy with ``Dirichlet(0.2)`` rows and ``rho_hat``
    the minimum over the scenarios (the authors' "1.01 times the worst-case cost" of ``pi_0``):
    ``pi_0`` meets every constraint strictly (where its cost is positive), so the problem is
    feasible. The authors draw with JAX's generator: this matches their construction and
    statistics, not their instances. Returns a :class:`rcmdp.ScenarioRCMDP` (``beta`` (J,)).
    """
    rng = np.random.default_rng(seed)
    S, A, J = n_states, n_actions, n_constraints
    costs = (rng.random((J + 1, S, A)) < 0.9).astype(np.float64)
    p0 = rng.dirichlet(np.full(S, 0.5))
    kernels = [rng.dirichlet(np.full(S, 0.1), size=(S, A)) for _ in range(n_models)]
    for P in kernels:  # Dirichlet(0.1) rows can underflow to exact zeros: renormalise
        P /= P.sum(axis=2, keepdims=True)
    pi0 = rng.dirichlet(np.full(A, 0.2), size=S)
    d = list(-costs[1:])
    probe = ScenarioRCMDP(kernels, -costs[0], gamma, d=d, beta=np.zeros(J), p0=p0)
    beta = slack * probe.robust_return(pi0, reward="d")
    return ScenarioRCMDP(kernels, -costs[0], gamma, d=d, beta=beta, p0=p0)
