"""The penalised KL nature, ``ambiguity="kl_penalty"`` (budget = temperature ``tau``): nature
minimises ``p . z + tau KL(p || pbar)``; its kernel is the Gibbs tilt and a row's value the
penalised minimum ``-tau log sum_j pbar_j exp(-z_j / tau)`` (in a model, ``z = gamma v`` and the
penalty is discounted: ``r + gamma (-tau log sum_j pbar_j exp(-v_j / tau))``). Every reference
here is computed independently in numpy / scipy."""

import numpy as np
import pytest
import scipy.sparse as sp
from reference import random_row_with_ties
from scipy.optimize import minimize
from scipy.special import logsumexp

import rcmdp

TAUS = (1e-6, 1e-3, 0.1, 1.0, 100.0)
GAMMA = 0.9


def closed_form(pbar, z, tau):
    """``(p, value)`` of ``min p.z + tau KL(p || pbar)`` from the closed form (logsumexp)."""
    on = pbar > 0
    if tau == 0:
        zmin = z[on].min()
        arg = on & (z == zmin)
        p = np.where(arg, pbar, 0.0) / pbar[arg].sum()
        return p, zmin
    a = np.full(pbar.shape, -np.inf)
    a[on] = -z[on] / tau
    value = -tau * logsumexp(a, b=np.where(on, pbar, 1.0))
    p = np.zeros_like(pbar)
    p[on] = np.exp(a[on] - logsumexp(a[on])) * pbar[on]
    return p / p.sum(), value


def penalised(p, pbar, z, tau):
    on = p > 0
    return p @ z + tau * np.sum(p[on] * np.log(p[on] / pbar[on]))


def slsqp(pbar, z, tau):
    """``min p.z + tau KL(p || pbar)`` over the simplex on pbar's support, by SLSQP."""
    on = np.flatnonzero(pbar > 0)
    q, zs = pbar[on], z[on]

    def f(x):
        x = np.maximum(x, 1e-300)
        return x @ zs + tau * np.sum(x * np.log(x / q))

    def g(x):
        x = np.maximum(x, 1e-300)
        return zs + tau * (np.log(x / q) + 1.0)

    res = minimize(f, q.copy(), jac=g, method="SLSQP", bounds=[(0.0, 1.0)] * len(on),
                   constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1.0,
                                 "jac": lambda x: np.ones_like(x)}],
                   options={"ftol": 1e-15, "maxiter": 500})
    return res.fun



def test_one_row_against_the_closed_form_and_slsqp():
    rng = np.random.default_rng(0)
    for k in range(200):
        pbar, z = random_row_with_ties(rng)
        for tau in (0.0,) + TAUS:
            p, value = rcmdp.worst_case(pbar, z, tau, ambiguity="kl_penalty")
            p_ref, v_ref = closed_form(pbar, z, tau)
            assert abs(value - v_ref) <= 1e-12 * (1 + abs(v_ref)), (k, tau, value, v_ref)
            np.testing.assert_allclose(p, p_ref, atol=1e-12, err_msg=f"row {k} tau {tau}")
            assert p.sum() == pytest.approx(1.0, abs=1e-12)
            assert np.all(p[pbar == 0] == 0)
            # The value is the penalised one, reproduced by the returned kernel.
            assert abs(penalised(p, pbar, z, tau) - value) <= 1e-9 * (1 + abs(value)) + 1e-9 * tau
            if tau >= 0.1 and k % 4 == 0:
                v_qp = slsqp(pbar, z, tau)
                assert value <= v_qp + 1e-9 * (1 + abs(v_qp))
                assert v_qp - value <= 1e-6 * (1 + abs(value)), (k, tau, v_qp, value)


def random_model(rng, n=5, a=3, sparse=False, zeros=0.4, d=False):
    P = rng.dirichlet(np.ones(n), size=(n, a))
    P[rng.random(P.shape) < zeros] = 0.0
    for s in range(n):
        for b in range(a):
            if P[s, b].sum() == 0:
                P[s, b, int(rng.integers(n))] = 1.0
    P /= P.sum(axis=2, keepdims=True)
    r = rng.normal(size=(n, a))
    kw = {"d": rng.normal(size=(n, a)), "beta": -5.0} if d else {}
    return P, r, kw


def penalised_rows(P, v, tau, gamma=GAMMA, R=None):
    """``gamma (-tau log sum_j P_j exp(-v_j / tau))`` per row (with per-transition rewards
    ``R``: the same with ``z = R + gamma v`` and temperature ``gamma tau``)."""
    z = np.broadcast_to(gamma * v[None, None, :] + (0.0 if R is None else R), P.shape)
    out = np.empty(P.shape[:2])
    for s in range(P.shape[0]):
        for b in range(P.shape[1]):
            out[s, b] = closed_form(P[s, b], z[s, b], gamma * tau)[1]
    return out


def numpy_vi(P, r, tau, R=None):
    v = np.zeros(P.shape[0])
    for _ in range(2000):
        nxt = (r + penalised_rows(P, v, tau, R=R)).max(axis=1)
        if np.max(np.abs(nxt - v)) < 1e-14:
            break
        v = nxt
    return nxt


def numpy_evaluation(P, r, tau, pi):
    v = np.zeros(P.shape[0])
    for _ in range(2000):
        nxt = (pi * (r + penalised_rows(P, v, tau))).sum(axis=1)
        if np.max(np.abs(nxt - v)) < 1e-14:
            break
        v = nxt
    return nxt


def as_sparse(P):
    n, a, _ = P.shape
    return sp.csr_array(P.reshape(n * a, n))


@pytest.mark.parametrize("layout", ["dense", "sparse-nominal", "sparse-simplex", "dense-nominal"])
def test_robust_vi_against_numpy(layout):
    rng = np.random.default_rng(1)
    for trial in range(4):
        P, r, _ = random_model(rng)
        tau = (0.0, 0.05, 0.7, 20.0)[trial]
        support = "nominal" if "nominal" in layout else "simplex"
        kernel = as_sparse(P) if layout.startswith("sparse") else P
        m = rcmdp.RCMDP(kernel, r, GAMMA, tau, ambiguity="kl_penalty", support=support)
        v_ref = numpy_vi(P, r, tau)
        sol = m.solve(tol=1e-12)
        np.testing.assert_allclose(sol.v, v_ref, atol=1e-9)
        # One sweep and the worst-case kernel: the tilt of pbar by exp(-v / tau).
        v = rng.normal(size=P.shape[0])
        np.testing.assert_allclose(m.q(v), r + penalised_rows(P, v, tau), atol=1e-12)
        K = m.worst_case(v)
        K = K.toarray().reshape(P.shape) if sp.issparse(K) else K
        for s in range(P.shape[0]):
            for b in range(P.shape[1]):
                np.testing.assert_allclose(K[s, b], closed_form(P[s, b], GAMMA * v, GAMMA * tau)[0],
                                           atol=1e-12)


def test_per_transition_rewards_take_the_discounted_temperature():
    rng = np.random.default_rng(2)
    P, _, _ = random_model(rng)
    R = rng.normal(size=P.shape)
    for tau in (0.0, 0.3, 5.0):
        m = rcmdp.RCMDP(P, R, GAMMA, tau, ambiguity="kl_penalty")
        v = rng.normal(size=P.shape[0])
        np.testing.assert_allclose(m.q(v), penalised_rows(P, v, tau, R=R), atol=1e-12)
        np.testing.assert_allclose(m.solve(tol=1e-12).v, numpy_vi(P, np.zeros(P.shape[:2]), tau, R=R),
                                   atol=1e-9)


@pytest.mark.parametrize("sparse", [False, True])
def test_evaluate_is_the_penalised_fixed_point(sparse):
    rng = np.random.default_rng(3)
    for tau in (0.0, 0.2, 3.0):
        P, r, _ = random_model(rng)
        m = rcmdp.RCMDP(as_sparse(P) if sparse else P, r, GAMMA, tau, ambiguity="kl_penalty")
        pi = rng.dirichlet(np.ones(P.shape[1]), size=P.shape[0])
        v_ref = numpy_evaluation(P, r, tau, pi)
        np.testing.assert_allclose(m.evaluate(pi, tol=1e-12), v_ref, atol=1e-9)
        assert m.robust_return(pi, tol=1e-12) == pytest.approx(m.p0 @ v_ref, abs=1e-9)
        det = rng.integers(P.shape[1], size=P.shape[0])
        onehot = np.eye(P.shape[1])[det]
        np.testing.assert_allclose(m.evaluate(det, tol=1e-12), numpy_evaluation(P, r, tau, onehot),
                                   atol=1e-9)


def softmax(theta):
    e = np.exp(theta - theta.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("sparse", [False, True])
def test_exact_gradient_against_finite_differences(sparse):
    rng = np.random.default_rng(4)
    P, r, _ = random_model(rng, n=4, a=3)
    for tau in (0.1, 2.0):
        m = rcmdp.RCMDP(as_sparse(P) if sparse else P, r, GAMMA, tau, ambiguity="kl_penalty")
        theta = rng.normal(size=(4, 3))
        g = m.policy_gradient(softmax(theta), tol=1e-12)
        assert g.value == pytest.approx(m.robust_return(softmax(theta), tol=1e-12), abs=1e-10)
        h = 1e-5
        fd = np.zeros_like(theta)
        for i in np.ndindex(theta.shape):
            e = np.zeros_like(theta)
            e[i] = h
            up = m.robust_return(softmax(theta + e), tol=1e-13)
            down = m.robust_return(softmax(theta - e), tol=1e-13)
            fd[i] = (up - down) / (2 * h)
        np.testing.assert_allclose(g.grad, fd, atol=1e-7)


@pytest.mark.parametrize("algorithm", ["epirc", "rcpg"])
def test_train_runs_on_a_constrained_kl_penalty_model(algorithm):
    rng = np.random.default_rng(5)
    P, r, kw = random_model(rng, n=4, a=2, d=True)
    m = rcmdp.RCMDP(P, r, GAMMA, 0.5, ambiguity="kl_penalty", **kw)
    res = rcmdp.train(m, algorithm, iterations=200, seed=0, progress=False)
    pi = np.asarray(res.policy)
    assert pi.shape == (4, 2) and np.all(np.isfinite(pi))
    np.testing.assert_allclose(pi.sum(axis=1), 1.0, atol=1e-9)


def test_bad_input_and_model_files(tmp_path):
    P = np.full((2, 1, 2), 0.5)
    r = np.zeros((2, 1))
    for bad in (-1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="budget"):
            rcmdp.RCMDP(P, r, GAMMA, bad, ambiguity="kl_penalty")
        with pytest.raises(ValueError, match="budget"):
            rcmdp.worst_case(np.array([0.5, 0.5]), np.array([0.0, 1.0]), bad, ambiguity="kl_penalty")
    with pytest.raises(ValueError, match="budget"):
        rcmdp.RCMDP(P, r, GAMMA, np.array([[0.1], [-0.2]]), ambiguity="kl_penalty")
    with pytest.raises(ValueError, match="rectangular"):
        rcmdp.RCMDP(P, r, GAMMA, 0.1, ambiguity="kl_penalty", rectangular="s")
    # A temperature of 0 is the plain minimum; with_budget(0) is the nominal MDP.
    m = rcmdp.RCMDP(P, np.array([[1.0], [0.0]]), GAMMA, 0.0, ambiguity="kl_penalty")
    assert m.with_budget(0.0).ambiguity == "l1"
    assert m.replace(budget=0.0).ambiguity == "kl_penalty"
    assert m.solve().v[0] < m.with_budget(0.0).solve().v[0]
    path = tmp_path / "m.npz"
    m.with_budget(0.25).save(path)
    back = rcmdp.RCMDP.load(path)
    assert back.ambiguity == "kl_penalty" and float(back.budget_array().max()) == 0.25
    v = np.array([0.3, -1.0])
    np.testing.assert_array_equal(back.q(v), m.with_budget(0.25).q(v))
