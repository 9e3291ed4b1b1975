"""rcmdp.worst_case for every ambiguity set against independent references: HiGHS LPs for the
polyhedral sets (L1, weighted L1, L-infinity) and the KL dual maximised on a fine grid plus
scipy's scalar optimiser, on thousands of random rows with ties, zeros, budget 0 and budgets
that reach a vertex. The returned p must attain the returned value and lie in the set."""

import numpy as np
import pytest
from reference import kl_divergence, kl_dual_value, lp_worst_case_sets

import rcmdp


def random_rows(seed, count, *, masked=False, weights=False):
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(count):
        n = int(rng.integers(1, 9))
        pbar = rng.random(n) * (rng.random(n) > 0.3)
        if pbar.sum() == 0:
            pbar[rng.integers(n)] = 1.0
        pbar /= pbar.sum()
        z = rng.integers(-2, 3, n).astype(float) if k % 2 else rng.normal(size=n)
        psi = [0.0, 3.0, 50.0][k % 3] if k % 4 == 0 else float(rng.random() * 1.2)
        w = rng.choice([0.5, 1.0, 2.0, 3.5], n) if weights else None
        mask = (pbar > 0) | (rng.random(n) < 0.5) if masked else None
        rows.append((pbar, z, psi, w, mask))
    return rows


def check_in_simplex(p, pbar, mask):
    assert p.shape == pbar.shape
    assert np.all(p >= -1e-15)
    assert abs(p.sum() - 1.0) < 1e-12
    if mask is not None:
        assert np.all(p[~mask] == 0)


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("ambiguity", ["l1", "l1w", "linf"])
def test_polyhedral_sets_match_highs(ambiguity, masked):
    rows = random_rows(1 + masked, 1500, masked=masked, weights=ambiguity == "l1w")
    want = lp_worst_case_sets(rows, ambiguity)
    for (pbar, z, psi, w, mask), ref in zip(rows, want):
        p, value = rcmdp.worst_case(pbar, z, psi, ambiguity=ambiguity, weights=w, support=mask)
        check_in_simplex(p, pbar, mask)
        assert value == pytest.approx(p @ z, abs=1e-12)
        if ambiguity == "linf":
            assert np.max(np.abs(p - pbar)) <= psi + 1e-12
        else:
            assert np.sum((1.0 if w is None else w) * np.abs(p - pbar)) <= psi + 1e-9
        assert value == pytest.approx(ref, abs=1e-8)


def test_l1_agrees_with_worst_case_l1():
    for pbar, z, psi, _, mask in random_rows(5, 300, masked=True):
        p, value = rcmdp.worst_case(pbar, z, psi, support=mask)
        p_old, value_old = rcmdp.worst_case_l1(pbar, z, psi, support=mask)
        np.testing.assert_array_equal(p, p_old)
        assert value == value_old


def test_kl_matches_its_dual():
    for pbar, z, psi, _, _ in random_rows(3, 2000):
        p, value = rcmdp.worst_case(pbar, z, psi, ambiguity="kl")
        check_in_simplex(p, pbar, pbar > 0)  # zeros of pbar stay zero
        assert value == pytest.approx(p @ z, abs=1e-12)
        assert kl_divergence(p, pbar) <= psi + 1e-9
        assert value == pytest.approx(kl_dual_value(pbar, z, psi), abs=1e-7)


def test_kl_vertex_case_is_pbar_on_argmin():
    pbar = np.array([0.2, 0.3, 0.5, 0.0])
    z = np.array([1.0, 0.0, 0.0, -5.0])
    for budget in [0.25, 7.0]:  # -log(mass on argmin z) = -log(0.8) = 0.223
        p, value = rcmdp.worst_case(pbar, z, budget, ambiguity="kl")
        np.testing.assert_allclose(p, [0.0, 0.375, 0.625, 0.0], atol=1e-15)
        assert value == 0.0
    p, value = rcmdp.worst_case(pbar, z, 0.2231435513142, ambiguity="kl")  # just below
    assert 0 < value < 1e-9


@pytest.mark.parametrize(
    "kwargs, arg",
    [
        ({"ambiguity": "l3"}, "ambiguity"),
        ({"ambiguity": "l1w"}, "weights"),
        ({"ambiguity": "l1w", "weights": np.ones(2)}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, 0.0, 1.0])}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, -1.0, 1.0])}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, np.inf, 1.0])}, "weights"),
        ({"ambiguity": "linf", "weights": np.ones(3)}, "weights"),
    ],
)
def test_bad_set_arguments(kwargs, arg):
    with pytest.raises(ValueError, match=f"^{arg}"):
        rcmdp.worst_case(np.array([0.5, 0.5, 0.0]), np.array([0.0, 1.0, 2.0]), 0.1, **kwargs)


@pytest.mark.parametrize("budget", [-0.1, np.inf, np.nan])
def test_bad_kl_budget(budget):
    with pytest.raises(ValueError, match="^budget"):
        rcmdp.worst_case(np.array([0.5, 0.5]), np.array([0.0, 1.0]), budget, ambiguity="kl")
