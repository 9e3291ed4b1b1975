"""rcmdp.bayesian_budget and RCMDP.from_counts(method="bayes"): coverage of fresh posterior draws,
the 1/sqrt(n) rate, and budgets below Hoeffding's on the experiment domains."""

import numpy as np
import pytest
import scipy.sparse as sp

import rcmdp
from rcmdp import domains

pytestmark = pytest.mark.filterwarnings("ignore:hoeffding_budget:UserWarning")


def test_coverage_of_fresh_posterior_draws():
    rng = np.random.default_rng(0)
    S, A, delta = 4, 2, 0.2
    counts = rng.integers(0, 15, size=(S, A, S))
    psi = rcmdp.bayesian_budget(counts, delta, samples=4000, seed=1)
    # Fresh draws (another generator) of every row's posterior, centred on its mean.
    fresh = np.random.default_rng(99)
    inside_all = np.ones(5000, bool)
    for s in range(S):
        for a in range(A):
            alpha = counts[s, a] + 1.0
            draws = fresh.dirichlet(alpha, size=5000)
            dist = np.abs(draws - alpha / alpha.sum()).sum(axis=1)
            inside = dist <= psi[s, a]
            assert inside.mean() >= 1 - delta / (S * A) - 0.01
            inside_all &= inside
    assert inside_all.mean() >= 1 - delta


def test_budget_shrinks_like_one_over_sqrt_n():
    p = np.array([0.5, 0.3, 0.2])
    budgets = []
    ns = [100, 400, 1600, 6400]
    for n in ns:
        counts = np.round(p * n).astype(np.int64).reshape(1, 1, 3).repeat(3, axis=0)
        budgets.append(rcmdp.bayesian_budget(counts, 0.1, samples=4000, seed=2)[0, 0])
    ratios = np.array(budgets[:-1]) / np.array(budgets[1:])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.12)  # 4x the data, half the budget


def test_weighted_budget_and_bad_input():
    counts = np.ones((2, 1, 2), dtype=np.int64) * 5
    w = np.array([1.0, 3.0])
    plain = rcmdp.bayesian_budget(counts, 0.1, seed=0)
    weighted = rcmdp.bayesian_budget(counts, 0.1, seed=0, weights=w)
    # Same draws: |p - pbar| is equal on both entries of a 2-state row, so the norm scales by 2.
    np.testing.assert_allclose(weighted, plain * 2.0, rtol=1e-12)
    for kwargs, arg in [
        ({"prior": 0.0}, "prior"),
        ({"samples": 0}, "samples"),
        ({"weights": np.array([1.0, 0.0])}, "weights"),
    ]:
        with pytest.raises(ValueError, match=f"^{arg}"):
            rcmdp.bayesian_budget(counts, 0.1, **kwargs)
    with pytest.raises(ValueError, match="^delta"):
        rcmdp.bayesian_budget(counts, 1.5)
    with pytest.raises(ValueError, match="^method"):
        rcmdp.RCMDP.from_counts(counts, np.zeros((2, 1)), 0.9, 0.1, method="bootstrap")


def test_seeded_and_reproducible():
    counts = np.random.default_rng(3).integers(0, 9, size=(3, 2, 3))
    a = rcmdp.bayesian_budget(counts, 0.05, seed=7)
    np.testing.assert_array_equal(a, rcmdp.bayesian_budget(counts, 0.05, seed=7))
    assert not np.array_equal(a, rcmdp.bayesian_budget(counts, 0.05, seed=8))


@pytest.mark.parametrize(
    "make", [domains.riverswim, domains.machine_replacement, domains.inventory]
)
@pytest.mark.parametrize("n", [20, 200])
def test_below_hoeffding_on_experiment_domains(make, n):
    truth = make()
    counts = domains.sample_counts(truth, n, seed=0)
    bayes = rcmdp.bayesian_budget(counts, 0.05, seed=0)
    hoeffding = rcmdp.hoeffding_budget(counts, 0.05)
    assert bayes.max() < hoeffding.min()


def test_from_counts_bayes_model_dense_and_sparse():
    counts = np.random.default_rng(4).integers(0, 6, size=(3, 2, 3))
    counts[1, 1] = 0
    r = np.ones((3, 2))
    m = rcmdp.RCMDP.from_counts(counts, r, 0.9, 0.1, method="bayes", seed=3)
    expected = (counts + 1.0) / (counts + 1.0).sum(axis=2, keepdims=True)
    np.testing.assert_allclose(m.P, expected, rtol=1e-14)
    np.testing.assert_array_equal(m.budget_array(), rcmdp.bayesian_budget(counts, 0.1, seed=3))
    sparse = sp.csr_array(counts.reshape(6, 3))
    ms = rcmdp.RCMDP.from_counts(sparse, r, 0.9, 0.1, method="bayes", seed=3)
    P = ms.P.toarray()
    # The prior sits on the observed transitions; the unobserved pair (1, 1) is a self-loop.
    assert P[3, 1] == 1.0 and ms.budget_array()[1, 1] == 2.0
    on = counts.reshape(6, 3) > 0
    assert np.all((P > 0)[[0, 1, 2, 4, 5]] == on[[0, 1, 2, 4, 5]])
