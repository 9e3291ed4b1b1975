"""The Burg entropy set, ``ambiguity="burg"``: ``sum_j pbar_j log(pbar_j / p_j) <= psi`` (that is
``KL(pbar || p)``), ``p`` on pbar's support. References computed independently: a bisection in
numpy on the dual's parameter (the KKT form ``p_j ~ pbar_j / (z_j + mu)``), and scipy's SLSQP on
the convex program itself."""

import numpy as np
import pytest
import scipy.sparse as sp
from reference import random_row_with_ties
from scipy.optimize import minimize

import rcmdp

GAMMA = 0.9
PSIS = (1e-9, 1e-6, 1e-3, 0.05, 0.3, 1.0, 4.0, 30.0)


def burg(p, pbar):
    m = pbar > 0
    return float(np.sum(pbar[m] * np.log(pbar[m] / p[m])))


def bisection_oracle(pbar, z, psi):
    """``(p, value)``: bisection on ``mu > -min z`` (over pbar's support) of the divergence of
    ``p_j = pbar_j / (z_j + mu) / sum_k pbar_k / (z_k + mu)``, which falls from infinity to 0."""
    m = pbar > 0
    zs = z[m]
    if psi == 0 or zs.max() == zs.min():
        return pbar.copy(), float(pbar @ z)

    def point(nu):  # nu = mu + min z > 0
        w = zs - zs.min() + nu
        q = pbar[m] / w
        return q / q.sum()

    lo, hi = 0.0, 1.0
    while burg_on(point(hi), pbar[m]) > psi:
        hi *= 2
    for _ in range(400):
        # Geometric steps down while no lower end is known, then halves.
        mid = hi / 16 if lo == 0 and hi > 1e-250 else 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if burg_on(point(mid), pbar[m]) > psi:
            lo = mid
        else:
            hi = mid
    p = np.zeros_like(pbar)
    p[m] = point(hi)
    return p, float(p @ z)


def burg_on(q, pb):
    return float(np.sum(pb * np.log(pb / q)))


def slsqp_value(pbar, z, psi):
    m = pbar > 0
    pb, zs = pbar[m], z[m]
    n = len(pb)
    cons = [{"type": "eq", "fun": lambda x: x.sum() - 1.0},
            {"type": "ineq", "fun": lambda x: psi - burg_on(x, pb)}]
    best = np.inf
    for x0 in (pb.copy(), 0.5 * pb + 0.5 * np.eye(n)[int(np.argmin(zs))]):
        res = minimize(lambda x: x @ zs, x0, jac=lambda x: zs, method="SLSQP",
                       bounds=[(1e-12, 1.0)] * n, constraints=cons,
                       options={"ftol": 1e-14, "maxiter": 1000})
        x = res.x
        if abs(x.sum() - 1) < 1e-7 and burg_on(x, pb) <= psi + 1e-7:
            best = min(best, x @ zs)
    return best



def test_one_row_against_the_bisection_and_slsqp():
    rng = np.random.default_rng(0)
    n_qp = 0
    for k in range(200):
        pbar, z = random_row_with_ties(rng)
        for psi in (0.0,) + PSIS:
            p, value = rcmdp.worst_case(pbar, z, psi, ambiguity="burg")
            assert np.all(p[pbar == 0] == 0) and np.all(p[pbar > 0] > 0)
            assert p.sum() == pytest.approx(1.0, abs=1e-12)
            assert burg(p, pbar) <= psi * (1 + 1e-9) + 1e-15, (k, psi)
            assert value == pytest.approx(p @ z, abs=1e-12)
            _, v_ref = bisection_oracle(pbar, z, psi)
            assert abs(value - v_ref) <= 1e-10 * (1 + abs(v_ref)), (k, psi, value, v_ref)
            if 1e-3 <= psi <= 1.0 and k % 4 == 0:  # SLSQP stalls on far tilts
                v_qp = slsqp_value(pbar, z, psi)
                # SLSQP sometimes ends outside the set from every start: no reference then.
                if np.isfinite(v_qp):
                    assert abs(v_qp - value) <= 1e-6, (k, psi, v_qp, value)
                    n_qp += 1
    assert n_qp >= 150, n_qp


def random_model(rng, n=5, a=3, zeros=0.4):
    P = rng.dirichlet(np.ones(n), size=(n, a))
    P[rng.random(P.shape) < zeros] = 0.0
    for s in range(n):
        for b in range(a):
            if P[s, b].sum() == 0:
                P[s, b, int(rng.integers(n))] = 1.0
    P /= P.sum(axis=2, keepdims=True)
    return P, rng.normal(size=(n, a))


@pytest.mark.parametrize("layout", ["dense", "sparse"])
def test_robust_vi_against_numpy(layout):
    rng = np.random.default_rng(2)
    for psi in (0.0, 0.05, 0.4, 3.0):
        P, r = random_model(rng)
        kernel = sp.csr_array(P.reshape(-1, P.shape[0])) if layout == "sparse" else P
        m = rcmdp.RCMDP(kernel, r, GAMMA, psi, ambiguity="burg")
        v_star = m.solve(tol=1e-12).v
        q = np.empty(P.shape[:2])
        for s in range(P.shape[0]):
            for b in range(P.shape[1]):
                q[s, b] = r[s, b] + bisection_oracle(P[s, b], GAMMA * v_star, psi)[1]
        residual = np.max(np.abs(q.max(axis=1) - v_star))
        assert residual / (1 - GAMMA) <= 1e-9
        K = m.worst_case(rng.normal(size=P.shape[0]))
        K = K.toarray().reshape(P.shape) if sp.issparse(K) else K
        np.testing.assert_allclose(K.sum(axis=2), 1.0, atol=1e-12)
        assert np.all(K[P == 0] == 0)
        for s in range(P.shape[0]):
            for b in range(P.shape[1]):
                assert burg(K[s, b], P[s, b]) <= psi * (1 + 1e-9) + 1e-15


def softmax(theta):
    e = np.exp(theta - theta.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def test_exact_gradient_against_finite_differences():
    rng = np.random.default_rng(4)
    P, r = random_model(rng, n=4, a=3, zeros=0.2)
    m = rcmdp.RCMDP(P, r, GAMMA, 0.2, ambiguity="burg")
    theta = rng.normal(size=(4, 3))
    g = m.policy_gradient(softmax(theta), tol=1e-12)
    h = 1e-5
    fd = np.zeros_like(theta)
    for i in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[i] = h
        fd[i] = (m.robust_return(softmax(theta + e), tol=1e-13)
                 - m.robust_return(softmax(theta - e), tol=1e-13)) / (2 * h)
    np.testing.assert_allclose(g.grad, fd, atol=1e-6)


def test_bad_input_and_model_files(tmp_path):
    P = np.full((2, 1, 2), 0.5)
    r = np.array([[1.0], [0.0]])
    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match="budget"):
            rcmdp.RCMDP(P, r, GAMMA, bad, ambiguity="burg")
        with pytest.raises(ValueError, match="budget"):
            rcmdp.worst_case(np.array([0.5, 0.5]), np.array([0.0, 1.0]), bad, ambiguity="burg")
    with pytest.raises(ValueError, match="ambiguity"):
        rcmdp.RCMDP(P, r, GAMMA, 0.1, ambiguity="burgg")
    m = rcmdp.RCMDP(P, r, GAMMA, 0.2, ambiguity="burg")
    m.save(tmp_path / "m.npz")
    back = rcmdp.RCMDP.load(tmp_path / "m.npz")
    assert back.ambiguity == "burg"
    v = np.array([0.3, -1.0])
    np.testing.assert_array_equal(back.q(v), m.q(v))
