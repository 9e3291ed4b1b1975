"""Every constrained answer carries a certificate: ``upper`` bounds the best robust return over
robustly feasible policies and ``gap = upper - value``; the epigraph bisection never closes
below a reachable level.

References, independent of rcmdp's solvers: Altman's occupancy LP written from scratch and the
best mixture of deterministic policies (``tests/test_constrained.py``), robust policy values by
one LP each (``tests/reference.py``), brute force over deterministic policies, random
randomised policies, and SLSQP restarts of the smooth epigraph programme on scenario sets."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from reference import (
    lp_robust_policy_value,
    numpy_policy_value,
    scenario_lp_upper_bound,
    scenario_returns,
    slsqp_scenario_cmdp,
)
from test_constrained import _stack_d, occupancy_lp_value

import rcmdp
from rcmdp.bounds import upper_bound
from rcmdp.domains import kitamura_garnet, random_cmdp

pytestmark = pytest.mark.filterwarnings("ignore::rcmdp.GapWarning")


def _policies(model, n_random=150, seed=0):
    """Every deterministic policy, then ``n_random`` random randomised ones."""
    S, A = model.n_states, model.n_actions
    for actions in itertools.product(range(A), repeat=S):
        yield np.eye(A)[list(actions)]
    rng = np.random.default_rng(seed)
    for _ in range(n_random):
        yield rng.dirichlet(np.full(A, 0.3), size=S)


def _best_feasible_l1(model):
    """The largest robust return of ``r`` over the feasible policies of :func:`_policies`, each
    function valued by its own LP (L1 ball, simplex support)."""
    D, beta = _stack_d(model), np.atleast_1d(model.beta)
    best = -np.inf
    for pi in _policies(model):
        d = [model.p0 @ lp_robust_policy_value(model.P, dk, model.gamma, model.budget, pi)
             for dk in D]  # fmt: skip
        if np.all(np.array(d) >= beta):
            best = max(best, model.p0 @ lp_robust_policy_value(model.P, np.asarray(model.r),
                                                               model.gamma, model.budget, pi))
    return best


def _best_feasible(model):
    """As :func:`_best_feasible_l1` with the core's robust evaluations (any set)."""
    beta = np.atleast_1d(model.beta)
    best = -np.inf
    for pi in _policies(model):
        if np.all(np.atleast_1d(model.robust_return(pi, reward="d", tol=1e-12)) >= beta):
            best = max(best, model.robust_return(pi, reward="r", tol=1e-12))
    return best


METHODS = ("auto", "lagrangian", "epigraph")


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("K,budget", [(1, 0.0), (1, 0.2), (2, 0.3), (1, 0.6)])
def test_upper_bounds_every_feasible_policy_and_every_answer_l1(seed, K, budget):
    model = random_cmdp(3, 3, n_constraints=K, budget=budget, tightness=0.4 if K == 1 else 0.1,
                        seed=seed)  # fmt: skip
    best = _best_feasible_l1(model)
    bound = upper_bound(model).upper
    assert bound >= best - 1e-9
    for method in METHODS:
        try:
            sol = model.solve_constrained(method)
        except rcmdp.InfeasibleError:
            # deterministic policies only, or no sampled policy is feasible either
            assert method == "lagrangian" or best == -np.inf
            continue
        assert sol.upper >= sol.value and sol.gap == pytest.approx(sol.upper - sol.value)
        assert sol.upper >= best - 1e-9
        assert sol.converged == (sol.gap <= 1e-6 * max(1.0, abs(sol.value)))


@pytest.mark.parametrize("ambiguity", ["l1w", "linf", "kl"])
@pytest.mark.parametrize("seed", range(2))
def test_upper_bounds_every_feasible_policy_for_the_other_sets(ambiguity, seed):
    base = random_cmdp(3, 3, n_constraints=1, budget=0.2, tightness=0.4, seed=seed)
    weights = np.random.default_rng(seed).uniform(0.5, 2.0, (3, 3, 3)) if ambiguity == "l1w" else None
    model = rcmdp.RCMDP(base.P, base.r, base.gamma, 0.2, d=base.d, beta=base.beta, p0=base.p0,
                        ambiguity=ambiguity, weights=weights)  # fmt: skip
    best = _best_feasible(model)
    for method in METHODS:
        sol = model.solve_constrained(method)
        assert sol.upper >= sol.value and sol.upper >= best - 1e-9


@pytest.mark.parametrize("seed", [0, 1, 3, 4])  # seed 2 with K = 3 is infeasible
@pytest.mark.parametrize("K", [1, 3])
def test_upper_is_the_lp_optimum_at_budget_zero(seed, K):
    model = random_cmdp(5, 3, n_constraints=K, tightness=0.5 if K == 1 else 0.1, seed=seed)
    opt = occupancy_lp_value(model)
    assert upper_bound(model).upper == pytest.approx(opt, abs=1e-7)
    for method in ("lp", "epigraph"):
        sol = model.solve_constrained(method)
        assert sol.upper == pytest.approx(opt, abs=1e-7) and sol.converged
    sol = model.solve_constrained()
    assert sol.method == "lp" and sol.gap <= 1e-7


@pytest.mark.parametrize("seed", range(3))
def test_scenario_upper_bounds_slsqp_and_is_the_best_kernel_lp(seed):
    m = kitamura_garnet(n_states=4, n_actions=3, n_constraints=2, n_models=3, gamma=0.9,
                        seed=seed)  # fmt: skip
    value, _ = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0, starts=6, seed=seed)
    bound = upper_bound(m).upper
    assert bound == pytest.approx(scenario_lp_upper_bound(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0),
                                  abs=1e-7)  # fmt: skip
    assert bound >= value - 1e-9
    sol = m.solve_constrained()
    assert sol.method == "epigraph" and sol.upper == pytest.approx(bound, abs=1e-9)
    assert sol.value >= value - 0.01 * abs(value) and sol.value <= bound + 1e-9
    # the value is the robust return, by numpy solves on every kernel
    assert sol.value == pytest.approx(scenario_returns(m.Ps, m.r, m.gamma, m.p0, sol.policy).min(),
                                      abs=1e-7)  # fmt: skip


def _one_kernel(seed):
    """The one-kernel setting of Kitamura et al.'s garnet: a plain CMDP (gamma 0.99)."""
    return kitamura_garnet(n_models=1, gamma=0.99, seed=seed).scenarios[0]


def test_bisection_no_longer_closes_below_the_optimum():
    """Seed 10 of the one-kernel garnet: the bisection of the previous release lowered its top
    at levels its projected steps missed and closed 26% below the LP optimum, reporting
    convergence. Now the epigraph solver itself (not the LP default) ends at the optimum, with
    a closed certificate, and so does ``train`` with 2000 steps."""
    model = _one_kernel(10)
    opt = occupancy_lp_value(model)
    sol = model.solve_constrained("epigraph")
    assert sol.value >= opt - 1e-4 * abs(opt) and sol.value <= opt + 1e-7
    assert sol.feasible and sol.converged and sol.upper == pytest.approx(opt, abs=1e-7)
    res = rcmdp.train(model, "epirc", iterations=2000, seed=0, progress=False)
    got = model.robust_return(res.policy, reward="r")
    assert got >= opt - 0.01 * abs(opt) and res.satisfied(model)
    cert = res.certify(model)
    assert cert.upper == pytest.approx(opt, abs=1e-7) and cert.gap <= 0.01 * abs(opt)
    # the paper's projected step (kept as step="gradient") still misses the optimum here, but
    # no longer claims it: its gap stays open
    paper = model.solve_constrained("epigraph", step="gradient", iterations=300)
    assert paper.upper == pytest.approx(opt, abs=1e-7) and paper.gap == pytest.approx(
        paper.upper - paper.value)


def test_an_open_gap_warns_and_says_so():
    model = _one_kernel(10)
    with pytest.warns(rcmdp.GapWarning, match="gap stayed open"):
        sol = model.solve_constrained("epigraph", iterations=3)
    assert not sol.converged and sol.gap > 1e-6 * abs(sol.value)
    with warnings.catch_warnings():
        warnings.simplefilter("error", rcmdp.GapWarning)
        assert model.solve_constrained().converged  # the LP: closed, no warning
    scenario = kitamura_garnet(n_states=4, n_actions=3, n_constraints=2, n_models=3, gamma=0.9,
                               seed=0)  # fmt: skip
    with pytest.warns(rcmdp.GapWarning):
        sol = scenario.solve_constrained()
    assert not sol.converged and "converged=False" in repr(sol) and "upper=" in repr(sol)


def test_one_kernel_scenario_set_is_solved_by_the_lp():
    model = kitamura_garnet(n_states=6, n_actions=4, n_constraints=2, n_models=1, gamma=0.9,
                            seed=0)  # fmt: skip
    sol = model.solve_constrained()
    assert sol.method == "lp" and sol.converged
    assert sol.value == pytest.approx(occupancy_lp_value(model.scenarios[0]), abs=1e-7)


def test_lagrangian_says_no_deterministic_policy_is_feasible():
    """A problem that only randomised policies solve: the multiplier search (deterministic
    policies) says so and points at the default, which solves it."""
    from test_constrained import mixture_optimum

    for seed in range(40):
        model = random_cmdp(3, 3, n_constraints=2, tightness=0.05, seed=seed)
        try:
            model.solve_constrained("lagrangian")
        except rcmdp.InfeasibleError as exc:
            try:
                expected = mixture_optimum(model)
            except AssertionError:
                continue  # infeasible for mixtures too
            message = str(exc)
            break
    else:
        pytest.skip("no instance with only randomised feasible policies")
    assert "no deterministic policy" in message and "default method" in message
    assert "infeasible" not in message.split(";")[0]
    sol = model.solve_constrained()
    assert sol.feasible and sol.value == pytest.approx(expected, abs=1e-7)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("budget", [0.0, 0.3])
def test_epirc_feasible_policies_pass_satisfied(seed, budget):
    """EpiRC keeps as feasible only what ``satisfied`` (default tolerance) accepts."""
    model = random_cmdp(5, 3, n_constraints=2, budget=budget, tightness=0.3, seed=seed)
    res = rcmdp.train(model, "epirc", iterations=300, seed=0, progress=False, warm_start=None)
    d = np.atleast_1d(model.robust_return(res.policy, reward="d", tol=1e-12))
    if np.all(d >= np.atleast_1d(model.beta) - 1e-6):
        assert res.satisfied(model)
        assert np.all(d >= np.atleast_1d(model.beta))  # exactly, not only within rounding


def test_upper_of_the_nominal_problem_by_brute_force_mixtures():
    """At budget 0 the bound equals the best mixture of deterministic policies (numpy solves,
    an LP over the mixture weights): independent of every rcmdp solver."""
    from test_constrained import mixture_optimum

    model = random_cmdp(3, 3, n_constraints=2, tightness=0.3, seed=9)
    assert upper_bound(model).upper == pytest.approx(mixture_optimum(model), abs=1e-7)
    # and the deterministic policies' returns behind it, by numpy
    P, r = model.P, np.asarray(model.r)
    best = max(model.p0 @ numpy_policy_value(P, r, model.gamma, np.array(a))
               for a in itertools.product(range(3), repeat=3))  # fmt: skip
    assert upper_bound(model).upper <= best + 1e-7
