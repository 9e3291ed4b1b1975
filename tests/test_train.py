"""The learning algorithms (paper, Algorithms 1 and 2, section 4) against independent references:
the exact gradient (Monte-Carlo unbiasedness), Altman's occupancy LP (HiGHS) for constrained
MDPs, the robust constraint, the robust value of a frozen policy (RC-AC's critic)."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import scipy.optimize as so
from conftest import assert_sigint_stops

import rcmdp
from rcmdp.algorithms import Schedule
from rcmdp.algorithms.rcpg import monte_carlo_gradient
from rcmdp.policy import score_sum, softmax
from rcmdp.sampler import Sampler

# -- helpers ---------------------------------------------------------------------------------


def occupancy_lp(P, r, d, gamma, p0, beta):
    """Altman's LP: max sum x r s.t. flow constraints, sum x d >= beta, x >= 0 (HiGHS)."""
    S, A, _ = P.shape
    A_eq = np.zeros((S, S * A))
    for s in range(S):
        for a in range(A):
            A_eq[s, s * A + a] += 1.0
            A_eq[:, s * A + a] -= gamma * P[s, a]
    res = so.linprog(
        -r.ravel(), A_ub=-d.reshape(1, -1), b_ub=[-beta], A_eq=A_eq, b_eq=p0,
        bounds=(0, None), method="highs",
    )  # fmt: skip
    assert res.status == 0
    x = res.x.reshape(S, A)
    return -res.fun, x


def constrained_mdp(seed, S=5, A=3, gamma=0.9, budget=0.0):
    """A random CMDP whose constraint is active: beta halfway between the constraint return of
    the unconstrained optimum and the best constraint return (robust ones when budget > 0)."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(S, 0.5), size=(S, A))
    r = rng.uniform(0, 1, (S, A))
    d = -rng.uniform(0, 1, (S, A))
    p0 = np.full(S, 1.0 / S)
    m = rcmdp.RCMDP(P, r, gamma, budget, d=d, p0=p0)
    d_unconstrained = m.robust_return(m.solve().policy, reward="d")
    d_best = p0 @ rcmdp.RCMDP(P, d, gamma, budget, p0=p0).solve().v
    assert d_best > d_unconstrained + 0.1  # room for an active constraint
    return m.replace(beta=d_unconstrained + 0.5 * (d_best - d_unconstrained)), (P, r, d)


# Exact gradients, a constant theta step and a damped multiplier: the settings under which the
# last iterate converges (see the rcpg docstring; the paper's plain multiplier oscillates).
CONVERGENT = dict(
    gradient="exact", direction="vanilla", zeta_theta=Schedule(5.0), zeta_lam=Schedule(1.0, 0.6, 100.0), lam_kp=0.5,
    normalize=False, record_every=1000, progress=False,
)  # fmt: skip


# -- Monte-Carlo gradients are unbiased ---------------------------------------------------------


@pytest.mark.parametrize("nature", ["nominal", "lagrangian", "r"])
@pytest.mark.parametrize("variant", ["paper", "reward_to_go_baseline"])
def test_monte_carlo_gradient_is_unbiased(nature, variant):
    rng = np.random.default_rng(3)
    S, A, gamma, lam = 4, 3, 0.7, 0.6
    P = rng.dirichlet(np.ones(S), size=(S, A))
    model = rcmdp.RCMDP(P, rng.uniform(-1, 1, (S, A)), gamma, 0.4, d=rng.uniform(-1, 1, (S, A)))
    pi = softmax(rng.normal(size=(S, A)))
    exact = model.policy_gradient(pi, lam=lam, nature="nominal" if nature == "nominal" else nature)
    if nature == "nominal":
        sampler = Sampler(model)
        v_hat = model.with_budget(0.0).evaluate(pi, lam=lam)
    else:
        v_hat = model.evaluate(pi, lam=lam, reward=nature)
        sampler = Sampler(model, model.worst_case(v_hat, lam=lam, reward=nature))
    horizon = 70  # gamma^T < 1e-10: the truncation bias is negligible
    estimates = []
    for b in range(120):
        ep = sampler.episodes(pi, horizon, 250, seed=b)
        x = ep.rewards + lam * ep.constraint
        if variant == "paper":
            estimates.append(monte_carlo_gradient(pi, gamma, x, ep))
        else:
            estimates.append(monte_carlo_gradient(pi, gamma, x, ep, True, v_hat))
    est = np.array(estimates)
    mean, se = est.mean(axis=0), est.std(axis=0, ddof=1) / np.sqrt(len(est))
    z = (mean - exact.grad) / se
    assert np.abs(z).max() < 4.5, np.abs(z).max()
    # And the estimate is informative: its error is far below the gradient's size.
    assert np.abs(mean - exact.grad).max() < 0.1 * np.abs(exact.grad).max()


def test_score_sum_matches_explicit_loop():
    rng = np.random.default_rng(0)
    pi = softmax(rng.normal(size=(5, 3)))
    s, a, w = rng.integers(0, 5, 40), rng.integers(0, 3, 40), rng.normal(size=40)
    ref = np.zeros((5, 3))
    for si, ai, wi in zip(s, a, w):
        ref[si] -= wi * pi[si]
        ref[si, ai] += wi
    np.testing.assert_allclose(score_sum(pi, s, a, w), ref, atol=1e-12)


# -- constrained optimum (budget 0): Altman's LP ------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("algorithm", ["cpg", "rcpg"])
def test_budget_zero_reaches_the_occupancy_lp_optimum(seed, algorithm):
    model, (P, r, d) = constrained_mdp(seed)
    opt, x = occupancy_lp(P, r, d, model.gamma, model.p0, model.beta)
    pi_lp = x / x.sum(axis=1, keepdims=True)
    assert (np.sort(pi_lp, axis=1)[:, -2] > 1e-6).any()  # the LP optimum randomises
    res = rcmdp.train(model, algorithm, iterations=3000, seed=0, **CONVERGENT)
    got_r = model.robust_return(res.policy, reward="r")
    got_d = model.robust_return(res.policy, reward="d")
    assert abs(got_r - opt) <= 0.02 * abs(opt)
    assert got_d >= model.beta - 0.01 * abs(model.beta)


# -- robust constraint (budget > 0) ---------------------------------------------------------------


@pytest.mark.parametrize("worst_case", ["d", "separate"])
def test_rcpg_meets_the_robust_constraint_where_cpg_fails(worst_case):
    model, _ = constrained_mdp(4, budget=0.3)
    nominal = model.with_budget(0.0)
    assert model.solve().v @ model.p0 < nominal.solve().v @ model.p0 - 0.1  # robustness matters
    rc = rcmdp.train(model, "rcpg", iterations=3000, seed=0, worst_case=worst_case, **CONVERGENT)
    c = rcmdp.train(model, "cpg", iterations=3000, seed=0, **CONVERGENT)
    tol = 0.01 * abs(model.beta)
    assert model.robust_return(rc.policy, reward="d") >= model.beta - tol
    assert model.robust_return(c.policy, reward="d") < model.beta - 10 * tol
    # CPG meets its own (nominal) constraint: the difference is robustness, not convergence.
    assert nominal.robust_return(c.policy, reward="d") >= model.beta - tol


def test_shared_lagrangian_worst_case_can_miss_the_robust_constraint():
    """Proposition 2's shared worst case: the multiplier sees d on the kernel that minimises
    r + lam d, above the robust constraint value, and lets the policy violate it here."""
    model, _ = constrained_mdp(4, budget=0.3)
    rc = rcmdp.train(model, "rcpg", iterations=3000, seed=0, worst_case="lagrangian",
                     select="last", **CONVERGENT)  # fmt: skip
    pi = rc.policy
    seen = model.policy_gradient(pi, lam=rc.lam, reward="d", nature="lagrangian").value
    robust = model.robust_return(pi, reward="d")
    assert seen >= model.beta - 0.01 * abs(model.beta)  # what the algorithm believes
    assert robust < model.beta - 0.1 * abs(model.beta)  # what holds in the worst case


# -- the algorithms through the one entry point --------------------------------------------------


def _small_cmdp():
    model, _ = constrained_mdp(0, S=6, budget=0.2)
    return model


@pytest.mark.parametrize("algorithm", rcmdp.algorithms.ALGORITHMS)
def test_train_api_and_thread_independence(algorithm):
    model = _small_cmdp()
    kw = dict(iterations=40, seed=7, progress=False)
    if algorithm == "lrcpg":
        kw["goal"] = [0]
    a = rcmdp.train(model, algorithm, threads=1, **kw)
    b = rcmdp.train(model, algorithm, threads=2, **kw)
    assert isinstance(a, rcmdp.TrainResult)
    assert a.policy.shape == (6, 3) and a.theta.shape == (6, 3)
    np.testing.assert_allclose(a.policy.sum(axis=1), 1.0)
    for key in ("iteration", "robust_r", "robust_d", "nominal_r", "nominal_d", "lam", "time"):
        assert key in a.history
        if key not in ("time",):
            np.testing.assert_array_equal(a.history[key], b.history[key])
    np.testing.assert_array_equal(a.theta, b.theta)
    # Exact gradients (the default) use no randomness; sampled ones change with the seed.
    mc = {"rcac": {"critic": "td"}, "epirc": None}.get(algorithm, {"gradient": "mc"})
    if mc is not None:
        a = rcmdp.train(model, algorithm, threads=1, **kw, **mc)
        b = rcmdp.train(model, algorithm, threads=2, **kw, **mc)
        np.testing.assert_array_equal(a.theta, b.theta)
        c = rcmdp.train(model, algorithm, threads=1, **{**kw, "seed": 8}, **mc)
        assert not np.array_equal(a.theta, c.theta)


def test_train_rejects_bad_arguments():
    model = _small_cmdp()
    with pytest.raises(ValueError, match="algorithm"):
        rcmdp.train(model, "ppo", iterations=1, seed=0)
    with pytest.raises(ValueError, match="iterations"):
        rcmdp.train(model, "rcpg", iterations=0, seed=0)
    with pytest.raises(TypeError, match="seed"):
        rcmdp.train(model, "rcpg", iterations=1, seed=1.5)
    with pytest.raises(TypeError, match="model"):
        rcmdp.train("model", "rcpg", iterations=1, seed=0)
    with pytest.raises(ValueError, match="worst_case"):
        rcmdp.train(model, "rcpg", iterations=1, seed=0, worst_case="best")
    no_d = rcmdp.RCMDP(model.P, model.r, model.gamma, 0.1)
    with pytest.raises(ValueError, match="constraint"):
        rcmdp.train(no_d, "cpg", iterations=1, seed=0)
    assert rcmdp.train(no_d, "pg", iterations=2, seed=0, progress=False).lam == 0.0


def test_callback_sees_records_and_can_stop(capsys):
    model = _small_cmdp()
    seen = []

    def callback(k, record):
        seen.append((k, record["robust_r"]))
        return k >= 4

    res = rcmdp.train(model, "rcpg", iterations=100, seed=0, callback=callback, progress=False)
    assert [k for k, _ in seen] == [0, 1, 2, 3, 4]
    assert len(res.history["iteration"]) == 5
    assert capsys.readouterr().err == ""


def test_progress_bar_when_asked(capsys):
    rcmdp.train(_small_cmdp(), "cpg", iterations=3, seed=0, progress=True)
    err = capsys.readouterr().err
    assert "cpg" in err and "3/3" in err and "robust r" in err


def test_rcpg_improves_the_lagrangian_with_monte_carlo_gradients():
    """The paper's estimator, default schedules: the robust Lagrangian return goes up."""
    model = _small_cmdp()
    res = rcmdp.train(model, "rcpg", iterations=300, seed=1, episodes=128, reward_to_go=True,
                      baseline=True, progress=False, gradient="mc")  # fmt: skip
    h = res.history
    start = h["robust_r"][0] + h["lam"][0] * (h["robust_d"][0] - model.beta)
    end_pi = res.policy
    end = model.robust_return(end_pi, lam=h["lam"][0])
    assert end > model.robust_return(np.full((6, 3), 1 / 3), lam=h["lam"][0])
    assert np.isfinite(start)


# -- RC-AC ------------------------------------------------------------------------------------


def test_rcac_critic_learns_the_robust_value_of_a_frozen_policy():
    """With the actor and lam frozen, Algorithm 2's critic is robust TD(0) against its own
    worst case: it converges to the robust Lagrangian value of the policy."""
    model = _small_cmdp()
    rng = np.random.default_rng(0)
    theta0 = rng.normal(size=(6, 3))
    res = rcmdp.train(
        model, "rcac", iterations=6000, seed=0, walkers=256, theta0=theta0, lam0=0.5, critic="td",
        zeta_theta=0.0, zeta_lam=0.0, zeta_w=Schedule(0.5, 0.7, 200.0), record_every=10**6,
        progress=False,
    )  # fmt: skip
    np.testing.assert_array_equal(res.theta, theta0)
    v = model.evaluate(softmax(theta0), lam=0.5)
    w = res.hyperparameters["critic"]
    np.testing.assert_allclose(w, v, atol=0.03 * np.abs(v).max())
    # The plain nominal value is far enough away that the test tells the two apart.
    v_nom = model.with_budget(0.0).evaluate(softmax(theta0), lam=0.5)
    assert np.abs(v_nom - v).max() > 0.2 * np.abs(v).max()


def test_rcac_learns_a_better_policy():
    model = _small_cmdp()
    res = rcmdp.train(model, "rcac", iterations=3000, seed=0, constrained=False, progress=False,
                      record_every=3000)  # fmt: skip
    uniform = np.full((6, 3), 1 / 3)
    assert model.robust_return(res.policy, reward="r") > model.robust_return(uniform, reward="r")


# -- Lyapunov ----------------------------------------------------------------------------------


def test_goal_lyapunov_and_descent_check():
    from rcmdp.domains import navigation

    model = navigation(n=5, budget=0.2)
    goal = model.n_states - 1
    V = rcmdp.lyapunov.goal_lyapunov(model, [goal])
    assert V[goal] == pytest.approx(0.0, abs=1e-9)
    assert (np.delete(V, goal) >= 1.0 - 1e-9).all()
    # The policy that minimises the time to goal makes V descend against every kernel.
    helper_policy = model.replace(r=np.where(np.arange(25) == goal, 0.0, -1.0)[:, None]
                                  .repeat(4, axis=1)).solve().policy  # fmt: skip
    report = rcmdp.lyapunov.descent_check(model, V, helper_policy, exclude=[goal])
    assert report.fraction == 1.0 and report.worst <= 1e-6
    # A policy that walks away from the goal (always "up") violates it somewhere.
    bad = rcmdp.lyapunov.descent_check(model, V, np.zeros(25, dtype=int), exclude=[goal])
    assert bad.fraction < 1.0 and bad.worst > 0.1
    # The nominal check is weaker than the robust one.
    nominal = rcmdp.lyapunov.descent_check(model, V, helper_policy, robust=False)
    assert (nominal.delta <= report.delta + 1e-12).all()


def test_lrcpg_meets_the_stability_constraint():
    from rcmdp.domains import navigation

    model = navigation(n=5, budget=0.1)
    res = rcmdp.train(model, "lrcpg", iterations=1500, seed=0, goal=[24], beta=0.0, **CONVERGENT)
    stable = rcmdp.lyapunov.stability_constraint(model, res.hyperparameters["lyapunov"], beta=0.0)
    assert stable.robust_return(res.policy, reward="d") >= -0.01


def test_stability_constraint_value_telescopes():
    """rho(pi, d_s) with gamma: E sum gamma^t (V(s_t) - V(s_{t+1})); check against a Monte-Carlo
    estimate from the nominal sampler (independent of the core's shaping fold)."""
    rng = np.random.default_rng(2)
    P = rng.dirichlet(np.ones(4), size=(4, 2))
    model = rcmdp.RCMDP(P, rng.random((4, 2)), 0.8, 0.0)
    V = rng.normal(size=4)
    stable = rcmdp.lyapunov.stability_constraint(model, V)
    pi = softmax(rng.normal(size=(4, 2)))
    ep = Sampler(stable).episodes(pi, 80, 40000, seed=0)
    g = ep.constraint @ (0.8 ** np.arange(80))
    np.testing.assert_allclose(ep.constraint, V[ep.states[:, :-1]] - V[ep.states[:, 1:]])
    assert abs(g.mean() - stable.robust_return(pi, reward="d")) < 5 * g.std() / np.sqrt(g.size)


def test_shaped_training_reports_the_original_model():
    model = _small_cmdp()
    V = np.linspace(0, 5, 6)
    res = rcmdp.train(model, "rcpg", iterations=3, seed=0, shaping=V, progress=False)
    assert res.history["robust_r"][-1] == pytest.approx(
        model.robust_return(res.policy, reward="r", tol=1e-8), abs=1e-6
    )


# -- interrupts ------------------------------------------------------------------------------

LONG_TRAIN = textwrap.dedent(
    """
    import sys
    import numpy as np
    import rcmdp
    from rcmdp.domains import navigation
    model = navigation(n=30, budget=0.2)
    print("ready", flush=True)
    try:
        rcmdp.train(model, "rcpg", iterations=10**7, seed=0, episodes=256, progress=False)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        print("usable", rcmdp.train(navigation(n=4), "pg", iterations=2, seed=0,
              progress=False).policy.shape, flush=True)
        sys.exit(0)
    sys.exit(3)
    """
)


def test_sigint_stops_a_long_training_run_quickly():
    assert_sigint_stops(LONG_TRAIN, wait=2.0, usable="usable (16, 4)")


def test_natural_step_is_the_advantage_even_where_the_softmax_saturated():
    """The default direction is the softmax's natural gradient: one PG step (nominal kernel, no
    constraint) moves theta by ``(q - v) / max|r|``, q and v of the current policy solved here
    by numpy (``(I - gamma P_pi) v = r_pi``), also in states where the policy is already
    deterministic to 1e-13 (where the plain gradient ``x pi (q - v)`` all but vanishes)."""
    rng = np.random.default_rng(3)
    S, A, gamma = 5, 3, 0.9
    P = rng.dirichlet(np.ones(S), size=(S, A))
    r = rng.random((S, A))
    model = rcmdp.RCMDP(P, r, gamma, 0.0)
    theta0 = rng.normal(size=(S, A))
    theta0[:2, 0] += 30.0  # saturated in states 0 and 1
    pi = np.exp(theta0 - theta0.max(axis=1, keepdims=True))
    pi /= pi.sum(axis=1, keepdims=True)
    P_pi = np.einsum("sa,sat->st", pi, P)
    v = np.linalg.solve(np.eye(S) - gamma * P_pi, np.sum(pi * r, axis=1))
    q = r + gamma * P @ v
    res = rcmdp.train(model, "pg", iterations=1, seed=0, theta0=theta0, progress=False)
    np.testing.assert_allclose(res.theta - theta0, (q - v[:, None]) / r.max(), atol=1e-7)
    assert np.abs(res.theta - theta0)[:2, 1:].max() > 1e-3
