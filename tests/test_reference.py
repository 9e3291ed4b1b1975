"""Self-checks of the independent references (no rcmdp import): the references must agree
with each other before they are used to judge the library."""

import numpy as np
from conftest import random_model
from reference import (
    brute_force_robust_optimum,
    lp_robust_pi,
    lp_robust_policy_value,
    lp_robust_policy_value_iter,
    lp_robust_vi,
    lp_worst_case,
    lp_worst_case_batch,
    numpy_nominal_vi,
    numpy_policy_value,
    simplex_budget_optimum,
    simplex_budget_policy_value,
    vertex_worst_case,
)


def test_lp_matches_vertex_enumeration():
    rng = np.random.default_rng(1)
    for _ in range(60):
        n = int(rng.integers(1, 5))
        pbar = rng.dirichlet(np.ones(n)) * (rng.random(n) < 0.7)
        if pbar.sum() == 0:
            pbar[rng.integers(n)] = 1.0
        pbar /= pbar.sum()
        z = rng.integers(-2, 3, n).astype(float) if rng.random() < 0.5 else rng.normal(size=n)
        psi = float(rng.choice([0.0, 1e-12, rng.uniform(0, 2), 2.0, 3.0]))
        mask = (pbar > 0) | (rng.random(n) < 0.5)
        for m in (None, mask):
            _, v_lp = lp_worst_case(pbar, z, psi, m)
            _, v_bf = vertex_worst_case(pbar, z, psi, m)
            assert abs(v_lp - v_bf) <= 1e-10


def test_batch_equals_single():
    rng = np.random.default_rng(2)
    pbar = rng.dirichlet(np.ones(5), size=20)
    z = rng.normal(size=(20, 5))
    psi = rng.uniform(0, 2.5, size=20)
    _, vb = lp_worst_case_batch(pbar, z, psi)
    for k in range(20):
        assert abs(lp_worst_case(pbar[k], z[k], psi[k])[1] - vb[k]) <= 1e-11


def test_policy_value_lp_vs_iteration_and_nominal():
    rng = np.random.default_rng(3)
    for reward in ("sa", "sas"):
        m = random_model(rng, 4, 3, density=0.6, reward=reward)
        P, r, psi = m["P"], m["r"], m["budget"]
        for pol in (rng.integers(0, 3, 4), rng.dirichlet(np.ones(3), size=4)):
            for mask in (None, P > 0):
                a = lp_robust_policy_value(P, r, 0.7, psi, pol, mask)
                b = lp_robust_policy_value_iter(P, r, 0.7, psi, pol, mask, tol=1e-11)
                assert np.max(np.abs(a - b)) <= 1e-9
            a0 = lp_robust_policy_value(P, r, 0.9, 0.0, pol)
            assert np.max(np.abs(a0 - numpy_policy_value(P, r, 0.9, pol))) <= 1e-9


def test_brute_force_optimum_vs_lp_vi_and_closed_forms():
    rng = np.random.default_rng(4)
    m = random_model(rng, 3, 2, reward="sas")
    P, r = m["P"], m["r"]
    bf, _ = brute_force_robust_optimum(P, r, 0.8, 0.5)
    vi, _ = lp_robust_vi(P, r, 0.8, 0.5)
    assert np.max(np.abs(bf - vi)) <= 1e-9
    v0, _ = numpy_nominal_vi(P, r, 0.8)
    assert np.max(np.abs(v0 - lp_robust_vi(P, r, 0.8, 0.0)[0])) <= 1e-9
    rsa = r.mean(axis=2)
    assert (
        np.max(np.abs(simplex_budget_optimum(rsa, 0.8) - lp_robust_vi(P, rsa, 0.8, 2.0)[0])) <= 1e-9
    )
    pol = np.array([1, 0, 1])
    assert (
        np.max(
            np.abs(
                simplex_budget_policy_value(rsa, 0.8, pol)
                - lp_robust_policy_value(P, rsa, 0.8, 2.0, pol)
            )
        )
        <= 1e-9
    )


def test_lp_robust_pi_vs_vi():
    rng = np.random.default_rng(5)
    for support in (None, "nominal"):
        m = random_model(rng, 5, 3, density=0.5, reward="sas")
        P, r, psi = m["P"], m["r"], m["budget"]
        mask = None if support is None else P > 0
        v_pi, _, res = lp_robust_pi(P, r, 0.8, psi, mask)
        assert res <= 1e-10
        v_vi, _ = lp_robust_vi(P, r, 0.8, psi, mask)
        assert np.max(np.abs(v_pi - v_vi)) <= 1e-9
