"""model.q / model.worst_case against the rowwise LP; sparse vs dense."""

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import (
    pattern_dense,
    random_model,
    ref_mask,
    sparse_like,
    to_sparse,
)
from reference import lp_robust_q

import rcmdp

GAMMA = 0.9


def _scale(R, v):
    return max(1.0, np.abs(R).max() + GAMMA * np.abs(v).max())


def _lagr(m, lam):
    return m["r"] if m["d"] is None else m["r"] + lam * m["d"]


def _check_kernel(model, v, lam, q, P, psi, mask, R):
    """worst_case rows are distributions in the ball, inside the mask, achieving q."""
    S, A, _ = P.shape
    W = model.worst_case(v, lam)
    if model.is_sparse:
        assert sp.issparse(W) and W.format == "csr", type(W)
        assert W.shape == (S * A, S)
        W = W.toarray().reshape(S, A, S)
    else:
        assert isinstance(W, np.ndarray) and W.shape == (S, A, S)
    psi = np.broadcast_to(psi, (S, A))
    assert np.all(W >= -1e-15)
    assert np.max(np.abs(W.sum(axis=2) - 1.0)) <= 1e-12
    assert np.all(np.abs(W - P).sum(axis=2) <= psi + 1e-12)
    if mask is not None:
        assert np.all(W[~mask] == 0.0)
    R = np.asarray(R)
    if R.ndim == 2:
        q_w = R + GAMMA * W @ v
    else:
        q_w = np.einsum("sat,sat->sa", W, R + GAMMA * v[None, None, :])
    assert np.max(np.abs(q_w - q)) <= 1e-10 * _scale(R, v)


CASES = list(
    itertools.product(
        [(1, 1), (1, 3), (2, 2), (5, 3), (7, 2)],  # (S, A)
        ["sa", "sas"],
        ["simplex", "nominal"],
        [0.0, 0.7, -1.3],  # lam
    )
)


@pytest.mark.parametrize("SA,reward,support,lam", CASES)
def test_dense_q_equals_lp(SA, reward, support, lam):
    S, A = SA
    rng = np.random.default_rng(CASES.index((SA, reward, support, lam)))
    m = random_model(rng, S, A, density=0.5, reward=reward)
    model = rcmdp.RCMDP(m["P"], m["r"], GAMMA, m["budget"], d=m["d"], support=support)
    mask = ref_mask(m["P"], support)
    R = _lagr(m, lam)
    for _ in range(2):
        v = rng.normal(scale=3.0, size=S)
        q = model.q(v, lam)
        assert isinstance(q, np.ndarray) and q.shape == (S, A)
        q_ref = lp_robust_q(m["P"], R, GAMMA, m["budget"], v, mask)
        assert np.max(np.abs(q - q_ref)) <= 1e-9 * _scale(R, v)
        _check_kernel(model, v, lam, q, m["P"], m["budget"], mask, R)


def test_q_ties_integer_values():
    """Integer v and rewards create many ties."""
    rng = np.random.default_rng(9)
    S, A = 6, 3
    m = random_model(rng, S, A, density=0.6, reward="sas")
    r = rng.integers(-2, 3, size=(S, A, S)).astype(float)
    for support in ("simplex", "nominal"):
        model = rcmdp.RCMDP(m["P"], r, 0.5, m["budget"], support=support)
        v = rng.integers(-2, 3, size=S).astype(float)
        q = model.q(v)
        q_ref = lp_robust_q(m["P"], r, 0.5, m["budget"], v, ref_mask(m["P"], support))
        assert np.max(np.abs(q - q_ref)) <= 1e-9 * 5


def test_mixed_reward_shapes():
    """r (S, A) with d (S, A, S): r' = r + lam d, broadcast over s'."""
    rng = np.random.default_rng(10)
    S, A = 4, 2
    m = random_model(rng, S, A, density=0.7, reward="sa")
    d = rng.uniform(-1, 1, size=(S, A, S))
    model = rcmdp.RCMDP(m["P"], m["r"], GAMMA, m["budget"], d=d)
    v = rng.normal(size=S)
    R = m["r"][:, :, None] + 0.5 * d
    q_ref = lp_robust_q(m["P"], R, GAMMA, m["budget"], v)
    assert np.max(np.abs(model.q(v, 0.5) - q_ref)) <= 1e-9 * _scale(R, v)


SPARSE_FORMATS = ["csr_array", "csr_matrix", "coo_array", "coo_matrix", "csc_array", "csc_matrix"]


@pytest.mark.parametrize("fmt", SPARSE_FORMATS)
@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_sparse_equals_dense_sa_rewards(fmt, support):
    rng = np.random.default_rng(SPARSE_FORMATS.index(fmt) + 20 * (support == "nominal"))
    S, A = 8, 3
    m = random_model(rng, S, A, density=0.35, reward="sa")
    Psp = to_sparse(m["P"], fmt)
    dense = rcmdp.RCMDP(m["P"], m["r"], GAMMA, m["budget"], d=m["d"], support=support)
    sparse = rcmdp.RCMDP(Psp, m["r"], GAMMA, m["budget"], d=m["d"], support=support)
    assert sparse.is_sparse and not dense.is_sparse
    assert (sparse.n_states, sparse.n_actions) == (S, A)
    mask = ref_mask(m["P"], support)
    for lam in (0.0, 0.8):
        v = rng.normal(scale=2.0, size=S)
        qs, qd = sparse.q(v, lam), dense.q(v, lam)
        R = _lagr(m, lam)
        assert np.max(np.abs(qs - qd)) <= 1e-12 * _scale(R, v)
        q_ref = lp_robust_q(m["P"], R, GAMMA, m["budget"], v, mask)
        assert np.max(np.abs(qs - q_ref)) <= 1e-9 * _scale(R, v)
        _check_kernel(sparse, v, lam, qs, m["P"], m["budget"], mask, R)


@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("container", [sp.csr_array, sp.csr_matrix])
def test_sparse_transition_rewards(support, container):
    """Per-transition rewards given as a sparse matrix with P's pattern; transitions outside
    the pattern earn 0 (relevant in simplex mode, where nature may leave the pattern)."""
    rng = np.random.default_rng(31 + (support == "nominal"))
    S, A = 7, 2
    m = random_model(rng, S, A, density=0.4, reward="sas")
    Psp = container(to_sparse(m["P"], "csr_array"))
    rsp = container(sparse_like(Psp, m["r"]))
    dsp = container(sparse_like(Psp, m["d"]))
    pat = pattern_dense(Psp, S, A)
    r_dense = np.where(pat, m["r"], 0.0)
    d_dense = np.where(pat, m["d"], 0.0)
    sparse = rcmdp.RCMDP(Psp, rsp, GAMMA, m["budget"], d=dsp, support=support)
    dense = rcmdp.RCMDP(m["P"], r_dense, GAMMA, m["budget"], d=d_dense, support=support)
    mask = ref_mask(m["P"], support)
    for lam in (0.0, -0.6):
        v = rng.normal(scale=2.0, size=S)
        R = r_dense + lam * d_dense
        q_ref = lp_robust_q(m["P"], R, GAMMA, m["budget"], v, mask)
        qs = sparse.q(v, lam)
        assert np.max(np.abs(qs - q_ref)) <= 1e-9 * _scale(R, v)
        assert np.max(np.abs(dense.q(v, lam) - qs)) <= 1e-12 * _scale(R, v)
        _check_kernel(sparse, v, lam, qs, m["P"], m["budget"], mask, R)


def test_sparse_explicit_zeros_are_support():
    """support='nominal' with sparse P: STORED entries (even explicit zeros) are the support."""
    rng = np.random.default_rng(40)
    S, A = 6, 2
    m = random_model(rng, S, A, density=0.4, reward="sa")
    M = to_sparse(m["P"], "csr_array")
    # add explicit zeros at random positions not yet stored
    dense_pat = pattern_dense(M, S, A).reshape(S * A, S)
    extra = (~dense_pat) & (rng.random((S * A, S)) < 0.3)
    rows, cols = np.nonzero(dense_pat | extra)
    data = m["P"].reshape(S * A, S)[rows, cols]
    Psp = sp.csr_array((data, (rows, cols)), shape=(S * A, S))
    assert Psp.nnz == (dense_pat | extra).sum() and (Psp.data == 0).sum() == extra.sum() > 0
    model = rcmdp.RCMDP(Psp, m["r"], GAMMA, m["budget"], support="nominal")
    mask = pattern_dense(Psp, S, A)
    for _ in range(3):
        v = rng.normal(scale=2.0, size=S)
        q_ref = lp_robust_q(m["P"], m["r"], GAMMA, m["budget"], v, mask)
        q = model.q(v)
        assert np.max(np.abs(q - q_ref)) <= 1e-9 * _scale(m["r"], v)
        _check_kernel(model, v, 0.0, q, m["P"], m["budget"], mask, m["r"])
    # and it differs from the model whose support is the nonzeros only (sanity of the test)
    nz = rcmdp.RCMDP(
        sp.csr_array(m["P"].reshape(S * A, S)), m["r"], GAMMA, m["budget"], support="nominal"
    )
    v = rng.normal(scale=5.0, size=S)
    q_nz_ref = lp_robust_q(m["P"], m["r"], GAMMA, m["budget"], v, m["P"] > 0)
    assert np.max(np.abs(nz.q(v) - q_nz_ref)) <= 1e-9 * _scale(m["r"], v)


def test_budget_zero_q_is_nominal_and_budget_two_is_min():
    rng = np.random.default_rng(41)
    S, A = 5, 3
    m = random_model(rng, S, A, density=0.5, reward="sas")
    v = rng.normal(size=S)
    z = m["r"] + GAMMA * v
    nominal = rcmdp.RCMDP(m["P"], m["r"], GAMMA, 0.0)
    assert np.max(np.abs(nominal.q(v) - np.einsum("sat,sat->sa", m["P"], z))) <= 1e-12
    W = nominal.worst_case(v)
    assert np.max(np.abs(W - m["P"])) <= 1e-15
    full = rcmdp.RCMDP(m["P"], m["r"], GAMMA, 2.0)
    assert np.max(np.abs(full.q(v) - z.min(axis=2))) <= 1e-12
    full_nom = rcmdp.RCMDP(m["P"], m["r"], GAMMA, 2.0, support="nominal")
    assert np.max(np.abs(full_nom.q(v) - np.where(m["P"] > 0, z, np.inf).min(axis=2))) <= 1e-12


def test_properties_and_with_budget():
    rng = np.random.default_rng(42)
    S, A = 4, 3
    m = random_model(rng, S, A)
    model = rcmdp.RCMDP(m["P"], m["r"], 0.75, m["budget"], d=m["d"])
    assert model.n_states == S and model.n_actions == A
    assert model.gamma == 0.75 and model.is_sparse is False
    v = rng.normal(size=S)
    q_before = model.q(v, 0.3)
    other = model.with_budget(0.4)
    assert other is not model
    direct = rcmdp.RCMDP(m["P"], m["r"], 0.75, 0.4, d=m["d"])
    assert np.array_equal(other.q(v, 0.3), direct.q(v, 0.3))
    assert np.array_equal(model.q(v, 0.3), q_before)  # original untouched
    psi2 = rng.uniform(0, 2, size=(S, A))
    assert np.array_equal(
        model.with_budget(psi2).q(v), rcmdp.RCMDP(m["P"], m["r"], 0.75, psi2).q(v)
    )
    Psp = to_sparse(m["P"])
    smodel = rcmdp.RCMDP(Psp, m["r"], 0.75, m["budget"])
    assert smodel.is_sparse is True
    assert smodel.with_budget(0.4).is_sparse is True


def test_sparse_unsorted_and_duplicate_entries():
    """csr with unsorted column indices, and coo with duplicate entries (summed, scipy's
    convention) describe the same model as the dense array."""
    rng = np.random.default_rng(43)
    S, A = 6, 2
    m = random_model(rng, S, A, density=0.5, reward="sa")
    M = sp.csr_array(m["P"].reshape(S * A, S))
    # reverse the column order inside every row
    indices, data = M.indices.copy(), M.data.copy()
    for k in range(S * A):
        sl = slice(M.indptr[k], M.indptr[k + 1])
        indices[sl], data[sl] = indices[sl][::-1].copy(), data[sl][::-1].copy()
    unsorted = sp.csr_array((data, indices, M.indptr.copy()), shape=M.shape)
    assert not unsorted.has_sorted_indices
    # split every entry into two halves -> duplicates
    C = M.tocoo()
    dup = sp.coo_array(
        (
            np.concatenate([C.data / 2, C.data / 2]),
            (np.concatenate([C.row, C.row]), np.concatenate([C.col, C.col])),
        ),
        shape=M.shape,
    )
    v = rng.normal(scale=2.0, size=S)
    for support in ("simplex", "nominal"):
        dense = rcmdp.RCMDP(m["P"], m["r"], GAMMA, m["budget"], support=support)
        q_ref = lp_robust_q(m["P"], m["r"], GAMMA, m["budget"], v, ref_mask(m["P"], support))
        for Psp in (unsorted, dup):
            model = rcmdp.RCMDP(Psp, m["r"], GAMMA, m["budget"], support=support)
            q = model.q(v)
            assert np.max(np.abs(q - q_ref)) <= 1e-9 * _scale(m["r"], v)
            assert np.max(np.abs(q - dense.q(v))) <= 1e-12 * _scale(m["r"], v)
            _check_kernel(model, v, 0.0, q, m["P"], m["budget"], ref_mask(m["P"], support), m["r"])


def test_single_state_models():
    for sparse in (False, True):
        P = np.ones((1, 3, 1))
        r = np.array([[0.5, -1.0, 2.0]])
        Pin = to_sparse(P) if sparse else P
        model = rcmdp.RCMDP(Pin, r, 0.5, 0.7)
        sol = model.solve(tol=1e-12)
        assert abs(sol.v[0] - 4.0) <= 1e-12 and sol.policy[0] == 2
        assert np.max(np.abs(model.q(np.array([1.0])) - (r + 0.5))) <= 1e-15


@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("sparse", [False, True])
def test_bellman_sweep_is_max_of_lp_q(support, sparse):
    rng = np.random.default_rng(77)
    S, A = 6, 3
    m = random_model(rng, S, A, density=0.6)
    P = to_sparse(m["P"]) if sparse else m["P"]
    model = rcmdp.RCMDP(P, m["r"], GAMMA, m["budget"], d=m["d"], support=support)
    lam = 0.4
    v = rng.normal(scale=2.0, size=S)
    q_ref = lp_robust_q(m["P"], _lagr(m, lam), GAMMA, m["budget"], v, ref_mask(m["P"], support))
    tv, policy = model.bellman(v, lam)
    assert np.max(np.abs(tv - q_ref.max(axis=1))) <= 1e-9 * _scale(m["r"], v)
    assert policy.shape == (S,)
    assert np.all(q_ref[np.arange(S), policy] >= q_ref.max(axis=1) - 1e-9)


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_sweep_of_actions_sharing_their_states_equals_lp(support):
    """Regression (issue 12): where a state's actions all store the same next states (a grid's
    neighbours), the sweep reads and orders their values once for all its rows. Against the
    LP, with stored zeros, tied values, patterns of 1 to 16 states, budgets 0 (that state's
    rows take the general path) to above 2, and one state whose actions differ; the sweep
    and the q-values both."""
    rng = np.random.default_rng(12)
    S, A = 20, 3
    for trial in range(12):
        rows, cols, data = [], [], []
        for s in range(S):
            k = int(rng.integers(1, 17)) if s != 7 else 4
            pattern = np.sort(rng.choice(S, size=k, replace=False))
            for a in range(A):
                if s == 7 and a == 1:  # this state's actions differ
                    pattern = np.sort(rng.choice(S, size=5, replace=False))
                p = rng.dirichlet(np.ones(len(pattern)))
                if len(pattern) > 2 and rng.random() < 0.3:
                    p[0] = 0.0  # a stored zero
                    p /= p.sum()
                rows += [s * A + a] * len(pattern)
                cols += list(pattern)
                data += list(p)
        Psp = sp.csr_array((data, (rows, cols)), shape=(S * A, S))
        P = Psp.toarray().reshape(S, A, S)
        r = rng.uniform(-1.0, 1.0, size=(S, A))
        budget = [0.1, 0.7, 2.5][trial % 3]
        if trial % 4 == 3:  # per-(s, a) budgets, some states' rows at 0
            budget = rng.uniform(0.0, 1.0, size=(S, A)) * (rng.random((S, 1)) < 0.8)
        model = rcmdp.RCMDP(Psp, r, GAMMA, budget, support=support)
        mask = None if support == "simplex" else pattern_dense(Psp, S, A)
        v = rng.integers(-3, 4, size=S).astype(float) if trial % 2 else rng.normal(size=S)
        q_ref = lp_robust_q(P, r, GAMMA, budget, v, mask)
        tv, policy = model.bellman(v)
        assert np.max(np.abs(tv - q_ref.max(axis=1))) <= 1e-9 * _scale(r, v), trial
        assert np.all(q_ref[np.arange(S), policy] >= q_ref.max(axis=1) - 1e-9), trial
        # The q-values (policy iteration's greedy step) take the shared order too.
        q = model.q(v)
        assert np.max(np.abs(q - q_ref)) <= 1e-9 * _scale(r, v), trial
        assert np.array_equal(q.max(axis=1), tv), trial


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_short_random_rows_with_tied_and_signed_zero_values_equal_lp(support):
    """Regression (issue 12): short rows whose actions store different states find their
    lowest and highest values two at a time, by compares of values, and fall back to the
    shared order's keys where an extreme is zero (which tells -0 from +0). Against the LP,
    rows of 1 to 16 states of odd and even length, values from a few integers with both
    zeros (ties at the extremes everywhere), and budgets small to above 2. (Which of tied
    states nature picks leaves the values alone; the tie rule itself is a Rust test.)"""
    rng = np.random.default_rng(1212)
    S, A = 24, 3
    for trial in range(16):
        rows, cols, data = [], [], []
        for row in range(S * A):
            k = 1 + row % 16
            pattern = np.sort(rng.choice(S, size=k, replace=False))
            p = rng.dirichlet(np.ones(k))
            rows += [row] * k
            cols += list(pattern)
            data += list(p)
        Psp = sp.csr_array((data, (rows, cols)), shape=(S * A, S))
        P = Psp.toarray().reshape(S, A, S)
        r = rng.uniform(-1.0, 1.0, size=(S, A))
        budget = [0.05, 0.4, 1.3, 2.5][trial % 4]
        model = rcmdp.RCMDP(Psp, r, GAMMA, budget, support=support)
        mask = None if support == "simplex" else pattern_dense(Psp, S, A)
        v = rng.integers(-2, 3, size=S).astype(float)
        v[rng.random(S) < 0.5] *= -1.0  # zeros of both signs
        if trial % 2:
            v[v == 0.0] = -0.0
        q_ref = lp_robust_q(P, r, GAMMA, budget, v, mask)
        assert np.max(np.abs(model.q(v) - q_ref)) <= 1e-9 * _scale(r, v), trial
        tv, policy = model.bellman(v)
        assert np.max(np.abs(tv - q_ref.max(axis=1))) <= 1e-9 * _scale(r, v), trial


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_long_dense_rows_walked_in_blocks_equal_lp(support):
    """Rows long enough for the greedy walk to weigh eight states at a time: concentrated
    rows (most entries near zero, some exactly zero, the lowest states among them), tied
    values, budgets from a few states' mass to past the whole row's, against HiGHS, with the
    worst-case kernel checked and the sweep as the maximum of the q-values."""
    rng = np.random.default_rng(52 + (support == "nominal"))
    S, A = 90, 3
    P = rng.dirichlet(np.full(S, 0.05), size=(S, A))
    P[rng.random((S, A, S)) < 0.2] = 0.0
    v = np.round(rng.normal(size=S), 1)  # ties
    low = np.argsort(v, kind="stable")[:5]
    P[:, 0, low] = 0.0  # the walk ends next to the destination, or at it
    P[:, :, 0] += 1e-3  # no empty row
    P /= P.sum(axis=2, keepdims=True)
    r = rng.normal(size=(S, A))
    mask = ref_mask(P, support)
    for psi in (0.004, 0.05, 0.3, 1.0, 1.7, 2.0, 2.5):
        budget = rng.uniform(0.5, 1.0, size=(S, A)) * psi
        model = rcmdp.RCMDP(P, r, GAMMA, budget, support=support)
        q = model.q(v)
        q_ref = lp_robust_q(P, r, GAMMA, budget, v, mask)
        assert np.max(np.abs(q - q_ref)) <= 1e-9 * _scale(r, v), psi
        _check_kernel(model, v, 0.0, q, P, budget, mask, r)
        assert np.array_equal(model.bellman(v)[0], q.max(axis=1))
