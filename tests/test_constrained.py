"""Constrained optimisation against independent references: ``solve_constrained`` (Altman's
occupancy LP, the multiplier search, the epigraph algorithm) and every learning algorithm's
default settings.

References: the CMDP optimum as the best mixture of deterministic policies (each evaluated by a
numpy linear solve, the mixture weights by a separate HiGHS LP: the occupancy polytope's vertices
are the deterministic policies), an occupancy LP written here from scratch, the LP dual
(numpy value iteration of ``r + mu . d``), and robust policy values by row-wise LPs
(``tests/reference.py``)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.optimize as so
from reference import lp_robust_policy_value, numpy_nominal_vi, numpy_policy_value

import rcmdp
from rcmdp.domains import navigation, random_cmdp

# -- independent references ---------------------------------------------------------------------


def _stack_d(model):
    d = model.d if isinstance(model.d, list) else [model.d]
    return np.stack([np.asarray(x) for x in d])


def mixture_optimum(model):
    """The nominal CMDP optimum by brute force: every deterministic policy's returns (numpy
    solves), then the best mixture meeting every constraint (an LP over mixture weights)."""
    P, r, D = model.P, np.asarray(model.r), _stack_d(model)
    S, A = r.shape
    returns = []
    for actions in itertools.product(range(A), repeat=S):
        pol = np.array(actions)
        returns.append([model.p0 @ numpy_policy_value(P, x, model.gamma, pol)
                        for x in (r, *D)])  # fmt: skip
    R = np.array(returns)  # (n_policies, 1 + K)
    beta = np.atleast_1d(model.beta)
    res = so.linprog(-R[:, 0], A_ub=-R[:, 1:].T, b_ub=-beta, A_eq=np.ones((1, len(R))), b_eq=[1],
                     bounds=(0, None), method="highs")  # fmt: skip
    assert res.status == 0
    return -res.fun


def occupancy_lp_value(model):
    """Altman's LP, dense, written independently of rcmdp.constrained."""
    P, r, D = model.P, np.asarray(model.r), _stack_d(model)
    S, A = r.shape
    A_eq = np.zeros((S, S * A))
    for s in range(S):
        for a in range(A):
            A_eq[s, s * A + a] += 1.0
            A_eq[:, s * A + a] -= model.gamma * P[s, a]
    res = so.linprog(-r.ravel(), A_ub=-D.reshape(len(D), -1), b_ub=-np.atleast_1d(model.beta),
                     A_eq=A_eq, b_eq=model.p0, bounds=(0, None), method="highs")  # fmt: skip
    assert res.status == 0
    return -res.fun


def _tiny(seed, K=1, S=3, A=3, tightness=0.5):
    return random_cmdp(S, A, n_constraints=K, tightness=tightness, seed=seed)


# -- method="lp" --------------------------------------------------------------------------------


@pytest.mark.parametrize("K,seed", [(1, 0), (1, 1), (1, 2), (1, 3), (3, 4), (3, 5), (3, 7), (3, 8)])
def test_lp_matches_the_best_mixture_of_deterministic_policies(seed, K):
    model = _tiny(seed, K=K, tightness=0.5 if K == 1 else 0.1)
    expected = mixture_optimum(model)
    assert expected < model.p0 @ model.solve().v - 1e-6  # the constraints bind
    sol = model.solve_constrained("lp")
    assert sol.value == pytest.approx(expected, abs=1e-7)
    assert sol.feasible and sol.policy.shape == (3, 3)
    # The certificate: the returned policy's values, by an independent numpy solve.
    P, r = model.P, np.asarray(model.r)
    P_pi = np.einsum("sa,sat->st", sol.policy, P)
    v = np.linalg.solve(np.eye(3) - model.gamma * P_pi, (sol.policy * r).sum(axis=1))
    assert sol.value == pytest.approx(model.p0 @ v, abs=1e-8)
    assert np.all(sol.constraints >= np.atleast_1d(model.beta) - 1e-7)


@pytest.mark.parametrize("K", [1, 3])
@pytest.mark.parametrize("seed", range(3))
def test_lp_duals_close_the_duality_gap_with_complementary_slackness(seed, K):
    model = random_cmdp(6, 3, n_constraints=K, tightness=0.5 if K == 1 else 0.25, seed=seed)
    try:
        sol = model.solve_constrained("lp")
    except rcmdp.InfeasibleError:
        pytest.skip("jointly infeasible instance")
    # one constraint given as one array: floats, as the model's beta; several: (K,) arrays
    assert np.shape(sol.multipliers) == np.shape(sol.constraints) == np.shape(model.beta)
    assert np.shape(model.beta) == (() if K == 1 else (K,))
    mu = np.atleast_1d(sol.multipliers)
    assert np.all(mu >= 0)
    # Dual function at mu: max_pi rho(r + mu . d) - mu . beta (numpy value iteration).
    D = _stack_d(model)
    v, _ = numpy_nominal_vi(model.P, np.asarray(model.r) + np.tensordot(mu, D, 1), model.gamma)
    dual = model.p0 @ v - mu @ np.atleast_1d(model.beta)
    assert dual == pytest.approx(sol.value, abs=1e-6)  # zero duality gap
    slack = np.atleast_1d(sol.constraints) - np.atleast_1d(model.beta)
    np.testing.assert_allclose(mu * slack, 0.0, atol=1e-6)  # complementary slackness
    assert mu.max() > 1e-6  # the constraints are active: the test could fail


def test_lp_works_on_sparse_models_and_refuses_a_positive_budget():
    model = random_cmdp(300, 4, sparse=True, seed=2)
    sol = model.solve_constrained("lp")
    assert sol.feasible
    assert sol.value == pytest.approx(
        occupancy_lp_value(model.replace(P=model.P.toarray().reshape(300, 4, 300))), rel=1e-7)
    with pytest.raises(ValueError, match="epigraph"):
        model.with_budget(0.1).solve_constrained("lp")


def _dense(model):
    S, A = model.n_states, model.n_actions
    return model.replace(P=model.P.toarray().reshape(S, A, S)) if model.is_sparse else model


LARGER_LPS = {
    "sparse K=1": lambda: random_cmdp(400, 4, sparse=True, seed=5),
    "sparse K=2": lambda: random_cmdp(300, 3, sparse=True, n_constraints=2, tightness=0.3,
                                      seed=6),  # fmt: skip
    "dense K=3": lambda: random_cmdp(40, 4, n_constraints=3, tightness=0.2, seed=7),
    # a grid: many ties between actions, so a degenerate LP
    "navigation, beta active": lambda: _active(navigation(n=9, hazard_fraction=0.3, seed=1)),
}


def _active(model):
    from rcmdp.experiments.protocol import active_beta

    return model.replace(beta=active_beta(model, 0.5))


@pytest.mark.parametrize("case", list(LARGER_LPS))
def test_lp_warm_start_and_column_generation_reach_the_full_lp(case):
    """solve_lp starts HiGHS from the multiplier search's basis over a restricted set of
    pairs and adds pairs until no reduced cost is negative: its value must be the optimum of
    the full LP written independently (dense, scipy's HiGHS, from scratch), and the
    constraints must bind where the unconstrained optimum violates them."""
    model = LARGER_LPS[case]()
    expected = occupancy_lp_value(_dense(model))
    sol = model.solve_constrained("lp")
    assert sol.value == pytest.approx(expected, abs=1e-7 * max(1.0, abs(expected)))
    assert sol.feasible
    unconstrained = model.solve(method="pi").policy
    violated = np.atleast_1d(model.robust_return(unconstrained, reward="d")) < np.atleast_1d(sol.beta) - 1e-6
    assert violated.any()  # the constraints matter: the test could fail
    assert np.all(np.atleast_1d(sol.multipliers)[violated] >= 0)
    # the certificate: the dual bound at the multipliers meets the value
    assert abs(sol.gap) <= 1e-7 * max(1.0, abs(expected))


@pytest.mark.parametrize("case", ["sparse K=2", "dense K=3"])
def test_lp_column_generation_adds_the_missing_pairs(case, monkeypatch):
    """The restricted LP seeded with the start policy's pairs alone (not the search's other
    policies): the reduced-cost loop must add pairs until the full LP's optimum. (With K = 1
    the start basis, the policy and its entering pair, is already optimal: nothing to add.)"""
    import rcmdp.occupancy_lp as occupancy_lp  # where the LP's routes live and are looked up

    rounds = []
    add = occupancy_lp.add_columns
    monkeypatch.setattr(occupancy_lp, "dantzig_wolfe", lambda model, cands, threads: None)
    monkeypatch.setattr(occupancy_lp, "seed_columns", lambda cands, S, A, first: first)
    monkeypatch.setattr(occupancy_lp, "add_columns",
                        lambda h, cost, M, cols: rounds.append(cols.size) or add(h, cost, M, cols))
    model = LARGER_LPS[case]()
    expected = occupancy_lp_value(_dense(model))
    sol = model.solve_constrained("lp")
    assert sol.value == pytest.approx(expected, abs=1e-7 * max(1.0, abs(expected)))
    assert len(rounds) >= 2  # pairs were added after the first solve


@pytest.mark.parametrize("case", ["sparse K=1", "navigation, beta active"])
def test_one_constraint_through_highs_reaches_the_full_lp(case, monkeypatch):
    """The HiGHS route for K = 1 (taken when neither the parametric walk nor the policy-space
    column generation closes its gap), forced."""
    import rcmdp.occupancy_lp as occupancy_lp  # where the LP's routes live and are looked up

    monkeypatch.setattr(occupancy_lp, "parametric_optimum", lambda model, cands, threads: None)
    monkeypatch.setattr(occupancy_lp, "dantzig_wolfe", lambda model, cands, threads: None)
    model = LARGER_LPS[case]()
    sol = model.solve_constrained("lp")
    expected = occupancy_lp_value(_dense(model))
    assert sol.value == pytest.approx(expected, abs=1e-7 * max(1.0, abs(expected)))


@pytest.mark.parametrize("seed", [3, 4])
def test_parametric_walk_from_a_far_multiplier_reaches_the_lp(seed):
    """The walk started from the policy of 30 times the optimal multiplier (so many tie
    points lie between): it must end at the LP optimum, randomising in one state, with the
    LP's dual as its multiplier."""
    from types import SimpleNamespace

    from rcmdp.multiplier_search import parametric_optimum

    model = random_cmdp(40, 4, sparse=True, seed=seed)
    mu = np.atleast_1d(model.solve_constrained("lp").multipliers)[0]
    start = model.solve(lam=30.0 * mu, method="pi").policy
    cands = SimpleNamespace(best=(None, start, np.array([30.0 * mu])))
    policy, lam = parametric_optimum(model, cands, max_steps=10_000)
    expected = occupancy_lp_value(_dense(model))
    P_pi = np.einsum("sa,sat->st", policy, _dense(model).P)
    v = np.linalg.solve(np.eye(40) - model.gamma * P_pi, (policy * np.asarray(model.r)).sum(1))
    assert model.p0 @ v == pytest.approx(expected, abs=1e-8)
    assert ((policy > 0).sum(axis=1) > 1).sum() == 1
    assert lam[0] == pytest.approx(mu, rel=1e-6)
    start_value = model.robust_return(start, reward="r")
    assert start_value < expected - 1e-3 * abs(expected)  # the walk had a way to go


@pytest.mark.parametrize("case", ["sparse K=1", "sparse K=2", "dense K=3"])
def test_dantzig_wolfe_mixes_at_most_k_plus_one_policies_at_the_lp_optimum(case, monkeypatch):
    """Policy-space column generation alone (the route for K >= 2): its mixture's stationary
    policy must reach the full LP's optimum, from at most K + 1 deterministic policies, with
    multipliers that close the duality gap (numpy value iteration of ``r + mu . d``)."""
    import rcmdp.occupancy_lp as occupancy_lp  # where the LP's routes live and are looked up
    from rcmdp.multiplier_search import multiplier_search

    weights = []
    mixture = occupancy_lp.occupancy_mixture
    monkeypatch.setattr(occupancy_lp, "occupancy_mixture", lambda model, policies, alpha: (
        weights.append(np.asarray(alpha)) or mixture(model, policies, alpha)))  # fmt: skip
    model = LARGER_LPS[case]()
    policy, mu = occupancy_lp.dantzig_wolfe(model, multiplier_search(model))
    dense = _dense(model)
    P_pi = np.einsum("sa,sat->st", policy, dense.P)
    S = model.n_states
    v = np.linalg.solve(np.eye(S) - model.gamma * P_pi, (policy * np.asarray(model.r)).sum(1))
    expected = occupancy_lp_value(dense)
    assert model.p0 @ v == pytest.approx(expected, abs=1e-7 * max(1.0, abs(expected)))
    K = model.n_constraints
    assert 2 <= np.count_nonzero(weights[0] > 1e-12) <= K + 1  # a vertex of the master LP
    vd, _ = numpy_nominal_vi(dense.P, np.asarray(model.r) + np.tensordot(mu, _stack_d(model), 1),
                             model.gamma)  # fmt: skip
    dual = model.p0 @ vd - mu @ np.atleast_1d(model.beta)
    assert dual == pytest.approx(expected, abs=1e-6 * max(1.0, abs(expected)))


def test_lp_without_a_feasible_deterministic_policy_solves_the_full_lp():
    """Two tight constraints that the multiplier search's deterministic policies do not meet
    together, while a mixture does: the LP then starts cold on every pair."""
    for seed in range(40):
        model = _tiny(seed, K=2, tightness=0.05)
        try:
            model.solve_constrained("lagrangian")
        except rcmdp.InfeasibleError:
            try:
                expected = mixture_optimum(model)
            except AssertionError:
                continue  # infeasible for mixtures too
            break
    else:
        pytest.skip("no instance with only randomised feasible policies")
    sol = model.solve_constrained("lp")
    assert sol.value == pytest.approx(expected, abs=1e-7)
    assert sol.feasible


def test_infeasible_problem_reports_the_largest_constraint_value():
    model = _tiny(0)
    best_d = max(  # brute force over deterministic policies
        model.p0 @ numpy_policy_value(model.P, np.asarray(model.d), model.gamma, np.array(a))
        for a in itertools.product(range(3), repeat=3)
    )
    hopeless = model.replace(beta=best_d + 0.5)
    for method in ("lp", "lagrangian", "epigraph"):
        with pytest.raises(rcmdp.InfeasibleError, match="beta") as info:
            hopeless.solve_constrained(method)
        assert info.value.best[0] == pytest.approx(best_d, abs=1e-7)
        assert f"{best_d:.6g}" in str(info.value)


def test_bad_arguments():
    model = _tiny(1)
    with pytest.raises(ValueError, match="method"):
        model.solve_constrained("simplex")
    with pytest.raises(ValueError, match="d"):
        model.replace(d=None).solve_constrained("lp")
    with pytest.raises(TypeError, match="option"):
        model.solve_constrained("lp", steps=3)


# -- method="lagrangian" ---------------------------------------------------------------------------


@pytest.mark.parametrize("budget", [0.0, 0.3])
def test_multiplier_search_returns_a_feasible_deterministic_policy(budget):
    model = random_cmdp(3, 2, budget=budget, seed=4)
    sol = model.solve_constrained("lagrangian")
    assert set(np.unique(sol.policy)) <= {0.0, 1.0}
    # Every deterministic policy's robust values by row-wise LPs: the answer is feasible and
    # no feasible deterministic policy beats it by more than the search's resolution.
    P, r, d = model.P, np.asarray(model.r), np.asarray(model.d)
    best = -np.inf
    for actions in itertools.product(range(2), repeat=3):
        pol = np.array(actions)
        vd = model.p0 @ lp_robust_policy_value(P, d, model.gamma, budget, pol)
        if vd >= model.beta - 1e-9:
            best = max(best, model.p0 @ lp_robust_policy_value(P, r, model.gamma, budget, pol))
    assert sol.feasible and sol.value <= best + 1e-7
    pol = sol.policy.argmax(axis=1)
    assert np.atleast_1d(sol.constraints)[0] == pytest.approx(
        model.p0 @ lp_robust_policy_value(P, d, model.gamma, budget, pol), abs=1e-7)


# -- method="epigraph" and rcmdp.train(..., "epirc") ---------------------------------------------


@pytest.mark.parametrize("K,seed", [(1, 0), (1, 1), (1, 2), (3, 3), (3, 4)])
def test_epirc_reaches_the_lp_optimum_at_budget_zero(K, seed):
    model = random_cmdp(8, 3, n_constraints=K, tightness=0.5 if K == 1 else 0.2, seed=seed)
    opt = occupancy_lp_value(model)
    res = rcmdp.train(model, "epirc", iterations=3000, seed=0)
    got = model.robust_return(res.policy, reward="r")
    d = np.atleast_1d(model.robust_return(res.policy, reward="d"))
    beta = np.atleast_1d(model.beta)
    assert got >= opt - 0.01 * abs(opt) and got <= opt + 1e-6
    assert np.all(d >= beta - 0.01 * np.abs(beta))


@pytest.mark.parametrize("K,seed", [(1, 5), (1, 6), (2, 7)])
def test_epigraph_beats_the_multiplier_search_and_meets_every_robust_constraint(K, seed):
    model = random_cmdp(6, 3, n_constraints=K, budget=0.3, tightness=0.5 if K == 1 else 0.3,
                        seed=seed)  # fmt: skip
    lag = model.solve_constrained("lagrangian")
    epi = model.solve_constrained("epigraph")
    assert epi.value >= lag.value - 1e-9
    assert epi.feasible
    # The certificate's constraint values, checked by row-wise LP evaluations of the policy.
    for k, dk in enumerate(_stack_d(model)):
        v = lp_robust_policy_value(model.P, dk, model.gamma, 0.3, epi.policy)
        assert model.p0 @ v == pytest.approx(np.atleast_1d(epi.constraints)[k], abs=1e-6)
        assert model.p0 @ v >= np.atleast_1d(model.beta)[k] - 1e-6


def test_epirc_escapes_the_shared_lagrangian_trap():
    """A 5-state CMDP at budget 0.3 where the paper's RCPG (Proposition 2: one worst case for
    ``r + lam d``, the multiplier fed by ``d`` on that kernel) settles where it *believes* the
    constraint holds: at small ``lam`` nature's kernel attacks ``r``, so ``d`` measured there
    lies above its robust value, the multiplier stops growing, and the robust constraint is
    violated by more than 10%. EpiRC evaluates each function on its own worst case and never
    uses a multiplier: it meets the robust constraint, with a return no worse than the multiplier
    search's."""
    from test_train import CONVERGENT, constrained_mdp

    model, _ = constrained_mdp(4, budget=0.3)
    paper = rcmdp.train(model, "rcpg", iterations=3000, seed=0, worst_case="lagrangian",
                        select="last", **CONVERGENT)  # fmt: skip
    believed = model.policy_gradient(paper.policy, lam=paper.lam, reward="d",
                                     nature="lagrangian").value  # fmt: skip
    assert believed >= model.beta - 0.01 * abs(model.beta)
    assert model.robust_return(paper.policy, reward="d") < model.beta - 0.1 * abs(model.beta)
    epi = rcmdp.train(model, "epirc", iterations=3000, seed=0)
    assert model.robust_return(epi.policy, reward="d") >= model.beta - 1e-6
    lag = model.solve_constrained("lagrangian")
    assert model.robust_return(epi.policy, reward="r") >= lag.value - 1e-9
    levels = epi.hyperparameters["levels"]
    assert levels and {"level", "inner", "delta", "reached"} <= set(levels[0])
    assert {"level", "delta"} <= set(epi.history)


# -- section 1: every algorithm's defaults -------------------------------------------------------

DEFAULT_CASES = {
    "dense, budget 0, K=1": dict(n_states=8, n_actions=3, seed=10),
    "sparse, budget 0.2, K=1": dict(n_states=20, n_actions=3, sparse=True, budget=0.2, seed=11),
    "dense, budget 0.2, K=2": dict(n_states=8, n_actions=3, n_constraints=2, budget=0.2,
                                   tightness=0.3, seed=12),  # fmt: skip
    "sparse, budget 0, K=2": dict(n_states=20, n_actions=3, sparse=True, n_constraints=2,
                                  tightness=0.3, seed=13),  # fmt: skip
}


def _robust_reference(model):
    if np.all(model.budget_array() == 0):
        return occupancy_lp_value(model if not model.is_sparse else model.replace(
            P=model.P.toarray().reshape(model.n_states, model.n_actions, model.n_states)))
    return max(model.solve_constrained("lagrangian").value,
               model.solve_constrained("epigraph").value)  # fmt: skip


@pytest.fixture(scope="module")
def default_cases():
    out = {}
    for name, kw in DEFAULT_CASES.items():
        model = random_cmdp(**kw)
        out[name] = (model, _robust_reference(model))
    return out


#: Known misses of section 1, kept visible as strict xfails (issue 10 stays open on them).
KNOWN_MISSES: dict = {}


@pytest.mark.parametrize("case", list(DEFAULT_CASES))
@pytest.mark.parametrize("algorithm", ["pg", "rpg", "cpg", "rcpg", "rcac", "epirc"])
def test_default_settings_reach_the_reference(default_cases, case, algorithm, request):
    if (algorithm, case) in KNOWN_MISSES:
        request.applymarker(pytest.mark.xfail(reason=KNOWN_MISSES[algorithm, case], strict=True))
    model, robust_ref = default_cases[case]
    res = rcmdp.train(model, algorithm, iterations=2000, seed=0, progress=False)
    nominal = model.with_budget(0.0)
    if algorithm == "pg":
        on, ref, constrained = nominal, nominal.p0 @ nominal.solve(method="pi").v, False
    elif algorithm == "rpg":
        on, ref, constrained = model, model.p0 @ model.solve(method="pi").v, False
    elif algorithm == "cpg":
        on, ref, constrained = nominal, _robust_reference(nominal), True
    else:
        on, ref, constrained = model, robust_ref, True
    got = on.robust_return(res.policy, reward="r")
    assert got >= ref - 0.01 * abs(ref), (got, ref)
    if constrained:
        d = np.atleast_1d(on.robust_return(res.policy, reward="d"))
        beta = np.atleast_1d(on.beta)
        assert np.all(d >= beta - 0.01 * np.abs(beta)), (d, beta)


def test_lrcpg_defaults_reach_the_stability_constrained_optimum():
    model = navigation(n=5, budget=0.1)
    res = rcmdp.train(model, "lrcpg", iterations=2000, seed=0, goal=[24], progress=False)
    stable = rcmdp.lyapunov.stability_constraint(model, res.hyperparameters["lyapunov"], 0.0)
    ref = max(stable.solve_constrained("lagrangian").value,
              stable.solve_constrained("epigraph").value)  # fmt: skip
    assert stable.robust_return(res.policy, reward="d") >= -0.01
    assert stable.robust_return(res.policy, reward="r") >= ref - 0.01 * abs(ref)


def test_readme_example_meets_its_constraint():
    from rcmdp.domains import constrained_inventory

    model = constrained_inventory(budget=0.05, beta=-9.2)
    res = rcmdp.train(model, "rcpg", iterations=1000, seed=0)
    assert res.satisfied(model)
    ref = model.solve_constrained("epigraph").value
    assert model.robust_return(res.policy, reward="r") >= ref - 0.01 * abs(ref)


# -- several constraints: the API and its bad input ----------------------------------------------


def test_several_constraints_match_one_model_per_constraint():
    rng = np.random.default_rng(0)
    S, A, K = 6, 3, 3
    P = rng.dirichlet(np.ones(S), size=(S, A))
    r, d = rng.random((S, A)), -rng.random((K, S, A))
    stacked = rcmdp.RCMDP(P, r, 0.9, 0.2, d=d, beta=[-3.0, -3.0, -3.0])
    listed = rcmdp.RCMDP(P, r, 0.9, 0.2, d=list(d), beta=np.full(K, -3.0))
    pi = rng.dirichlet(np.ones(A), size=S)
    singles = [rcmdp.RCMDP(P, r, 0.9, 0.2, d=d[k]) for k in range(K)]
    expected = [m.robust_return(pi, reward="d") for m in singles]
    np.testing.assert_allclose(stacked.robust_return(pi, reward="d"), expected, rtol=1e-12)
    np.testing.assert_allclose(listed.robust_return(pi, reward="d"), expected, rtol=1e-12)
    assert stacked.robust_return(pi, reward=("d", 2)) == pytest.approx(expected[2], rel=1e-12)
    lam = np.array([0.5, 0.0, 2.0])
    combined = rcmdp.RCMDP(P, r + 0.5 * d[0] + 2.0 * d[2], 0.9, 0.2)
    assert stacked.robust_return(pi, lam=lam) == pytest.approx(combined.robust_return(pi), rel=1e-12)
    np.testing.assert_allclose(stacked.solve(lam=lam).v, combined.solve().v, atol=1e-7)
    g = stacked.policy_gradient(pi, reward=("d", 1))
    assert g.value == pytest.approx(singles[1].policy_gradient(pi, reward="d").value, rel=1e-10)


def test_several_constraints_bad_input():
    rng = np.random.default_rng(1)
    S, A = 4, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    r, d = rng.random((S, A)), -rng.random((2, S, A))
    with pytest.raises(ValueError, match="^beta: expected one threshold per constraint"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=d, beta=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="^beta: entry"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=d, beta=[0.0, np.nan])
    with pytest.raises(ValueError, match="^beta: expected a finite number"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=d[0], beta=np.inf)
    with pytest.raises(ValueError, match="^beta: expected a float"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=d[0], beta=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"^d: expected at least one constraint reward \(K >= 1\)"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=[])
    with pytest.raises(ValueError, match=r"^d\[1\]: expected shape"):
        rcmdp.RCMDP(P, r, 0.9, 0.1, d=[d[0], d[1][:, :1]])
    m = rcmdp.RCMDP(P, r, 0.9, 0.1, d=d, beta=[-1.0, -1.0])
    pi = np.full((S, A), 0.5)
    with pytest.raises(ValueError, match="^lam: expected shape"):
        m.robust_return(pi, lam=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="^lam: expected one multiplier per constraint"):
        m.robust_return(pi, lam=1.0)
    with pytest.raises(ValueError, match="^reward: constraint index 2 out of range"):
        m.robust_return(pi, reward=("d", 2))
    with pytest.raises(ValueError, match="^reward: 'd' is ambiguous"):
        m.q(np.zeros(S), reward="d")
    with pytest.raises(ValueError, match="^worst_case"):
        rcmdp.train(m, "rcpg", iterations=1, seed=0, worst_case="lagrangian")
