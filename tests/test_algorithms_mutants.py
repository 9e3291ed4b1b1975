"""Contracts of the learning algorithms that the mutation run (docs/RELIABILITY.md, "Python:
a sample of algorithms/") found unchecked: each test states the property it checks and the
independent reference it checks it against (finite differences of the core's exact robust
returns, the float64 range, the documented update rule on hand-built inputs). No test pins a
default hyperparameter value: defaults may be re-tuned; these contracts must hold for any."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

import rcmdp
from rcmdp.domains import navigation, random_cmdp
from rcmdp.policy import softmax

FLOAT_MAX = np.finfo(np.float64).max


# -- lrcpg: the Lyapunov function's overflow check ----------------------------------------------


@pytest.mark.parametrize("gamma", [0.4, 0.9])
def test_lyapunov_values_are_refused_exactly_when_shaping_overflows(gamma):
    """Shaped, ``gamma V(s') - V(s)`` is summed over ``1 / (1 - gamma)`` steps: values up to
    ``max_float (1 - gamma) / 2`` are trained on, 10% more are refused by name (the float64
    range is the reference)."""
    model = navigation(n=3, budget=0.1).replace(gamma=gamma)
    limit = FLOAT_MAX * (1.0 - gamma) / 2.0
    fits = rcmdp.train(model, "lrcpg", iterations=2, seed=0, progress=False,
                       lyapunov=np.full(model.n_states, 0.9 * limit))  # fmt: skip
    assert np.all(np.isfinite(fits.policy)) and np.all(np.isfinite(fits.history["robust_d"]))
    with pytest.raises(ValueError, match="^lyapunov: .*overflow"):
        rcmdp.train(model, "lrcpg", iterations=2, seed=0, progress=False,
                    lyapunov=np.full(model.n_states, 1.1 * limit))  # fmt: skip


def test_lrcpg_refuses_gamma_one_by_name_with_a_lyapunov_function():
    model = navigation(n=3, budget=0.1).replace(gamma=1.0)
    with pytest.raises(ValueError, match="^gamma: training needs gamma < 1"):
        rcmdp.train(model, "lrcpg", iterations=2, seed=0, progress=False,
                    lyapunov=np.zeros(model.n_states))  # fmt: skip
    with pytest.raises(ValueError, match="^gamma: .*need gamma < 1"):  # called directly
        rcmdp.algorithms.lrcpg(model, iterations=2, seed=0, progress=False,
                               lyapunov=np.zeros(model.n_states))  # fmt: skip


def test_lrcpg_takes_exactly_one_of_lyapunov_and_goal():
    model = navigation(n=3, budget=0.1)
    V = rcmdp.lyapunov.goal_lyapunov(model, [8])
    by_goal = rcmdp.train(model, "lrcpg", iterations=5, seed=0, progress=False, goal=[8])
    by_v = rcmdp.train(model, "lrcpg", iterations=5, seed=0, progress=False, lyapunov=V)
    # goal is the robust expected time to the goal (goal_lyapunov): the same training run.
    np.testing.assert_array_equal(by_goal.policy, by_v.policy)
    np.testing.assert_array_equal(by_v.hyperparameters["lyapunov"], V)
    for both in ({}, {"goal": [8], "lyapunov": V}):
        with pytest.raises(ValueError, match="^lyapunov: give either"):
            rcmdp.train(model, "lrcpg", iterations=2, seed=0, progress=False, **both)


def test_lrcpg_default_budget_is_lyapunov_stability():
    """The default is Lyapunov stability (beta = 0, paper section 4.1), not asymptotic
    stability: the same run as beta=0 given."""
    model = navigation(n=3, budget=0.1)
    default = rcmdp.train(model, "lrcpg", iterations=5, seed=0, progress=False, goal=[8])
    zero = rcmdp.train(model, "lrcpg", iterations=5, seed=0, progress=False, goal=[8], beta=0.0)
    assert default.hyperparameters["beta"] == 0.0
    np.testing.assert_array_equal(default.policy, zero.policy)


# -- train: options --------------------------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["epirc", "rcac"])
def test_rcpg_only_options_are_refused_by_name_for_other_algorithms(algorithm):
    """Only lrcpg forwards rcpg's options; the others name the option they do not take."""
    model = navigation(n=3, budget=0.1)
    with pytest.raises(TypeError, match="^episodes: not an option of algorithm"):
        rcmdp.train(model, algorithm, iterations=2, seed=0, episodes=4)
    with pytest.raises(TypeError, match="^direction: not an option of algorithm"):
        rcmdp.train(model, algorithm, iterations=2, seed=0, direction="vanilla")


# -- shaped training reports the original model ----------------------------------------------


@pytest.mark.parametrize("with_d", [True, False])
@pytest.mark.parametrize("algorithm", rcmdp.algorithms.ALGORITHMS)
def test_shaped_training_reports_returns_of_the_original_model(algorithm, with_d):
    """A constant potential V = 100 shifts every shaped return by about -100 (gamma V - V per
    step); the history must report the original model's returns, which lie between the
    smallest reward for ever and the robust optimum (``model.solve``)."""
    model = navigation(n=3, budget=0.1)
    if not with_d:
        if algorithm in ("cpg", "rcpg", "rcac", "epirc"):
            pytest.skip("needs a constraint")
        model = model.replace(d=None, beta=0.0)
    kw = {"goal": [8]} if algorithm == "lrcpg" else {}
    res = rcmdp.train(model, algorithm, iterations=3, seed=0, progress=False,
                      shaping=np.full(model.n_states, 100.0), **kw)  # fmt: skip
    best = model.p0 @ model.solve().v
    worst = np.min(model.r) / (1.0 - model.gamma)
    assert np.all(res.history["robust_r"] <= best + 1e-6)
    assert np.all(res.history["robust_r"] >= worst - 1e-6)
    if algorithm == "lrcpg":  # the last iterate's returns: r of the model, and its d or else
        # the stability cost of V on the original model
        last = rcmdp.train(model, algorithm, iterations=3, seed=0, progress=False, select="last",
                           shaping=np.full(model.n_states, 100.0), **kw)  # fmt: skip
        report = model if with_d else rcmdp.lyapunov.stability_constraint(
            model, last.hyperparameters["lyapunov"])  # fmt: skip
        for key in ("r", "d"):
            assert last.history[f"robust_{key}"][-1] == pytest.approx(
                report.robust_return(last.policy, reward=key), abs=1e-6)


# -- _common: options every algorithm shares ---------------------------------------------------


def _cmdp(K=1, budget=0.1):
    return random_cmdp(4, 3, n_constraints=K, budget=budget, seed=3)


@pytest.mark.parametrize("algorithm", ["rcpg", "rcac"])
def test_theta0_and_lam0_vector_are_used(algorithm):
    """A valid ``theta0`` is the start (a zero step keeps it); a (K,) ``lam0`` is one multiplier
    per constraint, and its wrong length is refused by name."""
    model = _cmdp(K=2)
    theta0 = np.arange(12.0).reshape(4, 3) / 10.0
    res = rcmdp.train(model, algorithm, iterations=1, seed=0, progress=False, theta0=theta0,
                      zeta_theta=0.0, zeta_lam=0.0, lam0=[0.5, 2.0])  # fmt: skip
    np.testing.assert_allclose(res.theta, theta0)
    np.testing.assert_allclose(res.policy, softmax(theta0))
    np.testing.assert_allclose(res.lam, [0.5, 2.0])
    with pytest.raises(ValueError, match="^lam0: expected one multiplier per constraint"):
        rcmdp.train(model, algorithm, iterations=1, seed=0, lam0=[0.5, 2.0, 1.0])
    with pytest.raises(ValueError, match="^theta0: expected finite values of shape"):
        rcmdp.train(model, algorithm, iterations=1, seed=0, theta0=theta0[:3])


@pytest.mark.parametrize("bad", [np.zeros(5, bool), np.zeros((4, 1), bool), np.zeros(4, int)])
def test_terminal_mask_is_a_boolean_of_shape_S(bad):
    model = _cmdp()
    good = np.array([False, False, False, True])
    res = rcmdp.train(model, "rcpg", iterations=2, seed=0, progress=False, gradient="mc",
                      terminal=good)  # fmt: skip
    assert np.all(np.isfinite(res.policy))
    for algorithm, options in (("rcpg", {"gradient": "mc"}), ("rcac", {})):
        with pytest.raises(ValueError, match="^terminal: expected a boolean mask of shape"):
            rcmdp.train(model, algorithm, iterations=2, seed=0, terminal=bad, **options)


def test_satisfied_compares_the_robust_constraint_with_beta_minus_tol():
    model = _cmdp()
    res = rcmdp.train(model, "rcpg", iterations=3, seed=0, progress=False)
    g = model.robust_return(res.policy, reward="d")  # the core's exact robust value
    assert res.satisfied(model.replace(beta=g - 0.1))
    assert not res.satisfied(model.replace(beta=g + 0.1))
    assert res.satisfied(model.replace(beta=g + 0.1), tol=0.2)
    assert not res.satisfied(model.replace(beta=g + 0.1), tol=0.05)


# -- rcpg: one exact step against finite differences --------------------------------------------


def _fixed_kernel_parts(model, kernel, pi, reward):
    """Value, occupancy and gradient (central finite differences in theta) of ``reward`` on a
    fixed kernel, by numpy linear solves (independent of the core's evaluation)."""
    S, A = pi.shape
    gamma, p0 = model.gamma, model.p0
    x_reward = np.asarray(model.r if reward == "r" else model.d, dtype=float)

    def value(p):
        P_pi = np.einsum("sa,sat->st", p, kernel)
        return p0 @ np.linalg.solve(np.eye(S) - gamma * P_pi, np.sum(p * x_reward, axis=1))

    theta, h = np.log(pi), 1e-5
    grad = np.zeros((S, A))
    for s in range(S):
        for a in range(A):
            e = np.zeros((S, A))
            e[s, a] = h
            grad[s, a] = (value(softmax(theta + e)) - value(softmax(theta - e))) / (2 * h)
    P_pi = np.einsum("sa,sat->st", pi, kernel)
    occupancy = np.linalg.solve((np.eye(S) - gamma * P_pi).T, p0)
    return value(pi), occupancy, grad


def _kernel(model, pi, reward, lam):
    """Nature's kernel for the value of ``reward`` ("lagrangian": r + lam d) under ``pi``."""
    if reward == "nominal":
        return np.asarray(model.P)
    v = model.evaluate(pi, lam=lam, reward=reward, tol=1e-12)
    return np.asarray(model.worst_case(v, lam=lam, reward=reward))


def _rarely_visited(model):
    """``model`` with state 3 entered with probability 1e-4 only (occupancy far below 1)."""
    P = np.array(model.P)
    P[:, :, 3] = 1e-4
    P[:, :, :3] *= (1.0 - 1e-4) / P[:, :, :3].sum(axis=-1, keepdims=True)
    return model.replace(P=P, p0=np.array([0.5, 0.3, 0.2, 0.0]))


@pytest.mark.parametrize("rare", [False, True])
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("direction", ["vanilla", "natural"])
@pytest.mark.parametrize("worst_case,lam_kp", [("separate", 0.5), ("lagrangian", 0.0),
                                               ("r", 0.5), ("nominal", 0.5)])  # fmt: skip
def test_rcpg_exact_step_follows_the_documented_update(worst_case, lam_kp, direction, normalize,
                                                       rare):  # fmt: skip
    """One iteration from the uniform policy: ``theta = zeta_theta (grad r + lam' grad d) /
    divisor`` (vanilla; natural: the parts' advantages ``q - v`` weighted by multiplier and
    occupancy, divided by the mixed occupancy) with the damped ``lam' = clip(lam + kp f (beta - g_d))``, and ``lam <-
    clip(lam - zeta_lam f (g_d - beta))``; ``f`` and ``divisor`` are 1 raw and the reward units
    of :class:`Units` normalised. Gradients, values and occupancies on each part's kernel are
    finite differences and numpy solves (``rare``: a state of occupancy about 1e-3 moves as
    if visited, the natural direction's point)."""
    model = _rarely_visited(_cmdp()) if rare else _cmdp()
    S, A, gamma, beta = 4, 3, model.gamma, float(model.beta)
    lam0, zeta_theta, zeta_lam, lam_max = 1.0, 0.7, 0.3, 50.0
    res = rcmdp.algorithms.rcpg(model, iterations=1, seed=0, gradient="exact",
                                direction=direction, worst_case=worst_case, lam_kp=lam_kp,
                                normalize=normalize, zeta_theta=zeta_theta, zeta_lam=zeta_lam,
                                lam0=lam0, lam_max=lam_max, select="last",
                                progress=False)  # fmt: skip
    pi = np.full((S, A), 1.0 / A)
    kernels = {"separate": ("r", "d"), "lagrangian": ("lagrangian",) * 2, "r": ("r", "r"),
               "nominal": ("nominal",) * 2}[worst_case]  # fmt: skip
    (_, x_r, g_r), (g_d, x_d, grad_d) = (
        _fixed_kernel_parts(model, _kernel(model, pi, nature, lam0), pi, reward)
        for nature, reward in zip(kernels, ("r", "d")))  # fmt: skip
    r_max, d_max = np.abs(model.r).max(), np.abs(model.d).max()
    f = r_max / (d_max * d_max / (1.0 - gamma)) if normalize else 1.0
    lam_theta = float(np.clip(lam0 + lam_kp * f * (beta - g_d), 0.0, lam_max))
    assert 0.0 < lam_theta < lam_max  # the clip is not what decides
    step = g_r + lam_theta * grad_d
    if direction == "natural":
        # the parts' advantages weighted by multiplier and occupancy: at the uniform policy
        # x(s) (q - v)(s, a) = grad[s, a] / pi(a|s) = A grad[s, a]
        mix = (x_r + lam_theta * x_d) / (1.0 + lam_theta)
        # a state nature keeps out of reach (occupancy 0) has a zero gradient row: it stays
        visited = mix > 0
        step = np.where(visited[:, None], A * step / np.where(visited, mix, 1.0)[:, None], 0.0)
    divisor = r_max + lam_theta * d_max if normalize else 1.0
    # the core's values are accurate to 1e-8 (rcpg's VALUE_TOL): divided by a rare state's
    # occupancy, that is about 1e-5 of its row
    rtol = 1e-4 if rare else 1e-5
    np.testing.assert_allclose(res.theta, zeta_theta * step / divisor, rtol=rtol, atol=1e-9)
    lam1 = np.clip(lam0 - zeta_lam * f * (g_d - beta), 0.0, lam_max)
    assert res.lam == pytest.approx(lam1, rel=1e-7)


def _trajectory(model, iterations, **kw):
    return rcmdp.algorithms.rcpg(model, iterations=iterations, seed=0, select="last",
                                 progress=False, **kw).theta  # fmt: skip


def test_rcpg_step_doubles_while_no_multiplier_acts_and_the_return_rises():
    """``grow=2`` (default) against the constant step (``grow=1``), without constraint (RPG):
    the first step is the same (no rise seen yet); the second, taken after the robust return
    of ``r`` rose, is twice the constant one from the same policy. Softmax policies are
    compared (the boosted iterate is recentred per state)."""
    model = _cmdp()
    kw = dict(constrained=False, worst_case="r")
    one = _trajectory(model, 1, **kw)
    np.testing.assert_array_equal(_trajectory(model, 1, grow=2.0, **kw), one)
    values = [model.robust_return(softmax(t), reward="r") for t in (np.zeros((4, 3)), one)]
    assert values[1] > values[0]
    constant_step = _trajectory(model, 2, grow=1.0, **kw) - one
    boosted = _trajectory(model, 2, grow=2.0, **kw)
    np.testing.assert_allclose(softmax(boosted), softmax(one + 2.0 * constant_step), rtol=1e-12)
    assert not np.allclose(softmax(boosted), softmax(one + constant_step), rtol=1e-6)
    assert np.all(boosted.max(axis=1) == 0.0)


def test_rcpg_step_stays_constant_while_a_multiplier_acts():
    """With every iterate violating the constraint (``beta`` above any return) the damped
    multiplier ``lam + kp (beta - g_d)`` is positive at every step, so ``grow`` changes
    nothing: the trajectories are bit-identical."""
    model = _cmdp()
    model = model.replace(beta=float(model.p0 @ model.replace(r=model.d).solve(method="pi").v)
                          + 1.0)  # fmt: skip
    np.testing.assert_array_equal(_trajectory(model, 6, grow=2.0), _trajectory(model, 6, grow=1.0))


@pytest.mark.parametrize("grow,exc", [(0.5, ValueError), (-1.0, ValueError),
                                      (float("nan"), ValueError), ("2", TypeError)])  # fmt: skip
def test_rcpg_grow_is_checked(grow, exc):
    with pytest.raises(exc, match="grow"):
        rcmdp.train(_cmdp(), "rcpg", iterations=1, seed=0, progress=False, grow=grow)


def test_rcpg_default_reaches_the_optimum_of_a_slack_constraint_fast():
    """The inventory experiment's failure in small: with the constraint slack the multiplier
    stays 0 and the problem is the robust MDP of ``r``, whose optimum policy iteration gives
    (independent of the gradients). The default (growing) step reaches it to 1e-6 in 150
    iterations; the constant step is measurably further."""
    model = random_cmdp(30, 4, budget=0.2, seed=11)
    model = model.replace(beta=-1e3)
    best = float(model.p0 @ model.solve(method="pi").v)

    def gap(**kw):
        res = rcmdp.train(model, "rcpg", iterations=150, seed=0, progress=False, **kw)
        assert res.satisfied(model)
        return (best - model.robust_return(res.policy, reward="r")) / abs(best)

    default, constant = gap(), gap(grow=1.0)
    assert -1e-9 <= default <= 1e-6
    assert constant > 10 * max(default, 1e-7)


# -- _common: the default horizon, the history, the best iterate ----------------------------------


@pytest.mark.filterwarnings("ignore:evaluate. tol=1e-08 lies below float64 resolution")
@pytest.mark.parametrize("gamma", [0.0, 0.3, 0.9, 0.99, 0.9999])
def test_default_horizon_is_where_the_discount_falls_below_1e_3(gamma):
    """Monte-Carlo episodes last until ``gamma^T < 1e-3`` (the shortest such T), at most 10^4
    steps, one step at gamma = 0."""
    model = _cmdp().replace(gamma=gamma)
    res = rcmdp.algorithms.rcpg(model, iterations=1, seed=0, gradient="mc", episodes=2,
                                progress=False)  # fmt: skip
    T = res.hyperparameters["horizon"]
    if gamma == 0.0:
        assert T == 1
    elif T < 10_000:
        assert gamma**T < 1e-3 <= gamma ** (T - 1)
    else:
        assert T == 10_000 and gamma**T > 1e-3


@pytest.mark.parametrize("algorithm", ["rcpg", "rcac"])
def test_history_records_every_kth_iteration_and_the_last(algorithm):
    model = _cmdp()
    start = time.perf_counter()
    res = rcmdp.train(model, algorithm, iterations=10, seed=0, progress=False, record_every=4)
    wall = time.perf_counter() - start
    np.testing.assert_array_equal(res.history["iteration"], [0, 4, 8, 9])
    # cumulative step time and per-record times: within the call's wall time, and disjoint
    h = res.history
    assert np.all(np.diff(h["time"]) >= 0) and np.all(h["time"] >= 0)
    assert np.all(h["record_time"] >= 0) and h["time"][-1] + h["record_time"].sum() <= wall
    # a record of one iteration every 2**63 - 1 (the largest count) keeps the first and last
    res = rcmdp.train(model, algorithm, iterations=3, seed=0, progress=False,
                      record_every=2**63 - 1)  # fmt: skip
    np.testing.assert_array_equal(res.history["iteration"], [0, 2])
    with pytest.raises(ValueError, match=r"^record_every: expected an integer in \[1, 2\*\*63\)"):
        rcmdp.train(model, algorithm, iterations=3, seed=0, record_every=2**63)


@pytest.mark.parametrize("algorithm,options", [("rcpg", {}), ("rcac", {}),
                                               ("rcac", {"critic": "td", "record_every": 1,
                                                         "constrained": False,
                                                         "zeta_theta": 30.0})])  # fmt: skip
def test_best_iterate_is_the_best_feasible_record(algorithm, options):
    """``select="best"`` returns the recorded iterate with the largest robust return of r among
    those meeting the robust constraint (the returned policy re-evaluated by the core); "last"
    returns the last iterate (unconstrained: the largest return recorded)."""
    model = _cmdp()
    kw = dict(iterations=40, seed=0, progress=False, zeta_theta=3.0)
    kw.update(options)
    if options.get("critic") != "td":
        kw["lam_kp"] = 0.0
    best = rcmdp.train(model, algorithm, **kw)
    h = best.history
    if options.get("constrained", True):
        feasible = h["robust_d"] >= model.beta
        assert feasible.any() and not feasible.all()  # the rule has something to choose
    else:  # every record counts
        feasible = np.ones(len(h["robust_r"]), bool)
        assert np.argmax(h["robust_r"]) < len(h["robust_r"]) - 1  # not simply the last
    value = model.robust_return(best.policy, reward="r", tol=1e-10)
    assert value == pytest.approx(h["robust_r"][feasible].max(), abs=1e-7)
    if "selected_iteration" in best.hyperparameters:
        k = best.hyperparameters["selected_iteration"]
        assert isinstance(k, int) and feasible[k] and h["robust_r"][k] == h["robust_r"][feasible].max()
    last = rcmdp.train(model, algorithm, select="last", **kw)
    if algorithm == "rcpg":
        assert last.hyperparameters["selected_iteration"] is None
    assert model.robust_return(last.policy, reward="r", tol=1e-10) == pytest.approx(
        last.history["robust_r"][-1], abs=1e-7)


# -- normalised steps: invariant under the reward units ---------------------------------------------


def _scaled(model, a, b):
    """r in units a times larger, d (and beta) b times larger."""
    return model.replace(r=a * np.asarray(model.r), d=b * np.asarray(model.d), beta=b * model.beta)


@pytest.mark.parametrize("shaped", [False, True])
@pytest.mark.parametrize("algorithm,options", [("rcpg", {"direction": "vanilla"}), ("rcac", {}),
                                               ("rcpg", {"gradient": "mc", "episodes": 8}),
                                               ("rcac", {"critic": "td"})])  # fmt: skip
def test_normalised_training_does_not_depend_on_the_reward_units(algorithm, options, shaped):
    """``normalize=True`` (default) measures the steps in reward units: r times a, d and beta
    times b (and the shaping potential times a) give the same policies, lam times a / b, and
    returns times a and b. (Not rcpg's default natural direction: its occupancy mix weighs
    the parts by ``1 : lam``, and lam carries the units of r per d.)"""
    model, a, b = _cmdp(), 8.0, 0.25
    V = np.linspace(0.0, 3.0, model.n_states)
    kw = dict(iterations=15, seed=1, progress=False, **options)
    one = rcmdp.train(model, algorithm, shaping=V if shaped else None, **kw)
    other = rcmdp.train(_scaled(model, a, b), algorithm, shaping=a * V if shaped else None, **kw)
    np.testing.assert_allclose(other.policy, one.policy, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(other.lam, one.lam * a / b, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(other.hyperparameters["lam_max"],
                               one.hyperparameters["lam_max"] * a / b, rtol=1e-12)  # fmt: skip
    np.testing.assert_allclose(other.history["robust_r"], a * one.history["robust_r"], rtol=1e-6)
    np.testing.assert_allclose(other.history["robust_d"], b * one.history["robust_d"], rtol=1e-6)


@pytest.mark.parametrize("states", [3, 5])
def test_report_on_a_model_of_another_size_is_refused_by_name(states):
    model = _cmdp()
    other = random_cmdp(states, 3, n_constraints=1, seed=4)
    for algorithm in ("rcpg", "rcac", "epirc"):
        with pytest.raises(ValueError, match="^report_on: expected a model with S=4, A=3"):
            rcmdp.train(model, algorithm, iterations=1, seed=0, report_on=other)


@pytest.mark.parametrize("algorithm", ["rcpg", "rcac"])
def test_raw_and_normalised_multiplier_caps_agree_in_unit_rewards(algorithm):
    """``normalize=False`` is the step in units of 1: on a model with ``max|r| = max|d| = 1``
    the default cap of lam is the same either way; zero ``lam_kp`` and ``lam_max`` are valid."""
    model = _cmdp()
    unit = model.replace(r=np.asarray(model.r) / np.abs(model.r).max(),
                         d=np.asarray(model.d) / np.abs(model.d).max(),
                         beta=model.beta / np.abs(model.d).max())  # fmt: skip
    caps = [rcmdp.train(unit, algorithm, iterations=1, seed=0, progress=False,
                        normalize=flag).hyperparameters["lam_max"] for flag in (True, False)]
    assert caps[0] == pytest.approx(caps[1], rel=1e-12)
    res = rcmdp.train(unit, algorithm, iterations=3, seed=0, progress=False, lam_kp=0.0,
                      lam_max=0.0, lam0=0.0)  # fmt: skip
    assert res.lam == 0.0


def test_td_walkers_restart_from_p0_after_the_horizon():
    """Algorithm 2's walkers restart from ``p0`` after ``horizon`` steps: with one step and
    ``p0`` on state 0 every walker updates the critics at state 0 only."""
    model = _cmdp().replace(p0=np.array([1.0, 0.0, 0.0, 0.0]))
    res = rcmdp.train(model, "rcac", iterations=20, seed=0, progress=False, critic="td",
                      horizon=1)  # fmt: skip
    for critic in (res.hyperparameters["critic"], res.hyperparameters["constraint_critic"]):
        assert critic[0] != 0.0 and np.all(critic[1:] == 0.0)
    longer = rcmdp.train(model, "rcac", iterations=20, seed=0, progress=False, critic="td",
                         horizon=2)  # fmt: skip
    assert np.any(longer.hyperparameters["critic"][1:] != 0.0)


@pytest.mark.parametrize("critic", ["td", "exact"])
def test_walkers_entering_a_terminal_state_restart(critic):
    """A walker that enters a ``terminal`` state restarts from ``p0`` (which avoids it), so no
    walker ever stands there: the TD critics never update it; the exact critic's actor step
    never moves its row of theta."""
    model = _cmdp().replace(p0=np.array([0.5, 0.5, 0.0, 0.0]))
    terminal = np.array([False, False, False, True])
    kw = dict(iterations=30, seed=0, progress=False, critic=critic, select="last")
    ended = rcmdp.train(model, "rcac", terminal=terminal, **kw)
    free = rcmdp.train(model, "rcac", **kw)
    if critic == "td":
        assert ended.hyperparameters["critic"][3] == 0.0
        assert free.hyperparameters["critic"][3] != 0.0
    else:
        assert np.all(ended.theta[3] == 0.0) and np.any(free.theta[3] != 0.0)


@pytest.mark.parametrize("K", [1, 2])
def test_walkers_beyond_memory_are_refused_before_allocating(monkeypatch, K):
    """Every walker (one group per part: r and each d_k) holds a row of S cumulative
    probabilities: on a machine that reports M bytes, the largest accepted count is
    M / (8 (1 + K) S) (the memory is faked small, so nothing large is allocated)."""
    model = _cmdp(K=K)
    per_walker = 8 * (1 + K) * model.n_states
    monkeypatch.setattr(rcmdp._validate, "memory_bytes", lambda: 1000 * per_walker)
    res = rcmdp.train(model, "rcac", iterations=1, seed=0, progress=False, walkers=1000)
    assert res.hyperparameters["walkers"] == 1000
    with pytest.raises(ValueError, match="^walkers: 1001 needs an array of"):
        rcmdp.train(model, "rcac", iterations=1, seed=0, progress=False, walkers=1001)


def test_categorical_draw_stays_in_range_when_a_row_sums_below_u():
    """A row of probabilities may sum to a little under 1 by rounding; a uniform draw above
    that sum still picks the last category (not one past it)."""
    from rcmdp.algorithms.rcac import _draw

    class Top:  # a generator whose every draw is the largest float below 1
        def random(self, n):
            return np.full(n, np.nextafter(1.0, 0.0))

    probs = np.array([[0.25, 0.25, 0.25, 0.25 - 3e-16], [0.5, 0.5 - 3e-16, 0.0, 0.0]])
    np.testing.assert_array_equal(_draw(Top(), probs), [3, 3])


def test_td_critic_refuses_several_constraints_by_name():
    with pytest.raises(ValueError, match="^critic: the TD critic handles one constraint"):
        rcmdp.train(_cmdp(K=2), "rcac", iterations=1, seed=0, critic="td")


@pytest.mark.parametrize("normalize", [False, True])
def test_td_first_step_follows_algorithm_2(normalize):
    """One TD step from critics at 0 with every walker in state 0 (``p0``) and per-pair rewards:
    ``delta = r + lam d``, the critics move by ``zeta_w`` times the walkers' mean TD errors
    (``w(0) - lam u(0) = zeta_w mean r``), the actor by ``zeta_theta / (walkers divisor)``
    times the score sum (its expectation ``pi (R - pi . R)``, within 5 standard errors), and
    ``lam <- clip(lam - zeta_lam f (p0 . u - beta), 0, lam_max)`` (``f``, ``divisor`` the
    reward units of :class:`Units`, 1 raw)."""
    model = _cmdp().replace(p0=np.array([1.0, 0.0, 0.0, 0.0]))
    r, d, gamma, beta = np.asarray(model.r), np.asarray(model.d), model.gamma, model.beta
    walkers, lam0, zw, zt, zl, lam_max = 40_000, 2.0, 0.5, 0.3, 0.2, 50.0
    res = rcmdp.train(model, "rcac", iterations=1, seed=0, progress=False, critic="td",
                      walkers=walkers, lam0=lam0, zeta_w=zw, zeta_theta=zt, zeta_lam=zl,
                      lam_max=lam_max, normalize=normalize, select="last")  # fmt: skip
    w, u = res.hyperparameters["critic"], res.hyperparameters["constraint_critic"]
    assert np.all(w[1:] == 0.0) and np.all(u[1:] == 0.0)
    mean_d = u[0] / zw  # the walkers' mean constraint reward
    assert mean_d == pytest.approx(d[0].mean(), abs=5 * d[0].std() / np.sqrt(walkers))
    mean_r = (w[0] - lam0 * u[0]) / zw
    assert mean_r == pytest.approx(r[0].mean(), abs=5 * r[0].std() / np.sqrt(walkers))
    r_max, d_max = np.abs(r).max(), np.abs(d).max()
    f = r_max / (d_max * d_max / (1.0 - gamma)) if normalize else 1.0
    divisor = r_max + lam0 * d_max if normalize else 1.0
    assert res.lam == pytest.approx(np.clip(lam0 - zl * f * (u[0] - beta), 0.0, lam_max), rel=1e-12)
    R = r[0] + lam0 * d[0]
    expected = zt / divisor * (R - R.mean()) / 3.0  # pi uniform: pi (R - pi . R)
    se = zt / divisor * R.std() / np.sqrt(walkers)
    np.testing.assert_allclose(res.theta[0], expected, atol=5 * se)
    assert np.all(res.theta[1:] == 0.0)


@pytest.mark.parametrize("critic", ["exact", "td"])
def test_rcac_without_a_constraint_needs_constrained_false(critic):
    """Both critics refuse ``constrained=True`` on a model without ``d`` (the exact critic
    used to train it silently unconstrained), and train it with ``constrained=False``."""
    model = _cmdp().replace(d=None, beta=0.0)
    with pytest.raises(ValueError, match="^constrained: the model has no constraint reward d"):
        rcmdp.train(model, "rcac", iterations=2, seed=0, critic=critic)
    res = rcmdp.train(model, "rcac", iterations=2, seed=0, progress=False, critic=critic,
                      constrained=False)  # fmt: skip
    assert res.lam == 0.0 and np.all(np.isnan(res.history["robust_d"]))


# -- epirc -------------------------------------------------------------------------------------


def test_epirc_stopped_by_the_callback_returns_the_best_feasible_iterate():
    """A callback that stops the run keeps what was found: the returned policy is the best
    robustly feasible one recorded (re-evaluated by the core), not the uniform policy (it was,
    with an empty bisection history)."""
    model = _cmdp()
    seen = []

    def stop_after_5(k, record):
        seen.append(k)
        return k >= 5

    res = rcmdp.train(model, "epirc", iterations=200, seed=0, progress=False,
                      callback=stop_after_5)  # fmt: skip
    h = res.history
    assert seen == [0, 1, 2, 3, 4, 5] and list(h["iteration"]) == seen
    feasible = h["robust_d"] >= model.beta
    assert feasible.any()
    value = model.robust_return(res.policy, reward="r", tol=1e-10)
    assert value == pytest.approx(h["robust_r"][feasible].max(), abs=1e-7)
    levels = res.hyperparameters["levels"]
    assert res.hyperparameters["steps"] == 5 and sum(level["inner"] for level in levels) == 5


@pytest.mark.parametrize("algorithm,options", [("rcpg", {}), ("rcpg", {"gradient": "mc"}),
                                               ("rcac", {}), ("rcac", {"critic": "td"})])  # fmt: skip
def test_multiplier_is_projected_on_zero_to_lam_max(algorithm, options):
    """``lam <- clip(lam - step (g_d - beta), 0, lam_max)``: a constraint that always holds
    drives lam to 0 and no further, one that never holds to ``lam_max`` and no further."""
    model = _cmdp()
    kw = dict(iterations=30, seed=0, progress=False, zeta_lam=100.0, lam_max=3.0, **options)
    slack = rcmdp.train(model.replace(beta=-1e3), algorithm, lam0=1.0, **kw)
    assert slack.lam == 0.0 and np.all(slack.history["lam"] == 0.0)
    hopeless = rcmdp.train(model.replace(beta=1e3), algorithm, lam0=0.0, **kw)
    assert hopeless.lam == 3.0 and np.all(hopeless.history["lam"] == 3.0)


def _simplex_projection_by_bisection(y):
    """Euclidean projection of each row on the simplex: ``max(y - tau, 0)`` with the ``tau``
    that makes it sum to 1, found by bisection (not by sorting, as the product does)."""
    out = np.empty_like(y)
    for i, row in enumerate(y):
        lo, hi = row.min() - 1.0, row.max()
        for _ in range(200):
            tau = 0.5 * (lo + hi)
            lo, hi = (tau, hi) if np.maximum(row - tau, 0).sum() > 1 else (lo, tau)
        out[i] = np.maximum(row - 0.5 * (lo + hi), 0)
    return out


def test_project_simplex_is_the_euclidean_projection():
    from rcmdp.algorithms.epirc import project_simplex

    rng = np.random.default_rng(0)
    y = np.concatenate([rng.normal(size=(20, 4)), 3 * rng.normal(size=(20, 4)),
                        [[0.5, 0.5, 0.5, 0.5], [2.0, 2.0, -1.0, 0.0], [0.2, 0.3, 0.1, 0.4]],
                        1e16 + np.array([[0.0, 0.0, 4.0, 4.0]])])  # fmt: skip
    p = project_simplex(y)
    assert np.all(p >= 0) and np.allclose(p.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(p[:-1], _simplex_projection_by_bisection(y[:-1]), atol=1e-9)
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 0.5, 0.5])  # two equal leaders at 1e16


def test_core_projection_and_projected_step_are_numpys_bit_for_bit():
    """The core's projection and Polyak step do numpy's arithmetic operation for operation
    (pairwise summation of the gain included), so EpiRC's iterates did not move when they
    moved into the core: random rows of every width, ties, zero entries, huge steps, and steps
    capped or not, against the numpy code they replaced (``tests/reference.py``)."""
    from reference import numpy_polyak_step, numpy_project_simplex

    from rcmdp import _core

    rng = np.random.default_rng(11)
    for trial in range(300):
        S, A = int(rng.integers(1, 160)), int(rng.integers(1, 9))
        pi = softmax(rng.normal(size=(S, A)) * rng.choice([0.1, 3.0, 30.0]))
        pi[rng.random((S, A)) < 0.2] = 0.0
        pi[pi.sum(axis=1) == 0, 0] = 1.0
        pi /= pi.sum(axis=1, keepdims=True)
        q = np.round(rng.normal(size=(S, A)), int(rng.integers(0, 3)))  # ties
        x = rng.uniform(0.0, 3.0, S)
        direction = x[:, None] * q if trial % 2 else q
        scale = float(rng.choice([1e-3, 1.0, 1e16]))
        y = pi + scale * direction
        np.testing.assert_array_equal(_core.project_simplex(y.ravel(), A).reshape(S, A),
                                      numpy_project_simplex(y))  # fmt: skip
        target, alpha_max = float(rng.choice([1e-6, 1e-2, 1.0, 1e3])), float(rng.uniform(0.1, 5))
        got = _core.polyak_step(pi.ravel(), direction.ravel(), x, q.ravel(), A, target,
                                alpha_max, 30).reshape(S, A)  # fmt: skip
        np.testing.assert_array_equal(got, numpy_polyak_step(pi, direction, x, q, target,
                                                             alpha_max))  # fmt: skip


def test_core_projected_step_names_a_misshapen_argument():
    from rcmdp import _core

    with pytest.raises(ValueError, match="direction: expected 2 x 3 values, got 5"):
        _core.polyak_step(np.full(6, 1 / 3), np.zeros(5), np.ones(2), np.zeros(6), 3, 0.1, 1.0, 30)
    with pytest.raises(ValueError, match="y: expected rows of 4 entries, got 6 values"):
        _core.project_simplex(np.zeros(6), 4)


def test_min_norm_combination_solves_its_quadratic_program():
    """Frank-Wolfe's weights against SLSQP on ``min ||mu G||^2`` over the simplex."""
    import scipy.optimize as so

    from rcmdp.algorithms.epirc import _min_norm_combination

    rng = np.random.default_rng(1)
    for n in (1, 2, 3):
        G = rng.normal(size=(n, 6))
        G[0] += 2.0  # not all through the origin
        mu = _min_norm_combination(G)
        assert np.all(mu >= 0) and mu.sum() == pytest.approx(1.0)
        ref = so.minimize(lambda m, G=G: np.sum((m @ G) ** 2), np.full(n, 1.0 / n),
                          method="SLSQP", bounds=[(0, 1)] * n,
                          constraints=[{"type": "eq", "fun": lambda m: m.sum() - 1}],
                          options={"ftol": 1e-14})  # fmt: skip
        assert np.sum((mu @ G) ** 2) <= ref.fun + 1e-6


def _deterministic_policies(S, A):
    for actions in itertools.product(range(A), repeat=S):
        yield np.eye(A)[list(actions)]


def test_epirc_bisection_brackets_the_constrained_optimum():
    """The bracket's top ``hi`` is a certified upper bound (at most the robust optimum of r
    alone, at least every robustly feasible deterministic policy's return, by brute force) and
    only falls where a certificate allows; the search bound ``top`` starts there; every level
    is the midpoint of ``lo`` and ``top`` (or ``top`` itself, retried from another start); a
    reached level raises lo (to a return some feasible iterate reached, within ``REACHED``
    bracket tolerances of the level); a missed one lowers ``top`` to it, never ``hi`` below a
    feasible return; the result is feasible and at least the last lo; every record's ``delta``
    is ``max(level - rho_r, beta - rho_d)``."""
    from rcmdp.algorithms.epirc import REACHED

    model = random_cmdp(4, 3, n_constraints=1, budget=0.1, seed=4)
    res = rcmdp.train(model, "epirc", iterations=400, seed=0, progress=False, inner=20)
    levels = res.hyperparameters["levels"]
    reached = [level["reached"] for level in levels]
    assert any(reached) and not all(reached)
    top = model.p0 @ model.solve(tol=1e-12).v
    feasible = [model.robust_return(p, reward="r") for p in _deterministic_policies(4, 3)
                if model.robust_return(p, reward="d") >= model.beta]  # fmt: skip
    assert max(feasible) <= levels[-1]["hi"] <= levels[0]["hi"] <= top + 1e-6
    assert levels[0]["top"] == levels[0]["hi"]
    slack = REACHED * res.hyperparameters["tol"] * max(1.0, abs(levels[0]["hi"]))
    for a, b in zip(levels, levels[1:]):
        assert a["level"] in (0.5 * (a["lo"] + a["top"]), a["top"])
        assert b["hi"] <= a["hi"]
        if a["reached"]:  # lo rises to the return reached, within REACHED of the bracket
            assert b["lo"] >= max(a["lo"], a["level"] - slack)
        elif a["level"] < a["top"]:
            assert b["top"] <= a["level"] and b["lo"] == a["lo"]
    value = model.robust_return(res.policy, reward="r", tol=1e-10)
    assert res.satisfied(model) and value >= levels[-1]["lo"] - 1e-9
    assert value <= res.hyperparameters["upper"] + 1e-9
    h = res.history
    np.testing.assert_allclose(
        h["delta"], np.maximum(h["level"] - h["robust_r"], model.beta - h["robust_d"]), atol=1e-12)


def test_epirc_warm_start_and_lower_level():
    """The first record is the warm start (None: uniform; or the policy given); from an
    infeasible start the bracket's lo is a return no policy falls below (every deterministic
    policy's robust return, and ``min r / (1 - gamma)`` itself, are above it)."""
    model = _cmdp()
    uniform = np.full((4, 3), 1.0 / 3.0)
    res = rcmdp.train(model, "epirc", iterations=3, seed=0, progress=False, warm_start=None)
    assert res.history["robust_r"][0] == pytest.approx(model.robust_return(uniform, reward="r"))
    infeasible = max(_deterministic_policies(4, 3),
                     key=lambda p: model.robust_return(p, reward="r"))  # fmt: skip
    assert model.robust_return(infeasible, reward="d") < model.beta
    res = rcmdp.train(model, "epirc", iterations=3, seed=0, progress=False,
                      warm_start=infeasible)  # fmt: skip
    assert res.history["robust_r"][0] == pytest.approx(model.robust_return(infeasible, reward="r"))
    lo = res.hyperparameters["levels"][0]["lo"]
    floor = np.min(model.r) / (1.0 - model.gamma)
    assert floor - 1e-6 <= lo <= floor
    with pytest.raises(ValueError, match="^warm_start: expected 'lagrangian'"):
        rcmdp.train(model, "epirc", iterations=3, seed=0, warm_start="best")


@pytest.mark.parametrize("name", ["eta", "tol", "relax"])
@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf])
def test_epirc_step_options_must_be_positive_and_finite(name, bad):
    model = _cmdp()
    with pytest.raises(ValueError, match=f"^{name}: expected"):
        rcmdp.train(model, "epirc", iterations=3, seed=0, **{name: bad})
    rcmdp.train(model, "epirc", iterations=3, seed=0, progress=False, **{name: 0.5})


def test_epirc_records_every_kth_step():
    res = rcmdp.train(_cmdp(), "epirc", iterations=20, seed=0, progress=False, record_every=3)
    assert len(res.history["iteration"]) >= 2 and np.all(res.history["iteration"] % 3 == 0)


@pytest.mark.parametrize("algorithm,options", [("rcpg", {}), ("rcpg", {"gradient": "mc"}),
                                               ("rcac", {}), ("rcac", {"critic": "td"}),
                                               ("lrcpg", {"goal": [3]})])  # fmt: skip
def test_a_callback_returning_true_stops_at_that_record(algorithm, options):
    seen = []

    def stop_at_3(k, record):
        seen.append(k)
        return k >= 3

    res = rcmdp.train(_cmdp(), algorithm, iterations=50, seed=0, progress=False,
                      record_every=1, callback=stop_at_3, **options)  # fmt: skip
    assert seen == [0, 1, 2, 3] and list(res.history["iteration"]) == seen


# -- rcpg: Monte-Carlo parts -------------------------------------------------------------------


@pytest.mark.parametrize("sparse,A", [(False, 3), (True, 3), (True, 1)])
def test_constraint_steps_read_each_constraint_along_the_episodes(sparse, A):
    """Per-step rewards of every d_k at ``(s_t, a_t, s_{t+1})`` (per pair or per transition,
    dense or sparse), 0 past an episode's end: read here by numpy indexing of the arrays given.
    (With one action and the last state terminal, an ended episode's padding steps sit in the
    last row of the sparse kernel, at a next state outside its pattern.)"""
    import scipy.sparse as sps

    from rcmdp.algorithms.rcpg import constraint_steps
    from rcmdp.sampler import Sampler

    rng = np.random.default_rng(0)
    S = 4
    P = rng.dirichlet(np.ones(S), size=(S, A))
    P[P < 0.15] = 0.0
    P[S - 1, :, S - 1] = 0.0  # the terminal state has no self-loop
    P /= P.sum(axis=-1, keepdims=True)
    d_pair, d_move = -rng.random((S, A)), -rng.random((S, A, S)) * (P > 0)
    kernel = sps.csr_array(P.reshape(S * A, S)) if sparse else P
    move = sps.csr_array(d_move.reshape(S * A, S)) if sparse else d_move
    model = rcmdp.RCMDP(kernel, rng.random((S, A)), 0.9, 0.1, d=[d_pair, move],
                        beta=[-5.0, -5.0])  # fmt: skip
    terminal = np.array([False, False, A > 1, A == 1])
    ep = Sampler(model).episodes(softmax(rng.normal(size=(S, A))), 7, 60, seed=1,
                                 terminal=terminal)  # fmt: skip
    assert ep.lengths.min() < 7  # some episodes end early
    s, a, s_next = ep.states[:, :-1], ep.actions, ep.states[:, 1:]
    inside = np.arange(7)[None, :] < ep.lengths[:, None]
    for k, ref in enumerate((d_pair[s, a], d_move[s, a, s_next])):
        np.testing.assert_array_equal(constraint_steps(model, k, ep), np.where(inside, ref, 0.0))


@pytest.mark.parametrize("worst_case", ["separate", "r", "nominal"])
def test_monte_carlo_constraint_values_are_each_constraints_own(worst_case):
    """With several constraints each multiplier moves by its own sampled constraint return:
    ``g_d = lam0 - lam1 + beta`` (raw steps, no clip) must be, within 5 standard errors, the
    exact value of that d_k on the kernel its episodes come from (``"separate"``: d_k's own
    worst case; ``"r"``: r's; ``"nominal"``: P), evaluated by the core."""
    base = _cmdp()
    d = np.asarray(base.d)
    model = base.replace(d=[d, d - 1.0], beta=[-5.0, -15.0])
    pi = np.full((4, 3), 1.0 / 3.0)
    episodes, lam0 = 4000, np.array([100.0, 100.0])
    res = rcmdp.train(model, "rcpg" if worst_case != "nominal" else "cpg", iterations=1, seed=0,
                      progress=False, gradient="mc", episodes=episodes, lam0=lam0, lam_kp=0.0,
                      zeta_lam=1.0, zeta_theta=0.0, normalize=False, lam_max=1e6,
                      **({} if worst_case == "nominal" else {"worst_case": worst_case}))  # fmt: skip
    g_d = lam0 - res.lam + model.beta
    for k in range(2):
        if worst_case == "separate":
            exact = model.robust_return(pi, reward=("d", k), tol=1e-12)
        else:
            kernel = _kernel(model, pi, "r" if worst_case == "r" else "nominal", 0.0)
            exact = rcmdp.RCMDP(kernel, model.r, model.gamma, 0.0, d=[d, d - 1.0],
                                p0=model.p0).robust_return(pi, reward=("d", k), tol=1e-12)  # fmt: skip
        assert g_d[k] == pytest.approx(exact, abs=5 * 3.0 / np.sqrt(episodes))


@pytest.mark.parametrize("step", ["gradient", "pmd"])
def test_polyak_step_reaches_its_target_gain_within_the_cap(step):
    """The projected step's first-order gain ``sum_s x(s) (pi'(s) - pi(s)) . q(s)`` equals the
    target when a step within ``eta`` spreads reaches it; otherwise the capped step (which moves
    pi by at most ``eta / spread`` times the direction, the projection being non-expansive) falls
    short; a direction without spread leaves pi unchanged."""
    from rcmdp.algorithms.epirc import _polyak_step

    rng = np.random.default_rng(5)
    pi = softmax(rng.normal(size=(4, 3)))
    q, x = rng.normal(size=(4, 3)), rng.uniform(0.5, 2.0, 4)

    def gain(p):
        return float(np.sum(x[:, None] * (p - pi) * q))

    direction = q if step == "pmd" else x[:, None] * q
    spread = np.max(direction.max(axis=1) - direction.min(axis=1))
    eta = 0.3
    centred = direction - direction.mean(axis=1, keepdims=True)
    for target in (1e-3, 1e-2):
        p = _polyak_step(pi, q, x, target, eta, step)
        assert np.all(p >= 0) and np.allclose(p.sum(axis=1), 1.0)
        assert gain(p) == pytest.approx(target, rel=1e-6)
        # a small step from an interior policy is not clipped: it moves along the (row-centred)
        # direction, x q for "gradient", q itself for "pmd" (the occupancy weight dropped)
        alpha = np.sum((p - pi) * centred) / np.sum(centred * centred)
        np.testing.assert_allclose(p - pi, alpha * centred, atol=1e-12)
    capped = _polyak_step(pi, q, x, 1e3, eta, step)
    assert 0 < gain(capped) < 1e3
    assert np.linalg.norm(capped - pi) <= eta / spread * np.linalg.norm(direction) + 1e-12
    assert gain(_polyak_step(pi, q, x, 1e3, 10 * eta, step)) > gain(capped)
    flat = np.repeat(rng.normal(size=(4, 1)), 3, axis=1)
    np.testing.assert_array_equal(_polyak_step(pi, flat, x, 1e-2, eta, step), pi)


@pytest.mark.parametrize("reward_to_go", [False, True])
@pytest.mark.parametrize("with_baseline", [False, True])
def test_monte_carlo_gradient_on_a_batch_worked_by_hand(reward_to_go, with_baseline):
    """Two episodes written out: the full return weighs every step's score, reward-to-go step
    t's by ``sum_{t' >= t} gamma^t' x_t'``, a baseline subtracts ``gamma^t b(s_t)``; steps past
    an episode's length count for nothing; the mean is over episodes. The scores
    ``e_a - pi(s)`` are written by hand."""
    from types import SimpleNamespace

    from rcmdp.algorithms.rcpg import monte_carlo_gradient

    gamma = 0.5
    pi = np.array([[0.25, 0.75], [0.6, 0.4]])
    # episode 0: (s0, a1, x=1) -> (s1, a0, x=2) -> s0 ; episode 1: (s1, a1, x=4), then ended
    batch = SimpleNamespace(states=np.array([[0, 1, 0], [1, 0, 0]]),
                            actions=np.array([[1, 0], [1, 0]]), lengths=np.array([2, 1]))  # fmt: skip
    x = np.array([[1.0, 2.0], [4.0, 0.0]])  # the sampler pads ended episodes with 0
    b = np.array([0.5, 3.0]) if with_baseline else None

    def score(s, a):
        out = np.zeros((2, 2))
        out[s, a] += 1.0
        out[s] -= pi[s]
        return out

    if reward_to_go:
        w00, w01, w10 = 1.0 + gamma * 2.0, gamma * 2.0, 4.0
    else:
        w00 = w01 = 1.0 + gamma * 2.0
        w10 = 4.0
    if with_baseline:
        w00, w01, w10 = w00 - b[0], w01 - gamma * b[1], w10 - b[1]
    expected = (w00 * score(0, 1) + w01 * score(1, 0) + w10 * score(1, 1)) / 2.0
    got = monte_carlo_gradient(pi, gamma, x, batch, reward_to_go=reward_to_go, baseline=b)
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def _segment_derivative(model, key, pi, p, t=1e-6):
    """d/dt rho_hat(pi + t (p - pi), key) at 0, by a forward difference of the core's robust
    return along the segment (policies all the way)."""
    f = lambda q: model.robust_return(q, reward=key, tol=1e-13)  # noqa: E731
    return (f(pi + t * (p - pi)) - f(pi)) / t


def test_bundle_step_gains_the_target_on_every_near_active_function():
    """The min-norm element ``g*`` of the near-active functions' gradients has ``<G_i, g*> >=
    |g*|^2`` for each of them, so the step ``target g* / |g*|^2`` gains at least ``target`` on
    every one at first order (measured here along the step by finite differences)."""
    from rcmdp.algorithms.epirc import NEAR_ACTIVE, _bundle_step, _Pieces

    base = _cmdp(K=2)
    d = np.asarray(base.d[0])
    model = base.replace(d=[d, d[:, ::-1].copy()], beta=[-4.6, -4.6])
    pi = np.full((4, 3), 1.0 / 3.0)
    pieces = _Pieces(model, None)
    values, grads, _, _ = pieces(pi)
    b = values[0] + 0.2
    beta = np.asarray(model.beta)
    gaps = pieces.gaps(values, b, beta)
    np.testing.assert_array_equal(gaps, np.concatenate(([b - values[0]], beta - values[1:])))
    near = np.flatnonzero(gaps >= gaps.max() - NEAR_ACTIVE * abs(gaps.max()))
    assert len(near) >= 2  # a bundle, not one function
    target = 1e-3
    p = _bundle_step(pi, gaps, grads, target)
    assert np.all(p >= 0) and np.allclose(p.sum(axis=1), 1.0) and not np.allclose(p, pi)
    keys = ["r", ("d", 0), ("d", 1)]
    for i in near:
        assert _segment_derivative(model, keys[i], pi, p) >= target * (1 - 1e-3)


def test_epirc_bundle_steps_move_an_infeasible_uniform_start_to_feasibility():
    """Two constraints, warm start None: the uniform policy violates them; the bundle steps
    reach a policy meeting both, whose return is at most the occupancy LP's optimum
    (tests/test_constrained.py's independent LP; budget 0)."""
    from test_constrained import occupancy_lp_value

    model = random_cmdp(4, 3, n_constraints=2, budget=0.0, tightness=0.5, seed=2)
    uniform = np.full((4, 3), 1.0 / 3.0)
    assert np.any(model.robust_return(uniform, reward="d") < model.beta)
    res = rcmdp.train(model, "epirc", iterations=300, seed=0, progress=False, warm_start=None,
                      step="bundle")  # fmt: skip
    assert res.hyperparameters["step"] == "bundle" and res.satisfied(model, tol=1e-9)
    assert model.robust_return(res.policy, reward="r") <= occupancy_lp_value(model) + 1e-6


@pytest.mark.parametrize("relax", [0.01, 0.02])
def test_epirc_first_step_gains_relax_times_delta(relax):
    """Polyak's rule: from the uniform start, the first step's gain on the active function is
    ``relax * Delta_b`` (at first order; the steps here are small, so the realised gain, read
    from the history's exact returns, agrees within 3%)."""
    model = _cmdp()
    res = rcmdp.train(model, "epirc", iterations=1, seed=0, progress=False, warm_start=None,
                      inner=1, relax=relax, eta=100.0, step="gradient")  # fmt: skip
    h = res.history
    gaps0 = [h["level"][0] - h["robust_r"][0], model.beta - h["robust_d"][0]]
    active = int(np.argmax(gaps0))
    assert h["delta"][0] == pytest.approx(gaps0[active]) and h["delta"][0] > 0
    value = h["robust_r"] if active == 0 else h["robust_d"]
    assert value[1] - value[0] == pytest.approx(relax * h["delta"][0], rel=0.03)


def test_epirc_history_times_lie_within_the_call():
    start = time.perf_counter()
    res = rcmdp.train(_cmdp(), "epirc", iterations=20, seed=0, progress=False)
    wall = time.perf_counter() - start
    h = res.history
    assert np.all(h["time"] >= 0) and np.all(np.diff(h["time"]) >= 0)
    assert np.all(h["record_time"] >= 0) and h["time"][-1] + h["record_time"].sum() <= wall


def test_epirc_on_a_scenario_set_starts_uniform():
    """A scenario set has no multiplier search: the default warm start is the uniform policy
    (its first record is the uniform policy's worst return over the scenarios)."""
    base = _cmdp()
    rng = np.random.default_rng(7)
    Ps = [np.asarray(base.P), rng.dirichlet(np.ones(4), size=(4, 3))]
    model = rcmdp.ScenarioRCMDP(Ps, base.r, base.gamma, d=base.d, beta=-6.0, p0=base.p0)
    res = rcmdp.train(model, "epirc", iterations=2, seed=0, progress=False)
    uniform = np.full((4, 3), 1.0 / 3.0)
    worst = min(rcmdp.RCMDP(P, base.r, base.gamma, 0.0, p0=base.p0).robust_return(uniform)
                for P in Ps)  # fmt: skip
    assert res.history["robust_r"][0] == pytest.approx(worst, abs=1e-9)


def test_epirc_bracket_and_step_rules():
    """A warm start whose constraint value exceeds beta by more than the evaluations'
    accuracy is feasible: lo starts at its return; one that meets it only with equality is
    not counted feasible (its exact value may lie below beta by the rounding), so that every
    policy EpiRC keeps passes ``satisfied``; a reached level moves lo to the return reached
    there (at least the old lo, at most hi); ``step="auto"`` is the trust-region step."""
    from rcmdp.algorithms.epirc import VALUE_TOL

    model = random_cmdp(4, 3, n_constraints=1, budget=0.1, seed=4)
    warm = np.full((4, 3), 1.0 / 3.0)
    g_d = model.robust_return(warm, reward="d", tol=1e-12)
    kw = dict(iterations=400, seed=0, progress=False, inner=20, warm_start=warm, step="auto")
    res = rcmdp.train(model.replace(beta=g_d - 2 * VALUE_TOL), "epirc", **kw)
    assert res.hyperparameters["step"] == "trust"
    levels, h = res.hyperparameters["levels"], res.history
    assert levels[0]["lo"] == pytest.approx(model.robust_return(warm, reward="r"), abs=1e-8)
    assert any(level["reached"] for level in levels[:-1])
    for a, b in zip(levels, levels[1:]):
        if a["reached"]:
            reached_r = h["robust_r"][h["level"] == a["level"]][-1]
            assert b["lo"] == max(a["lo"], min(reached_r, a["hi"]))
    tight = rcmdp.train(model.replace(beta=g_d), "epirc", **kw)
    assert tight.hyperparameters["levels"][0]["lo"] < model.robust_return(warm, reward="r") - 1.0
    assert tight.satisfied(model.replace(beta=g_d))
    two = rcmdp.train(_cmdp(K=2), "epirc", iterations=2, seed=0, progress=False, step="auto")
    assert two.hyperparameters["step"] == "trust"
