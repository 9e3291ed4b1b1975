"""Altman's occupancy LP of the nominal CMDP (budget 0): seeded by the multiplier search;
the parametric optimum for one constraint, column generation in policy space
(Dantzig-Wolfe) for several, HiGHS' simplex with column generation over pairs as the
fallback; certified by its dual bound."""

from __future__ import annotations

from dataclasses import replace

import highspy
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from .certify import (
    CERT_TOL,
    GAP_RTOL,
    ConstrainedSolution,
    as_probabilities,
    betas,
    certify,
    constraint_keys,
    lam_arg,
    raise_infeasible,
    robust_values,
    with_gap,
)
from .multiplier_search import multiplier_search, parametric_optimum, tie_point

#: Reduced cost below which a pair enters the LP (HiGHS' dual feasibility tolerance).
DUAL_TOL = 1e-7


# -- method="lp": Altman's occupancy LP ---------------------------------------------------------


def expected_rewards(nominal, key) -> np.ndarray:
    """(S, A) expected one-step rewards under the nominal kernel (the core's q of v = 0, which
    folds in per-transition rewards and shaping)."""
    lam = np.zeros(nominal.n_constraints) if nominal.several_constraints else 0.0
    return nominal.q(np.zeros(nominal.n_states), lam=lam, reward=key)


def flow_matrix(model) -> sp.csr_array:
    """``E x = p0``: ``sum_a x(s', a) - gamma sum_{s,a} P(s'|s,a) x(s,a)``, sparse (S, S*A)."""
    S, A = model.n_states, model.n_actions
    P = model.P if model.is_sparse else sp.csr_array(model.P.reshape(S * A, S))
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
    if np.any(model.budget_array() != 0.0) or getattr(model, "ambiguity", None) == "kl_penalty":
        raise ValueError(
            "method: 'lp' solves the nominal CMDP (budget 0); this model is robust (a positive "
            "budget, or a penalised KL nature): use method='epigraph' or method='lagrangian'"
        )
    if getattr(model, "bounds", None) is not None:
        raise ValueError(
            "method: 'lp' solves the nominal CMDP; this model is robust (explicit bounds): "
            "use method='epigraph' or method='lagrangian'"
        )
    if getattr(model, "rectangular", None) == "s":
        # Budget 0: the nominal CMDP, the same as its s,a-rectangular twin's, whose walks and
        # columns are deterministic policies (the s-rectangular solves return probabilities).
        return solve_lp(model.replace(rectangular="sa", budget=0.0), threads)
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
    return np.where(
        mass > 0, x / np.where(mass > 0, mass, 1.0), as_probabilities(model, policies[0])
    )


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
