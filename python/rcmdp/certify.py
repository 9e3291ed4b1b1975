"""Certificates of the robust constrained problem's answers: a policy's exact robust values
(each function on its own worst case), feasibility, :class:`ConstrainedSolution` and its
``upper`` / ``gap``, the weak-duality bound ``U(lam)`` of one multiplier (:func:`dual_bound`),
:class:`GapWarning` and :class:`InfeasibleError`."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from ._repr import fields_repr
from .scenario import ScenarioRCMDP

#: Accuracy of every robust evaluation behind a certificate.
CERT_TOL = 1e-9


#: Relative slack on a constraint below which a policy still counts as feasible (rounding of
#: the LP and of the evaluations; far below the 1% a user would notice).
FEASIBILITY_RTOL = 1e-6


#: Relative duality gap up to which the parametric walk's answer counts as the LP optimum.
GAP_RTOL = 1e-8


class GapWarning(UserWarning):
    """A constrained answer whose certified gap ``upper - value`` stayed above the requested
    tolerance: the policy is feasible, but it may be up to ``gap`` below the optimum (under
    ambiguity the bound itself can be loose: see :func:`upper_bound`)."""

    def __init__(self, message: str):
        super().__init__(message)


class InfeasibleError(ValueError):
    """No policy found that meets every robust constraint; ``best`` (K,) holds the largest
    robust value of each constraint any policy reached (each maximised on its own)."""

    def __init__(self, message: str, best: np.ndarray):
        super().__init__(message)
        self.best = best


@dataclass(frozen=True)
class ConstrainedSolution:
    """Result of :meth:`rcmdp.RCMDP.solve_constrained`.

    ``policy`` (S, A) probabilities; ``value`` its robust return of ``r`` and ``constraints``
    its robust returns of every ``d_k``, each on its own worst case (exact evaluations to
    ``tol``); ``beta`` the thresholds; ``feasible`` whether every constraint holds (within
    a relative 1e-6, :data:`FEASIBILITY_RTOL`); ``multipliers`` the LP duals (``"lp"``) or
    the multiplier of the returned policy (``"lagrangian"``), None for ``"epigraph"``; ``v_r``
    (S,) and ``v_d`` the robust values behind ``value`` and ``constraints``.

    Shapes follow the model's ``beta``: with one constraint given as one array,
    ``constraints``, ``beta`` and ``multipliers`` are floats and ``v_d`` is (S,); with several
    (``d`` a list or a stacked array, :attr:`rcmdp.RCMDP.several_constraints`) they are (K,)
    arrays and ``v_d`` is (K, S).

    The certificate: ``upper`` is an upper bound on the best robust return of ``r`` over all
    robustly feasible policies (:func:`upper_bound`: the LP's dual bound on a nominal model,
    weak duality by robust dynamic programming on a rectangular set, the best scenario's LP on
    a scenario set), and ``gap = upper - value >= 0`` how far this answer may be from the
    optimum; ``converged`` says whether ``gap <= tol * max(1, |value|)`` for the ``tol`` the
    solve was asked for (when not, a :class:`GapWarning` was issued).
    """

    policy: np.ndarray
    value: float
    constraints: np.ndarray
    beta: np.ndarray
    feasible: bool
    multipliers: np.ndarray | None
    method: str
    v_r: np.ndarray
    v_d: np.ndarray
    tol: float
    iterations: int
    upper: float = np.inf
    gap: float = np.inf
    converged: bool = False

    @property
    def violation(self) -> float:
        """``max_k (beta_k - constraints_k)``, clipped at 0."""
        return float(max(0.0, np.max(np.subtract(self.beta, self.constraints))))

    def __repr__(self) -> str:
        S, A = self.policy.shape
        return fields_repr(
            "ConstrainedSolution", method=self.method, S=S, A=A, feasible=self.feasible,
            value=self.value, constraints=self.constraints, beta=self.beta,
            multipliers=self.multipliers, iterations=self.iterations, upper=self.upper,
            gap=self.gap, converged=self.converged,
        )  # fmt: skip


# -- shared pieces --------------------------------------------------------------------------------


def betas(model) -> np.ndarray:
    return np.atleast_1d(np.asarray(model.beta, dtype=np.float64))


def constraint_keys(model) -> list:
    return [("d", k) for k in range(model.n_constraints)]


def lam_arg(model, lam: np.ndarray):
    """The model's own multiplier type: a float (one constraint as one array) or (K,)."""
    return lam if model.several_constraints else float(lam[0])


def own_shape(model, per_constraint):
    """``per_constraint`` ((K,) values or (K, S) rows) in the model's own shape: its first
    entry when the model has one constraint given as one array, else unchanged."""
    if per_constraint is None or model.several_constraints:
        return per_constraint
    first = np.asarray(per_constraint)[0]
    return float(first) if first.ndim == 0 else first


def as_probabilities(model, policy) -> np.ndarray:
    policy = np.asarray(policy)
    if policy.ndim == 2:
        return policy
    pi = np.zeros((model.n_states, model.n_actions))
    pi[np.arange(model.n_states), policy] = 1.0
    return pi


def robust_values(model, policy, tol=CERT_TOL, threads=None):
    """``(v_r (S,), v_d (K, S))``: exact robust values, each function on its own worst case."""
    v_r = model.evaluate(policy, reward="r", tol=tol, threads=threads)
    v_d = np.stack([model.evaluate(policy, reward=key, tol=tol, threads=threads)
                    for key in constraint_keys(model)])  # fmt: skip
    return v_r, v_d


def is_feasible(constraints, beta) -> bool:
    return bool(np.all(constraints >= beta - FEASIBILITY_RTOL * np.maximum(1.0, np.abs(beta))))


def certify(model, policy, method, multipliers, iterations, threads=None, tol=CERT_TOL):
    """A :class:`ConstrainedSolution` whose values are exact robust evaluations of ``policy``."""
    pi = as_probabilities(model, policy)
    v_r, v_d = robust_values(model, pi, tol, threads)
    beta = betas(model)
    constraints = v_d @ model.p0
    return ConstrainedSolution(
        policy=pi, value=float(model.p0 @ v_r), constraints=own_shape(model, constraints),
        beta=own_shape(model, beta), feasible=is_feasible(constraints, beta),
        multipliers=own_shape(model, None if multipliers is None else np.atleast_1d(multipliers)),
        method=method, v_r=v_r, v_d=own_shape(model, v_d), tol=tol, iterations=int(iterations),
    )  # fmt: skip


def best_constraint_values(model, threads=None) -> np.ndarray:
    """``max_pi rho_hat(pi, d_k)`` for every k: exact robust solves of each ``d_k`` alone
    (deterministic policies suffice for s,a-rectangular sets; s-rectangular solves return the
    optimal randomised policy)."""
    best = []
    for key in constraint_keys(model):
        policy = model.solve(reward=key, tol=CERT_TOL, method="pi", threads=threads).policy
        best.append(model.robust_return(policy, reward=key, tol=CERT_TOL, threads=threads))
    return np.array(best)


def _scenario_constraint_bounds(model, threads=None) -> np.ndarray:
    """``min_k max_pi rho_k(pi, d_j)`` for every j on a scenario set: each constraint solved
    exactly on each scenario, the smallest; an upper bound on its robust maximum."""
    return np.min([best_constraint_values(m, threads) for m in model.scenarios], axis=0)


def raise_infeasible(model, threads=None, found=None, deterministic=False):
    beta = betas(model)
    if isinstance(model, ScenarioRCMDP):
        best = _scenario_constraint_bounds(model, threads)
        found_text = "" if found is None else (
            f"; the least violating policy found has constraint values "
            f"{np.array2string(found, precision=6, separator=', ')}")  # fmt: skip
        bounds = ", ".join(
            f"d[{k}]: {b:.6g} (beta {t:.6g})" for k, (b, t) in enumerate(zip(best, beta))
        )
        reason = ("some constraint cannot be met by any policy" if np.any(best < beta) else
                  "no policy found meets every constraint")  # fmt: skip
        raise InfeasibleError(
            f"beta: the robust constrained problem is infeasible ({reason}); upper bounds on "
            f"each constraint's robust value (min over scenarios of its maximum): "
            f"{bounds}{found_text}",
            best,
        )
    best = best_constraint_values(model, threads)
    alone = ", ".join(f"d[{k}]: {b:.6g} (beta {t:.6g})" for k, (b, t) in enumerate(zip(best, beta)))
    detail = ""
    if found is not None:
        detail = (f"; the least violating policy found has constraint values "
                  f"{np.array2string(found, precision=6, separator=', ')}")  # fmt: skip
    if np.all(best >= beta) and deterministic and getattr(model, "rectangular", None) == "s":
        raise InfeasibleError(
            f"beta: no policy of method='lagrangian' (the multiplier search's optimal policies of "
            f"r + lam . d) meets every robust constraint; this does not prove the problem "
            f"infeasible, since other randomised policies may meet them: use the default method "
            f"(solve_constrained()). The largest robust constraint values, each maximised alone: "
            f"{alone}{detail}",
            best,
        )
    if np.all(best >= beta) and deterministic:
        raise InfeasibleError(
            f"beta: no deterministic policy of method='lagrangian' (the multiplier search) meets "
            f"every robust constraint; this does not prove the problem infeasible, since a "
            f"randomised policy may meet them: use the default method (solve_constrained()), "
            f"which searches randomised policies. The largest robust constraint values, each "
            f"maximised alone: {alone}{detail}",
            best,
        )
    if np.all(best >= beta):
        reason = "each constraint can be met alone, but no policy found meets them together"
    else:
        reason = "some constraint cannot be met by any policy"
    raise InfeasibleError(
        f"beta: the robust constrained problem is infeasible ({reason}); the largest robust "
        f"constraint values, each maximised alone: {alone}{detail}",
        best,
    )


def dual_bound(model, multipliers: np.ndarray, threads=None) -> float:
    """The weak-duality bound ``U(mu) = max_pi rho_hat(pi, r + mu . d) - mu . beta`` for any
    ``mu >= 0``, one exact robust solve of ``r + mu . d`` (plus its accuracy ``CERT_TOL``, so
    that the bound holds): on a nominal model the Lagrangian dual function, on a rectangular
    set an upper bound too, since ``min_P (r + mu . d) >= min_P r + mu . min_P d`` gives, for
    every robustly feasible ``pi``, ``rho_hat(pi, r) <= rho_hat(pi, r) + mu . (rho_hat(pi, d) -
    beta) <= rho_hat(pi, r + mu . d) - mu . beta <= U(mu)``."""
    multipliers = np.atleast_1d(np.asarray(multipliers, dtype=np.float64))
    v = model.solve(lam=lam_arg(model, multipliers), method="pi", tol=CERT_TOL,
                    threads=threads).v  # fmt: skip
    return float(model.p0 @ v) + CERT_TOL - float(multipliers @ betas(model))


def with_upper(sol: ConstrainedSolution, upper: float, tol: float = 0.0) -> ConstrainedSolution:
    """``sol`` with the certificate ``upper`` (never below the value it certifies: a value
    above the bound is rounding of the evaluations, at most ``CERT_TOL`` each), ``gap`` and
    ``converged`` (``gap <= tol * max(1, |value|)``)."""
    upper = max(float(upper), sol.value)
    gap = upper - sol.value
    return replace(sol, upper=upper, gap=gap,
                   converged=bool(gap <= tol * max(1.0, abs(sol.value))))  # fmt: skip


def with_gap(model, sol: ConstrainedSolution, threads=None) -> ConstrainedSolution:
    """The LP's answer with its dual bound at its own multipliers as ``upper``."""
    return with_upper(sol, dual_bound(model, sol.multipliers, threads))


def warn_if_open(sol: ConstrainedSolution, tol: float, stacklevel: int = 3) -> None:
    """A :class:`GapWarning` when the certificate did not close to ``tol``."""
    if not sol.converged:
        warnings.warn(
            f"solve_constrained: the certified gap stayed open: value {sol.value:.8g}, upper "
            f"bound {sol.upper:.8g} (gap {sol.gap:.3g}, {100 * sol.gap / max(1.0, abs(sol.value)):.3g}% "
            f"of |value|, asked for tol={tol:g}); the policy is feasible but may be up to the gap "
            f"below the optimum (under ambiguity the weak-duality bound itself can be loose)",
            GapWarning,
            stacklevel=stacklevel,
        )


def is_nominal(model) -> bool:
    """Whether ``model`` is a plain CMDP that Altman's LP solves exactly: budget 0 without
    explicit bounds (nor a penalised KL nature), or a scenario set of one kernel."""
    if isinstance(model, ScenarioRCMDP):
        return model.n_scenarios == 1
    if getattr(model, "ambiguity", None) == "kl_penalty":
        return False  # a temperature of 0 is the plain minimum, not the nominal kernel
    return bool(np.all(model.budget_array() == 0.0)) and getattr(model, "bounds", None) is None
