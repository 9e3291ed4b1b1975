"""hoeffding_budget and RCMDP.from_counts."""

import math

import numpy as np
import pytest
from reference import hoeffding_reference

import rcmdp

# the library warns when pairs are left with the uninformative budget 2; expected here
pytestmark = pytest.mark.filterwarnings("ignore:hoeffding_budget:UserWarning")


def test_hoeffding_hand_case():
    counts = np.array([[[3, 1]], [[0, 0]]])  # S = 2, A = 1
    delta = 0.05
    psi = rcmdp.hoeffding_budget(counts, delta)
    assert psi.shape == (2, 1)
    expected0 = math.sqrt(2.0 / 4 * math.log(2 * 1 * 2**2 / 0.05))  # = sqrt(0.5 log 160)
    assert abs(psi[0, 0] - expected0) <= 1e-14
    assert expected0 < 2.0
    assert psi[1, 0] == 2.0  # no data


def test_hoeffding_random_and_clipping():
    rng = np.random.default_rng(0)
    S, A = 4, 3
    counts = rng.integers(0, 50, size=(S, A, S))
    counts[0, 0] = 0  # n = 0
    counts[1, 2] = [1, 0, 0, 0]  # n = 1 -> clipped to 2
    counts[2, 1] = [100000, 3, 0, 7]  # large n
    for delta in (0.5, 0.05, 1e-6):
        psi = rcmdp.hoeffding_budget(counts, delta)
        ref = hoeffding_reference(counts, delta)
        assert psi.shape == (S, A) and psi.dtype == np.float64
        assert np.max(np.abs(psi - ref)) <= 1e-13
        assert np.all(psi <= 2.0) and np.all(psi > 0)
        assert psi[0, 0] == 2.0 and psi[1, 2] == 2.0
        n = 100010
        assert (
            abs(
                psi[2, 1] - math.sqrt(2 / n * (math.log(S * A) + S * math.log(2) - math.log(delta)))
            )
            <= 1e-14
        )


def test_hoeffding_no_overflow_large_S():
    S, A = 5000, 1
    counts = np.zeros((S, A, S), dtype=np.int64)
    counts[0, 0, 0] = 100000
    counts[1, 0, 7] = 3000
    counts[2, 0, :10] = 1
    delta = 0.01
    psi = rcmdp.hoeffding_budget(counts, delta)
    assert psi.shape == (S, A)
    assert np.all(np.isfinite(psi))
    L = math.log(S) + math.log(A) + S * math.log(2.0) - math.log(delta)
    assert abs(psi[0, 0] - math.sqrt(2 / 100000 * L)) <= 1e-13
    assert abs(psi[1, 0] - min(2.0, math.sqrt(2 / 3000 * L))) <= 1e-13
    assert psi[2, 0] == 2.0  # n = 10 is far too little for S = 5000
    assert np.all(psi[3:] == 2.0)
    assert psi[0, 0] < 2.0 and psi[1, 0] < 2.0


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_from_counts_nominal_and_budget(support):
    rng = np.random.default_rng(1)
    S, A = 5, 2
    counts = rng.integers(0, 40, size=(S, A, S)) * (rng.random((S, A, S)) < 0.6)
    counts[:, :, 0] += 1  # every row has data
    r = rng.uniform(-1, 1, size=(S, A))
    delta = 0.1
    model = rcmdp.RCMDP.from_counts(counts, r, 0.9, delta, support=support)
    P_emp = counts / counts.sum(axis=2, keepdims=True)
    v = rng.normal(size=S)
    W = model.with_budget(0.0).worst_case(v)
    W = W.toarray().reshape(S, A, S) if hasattr(W, "toarray") else np.asarray(W)
    assert np.max(np.abs(W - P_emp)) <= 1e-15
    psi = rcmdp.hoeffding_budget(counts, delta)
    direct = rcmdp.RCMDP(P_emp, r, 0.9, psi, support=support)
    for _ in range(3):
        v = rng.normal(scale=3.0, size=S)
        assert np.max(np.abs(model.q(v) - direct.q(v))) <= 1e-13


def test_from_counts_rows_without_data_are_valid():
    rng = np.random.default_rng(2)
    S, A = 4, 2
    counts = rng.integers(1, 20, size=(S, A, S))
    counts[3, 1] = 0
    r = rng.uniform(-1, 1, size=(S, A))
    model = rcmdp.RCMDP.from_counts(counts, r, 0.9, 0.05)
    v = rng.normal(size=S)
    W = model.with_budget(0.0).worst_case(v)
    W = W.toarray().reshape(S, A, S) if hasattr(W, "toarray") else np.asarray(W)
    assert np.all(W >= 0) and np.max(np.abs(W.sum(axis=2) - 1)) <= 1e-12
    P_emp = counts / np.maximum(counts.sum(axis=2, keepdims=True), 1)
    rows = counts.sum(axis=2) > 0
    assert np.max(np.abs(W[rows] - P_emp[rows])) <= 1e-15
    # the empty row has budget 2: its robust q is r + gamma min v (simplex mode)
    q = model.q(v)
    assert abs(q[3, 1] - (r[3, 1] + 0.9 * v.min())) <= 1e-13
    assert np.isfinite(model.solve().v).all()
