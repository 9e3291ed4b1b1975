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

Every method returns a :class:`ConstrainedSolution` whose ``value`` and ``constraints`` are
exact robust evaluations of the returned policy (to ``tol``), each function on its own worst
case, and whose ``upper`` bounds the optimum from above (:func:`upper_bound`), so that ``gap =
upper - value`` says how far the answer may be from the best robustly feasible policy. An
infeasible problem raises :class:`InfeasibleError` with the largest robust constraint values
found.
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import dataclass, replace

import highspy
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

METHODS = ("auto", "lp", "lagrangian", "epigraph")
#: Accuracy of every robust evaluation behind a certificate.
CERT_TOL = 1e-9
#: Relative slack on a constraint below which a policy still counts as feasible (rounding of
#: the LP and of the evaluations; far below the 1% a user would notice).
FEASIBILITY_RTOL = 1e-6
#: Reduced cost below which a pair enters the LP (HiGHS' dual feasibility tolerance).
DUAL_TOL = 1e-7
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
    (K,) its robust returns of every ``d_k``, each on its own worst case (exact evaluations to
    ``tol``); ``beta`` (K,) the thresholds; ``feasible`` whether every constraint holds (within
    a relative 1e-6, :data:`FEASIBILITY_RTOL`); ``multipliers`` (K,) the LP duals (``"lp"``) or
    the multiplier of the returned policy (``"lagrangian"``), None for ``"epigraph"``; ``v_r``
    (S,) and ``v_d`` (K, S) the robust values behind ``value`` and ``constraints``.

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
        return float(max(0.0, np.max(self.beta - self.constraints)))

    def __repr__(self) -> str:
        from ._repr import fields_repr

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
    return lam if model._d_vector else float(lam[0])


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
        policy=pi, value=float(model.p0 @ v_r), constraints=constraints, beta=beta,
        feasible=is_feasible(constraints, beta), multipliers=multipliers, method=method,
        v_r=v_r, v_d=v_d, tol=tol, iterations=int(iterations),
    )  # fmt: skip


def best_constraint_values(model, threads=None) -> np.ndarray:
    """``max_pi rho_hat(pi, d_k)`` for every k: exact robust solves of each ``d_k`` alone
    (deterministic policies suffice for s,a-rectangular sets)."""
    best = []
    for key in constraint_keys(model):
        core, w_r, w_d = model._target(0.0 if not model._d_vector else np.zeros(
            model.n_constraints), key)  # fmt: skip
        v, policy, *_ = core.solve(w_r, w_d, CERT_TOL, "pi", None, threads)
        best.append(model.robust_return(policy.astype(np.int64), reward=key, tol=CERT_TOL,
                                        threads=threads))  # fmt: skip
    return np.array(best)


def _scenario_constraint_bounds(model, threads=None) -> np.ndarray:
    """``min_k max_pi rho_k(pi, d_j)`` for every j on a scenario set: each constraint solved
    exactly on each scenario, the smallest; an upper bound on its robust maximum."""
    return np.min([best_constraint_values(m, threads) for m in model.scenarios], axis=0)


def raise_infeasible(model, threads=None, found=None, deterministic=False):
    from .scenario import ScenarioRCMDP

    beta = betas(model)
    if isinstance(model, ScenarioRCMDP):
        best = _scenario_constraint_bounds(model, threads)
        found_text = "" if found is None else (
            f"; the least violating policy found has constraint values "
            f"{np.array2string(found, precision=6, separator=', ')}")  # fmt: skip
        bounds = ", ".join(f"d[{k}]: {b:.6g} (beta {t:.6g})" for k, (b, t) in enumerate(zip(best, beta)))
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


# -- method="lp": Altman's occupancy LP ---------------------------------------------------------


def expected_rewards(nominal, key) -> np.ndarray:
    """(S, A) expected one-step rewards under the nominal kernel (the core's q of v = 0, which
    folds in per-transition rewards and shaping)."""
    lam = np.zeros(nominal.n_constraints) if nominal._d_vector else 0.0
    return nominal.q(np.zeros(nominal.n_states), lam=lam, reward=key)


def flow_matrix(model) -> sp.csr_array:
    """``E x = p0``: ``sum_a x(s', a) - gamma sum_{s,a} P(s'|s,a) x(s,a)``, sparse (S, S*A)."""
    S, A = model.n_states, model.n_actions
    P = model._csr if model.is_sparse else sp.csr_array(model.P.reshape(S * A, S))
    own = sp.csr_array((np.ones(S * A), (np.repeat(np.arange(S), A), np.arange(S * A))),
                       shape=(S, S * A))  # fmt: skip
    return sp.csr_array(own - model.gamma * P.T)


class QuietHighs(highspy.Highs):
    """``highspy.Highs`` without its banner: the wrapper's constructor logs it while enabling
    the callbacks (which cancelling on Ctrl-C needs), so logging is switched off first."""

    def enableCallbacks(self):
        self.setOptionValue("output_flag", False)
        return super().enableCallbacks()


def occupancy_lp(model):
    """Altman's LP as ``(cost, M, row_lower, row_upper)``: ``min cost . x`` over occupancies
    ``x >= 0`` (S*A,) with the flow rows ``E x = p0`` and the constraint rows ``D x >= beta``;
    ``M`` (S + K, S*A) is column-compressed."""
    r = expected_rewards(model, "r").ravel()
    D = np.stack([expected_rewards(model, key).ravel() for key in constraint_keys(model)])
    beta = betas(model)
    M = sp.csc_array(sp.vstack([flow_matrix(model), sp.csr_array(D)]))
    lower = np.concatenate([model.p0, beta])
    upper = np.concatenate([model.p0, np.full(beta.size, np.inf)])
    return -r, M, lower, upper


def add_columns(h: highspy.Highs, cost, M, cols: np.ndarray) -> None:
    block = M[:, cols]
    h.addCols(cols.size, cost[cols], np.zeros(cols.size), np.full(cols.size, np.inf),
              block.nnz, block.indptr[:-1], block.indices, block.data)  # fmt: skip


def run_interruptible(h: highspy.Highs) -> None:
    """``h.run()`` in HiGHS' own thread, so that Ctrl-C cancels the solve and is raised here
    (a plain ``run()`` holds the interpreter until HiGHS returns)."""
    h.HandleUserInterrupt = True
    thread = h.startSolve()
    try:
        while not h.wait(0.1)[0]:
            pass
    except KeyboardInterrupt:
        h.cancelSolve()
        while not h.wait(0.1)[0]:
            pass
        raise
    finally:
        thread.join()


def seed_columns(cands, S: int, A: int, first: np.ndarray) -> np.ndarray:
    """``first``, then the pairs ``(s, pi(s))`` of every deterministic policy the multiplier
    search met: the restricted LP's columns, each once, in that order."""
    order = [first] + [np.arange(S) * A + np.asarray(pi, dtype=np.int64) for pi in cands.policies]
    _, at = np.unique(np.concatenate(order), return_index=True)
    return np.concatenate(order)[np.sort(at)]


def tie_point(model, policy: np.ndarray, lam: float):
    """K = 1: where ``policy``, optimal for ``r + lam d``, stops being optimal as the
    multiplier falls (parametric programming on ``lam``): its advantages are linear in the
    multiplier, ``gain_r + lam' (-loss_d)``, so the first pair to tie is the one with the
    largest ``lam_tie = gain_r / loss_d`` at most ``lam``. Returns ``(flat pair, lam_tie)``, or
    None when no pair trades ``d`` for ``r``."""
    s = np.arange(model.n_states)
    key = constraint_keys(model)[0]
    qr = model.q(model.evaluate(policy, reward="r", tol=CERT_TOL), reward="r")
    qd = model.q(model.evaluate(policy, reward=key, tol=CERT_TOL), reward=key)
    gain_r = qr - qr[s, policy][:, None]
    loss_d = qd[s, policy][:, None] - qd
    scale = max(float(np.abs(qr).max()), float(np.abs(qd).max()), 1.0) * 1e-12
    usable = (gain_r > scale) & (loss_d > scale)
    lam_tie = np.where(usable, gain_r / np.where(usable, loss_d, 1.0), -np.inf)
    lam_tie[lam_tie > lam * (1.0 + 1e-6)] = -np.inf
    best = int(np.argmax(lam_tie))
    return (best, float(lam_tie.flat[best])) if np.isfinite(lam_tie.flat[best]) else None


def mixed(model, policy: np.ndarray, s: int, a: int, q: float) -> np.ndarray:
    """``policy`` (S,) as probabilities, with action ``a`` taken with probability ``q`` in
    state ``s``."""
    pi = as_probabilities(model, policy).copy()
    pi[s, policy[s]] = 1.0 - q
    pi[s, a] += q
    return pi


def mixing_weight(model, policy, s: int, a: int, beta: float) -> float:
    """The ``q`` at which the policy mixing ``a`` into state ``s`` meets ``rho(d) = beta``.
    Mixing in one state is a rank-one change of ``I - gamma P_pi``, so ``rho(d)`` is a
    linear-fractional function ``(d0 + b q) / (1 + c q)`` of ``q``: three evaluations fix it."""
    key = constraint_keys(model)[0]
    d0, dh, d1 = (float(model.robust_return(mixed(model, policy, s, a, q), reward=key,
                                            tol=CERT_TOL)) for q in (0.0, 0.5, 1.0))  # fmt: skip
    c = (2.0 * dh - d0 - d1) / (d1 - dh)
    b = d1 * (1.0 + c) - d0
    return float(np.clip((beta - d0) / (b - beta * c), 0.0, 1.0))


def parametric_optimum(model, cands, threads=None, max_steps: int = 64):
    """K = 1, without an LP factorisation: the optimum of Altman's LP mixes, in one state, two
    deterministic policies that are both optimal for ``r + lam* d`` (Altman 1999; Beutler &
    Ross 1985). From the search's best feasible policy (optimal for ``r + lam d``) the walk
    lowers the multiplier to each tie point, switching the tying pair while the switched
    policy stays feasible; at the first switch that breaks the constraint, the two policies
    are mixed in that state to meet it exactly. Returns ``(policy (S, A), [lam])``, or None
    when the walk does not close in ``max_steps``."""
    _, policy, lam = cands.best
    lam = float(lam[0])
    if lam == 0.0:  # the reward-optimal policy is feasible: the constraint does not bind
        return as_probabilities(model, policy), np.zeros(1)
    key, beta = constraint_keys(model)[0], float(betas(model)[0])
    policy = np.asarray(policy, dtype=np.int64)
    for _ in range(max_steps):
        tie = tie_point(model, policy, lam)
        if tie is None:
            return None
        (s, a), lam = divmod(tie[0], model.n_actions), tie[1]
        switched = policy.copy()
        switched[s] = a
        if float(model.robust_return(switched, reward=key, tol=CERT_TOL)) >= beta:
            policy = switched  # still feasible and better in r: walk on
            continue
        return mixed(model, policy, s, a, mixing_weight(model, policy, s, a, beta)), np.array([lam])
    return None


def dual_bound(model, multipliers: np.ndarray, threads=None) -> float:
    """The weak-duality bound ``U(mu) = max_pi rho_hat(pi, r + mu . d) - mu . beta`` for any
    ``mu >= 0``, one exact robust solve of ``r + mu . d`` (plus its accuracy ``CERT_TOL``, so
    that the bound holds): on a nominal model the Lagrangian dual function, on a rectangular
    set an upper bound too, since ``min_P (r + mu . d) >= min_P r + mu . min_P d`` gives, for
    every robustly feasible ``pi``, ``rho_hat(pi, r) <= rho_hat(pi, r) + mu . (rho_hat(pi, d) -
    beta) <= rho_hat(pi, r + mu . d) - mu . beta <= U(mu)``."""
    v = model.solve(lam=lam_arg(model, multipliers), method="pi", tol=CERT_TOL,
                    threads=threads).v  # fmt: skip
    return float(model.p0 @ v) + CERT_TOL - float(multipliers @ betas(model))


def start_basis(n_cols: int, n_basic_cols: int, S: int, K: int) -> highspy.HighsBasis:
    """The first ``n_basic_cols`` columns basic, the flow rows at their bound, and as many
    constraint slacks basic as the basis still needs (all K when ``n_basic_cols = S``)."""
    status = highspy.HighsBasisStatus
    basis = highspy.HighsBasis()
    basis.col_status = [status.kBasic] * n_basic_cols + [status.kLower] * (n_cols - n_basic_cols)
    slack = S + K - n_basic_cols
    basis.row_status = [status.kLower] * (S + K - slack) + [status.kBasic] * slack
    basis.valid = True
    return basis


def solve_lp(model, threads=None, cands=None) -> ConstrainedSolution:
    """The nominal CMDP's optimum (Altman's LP), seeded by the multiplier search: with one
    constraint by the parametric walk (:func:`parametric_optimum`), else, or when the walk does
    not close, by policy-space column generation (:func:`dantzig_wolfe`); neither factorises,
    so any size the solves handle. HiGHS on the LP itself (:func:`highs_lp`) is the fallback.
    Every answer carries its certificate of optimality, ``gap``: the dual bound at the
    returned multipliers minus the value (0 up to the solves' accuracy at the optimum)."""
    if np.any(model.budget_array() != 0.0):
        raise ValueError(
            "method: 'lp' solves the nominal CMDP (budget 0); this model's budget is positive: "
            "use method='epigraph' or method='lagrangian'"
        )
    if getattr(model, "bounds", None) is not None:
        raise ValueError(
            "method: 'lp' solves the nominal CMDP; this model is robust (explicit bounds): "
            "use method='epigraph' or method='lagrangian'"
        )
    cands = multiplier_search(model, threads) if cands is None else cands
    routes = [dantzig_wolfe] if model.n_constraints > 1 else [parametric_optimum, dantzig_wolfe]
    for route in routes if cands.best is not None else []:
        found = route(model, cands, threads=threads)
        if found is not None:
            policy, multipliers = found
            sol = with_gap(model, certify(model, policy, "lp", multipliers, len(cands.seen),
                                          threads), threads)  # fmt: skip
            if sol.feasible and sol.gap <= GAP_RTOL * max(1.0, abs(sol.value)):
                return replace(sol, converged=True)
    sol = with_gap(model, highs_lp(model, cands, threads), threads)
    return replace(sol, converged=bool(sol.gap <= GAP_RTOL * max(1.0, abs(sol.value))))


def dantzig_wolfe(model, cands, threads=None, max_rounds: int = 200):
    """Altman's LP by column generation in policy space (Dantzig-Wolfe): the master LP mixes
    deterministic policies, ``max sum_j alpha_j R_j`` s.t. ``sum_j alpha_j D_j >= beta``,
    ``sum_j alpha_j = 1`` (a mixture's occupancy is the mixture of theirs), over the policies
    the multiplier search met; its duals ``mu`` price a new policy, the exact solve of
    ``r + mu . d``, whose dual bound ``max_pi rho(r + mu . d) - mu . beta`` closes the gap or
    whose policy joins the master. No factorisation of ``I - gamma P``: any K, any size the
    solves handle. The optimum mixes at most K + 1 policies; their occupancies (the core's,
    :meth:`RCMDP.policy_gradient`) give the stationary policy. Returns ``(policy (S, A),
    mu)``, or None when the master has no feasible mixture or the gap stays open."""
    beta = betas(model)
    policies = list(cands.policies)
    returns = [cands.seen[pi.tobytes()] for pi in policies]
    for _ in range(max_rounds):
        R = np.array([value for value, _ in returns])
        D = np.array([constraints for _, constraints in returns])
        res = linprog(-R, A_ub=-D.T, b_ub=-beta, A_eq=np.ones((1, R.size)), b_eq=[1.0],
                      bounds=(0, None), method="highs")  # fmt: skip
        if res.status != 0:
            return None
        mu = np.maximum(-np.asarray(res.ineqlin.marginals), 0.0)
        sol = model.solve(lam=lam_arg(model, mu), method="pi", tol=CERT_TOL, threads=threads)
        bound = float(model.p0 @ sol.v - mu @ beta)
        if bound + res.fun <= GAP_RTOL * max(1.0, abs(res.fun)):
            return occupancy_mixture(model, policies, res.x), mu
        if any(np.array_equal(pi, sol.policy) for pi in policies):
            return None  # priced a policy already in the master: rounding keeps the gap open
        v_r, v_d = robust_values(model, sol.policy, CERT_TOL, threads)
        policies.append(sol.policy)
        returns.append((float(model.p0 @ v_r), v_d @ model.p0))
    return None


def occupancy_mixture(model, policies, alpha) -> np.ndarray:
    """The stationary policy whose occupancy is ``sum_j alpha_j x_j`` (Altman 1999)."""
    S, A = model.n_states, model.n_actions
    x = np.zeros((S, A))
    for pi, weight in zip(policies, alpha):
        if weight > 0:
            occupancy = model.policy_gradient(as_probabilities(model, pi), reward="r",
                                              nature="nominal", tol=CERT_TOL).occupancy  # fmt: skip
            x[np.arange(S), pi] += weight * occupancy
    mass = x.sum(axis=1, keepdims=True)
    return np.where(mass > 0, x / np.where(mass > 0, mass, 1.0), as_probabilities(model, policies[0]))


def with_gap(model, sol: ConstrainedSolution, threads=None) -> ConstrainedSolution:
    """The LP's answer with its dual bound at its own multipliers as ``upper``."""
    return with_upper(sol, dual_bound(model, sol.multipliers, threads))


def with_upper(sol: ConstrainedSolution, upper: float, tol: float = 0.0) -> ConstrainedSolution:
    """``sol`` with the certificate ``upper`` (never below the value it certifies: a value
    above the bound is rounding of the evaluations, at most ``CERT_TOL`` each), ``gap`` and
    ``converged`` (``gap <= tol * max(1, |value|)``)."""
    upper = max(float(upper), sol.value)
    gap = upper - sol.value
    return replace(sol, upper=upper, gap=gap,
                   converged=bool(gap <= tol * max(1.0, abs(sol.value))))  # fmt: skip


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


@dataclass(frozen=True)
class UpperBound:
    """``upper``: no robustly feasible policy's robust return of ``r`` exceeds it;
    ``multipliers`` (K,) where it was attained (None for a scenario set); ``policies``: the
    exact solutions met on the way (LP optima of the kernels behind the bound), useful starts."""

    upper: float
    multipliers: np.ndarray | None
    policies: tuple = ()


def is_nominal(model) -> bool:
    """Whether ``model`` is a plain CMDP that Altman's LP solves exactly: budget 0 without
    explicit bounds, or a scenario set of one kernel."""
    from .scenario import ScenarioRCMDP

    if isinstance(model, ScenarioRCMDP):
        return model.n_scenarios == 1
    return bool(np.all(model.budget_array() == 0.0)) and getattr(model, "bounds", None) is None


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
    from .scenario import ScenarioRCMDP

    if isinstance(model, ScenarioRCMDP):
        found = [solve_lp(m, threads) for m in model.scenarios]
        best = min(found, key=lambda sol: sol.upper)
        return UpperBound(best.upper, None, tuple(sol.policy for sol in found))
    if is_nominal(model):
        sol = solve_lp(model, threads, cands)
        return UpperBound(sol.upper, sol.multipliers, (sol.policy,))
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


def highs_lp(model, cands, threads=None) -> ConstrainedSolution:
    """Altman's LP by HiGHS' simplex with column generation: the restricted LP over the pairs
    of the multiplier search's policies, started from the best feasible one's basis (with its
    tying pair, :func:`tie_point`, when one constraint binds), then every pair whose reduced
    cost under the duals is negative is added, until none is: the full LP's optimality
    conditions, checked on all S*A pairs. Cold, HiGHS does not finish at S A = 10^5
    (benches/RESULTS.md); warm, it still factorises bases of ``I - gamma P_pi``, which fill in
    on random kernels of that size."""
    S, A = model.n_states, model.n_actions
    cost, M, lower, upper = occupancy_lp(model)
    h = QuietHighs()
    h.setOptionValue("small_matrix_value", 1e-12)  # keep tiny transition probabilities
    h.addRows(M.shape[0], lower, upper, 0, np.zeros(1, np.int32), np.zeros(0, np.int32),
              np.zeros(0))  # fmt: skip
    if cands.best is None:  # no feasible deterministic policy: the full LP, cold
        cols = np.arange(S * A)
        add_columns(h, cost, M, cols)
    else:  # the best feasible policy's basis, with its tying pair when the constraint binds
        _, policy, lam = cands.best
        first = np.arange(S) * A + policy
        tie = tie_point(model, policy, float(lam[0])) if lam.size == 1 and lam[0] > 0 else None
        if tie is not None:
            first = np.append(first, tie[0])
        cols = seed_columns(cands, S, A, first)
        add_columns(h, cost, M, cols)
        h.setBasis(start_basis(cols.size, first.size, S, M.shape[0] - S))
    in_lp = np.zeros(S * A, dtype=bool)
    in_lp[cols] = True
    iterations = 0
    while True:
        run_interruptible(h)
        iterations += h.getInfo().simplex_iteration_count
        status = h.getModelStatus()
        if status == highspy.HighsModelStatus.kInfeasible and not in_lp.all():
            entering = np.flatnonzero(~in_lp)  # the restricted LP is infeasible: all pairs
        elif status == highspy.HighsModelStatus.kInfeasible:
            raise_infeasible(model, threads)
        elif status != highspy.HighsModelStatus.kOptimal:
            raise RuntimeError(
                f"solve_constrained: HiGHS did not solve the occupancy LP (model status "
                f"{h.modelStatusToString(status)}); use method='lagrangian' or 'epigraph'"
            )
        else:
            y = np.asarray(h.getSolution().row_dual)
            reduced = cost - M.T @ y
            entering = np.flatnonzero(~in_lp & (reduced < -DUAL_TOL))
        if entering.size == 0:
            break
        add_columns(h, cost, M, entering)
        cols = np.concatenate([cols, entering])
        in_lp[entering] = True
    solution = h.getSolution()
    x = np.zeros(S * A)
    x[cols] = np.maximum(np.asarray(solution.col_value), 0.0)
    x = x.reshape(S, A)
    mass = x.sum(axis=1, keepdims=True)
    pi = np.where(mass > 0, x / np.where(mass > 0, mass, 1.0), 1.0 / A)
    # the duals of the rows D x >= beta of the minimisation: the optimal multipliers
    multipliers = np.maximum(np.asarray(solution.row_dual)[S:], 0.0)
    return certify(model, pi, "lp", multipliers, iterations, threads)


# -- method="lagrangian": multiplier search with exact robust solves ----------------------------


class _Candidates:
    """Every deterministic policy met in the search, evaluated exactly (each function on its
    own worst case); keeps the best feasible one."""

    def __init__(self, model, threads):
        self.model, self.threads = model, threads
        self.beta = betas(model)
        self.seen: dict[bytes, tuple] = {}
        self.policies: list[np.ndarray] = []  # every distinct policy, in the order met
        self.best = None  # (value, policy, lam)
        self.least_violating = None  # (violation, constraints)
        self.bounds: dict[float, float] = {}  # K = 1: lam -> U(lam), the weak-duality bound
        self.upper = (np.inf, None)  # the smallest U(lam) met, and its lam (K,)

    def _record_bound(self, lam: np.ndarray, v: np.ndarray, tol: float) -> float:
        """``U(lam)`` from the solve of ``r + lam . d`` (``v`` to ``tol``): a valid upper bound
        on the constrained optimum (:func:`dual_bound`)."""
        bound = float(self.model.p0 @ v) + tol - float(lam @ self.beta)
        if lam.size == 1:
            self.bounds[float(lam[0])] = bound
        if bound < self.upper[0]:
            self.upper = (bound, lam.copy())
        return bound

    def bound_at(self, lam: float) -> float:
        """K = 1: ``U(lam)`` by one more exact solve (its policy joins the candidates)."""
        lam = np.array([lam])
        self.add(lam)
        return self.bounds[float(lam[0])]

    def add(self, lam: np.ndarray):
        """Solve for ``r + lam . d``; returns the policy's robust constraint values (K,)."""
        m = self.model
        sol = m.solve(lam=lam_arg(m, lam), method="pi", tol=CERT_TOL * 10, threads=self.threads)
        self._record_bound(lam, sol.v, CERT_TOL * 10)
        key = sol.policy.tobytes()
        if key not in self.seen:
            v_r, v_d = robust_values(m, sol.policy, CERT_TOL, self.threads)
            self.seen[key] = (float(m.p0 @ v_r), v_d @ m.p0)
            self.policies.append(sol.policy)
        value, constraints = self.seen[key]
        if is_feasible(constraints, self.beta):
            if self.best is None or value > self.best[0]:
                self.best = (value, sol.policy, lam.copy())
        violation = float(np.max(self.beta - constraints))
        if self.least_violating is None or violation < self.least_violating[0]:
            self.least_violating = (violation, constraints)
        return constraints


def _lam_scale(model) -> float:
    """Multipliers in units of r per d: ``max|r| / max|d|``."""
    r = float(np.abs(model._r).max()) if model._r.size else 1.0
    d = max((float(np.abs(flat).max()) for flat, _ in model._ds if flat.size), default=1.0)
    return (r if r > 0 else 1.0) / (d if d > 0 else 1.0)


def _search_one(cands: _Candidates, scale: float, steps: int) -> None:
    """K = 1: the smallest feasible multiplier by doubling then bisection on a log scale (the
    robust constraint value of the optimal policy for ``r + lam d`` grows with ``lam``)."""
    beta = cands.beta[0]
    if cands.add(np.zeros(1))[0] >= beta:
        return
    lo, hi = 0.0, scale
    while cands.add(np.array([hi]))[0] < beta:
        lo, hi = hi, hi * 4.0
        if hi > scale * 1e12:
            return
    for _ in range(steps):
        mid = np.sqrt(lo * hi) if lo > 0 else hi / 4.0
        if cands.add(np.array([mid]))[0] >= beta:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-9 * hi:
            break


def _search_many(cands: _Candidates, scale: float, steps: int) -> None:
    """K > 1: projected subgradient descent on the dual function (its subgradient at ``lam``
    is ``beta - rho(pi_lam, d)``), steps in units of ``scale``, then a bisection on the size of
    the best direction found."""
    K = cands.beta.size
    lam = np.zeros(K)
    span = np.maximum(np.abs(cands.beta), 1.0)
    for t in range(steps):
        g = cands.beta - cands.add(lam)
        if np.all(g <= 0) and t == 0:
            return
        lam = np.maximum(0.0, lam + scale * (g / span) * 2.0 / np.sqrt(t + 1.0))
    direction = cands.best[2] if cands.best is not None and np.any(cands.best[2]) else lam
    if not np.any(direction):
        direction = np.ones(K) * scale
    lo, hi = 0.0, 1.0
    while not is_feasible(cands.add(direction * hi), cands.beta):
        lo, hi = hi, hi * 4.0
        if hi > 1e12:
            return
    for _ in range(steps // 2):
        mid = 0.5 * (lo + hi)
        if is_feasible(cands.add(direction * mid), cands.beta):
            hi = mid
        else:
            lo = mid


def multiplier_search(model, threads=None, steps=60) -> _Candidates:
    cands = _Candidates(model, threads)
    scale = _lam_scale(model)
    if model.n_constraints == 1:
        _search_one(cands, scale, steps)
    else:
        _search_many(cands, scale, steps)
    return cands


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


# -- entry point --------------------------------------------------------------------------------


def solve_constrained(model, method="auto", *, tol=1e-6, threads=None, **options):
    """See :meth:`rcmdp.RCMDP.solve_constrained`."""
    from ._validate import choice, threads_value

    choice(method, "method", METHODS)
    threads = threads_value(threads)
    if model.n_constraints == 0:
        raise ValueError("d: solve_constrained needs a model with a constraint reward d")
    if model.rectangular == "s":
        raise ValueError(
            "method: no method of solve_constrained supports s-rectangular models "
            "(rectangular='s') yet; use rectangular='sa'"
        )
    model._check_discounted()
    from .scenario import ScenarioRCMDP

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
        from .algorithms.epirc import epigraph_solve

        sol = epigraph_solve(model, tol=tol, threads=threads, **options)
    warn_if_open(sol, tol, stacklevel=4)
    return sol


def _method_options(method: str) -> tuple:
    """The keyword options ``method`` takes besides ``tol`` and ``threads``."""
    if method == "lp":
        return ()
    if method == "lagrangian":
        return ("steps",)
    from .algorithms.epirc import epigraph_solve, epirc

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
        from .algorithms._common import check_count

        check_count(options["steps"], "steps")
