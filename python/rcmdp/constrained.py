"""Exact and near-exact solvers of the robust constrained problem
``max_pi rho_hat(pi, r)  s.t.  rho_hat(pi, d_k) >= beta_k`` (every function on its own worst case):
:meth:`rcmdp.RCMDP.solve_constrained`.

* ``method="lp"``: the nominal CMDP (budget 0), the optimum of Altman's occupancy LP (Altman
  1999), seeded by the multiplier search and found without factorising ``I - gamma P``: one
  constraint by a parametric walk on the multiplier (the policy randomises in one state),
  several by column generation in policy space (Dantzig-Wolfe: a mixture of at most K + 1
  deterministic policies). HiGHS' simplex on the LP itself (sparse matrices, column
  generation over pairs) is the fallback. The multipliers are the LP duals; the duality gap
  at them, ``gap``, certifies optimality.
* ``method="lagrangian"``: a search over the multiplier(s) with exact robust solves of
  ``r + lam . d``; every candidate's deterministic policy is evaluated exactly, ``r`` and each
  ``d_k`` on its own worst case; the best robustly feasible one is returned. Robust CMDPs lack
  strong duality in general, so this is a strong baseline, not an optimum.
* ``method="epigraph"``: EpiRC-PGS (Kitamura et al., ICLR 2025, "Near-Optimal Policy
  Identification in Robust Constrained MDPs via Epigraph Form"), exact gradients, warm-started
  from the multiplier search (so it is never worse than it), run to a tolerance.

* ``method="auto"`` (default): ``"lp"`` wherever it is exact (a nominal model: budget 0 without
  explicit bounds, or a scenario set of one kernel), else ``"epigraph"``.

s-rectangular models (``rectangular="s"``) take every method: ``"lp"`` at budget 0 (the
nominal CMDP), ``"lagrangian"`` over the optimal randomised policies of ``r + lam . d``,
``"epigraph"`` with Danskin's gradients on nature's answer to the current policy; the
weak-duality bound holds for them as for any set (nature picks one kernel for ``r + mu . d``,
and a minimum of a sum is at least the sum of the minima).

Every method returns a :class:`ConstrainedSolution` whose ``value`` and ``constraints`` are
exact robust evaluations of the returned policy (to ``tol``), each function on its own worst
case, and whose ``upper`` bounds the optimum from above (:func:`upper_bound`), so that ``gap =
upper - value`` says how far the answer may be from the best robustly feasible policy. An
infeasible problem raises :class:`InfeasibleError` with the largest robust constraint values
found.
"""

from __future__ import annotations

import inspect

from ._seams import provide_constrained_solver
from ._validate import check_count, choice, threads_value
from .algorithms.epirc import epigraph_solve, epirc
from .bounds import (  # noqa: F401  (rcmdp.constrained's names, kept)
    UpperBound,
    solve_lagrangian,
    upper_bound,
)
from .certify import (  # noqa: F401  (rcmdp.constrained's names, kept)
    CERT_TOL,
    FEASIBILITY_RTOL,
    GAP_RTOL,
    ConstrainedSolution,
    GapWarning,
    InfeasibleError,
    as_probabilities,
    best_constraint_values,
    betas,
    certify,
    constraint_keys,
    dual_bound,
    is_feasible,
    is_nominal,
    lam_arg,
    raise_infeasible,
    robust_values,
    warn_if_open,
    with_gap,
    with_upper,
)
from .multiplier_search import (  # noqa: F401  (rcmdp.constrained's names, kept)
    mixed,
    mixing_weight,
    multiplier_search,
    parametric_optimum,
    tie_point,
)
from .occupancy_lp import (  # noqa: F401  (rcmdp.constrained's names, kept)
    DUAL_TOL,
    QuietHighs,
    add_columns,
    dantzig_wolfe,
    expected_rewards,
    flow_matrix,
    highs_lp,
    occupancy_lp,
    occupancy_mixture,
    run_interruptible,
    seed_columns,
    solve_lp,
    start_basis,
)
from .scenario import ScenarioRCMDP

METHODS = ("auto", "lp", "lagrangian", "epigraph")


# -- entry point --------------------------------------------------------------------------------


def solve_constrained(model, method="auto", *, tol=1e-6, threads=None, **options):
    """See :meth:`rcmdp.RCMDP.solve_constrained`."""
    choice(method, "method", METHODS)
    threads = threads_value(threads)
    if model.n_constraints == 0:
        raise ValueError("d: solve_constrained needs a model with a constraint reward d")
    model.check_discounted()
    scenario = isinstance(model, ScenarioRCMDP)
    if method == "auto":
        method = "lp" if is_nominal(model) and not options else "epigraph"
    if scenario and method != "epigraph" and not (method == "lp" and is_nominal(model)):
        raise ValueError(
            f"method: {method!r} needs dynamic programming (an s,a-rectangular rcmdp.RCMDP); a "
            f"ScenarioRCMDP is solved by method='epigraph' (or 'lp' with one kernel)"
        )
    _check_method_options(method, options)
    if method == "lp":
        sol = solve_lp(model.scenarios[0] if scenario else model, threads)
    elif method == "lagrangian":
        sol = solve_lagrangian(model, threads=threads, tol=tol, **options)
    else:
        sol = epigraph_solve(model, tol=tol, threads=threads, **options)
    warn_if_open(sol, tol, stacklevel=4)
    return sol


provide_constrained_solver(solve_constrained)  # RCMDP.solve_constrained runs it (rcmdp._seams)


def _method_options(method: str) -> tuple:
    """The keyword options ``method`` takes besides ``tol`` and ``threads``."""
    if method == "lp":
        return ()
    if method == "lagrangian":
        return ("steps",)
    fixed = {"model", "seed", "tol", "threads", "options"}  # given by solve_constrained
    names = [*inspect.signature(epigraph_solve).parameters, *inspect.signature(epirc).parameters]
    return tuple(n for n in dict.fromkeys(names) if n not in fixed)


def _check_method_options(method: str, options: dict) -> None:
    """An option ``method`` does not take is a TypeError naming it (not Python's own
    "got an unexpected keyword argument"); ``steps`` of the multiplier search is a count."""
    accepted = _method_options(method)
    for key in options:
        if key not in accepted:
            raise TypeError(
                f"{key}: not an option of method={method!r} "
                f"(its options: {', '.join(accepted) or 'none besides tol and threads'})"
            )
    if "steps" in options:
        check_count(options["steps"], "steps")
