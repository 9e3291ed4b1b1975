"""Finite scenario sets (rcmdp.ScenarioRCMDP, non-rectangular) and Kitamura et al.'s garnet.

Every value is checked against independent numpy linear solves on each kernel
(tests/reference.py: ``(I - gamma P_pi)^{-1} r_pi``), gradients against central finite
differences of the robust return, and trained policies against the best of several SLSQP runs of
the smooth epigraph programme (a local reference: non-rectangular problems can need randomised
policies, so a brute force over deterministic ones is no reference) and the LP upper bound
``min_k`` of each kernel's own CMDP optimum.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import random_kernel
from reference import (
    numpy_policy_value,
    scenario_lp_upper_bound,
    scenario_returns,
    slsqp_scenario_cmdp,
)

import rcmdp
from rcmdp.domains import kitamura_garnet
from rcmdp.policy import softmax


def _model(seed=0, S=4, A=3, K=3, J=2, sparse=False, gamma=0.9):
    rng = np.random.default_rng(seed)
    Ps = [random_kernel(rng, S, A, density=0.6 if sparse else 1.0) for _ in range(K)]
    r = rng.uniform(-1, 1, (S, A))
    ds = [rng.uniform(-1, 0, (S, A)) for _ in range(J)]
    p0 = rng.dirichlet(np.ones(S))
    given = [sp.csr_array(P.reshape(S * A, S)) for P in Ps] if sparse else Ps
    model = rcmdp.ScenarioRCMDP(given, r, gamma, d=ds, beta=np.full(J, -3.0), p0=p0)
    return model, Ps, r, ds, p0


def _policies(rng, S, A):
    yield rng.integers(0, A, S)
    for _ in range(3):
        yield rng.dirichlet(np.ones(A), size=S)


# -- values -------------------------------------------------------------------------------------


@pytest.mark.parametrize("sparse", [False, True])
def test_robust_values_are_the_minimum_over_the_models(sparse):
    model, Ps, r, ds, p0 = _model(sparse=sparse)
    rng = np.random.default_rng(1)
    lam = np.array([0.7, 2.0])
    for pi in _policies(rng, model.n_states, model.n_actions):
        for reward, R in [("r", r), (("d", 1), ds[1]), ("lagrangian", r + np.tensordot(lam, np.stack(ds), 1))]:
            returns = scenario_returns(Ps, R, model.gamma, p0, pi)
            k = int(np.argmin(returns))
            got = model.robust_return(pi, lam=lam, reward=reward)
            assert got == pytest.approx(returns.min(), rel=1e-9, abs=1e-9)
            assert model.worst_scenario(pi, lam=lam, reward=reward) == k
            np.testing.assert_allclose(model.evaluate(pi, lam=lam, reward=reward),
                                       numpy_policy_value(Ps[k], R, model.gamma, pi),
                                       rtol=1e-9, atol=1e-9)  # fmt: skip
        # several constraints: each on its own minimising scenario
        per = np.array([scenario_returns(Ps, d, model.gamma, p0, pi) for d in ds])  # (J, K)
        np.testing.assert_allclose(model.robust_return(pi, reward="d"), per.min(axis=1),
                                   rtol=1e-9, atol=1e-9)  # fmt: skip
        np.testing.assert_array_equal(model.worst_scenario(pi, reward="d"), per.argmin(axis=1))
        v = model.evaluate(pi, reward="d")
        for j, d in enumerate(ds):
            k = int(per[j].argmin())
            np.testing.assert_allclose(v[j], numpy_policy_value(Ps[k], d, model.gamma, pi),
                                       rtol=1e-9, atol=1e-9)  # fmt: skip


def test_the_minimising_scenario_differs_between_functions():
    """Not a state-wise or shared worst case: r and a constraint can pick different kernels
    (the test above would not notice a shared one on such a draw)."""
    seen = False
    for seed in range(20):
        model, Ps, r, ds, p0 = _model(seed=seed)
        pi = np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
        k_r = model.worst_scenario(pi, reward="r")
        k_d = model.worst_scenario(pi, reward=("d", 0))
        assert k_r == int(np.argmin(scenario_returns(Ps, r, model.gamma, p0, pi)))
        assert k_d == int(np.argmin(scenario_returns(Ps, ds[0], model.gamma, p0, pi)))
        seen |= k_r != k_d
    assert seen


def test_one_scenario_is_the_nominal_rcmdp():
    """K = 1: the same numbers as the nominal RCMDP, and the same training run."""
    rng = np.random.default_rng(3)
    P, r, d = random_kernel(rng, 4, 2), rng.uniform(0, 1, (4, 2)), -rng.uniform(0, 1, (4, 2))
    one = rcmdp.ScenarioRCMDP([P], r, 0.9, d=d, beta=-4.0)
    nominal = rcmdp.RCMDP(P, r, 0.9, 0.0, d=d, beta=-4.0)
    a = rcmdp.train(one, "rcpg", iterations=20, seed=0, progress=False)
    b = rcmdp.train(nominal, "rcpg", iterations=20, seed=0, progress=False)
    np.testing.assert_array_equal(a.policy, b.policy)
    np.testing.assert_array_equal(a.history["robust_d"], b.history["robust_d"])


# -- gradients ------------------------------------------------------------------------------------


def _fd_gradient(f, theta, h=1e-6):
    g = np.zeros_like(theta)
    for idx in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[idx] = h
        g[idx] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g


def _separated_theta(model, reward, lam, rng, margin=1e-3):
    """Logits at which the minimising scenario is unique (by ``margin``): the robust return is
    differentiable there."""
    Ps = model.Ps
    for _ in range(100):
        theta = rng.normal(size=(model.n_states, model.n_actions))
        pi = softmax(theta)
        returns = [m.robust_return(pi, lam=lam, reward=reward) for m in model.scenarios]
        top = np.sort(returns)
        if top[1] - top[0] > margin * max(1.0, abs(top[0])):
            return theta
    raise AssertionError(f"no separated point among 100 draws ({len(Ps)} scenarios)")


@pytest.mark.parametrize("reward", ["r", ("d", 0), ("d", 1), "lagrangian"])
def test_gradient_matches_finite_differences_of_the_robust_return(reward):
    model, *_ = _model(seed=5)
    lam = np.array([0.5, 1.5])
    theta = _separated_theta(model, reward, lam, np.random.default_rng(7))
    g = model.policy_gradient(softmax(theta), lam=lam, reward=reward)
    fd = _fd_gradient(lambda t: model.robust_return(softmax(t), lam=lam, reward=reward), theta)
    np.testing.assert_allclose(g.grad, fd, rtol=1e-5, atol=1e-7)
    assert g.value == pytest.approx(model.robust_return(softmax(theta), lam=lam, reward=reward))
    k = model.worst_scenario(softmax(theta), lam=lam, reward=reward)
    np.testing.assert_array_equal(g.kernel, model.Ps[k])


def test_gradient_on_another_functions_scenario_holds_that_kernel_fixed():
    model, Ps, r, ds, p0 = _model(seed=6)
    theta = _separated_theta(model, "r", 0.0, np.random.default_rng(8))
    pi = softmax(theta)
    k = int(np.argmin(scenario_returns(Ps, r, model.gamma, p0, pi)))
    g = model.policy_gradient(pi, reward=("d", 0), nature="r")
    fd = _fd_gradient(lambda t: p0 @ numpy_policy_value(Ps[k], ds[0], model.gamma, softmax(t)),
                      theta)  # fmt: skip
    np.testing.assert_allclose(g.grad, fd, rtol=1e-5, atol=1e-7)
    mixture = sum(Ps) / len(Ps)
    g = model.policy_gradient(pi, reward="r", nature="nominal")
    fd = _fd_gradient(lambda t: p0 @ numpy_policy_value(mixture, r, model.gamma, softmax(t)), theta)
    np.testing.assert_allclose(g.grad, fd, rtol=1e-5, atol=1e-7)


# -- what a scenario set refuses -------------------------------------------------------------------


@pytest.mark.parametrize("method", ["solve", "q", "bellman", "worst_case"])
def test_dynamic_programming_is_refused(method):
    model, *_ = _model()
    with pytest.raises(TypeError, match=rf"^{method}: dynamic programming does not apply"):
        getattr(model, method)(np.zeros(model.n_states))


@pytest.mark.parametrize("method", ["lp", "lagrangian"])
def test_solve_constrained_needs_the_epigraph(method):
    model, *_ = _model()
    with pytest.raises(ValueError, match=r"^method: .* needs dynamic programming"):
        model.solve_constrained(method)


@pytest.mark.parametrize("alg", ["rcac", "lrcpg"])
def test_rectangular_algorithms_are_refused(alg):
    model, *_ = _model()
    with pytest.raises(TypeError, match=r"^model: algorithm .* needs dynamic programming"):
        rcmdp.train(model, alg, iterations=1, seed=0, lyapunov=np.zeros(model.n_states))


def test_monte_carlo_gradients_and_shaping_are_refused():
    model, *_ = _model()
    with pytest.raises(ValueError, match=r"^gradient: 'mc'"):
        rcmdp.train(model, "rcpg", iterations=1, seed=0, gradient="mc")
    with pytest.raises(ValueError, match=r"^shaping:"):
        rcmdp.train(model, "rcpg", iterations=1, seed=0, shaping=np.zeros(model.n_states))


# -- bad input --------------------------------------------------------------------------------------


def _bad_inputs():
    rng = np.random.default_rng(0)
    P, Q = random_kernel(rng, 3, 2), random_kernel(rng, 3, 2)
    not_dist = Q.copy()
    not_dist[1, 0, 0] += 0.5
    negative = Q.copy()
    negative[0, 1] = [1.5, -0.5, 0.0]
    r = np.zeros((3, 2))
    return {
        "empty": (([], r, 0.9), {}, ValueError, r"^Ps: expected at least one kernel"),
        "shapes": (([P, random_kernel(rng, 4, 2)], r, 0.9), {}, ValueError,
                   r"^Ps: kernel 1 has S=4"),
        "actions": (([P, random_kernel(rng, 3, 3)], r, 0.9), {}, ValueError,
                    r"^Ps: kernel 1 has S=3, A=3"),
        "not_distribution": (([P, not_dist], r, 0.9), {}, ValueError, r"^Ps\[1\]: row \(s=1, a=0\)"),
        "negative": (([P, negative], r, 0.9), {}, ValueError, r"^Ps\[1\]: row \(s=0, a=1\)"),
        "nan": (([np.full((3, 2, 3), np.nan)], r, 0.9), {}, ValueError, r"^Ps\[0\]:"),
        "bad_shape": (([np.ones((3, 2))], r, 0.9), {}, ValueError, r"^Ps\[0\]:"),
        "single": ((P, r, 0.9), {}, ValueError, r"^Ps: expected a list of K kernels, got a single"),
        "not_list": (("P", r, 0.9), {}, TypeError, r"^Ps: expected a list"),
        "r_shape": (([P, Q], np.zeros((2, 2)), 0.9), {}, ValueError, r"^r:"),
        "gamma": (([P, Q], r, 1.5), {}, ValueError, r"^gamma:"),
        "beta": (([P, Q], r, 0.9), dict(d=[r, r], beta=np.zeros(3)), ValueError, r"^beta:"),
        "p0": (([P, Q], r, 0.9), dict(p0=np.ones(3)), ValueError, r"^p0:"),
    }  # fmt: skip


@pytest.mark.parametrize("case", sorted(_bad_inputs()))
def test_bad_input_names_the_argument(case):
    args, kwargs, exc, pattern = _bad_inputs()[case]
    with pytest.raises(exc, match=pattern):
        rcmdp.ScenarioRCMDP(*args, **kwargs)


def test_bad_method_arguments_name_the_argument():
    model, *_ = _model()
    S, A = model.n_states, model.n_actions
    with pytest.raises(ValueError, match=r"^budget: a scenario set has no budget"):
        model.with_budget(0.3)
    with pytest.raises(ValueError, match=r"^nature: 'd' is ambiguous"):
        model.policy_gradient(np.full((S, A), 1 / A), reward="r", nature="d")
    with pytest.raises(ValueError, match=r"^nature: constraint index 5"):
        model.policy_gradient(np.full((S, A), 1 / A), reward="r", nature=("d", 5))
    with pytest.raises(TypeError, match=r"^policy: a softmax gradient"):
        model.policy_gradient(np.zeros(S, dtype=np.int64), reward="r")
    with pytest.raises(ValueError, match=r"^policy:"):
        model.evaluate(np.full((S + 1, A), 1 / A), reward="r")
    with pytest.raises(ValueError, match=r"^reward: 'd' is ambiguous"):
        model.policy_gradient(np.full((S, A), 1 / A), reward="d")


def test_pickles_and_the_nominal_is_the_mixture():
    model, Ps, r, ds, p0 = _model(sparse=True)
    again = pickle.loads(pickle.dumps(model))
    pi = np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
    assert again.robust_return(pi, reward="r") == model.robust_return(pi, reward="r")
    mixture = sum(Ps) / len(Ps)
    assert model.with_budget(0.0).robust_return(pi, reward="r") == pytest.approx(
        p0 @ numpy_policy_value(mixture, r, model.gamma, pi), rel=1e-9)  # fmt: skip


# -- Kitamura et al.'s garnet -----------------------------------------------------------------------


def test_garnet_follows_the_papers_construction():
    m = kitamura_garnet(seed=3)
    assert (m.n_states, m.n_actions, m.n_scenarios, m.n_constraints, m.gamma) == (7, 4, 5, 5, 0.995)
    for f in [m.r, *m.d]:
        assert set(np.unique(f)) <= {0.0, -1.0}
    for P in m.Ps:
        np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    # thresholds 1.01 times the worst-case cost of a policy: below that policy's robust values,
    # and reproducible from the seed
    assert np.all(m.beta < 0)
    np.testing.assert_array_equal(kitamura_garnet(seed=3).beta, m.beta)
    assert not np.array_equal(kitamura_garnet(seed=4).beta, m.beta)


@pytest.fixture(scope="module")
def garnet_reference():
    """Seed 0: the best of three SLSQP runs (uniform + two random starts) and the LP bound."""
    m = kitamura_garnet(seed=0)
    value, pi = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0, starts=3)
    bound = scenario_lp_upper_bound(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0)
    return m, value, pi, bound


def _robustly_feasible(m, pi, rtol=0.0):
    """By numpy on every kernel (not through the library); strictly unless ``rtol``."""
    return all(scenario_returns(m.Ps, d, m.gamma, m.p0, pi).min() >= b - rtol * abs(b)
               for d, b in zip(m.d, m.beta))  # fmt: skip


def test_garnet_reference_is_feasible_with_active_constraints(garnet_reference):
    m, value, pi, bound = garnet_reference
    # SLSQP meets its constraints to its own accuracy: 1e-7 relative (far below the 0.5% below)
    assert value is not None and _robustly_feasible(m, pi, rtol=1e-7)
    assert value <= bound + 1e-6
    slack = np.array([scenario_returns(m.Ps, d, m.gamma, m.p0, pi).min() - b
                      for d, b in zip(m.d, m.beta)])  # fmt: skip
    assert np.min(slack) <= 1e-6 * 200  # an active constraint at the reference
    # and the constraints matter: the scenario-wise unconstrained optimum is far above
    unconstrained = min(mk.solve().v @ m.p0 for mk in m.scenarios)
    assert unconstrained > value + 1.0


def test_epirc_defaults_reach_the_reference_on_the_garnet(garnet_reference):
    m, value, _, bound = garnet_reference
    res = rcmdp.train(m, "epirc", iterations=2000, seed=0, progress=False)
    assert _robustly_feasible(m, res.policy)
    assert res.satisfied(m)
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    assert got >= value - 0.005 * abs(value)  # within 0.5% of the SLSQP reference
    assert got <= bound + 1e-6


def test_solve_constrained_on_the_garnet_is_certified(garnet_reference):
    m, value, _, bound = garnet_reference
    sol = m.solve_constrained(iterations=2000)
    assert sol.feasible and _robustly_feasible(m, sol.policy)
    assert sol.value == pytest.approx(scenario_returns(m.Ps, m.r, m.gamma, m.p0, sol.policy).min(),
                                      rel=1e-8)  # fmt: skip
    assert value - 0.005 * abs(value) <= sol.value <= bound + 1e-6


def test_epirc_defaults_reach_the_reference_on_garnet_seed_1():
    m = kitamura_garnet(seed=1)
    value, _ = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0, starts=1)
    res = rcmdp.train(m, "epirc", iterations=2000, seed=0, progress=False)
    assert _robustly_feasible(m, res.policy)
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    assert got >= value - 0.005 * abs(value)


def test_rcpg_defaults_reach_the_reference_on_the_garnet(garnet_reference):
    """gamma = 0.995, five constraints, five scenarios. With the occupancy-preconditioned plain
    gradient ``pi (q - v)`` the softmax saturated in the first iterations and the violated
    constraints stayed violated (the natural gradient does not vanish there). With Danskin's
    gradient of the one minimising scenario the iterates zigzagged between tied scenarios and
    the best feasible one ended 2.1% below the reference after 2000 iterations (1% is the
    issue's bar); the soft minimum over the scenarios (``smooth``) reaches it."""
    m, value, _, bound = garnet_reference
    res = rcmdp.train(m, "rcpg", iterations=1000, seed=0, progress=False)
    assert _robustly_feasible(m, res.policy)
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    assert value - 0.01 * abs(value) <= got <= bound + 1e-6


def test_rpg_defaults_reach_the_robust_optimum_on_the_garnet():
    """``max_pi min_k rho_k(pi, r)`` without constraints, against the best of four SLSQP runs
    of its epigraph programme (the growing step of rectangular models overshot here: 0.66%
    below with ``grow=2``)."""
    m = kitamura_garnet(seed=0)
    value, _ = slsqp_scenario_cmdp(m.Ps, m.r, [], np.zeros(0), m.gamma, m.p0)
    res = rcmdp.train(m, "rpg", iterations=2000, seed=0, progress=False)
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    assert value - 0.01 * abs(value) <= got <= value + 1e-6 * abs(value)


@pytest.mark.parametrize("key", ["r", ("d", 1)])
def test_soft_minimum_gradient_matches_finite_differences(key):
    """The step's direction on a scenario set: the gradient in the logits of the soft minimum
    ``-tau log sum_k exp(-rho_k / tau)``, against central differences of that function computed
    by numpy's linear solves on each kernel; as ``tau -> 0`` it is the minimising scenario's."""
    from rcmdp.algorithms.rcpg import _SoftMin

    model, Ps, r, ds, p0 = _model(seed=3)
    R = r if key == "r" else ds[1]
    rng = np.random.default_rng(1)
    theta = rng.normal(size=(4, 3))

    def soft(th, tau):
        rho = scenario_returns(Ps, R, model.gamma, p0, softmax(th))
        return -tau * np.log(np.sum(np.exp(-(rho - rho.min()) / tau))) + rho.min()

    for tau in (0.05, 0.5):
        got = _SoftMin.of(model, softmax(theta), key, tau, None)
        fd = np.zeros_like(theta)
        for i in np.ndindex(theta.shape):
            e = np.zeros_like(theta)
            e[i] = 1e-6
            fd[i] = (soft(theta + e, tau) - soft(theta - e, tau)) / 2e-6
        np.testing.assert_allclose(got.grad, fd, atol=1e-7)
        assert got.value == pytest.approx(scenario_returns(Ps, R, model.gamma, p0,
                                                           softmax(theta)).min(), rel=1e-10)  # fmt: skip
        assert 1 <= len(got.members) <= 3
        assert sum(w for _, w in got.members) == pytest.approx(1.0)
    rho = scenario_returns(Ps, R, model.gamma, p0, softmax(theta))
    tiny = _SoftMin.of(model, softmax(theta), key, 1e-9 * np.ptp(rho), None)
    assert len(tiny.members) == 1  # no tie here: the minimising scenario's gradient alone
    danskin = model.policy_gradient(softmax(theta), reward=key)
    np.testing.assert_allclose(tiny.grad, danskin.grad, rtol=1e-9, atol=1e-12)


def test_scenario_defaults_differ_where_nature_picks_scenarios():
    """The scenario defaults (soft minimum, step 0.1, ``lam_kp=20``, constant step) apply where
    nature picks scenarios; ``pg`` and ``cpg`` run on the mixture kernel with the general ones,
    and an explicit value wins."""
    from rcmdp.algorithms._common import Schedule

    model, *_ = _model()
    hp = rcmdp.train(model, "rcpg", iterations=2, seed=0, progress=False).hyperparameters
    assert (hp["lam_kp"], hp["grow"], hp["zeta_theta"]) == (20.0, 1.0, Schedule(0.1))
    hp = rcmdp.train(model, "cpg", iterations=2, seed=0, progress=False).hyperparameters
    assert (hp["lam_kp"], hp["grow"], hp["zeta_theta"]) == (0.5, 2.0, Schedule(1.0))
    hp = rcmdp.train(model, "rcpg", iterations=2, seed=0, progress=False, lam_kp=1.0, grow=3.0,
                     zeta_theta=Schedule(0.5)).hyperparameters  # fmt: skip
    assert (hp["lam_kp"], hp["grow"], hp["zeta_theta"]) == (1.0, 3.0, Schedule(0.5))


@pytest.mark.parametrize("smooth", [-1e-3, float("nan"), "0.1"])
def test_smooth_is_checked(smooth):
    model, *_ = _model()
    with pytest.raises((TypeError, ValueError), match=r"^smooth"):
        rcmdp.train(model, "rcpg", iterations=1, seed=0, progress=False, smooth=smooth)


def test_rcpg_defaults_reach_the_lp_optimum_on_one_garnet_kernel():
    """The first garnet kernel alone, as an RCMDP at budget 0 (gamma 0.995, 5 constraints):
    the defaults meet every constraint and end within 1% of Altman's occupancy LP (HiGHS)."""
    m = kitamura_garnet(seed=0)
    one = rcmdp.RCMDP(m.Ps[0], m.r, m.gamma, 0.0, d=m.d, beta=m.beta, p0=m.p0)
    lp = one.solve_constrained("lp")
    assert lp.feasible
    res = rcmdp.train(one, "rcpg", iterations=2000, seed=0, progress=False)
    kernel = np.array([m.Ps[0]])
    for d, b in zip(m.d, m.beta):  # by numpy, not through the library
        assert scenario_returns(kernel, d, m.gamma, m.p0, res.policy).min() >= b
    got = scenario_returns(kernel, m.r, m.gamma, m.p0, res.policy).min()
    assert lp.value - 0.01 * abs(lp.value) <= got <= lp.value + 1e-6


@pytest.mark.parametrize("alg", ["pg", "rpg", "cpg"])
def test_baselines_train_on_a_scenario_set(alg):
    m = kitamura_garnet(seed=0)
    res = rcmdp.train(m, alg, iterations=20, seed=0, progress=False)
    h = res.history
    assert len(h["robust_r"]) == 20 and np.all(np.isfinite(h["robust_d"]))
    # pg ascends the return on the nominal (mixture) kernel, rpg the scenario minimum
    key = "robust_r" if alg == "rpg" else "nominal_r"
    if alg != "cpg":
        assert h[key][-1] > h[key][0]
