"""Contracts of the learning algorithms that the mutation run (docs/RELIABILITY.md, "Python:
a sample of algorithms/") found unchecked: each test states the property it checks and the
independent reference it checks it against (finite differences of the core's exact robust
returns, the float64 range, the documented update rule on hand-built inputs). No test pins a
default hyperparameter value: defaults may be re-tuned; these contracts must hold for any."""

from __future__ import annotations

import numpy as np
import pytest

import rcmdp
from rcmdp.domains import navigation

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
