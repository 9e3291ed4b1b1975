"""The certified upper bound on the robust constrained optimum (:func:`upper_bound`) and the
multiplier-search solver ``method="lagrangian"`` that it certifies."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .certify import (
    ConstrainedSolution,
    certify,
    is_nominal,
    raise_infeasible,
    with_upper,
)
from .multiplier_search import multiplier_search
from .occupancy_lp import solve_lp
from .scenario import ScenarioRCMDP


@dataclass(frozen=True)
class UpperBound:
    """``upper``: no robustly feasible policy's robust return of ``r`` exceeds it;
    ``multipliers`` (K,) where it was attained (None for a scenario set); ``policies``: the
    exact solutions met on the way (LP optima of the kernels behind the bound), useful starts."""

    upper: float
    multipliers: np.ndarray | None
    policies: tuple = ()


def upper_bound(model, threads=None, cands=None) -> UpperBound:
    """An upper bound on ``max rho_hat(pi, r)`` over robustly feasible policies.

    * Nominal model: the LP's dual bound at its optimal multipliers (tight: strong duality).
    * Rectangular set: ``min_mu U(mu)``, ``U`` the weak-duality bound of :func:`dual_bound`,
      over every multiplier of the search (``cands``, run here when None) and, with one
      constraint, a golden-section refinement around the best (``U`` need not be convex under
      ambiguity, so this is a local minimum; every value is a valid bound). Loose in general:
      robust CMDPs lack strong duality (measured 2-11% above the best policy found on 6-state
      random CMDPs at budget 0.3).
    * Scenario set: ``min_k`` of the LP optimum of kernel ``k`` alone (its dual bound). A
      robustly feasible policy is feasible on every kernel, and its robust return is at most
      its return on each; this equals ``min_mu min_k max_pi rho_k(pi, r + mu . d) - mu .
      beta``, the weak-duality bound with ``min`` and ``max`` swapped.

    Raises :class:`InfeasibleError` where a kernel's LP shows that no policy is feasible.
    """
    if isinstance(model, ScenarioRCMDP):
        found = [solve_lp(m, threads) for m in model.scenarios]
        best = min(found, key=lambda sol: sol.upper)
        return UpperBound(best.upper, None, tuple(sol.policy for sol in found))
    if is_nominal(model):
        sol = solve_lp(model, threads, cands)
        return UpperBound(sol.upper, np.atleast_1d(sol.multipliers), (sol.policy,))
    cands = multiplier_search(model, threads) if cands is None else cands
    if model.n_constraints == 1:
        _refine_one(cands)
    upper, lam = cands.upper
    return UpperBound(upper, lam)


def _refine_one(cands, rounds: int = 24) -> None:
    """K = 1: golden-section search on ``U(lam)`` in the bracket of the search's best
    multiplier (its neighbours among the multipliers met)."""
    met = np.array(sorted(cands.bounds))
    if met.size < 2:
        return
    i = int(np.argmin([cands.bounds[lam] for lam in met]))
    a, b = met[max(i - 1, 0)], met[min(i + 1, met.size - 1)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = b - ratio * (b - a), a + ratio * (b - a)
    f1, f2 = cands.bound_at(x1), cands.bound_at(x2)
    for _ in range(rounds):
        if b - a <= 1e-9 * max(1.0, b):
            break
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - ratio * (b - a)
            f1 = cands.bound_at(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + ratio * (b - a)
            f2 = cands.bound_at(x2)


def solve_lagrangian(model, steps=60, threads=None, tol=0.0) -> ConstrainedSolution:
    """The best robustly feasible deterministic policy of the multiplier search, with the
    search's weak-duality bound (:func:`upper_bound`) as its certificate."""
    cands = multiplier_search(model, threads, steps)
    if cands.best is None:
        raise_infeasible(model, threads, cands.least_violating[1], deterministic=True)
    bound = upper_bound(model, threads, cands)
    _, policy, lam = cands.best  # the refinement may have met a better one
    sol = certify(model, policy, "lagrangian", lam, len(cands.seen), threads)
    return with_upper(sol, bound.upper, tol)
