"""rcmdp.worst_case_l1 against the LP optimum (HiGHS) and property tests."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import lp_worst_case, lp_worst_case_batch, vertex_worst_case

import rcmdp

N_PER_SIZE = 300  # x 8 sizes = 2400 random instances per mask mode


def _instances(rng, n, K):
    """K random instances of size n with ties, zeros in pbar and edge budgets."""
    pbar = rng.dirichlet(np.ones(n), size=K)
    zero = rng.random((K, n)) < 0.3
    pbar = np.where(zero, 0.0, pbar)
    # some vertices (one-hot pbar)
    onehot = rng.random(K) < 0.1
    pbar[onehot] = 0.0
    pbar[onehot, rng.integers(0, n, onehot.sum())] = 1.0
    empty = pbar.sum(axis=1) == 0
    pbar[empty, rng.integers(0, n, empty.sum())] = 1.0
    pbar /= pbar.sum(axis=1, keepdims=True)
    z = rng.normal(scale=3.0, size=(K, n))
    ties = rng.random(K) < 0.5
    z[ties] = rng.integers(-2, 3, size=(ties.sum(), n)).astype(float)
    const = rng.random(K) < 0.03
    z[const] = 1.5
    kinds = rng.integers(0, 7, size=K)
    psi = np.select(
        [kinds == 0, kinds == 1, kinds == 2, kinds == 3, kinds == 4],
        [0.0, 1e-12, 2.0, 3.0, rng.uniform(1e-9, 1e-6, size=K)],
        default=rng.uniform(0.0, 2.0, size=K),
    )
    mask = (pbar > 0) | (rng.random((K, n)) < 0.4)
    return pbar, z, psi, mask


def _check_point(p, value, pbar, z, psi, mask):
    n = len(pbar)
    assert isinstance(p, np.ndarray) and p.shape == (n,) and p.dtype == np.float64
    assert np.all(p >= -1e-15), p
    assert abs(p.sum() - 1.0) <= 1e-12, p.sum()
    assert np.abs(p - pbar).sum() <= psi + 1e-12, (np.abs(p - pbar).sum(), psi)
    if mask is not None:
        assert np.all(p[~mask] == 0.0), (p, mask)
    scale = max(1.0, np.abs(z).sum())
    assert abs(p @ z - value) <= 1e-12 * scale, (p @ z, value)


@pytest.mark.parametrize("use_mask", [False, True])
def test_worst_case_equals_lp_random(use_mask):
    rng = np.random.default_rng(100 + use_mask)
    count = 0
    worst = 0.0
    for n in range(1, 9):
        pbar, z, psi, mask = _instances(rng, n, N_PER_SIZE)
        _, lp_vals = lp_worst_case_batch(pbar, z, psi, mask if use_mask else None)
        for k in range(N_PER_SIZE):
            m = mask[k] if use_mask else None
            if use_mask:
                p, value = rcmdp.worst_case_l1(pbar[k], z[k], psi[k], support=m)
            else:
                p, value = rcmdp.worst_case_l1(pbar[k], z[k], psi[k])
            assert isinstance(value, float)
            _check_point(p, value, pbar[k], z[k], psi[k], m)
            err = abs(value - lp_vals[k])
            worst = max(worst, err)
            assert err <= 1e-9 * max(1.0, np.abs(z[k]).max()), (
                n,
                pbar[k].tolist(),
                z[k].tolist(),
                psi[k],
                None if m is None else m.tolist(),
                value,
                lp_vals[k],
            )
            count += 1
    assert count >= 2000


@pytest.mark.parametrize("n", [50, 257, 1000])
def test_worst_case_large_rows(n):
    """Longer rows (sorting / partial-removal paths) against the LP."""
    rng = np.random.default_rng(n)
    K = 12 if n < 1000 else 4  # HiGHS needs ~1 s per degenerate 1000-state row
    pbar, z, psi, mask = _instances(rng, n, K)
    # sparse-ish rows as in real kernels
    pbar = np.where(rng.random((K, n)) < 0.05, pbar, 0.0)
    pbar[:, 0] += 1e-3
    pbar /= pbar.sum(axis=1, keepdims=True)
    if n >= 1000:  # integer ties make the LP very degenerate (slow for HiGHS) at this size
        z = rng.normal(scale=3.0, size=(K, n))
        psi = np.array([0.3, 0.9, 1e-7, 2.0])
    mask = (pbar > 0) | (rng.random((K, n)) < 0.1)
    for use_mask in (False, True):
        for k in range(K):
            m = mask[k] if use_mask else None
            p, value = rcmdp.worst_case_l1(pbar[k], z[k], psi[k], support=m)
            _check_point(p, value, pbar[k], z[k], psi[k], m)
            ref = lp_worst_case(pbar[k], z[k], psi[k], m)[1]
            assert abs(value - ref) <= 1e-9 * max(1.0, np.abs(z[k]).max())


def test_worst_case_small_vs_vertex_enumeration():
    """A second, LP-free reference on tiny instances."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        n = int(rng.integers(1, 5))
        pbar, z, psi, mask = (a[0] for a in _instances(rng, n, 1))
        for m in (None, mask):
            _p, value = rcmdp.worst_case_l1(pbar, z, psi, support=m)
            _, ref = vertex_worst_case(pbar, z, psi, m)
            assert abs(value - ref) <= 1e-9 * max(1.0, np.abs(z).max())


@pytest.mark.parametrize(
    "pbar,z,psi,expected",
    [
        ([1.0], [3.0], 0.7, 3.0),  # one state
        ([0.5, 0.5], [0.0, 1.0], 0.0, 0.5),  # budget 0 -> nominal
        ([0.5, 0.5], [0.0, 1.0], 0.4, 0.3),  # move 0.2 onto the low state
        ([0.5, 0.5], [0.0, 1.0], 1.0, 0.0),  # all mass on the low state
        ([0.5, 0.5], [0.0, 1.0], 2.0, 0.0),
        ([0.5, 0.5], [0.0, 1.0], 3.0, 0.0),
        ([0.0, 1.0, 0.0], [5.0, 1.0, -1.0], 1.0, 0.0),  # zero-pbar state receives mass
        ([0.25, 0.25, 0.25, 0.25], [1.0, 1.0, 1.0, 1.0], 1.0, 1.0),  # all tied
        ([0.2, 0.3, 0.5], [-1.0, 2.0, 2.0], 2.0, -1.0),
    ],
)
def test_worst_case_hand_cases(pbar, z, psi, expected):
    pbar, z = np.array(pbar), np.array(z)
    p, value = rcmdp.worst_case_l1(pbar, z, psi)
    assert abs(value - expected) <= 1e-14
    _check_point(p, value, pbar, z, psi, None)


def test_worst_case_mask_hand_case():
    pbar = np.array([0.0, 1.0, 0.0])
    z = np.array([5.0, 1.0, -1.0])
    mask = np.array([True, True, False])
    p, value = rcmdp.worst_case_l1(pbar, z, 1.0, support=mask)
    assert value == 1.0 and np.array_equal(p, pbar)  # the only cheaper state is masked out
    mask = np.array([False, True, True])
    p, value = rcmdp.worst_case_l1(pbar, z, 1.0, support=mask)
    assert abs(value - 0.0) <= 1e-15
    assert p[0] == 0.0


def test_worst_case_does_not_modify_inputs():
    pbar = np.array([0.2, 0.3, 0.5])
    z = np.array([3.0, -1.0, 0.5])
    mask = np.array([True, True, True])
    copies = pbar.copy(), z.copy(), mask.copy()
    rcmdp.worst_case_l1(pbar, z, 0.7, support=mask)
    assert np.array_equal(pbar, copies[0]) and np.array_equal(z, copies[1])
    assert np.array_equal(mask, copies[2])


# ---------------------------------------------------------------------------
# Hypothesis properties
# ---------------------------------------------------------------------------


@st.composite
def instances(draw, with_mask=None):
    n = draw(st.integers(1, 8))
    w = draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    w = np.array(w)
    if w.sum() <= 1e-3:
        w[draw(st.integers(0, n - 1))] = 1.0
    pbar = w / w.sum()
    if draw(st.booleans()):
        z = np.array(draw(st.lists(st.integers(-3, 3), min_size=n, max_size=n)), float)
    else:
        z = np.array(draw(st.lists(st.floats(-10.0, 10.0), min_size=n, max_size=n)))
    psi = draw(st.one_of(st.sampled_from([0.0, 1e-12, 2.0, 3.0]), st.floats(0.0, 2.5)))
    use_mask = draw(st.booleans()) if with_mask is None else with_mask
    mask = None
    if use_mask:
        extra = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        mask = (pbar > 0) | extra
    return pbar, z, psi, mask


HSET = settings(max_examples=150, deadline=None, derandomize=True)
TOL = 1e-9


@HSET
@given(instances())
def test_prop_feasible_and_below_feasible_points(inst):
    pbar, z, psi, mask = inst
    p, value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)
    _check_point(p, value, pbar, z, psi, mask)
    scale = max(1.0, np.abs(z).max())
    # pbar itself is feasible
    assert value <= pbar @ z + TOL * scale
    # mixtures toward every allowed vertex, as far as the budget allows
    n = len(pbar)
    allowed = np.ones(n, bool) if mask is None else mask
    for j in np.flatnonzero(allowed):
        e = np.zeros(n)
        e[j] = 1.0
        dist = np.abs(e - pbar).sum()
        theta = 1.0 if dist == 0 else min(1.0, psi / dist)
        q = (1 - theta) * pbar + theta * e
        assert value <= q @ z + TOL * scale
    # never below the smallest allowed z; equal to it once the ball covers the simplex
    zmin = z[allowed].min()
    assert value >= zmin - TOL * scale
    if psi >= 2.0:
        assert abs(value - zmin) <= TOL * scale


@HSET
@given(instances(), st.floats(0.0, 2.5))
def test_prop_monotone_and_convex_in_budget(inst, psi2):
    pbar, z, psi, mask = inst
    lo, hi = sorted([psi, psi2])
    scale = max(1.0, np.abs(z).max())
    v_lo = rcmdp.worst_case_l1(pbar, z, lo, support=mask)[1]
    v_hi = rcmdp.worst_case_l1(pbar, z, hi, support=mask)[1]
    v_mid = rcmdp.worst_case_l1(pbar, z, 0.5 * (lo + hi), support=mask)[1]
    assert v_hi <= v_lo + TOL * scale
    # LP value is convex in the right-hand side psi
    assert v_mid <= 0.5 * (v_lo + v_hi) + TOL * scale


@HSET
@given(instances(), st.floats(-5.0, 5.0), st.floats(0.1, 10.0), st.randoms(use_true_random=False))
def test_prop_shift_scale_permutation(inst, c, alpha, rnd):
    pbar, z, psi, mask = inst
    scale = max(1.0, np.abs(z).max())
    value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)[1]
    v_shift = rcmdp.worst_case_l1(pbar, z + c, psi, support=mask)[1]
    assert abs(v_shift - (value + c)) <= TOL * (scale + abs(c))
    v_scale = rcmdp.worst_case_l1(pbar, alpha * z, psi, support=mask)[1]
    assert abs(v_scale - alpha * value) <= TOL * alpha * scale
    perm = np.array(rnd.sample(range(len(pbar)), len(pbar)))
    pm = None if mask is None else mask[perm]
    v_perm = rcmdp.worst_case_l1(pbar[perm] / pbar[perm].sum(), z[perm], psi, support=pm)[1]
    assert abs(v_perm - value) <= TOL * scale


@settings(max_examples=60, deadline=None, derandomize=True)
@given(instances())
def test_prop_equals_lp(inst):
    pbar, z, psi, mask = inst
    value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)[1]
    ref = lp_worst_case(pbar, z, psi, mask)[1]
    assert abs(value - ref) <= TOL * max(1.0, np.abs(z).max())
