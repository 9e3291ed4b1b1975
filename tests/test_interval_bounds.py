"""RCMDP(..., ambiguity="linf", bounds=(lower, upper)): interval sets with explicit bounds (the
interval-MDP convention). q-values, Bellman sweeps, worst-case kernels, solves and policy
evaluation on small dense and sparse models (ties in v, zeros in P, bounds pinned at P) against
one HiGHS LP per row, ``min z.p s.t. sum p = 1, lower <= p <= upper`` (tests/reference.py);
bounds equal to the L-infinity ball against ambiguity="linf" with that budget, pinned bounds
against the nominal model; save/load, copies, and bad input."""

import pickle

import numpy as np
import pytest
import scipy.sparse as sp
from reference import lp_worst_case_bounds

import rcmdp

S, A, GAMMA = 5, 3, 0.9


def random_kernel(rng):
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6)
    P[..., 0] += 1e-3 * (P.sum(axis=2) == 0)  # no empty row
    return P / P.sum(axis=2, keepdims=True)


def random_bounds(rng, P, pattern):
    """``lower <= P <= upper`` on ``pattern`` (0 off it), some entries pinned at P, one row
    pinned whole, some lower bounds 0 and upper bounds 1."""
    lower = P * rng.random(P.shape) * (rng.random(P.shape) < 0.7)
    upper = P + (1.0 - P) * rng.random(P.shape) * (rng.random(P.shape) < 0.8)
    upper[rng.random(P.shape) < 0.1] = 1.0
    pin = rng.random(P.shape) < 0.15
    lower[pin], upper[pin] = P[pin], P[pin]
    lower[1, 2], upper[1, 2] = P[1, 2], P[1, 2]
    return np.where(pattern, lower, 0.0), np.where(pattern, upper, 0.0)


def _csr_with_pattern(values, pattern):
    """(S*A, S) CSR with exactly ``pattern``'s entries stored (explicit zeros included)."""
    rows, cols = np.nonzero(pattern.reshape(S * A, S))
    vals = values.reshape(S * A, S)[rows, cols]
    return sp.csr_array((vals, (rows, cols)), shape=(S * A, S))


def bounds_model(seed, *, sparse, support="simplex", transition_reward=False):
    """(model, P, r, lower, upper, pattern): ``pattern`` is where nature may put mass."""
    rng = np.random.default_rng(seed)
    P = random_kernel(rng)
    if sparse:
        pattern = (P > 0) | (rng.random(P.shape) < 0.2)  # stored entries, explicit zeros too
        support = "nominal"
    else:
        pattern = P > 0 if support == "nominal" else np.ones(P.shape, bool)
    lower, upper = random_bounds(rng, P, pattern)
    r = rng.normal(size=(S, A, S)) if transition_reward else rng.normal(size=(S, A))
    if sparse:
        Ps = _csr_with_pattern(P, pattern)
        rs = _csr_with_pattern(r, pattern) if transition_reward else r
        bounds = (_csr_with_pattern(lower, pattern), _csr_with_pattern(upper, pattern))
        m = rcmdp.RCMDP(Ps, rs, GAMMA, 0.0, support=support, ambiguity="linf", bounds=bounds)
        r = np.where(pattern, r, 0.0) if transition_reward else r
    else:
        m = rcmdp.RCMDP(P, r, GAMMA, 0.0, support=support, ambiguity="linf", bounds=(lower, upper))
    # Off the pattern nature has no room: [0, 0] (dense nominal support: P = 0 there too).
    return m, P, r, lower, upper, pattern


def reference_q(P, r, lower, upper, pattern, v):
    """Row-wise robust q-values by the LP, over the entries nature may use."""
    rows = []
    for s in range(S):
        for a in range(A):
            z = (r[s, a] if r.ndim == 3 else 0.0) + GAMMA * v
            keep = pattern[s, a]
            rows.append((lower[s, a][keep], upper[s, a][keep], np.broadcast_to(z, (S,))[keep]))
    q = lp_worst_case_bounds(rows).reshape(S, A)
    return q + (0.0 if r.ndim == 3 else r)


CASES = [
    (sparse, support, trans)
    for sparse in [False, True]
    for support in ["simplex", "nominal"]
    for trans in [False, True]
    if not (sparse and support == "simplex")
]


def _dense(K):
    return K.toarray().reshape(S, A, S) if sp.issparse(K) else K


@pytest.mark.parametrize("sparse, support, trans", CASES)
def test_q_bellman_worst_case_against_the_lp(sparse, support, trans):
    m, P, r, lower, upper, pattern = bounds_model(
        3, sparse=sparse, support=support, transition_reward=trans
    )
    rng = np.random.default_rng(1)
    for _ in range(3):
        v = rng.normal(size=S) * 3
        v[1] = v[2]  # a tie
        q = m.q(v)
        np.testing.assert_allclose(q, reference_q(P, r, lower, upper, pattern, v), atol=1e-9)
        tv, greedy = m.bellman(v)
        np.testing.assert_allclose(tv, q.max(axis=1), atol=0)
        np.testing.assert_array_equal(greedy, q.argmax(axis=1))
        K = _dense(m.worst_case(v))
        for s in range(S):
            for a in range(A):
                p = K[s, a]
                assert abs(p.sum() - 1) < 1e-12
                assert np.all(p >= lower[s, a] - 1e-12) and np.all(p <= upper[s, a] + 1e-12)
                z = (r[s, a] if r.ndim == 3 else 0.0) + GAMMA * v
                rsa = 0.0 if r.ndim == 3 else r[s, a]
                assert rsa + p @ z == pytest.approx(q[s, a], abs=1e-10)


def test_the_model_is_robust_with_budget_zero():
    m, P, r, *_ = bounds_model(7, sparse=False)
    v = np.random.default_rng(0).normal(size=S)
    nominal = r + GAMMA * P @ v
    assert np.all(m.q(v) <= nominal + 1e-12)
    assert np.any(m.q(v) < nominal - 1e-3)


def test_sparse_bounds_as_stored_entries_equal_sparse_matrices():
    m, *_ = bounds_model(4, sparse=True)
    lower, upper = (np.asarray(b.data) for b in m.bounds)
    flat = m.replace(bounds=(lower.copy(), upper.copy()))
    v = np.random.default_rng(2).normal(size=S)
    np.testing.assert_array_equal(flat.q(v), m.q(v))


@pytest.mark.parametrize("per_pair", [False, True])
def test_bounds_of_the_ball_equal_linf_with_that_budget(per_pair):
    rng = np.random.default_rng(5)
    P = random_kernel(rng)
    r = rng.normal(size=(S, A))
    budget = rng.random((S, A)) * 0.5 if per_pair else 0.15
    psi = np.broadcast_to(np.asarray(budget)[..., None] if per_pair else budget, P.shape)
    lower, upper = np.maximum(P - psi, 0.0), np.minimum(P + psi, 1.0)
    ball = rcmdp.RCMDP(P, r, GAMMA, budget, ambiguity="linf")
    box = rcmdp.RCMDP(P, r, GAMMA, 0.0, ambiguity="linf", bounds=(lower, upper))
    for seed in range(3):
        v = np.random.default_rng(seed).normal(size=S) * 2
        v[3] = v[0]
        np.testing.assert_allclose(box.q(v), ball.q(v), atol=1e-12)
        np.testing.assert_allclose(_dense(box.worst_case(v)), _dense(ball.worst_case(v)), atol=1e-12)
    np.testing.assert_allclose(box.solve(tol=1e-11).v, ball.solve(tol=1e-11).v, atol=1e-9)


@pytest.mark.parametrize("sparse", [False, True])
def test_bounds_pinned_at_p_give_the_nominal_model(sparse):
    rng = np.random.default_rng(6)
    P = random_kernel(rng)
    r = rng.normal(size=(S, A))
    if sparse:
        Ps = sp.csr_array(P.reshape(S * A, S))
        pinned = (Ps.copy(), Ps.copy())
        m = rcmdp.RCMDP(Ps, r, GAMMA, 0.0, support="nominal", ambiguity="linf", bounds=pinned)
    else:
        m = rcmdp.RCMDP(P, r, GAMMA, 0.0, ambiguity="linf", bounds=(P.copy(), P.copy()))
    v = rng.normal(size=S)
    np.testing.assert_allclose(m.q(v), r + GAMMA * P @ v, atol=1e-12)
    np.testing.assert_allclose(_dense(m.worst_case(v)), P, atol=1e-15)
    nominal = rcmdp.RCMDP(P, r, GAMMA, 0.0)
    np.testing.assert_allclose(m.solve(tol=1e-11).v, nominal.solve(tol=1e-11).v, atol=1e-9)


@pytest.mark.parametrize("sparse, support, trans", CASES)
def test_solve_is_a_fixed_point_and_vi_pi_agree(sparse, support, trans):
    m, P, r, lower, upper, pattern = bounds_model(
        9, sparse=sparse, support=support, transition_reward=trans
    )
    vi = m.solve(tol=1e-10)
    pi = m.solve(tol=1e-10, method="pi")
    np.testing.assert_allclose(vi.v, pi.v, atol=1e-8)
    ref = reference_q(P, r, lower, upper, pattern, vi.v)
    np.testing.assert_allclose(vi.v, ref.max(axis=1), atol=1e-7)  # v = T v by the LP
    pi_rand = np.random.default_rng(0).dirichlet(np.ones(A), size=S)
    v_rand = m.evaluate(pi_rand, tol=1e-12)
    ref = reference_q(P, r, lower, upper, pattern, v_rand)
    np.testing.assert_allclose(v_rand, (pi_rand * ref).sum(axis=1), atol=1e-7)  # v = T_pi v
    assert np.all(m.evaluate(vi.policy, tol=1e-12) >= v_rand - 1e-8)


def test_thread_count_does_not_change_results():
    m, *_ = bounds_model(8, sparse=True)
    v = np.random.default_rng(2).normal(size=S)
    np.testing.assert_array_equal(m.q(v, threads=1), m.q(v, threads=2))
    np.testing.assert_array_equal(m.solve(threads=1).v, m.solve(threads=2).v)


@pytest.mark.parametrize("sparse", [False, True])
def test_save_load_and_copies_keep_the_bounds(tmp_path, sparse):
    m, *_ = bounds_model(4, sparse=sparse)
    m.save(tmp_path / "m.npz")
    v = np.random.default_rng(0).normal(size=S)
    for copy in [rcmdp.RCMDP.load(tmp_path / "m.npz"), pickle.loads(pickle.dumps(m)),
                 m.replace(beta=1.0)]:  # fmt: skip
        assert copy.ambiguity == "linf" and copy.bounds is not None
        np.testing.assert_array_equal(copy.q(v), m.q(v))


def test_with_budget_zero_drops_the_bounds_and_others_are_refused():
    m, P, r, *_ = bounds_model(2, sparse=False)
    v = np.arange(S, dtype=float)
    np.testing.assert_allclose(m.with_budget(0.0).q(v), r + GAMMA * P @ v, atol=1e-13)
    with pytest.raises(ValueError, match="^budget"):
        m.with_budget(0.1)


def _bad(P=None, **kwargs):
    P = np.array([[[0.5, 0.5]], [[1.0, 0.0]]]) if P is None else P
    kwargs.setdefault("ambiguity", "linf")
    return rcmdp.RCMDP(P, np.zeros((2, 1)), 0.9, kwargs.pop("budget", 0.0), **kwargs)


LO, HI = np.zeros((2, 1, 2)), np.ones((2, 1, 2))


def _with(arr, idx, value):
    out = arr.copy()
    out[idx] = value
    return out


@pytest.mark.parametrize(
    "kwargs",
    [
        {"bounds": (LO, HI), "ambiguity": "l1"},
        {"bounds": (LO, HI), "ambiguity": "l1w", "weights": np.ones(2)},
        {"bounds": (LO, HI), "ambiguity": "kl"},
        {"bounds": (LO, HI), "rectangular": "s"},
        {"bounds": (LO, HI), "budget": 0.1},
        {"bounds": (LO, HI), "budget": np.full((2, 1), 0.1)},
        {"bounds": (LO,)},
        {"bounds": LO},
        {"bounds": (LO[:, :, :1], HI)},
        {"bounds": (LO, np.ones((2, 2)))},
        {"bounds": (_with(LO, (0, 0, 0), np.nan), HI)},
        {"bounds": (LO, _with(HI, (0, 0, 1), np.inf))},
        {"bounds": (_with(LO, (0, 0, 0), -0.1), HI)},
        {"bounds": (LO, _with(HI, (0, 0, 0), 1.5))},
        {"bounds": (_with(LO, (0, 0, 0), 0.6), HI)},  # lower > P
        {"bounds": (LO, _with(HI, (0, 0, 1), 0.4))},  # P > upper
        {"bounds": (LO, _with(HI, (1, 0, 0), 0.0))},  # P > upper, pinned row
        {"bounds": (LO.astype(np.float32), HI)},
    ],
)
def test_bad_bounds_name_bounds(kwargs):
    with pytest.raises((ValueError, TypeError), match="^bounds"):
        _bad(**kwargs)


def test_bad_bounds_are_value_errors_where_values_are_wrong():
    with pytest.raises(ValueError, match=r"^bounds: .*entry \(0, 0, 0\) has lower > P"):
        _bad(bounds=(_with(LO, (0, 0, 0), 0.6), HI))
    with pytest.raises(ValueError, match="^bounds"):
        _bad(bounds=(LO, HI), rectangular="s")


def test_bad_sparse_bounds():
    Ps = sp.csr_array(np.array([[0.5, 0.5], [1.0, 0.0]]))
    lo, hi = np.zeros(3), np.ones(3)
    # Nature moves mass within the stored entries only: support="nominal" is required.
    with pytest.raises(ValueError, match="^support"):
        _bad(Ps, bounds=(lo, hi))
    with pytest.raises(ValueError, match="^bounds"):
        _bad(Ps, bounds=(np.zeros(4), hi), support="nominal")
    with pytest.raises(ValueError, match="^bounds"):
        _bad(Ps, bounds=(LO, HI), support="nominal")  # dense (S, A, S) for a sparse P
    off = sp.csr_array(np.array([[0.0, 1.0], [1.0, 1.0]]))  # (1, 1) is off P's pattern
    with pytest.raises(ValueError, match="^bounds"):
        _bad(Ps, bounds=(sp.csr_array((2, 2)), off), support="nominal")
    with pytest.raises(ValueError, match=r"^bounds: .*entry \(0, 1\) has P > upper"):
        _bad(Ps, bounds=(lo, np.array([1.0, 0.2, 1.0])), support="nominal")


def test_descent_check_uses_the_bounds():
    m, P, r, lower, upper, pattern = bounds_model(11, sparse=False)
    V = np.random.default_rng(3).random(S) * 4
    pi = np.full((S, A), 1.0 / A)
    report = rcmdp.lyapunov.descent_check(m, V, pi)
    rows = [(lower[s, a], upper[s, a], -V) for s in range(S) for a in range(A)]
    worst = -lp_worst_case_bounds(rows).reshape(S, A)  # max_p E_p[V] over each box
    np.testing.assert_allclose(report.delta, worst - V[:, None], atol=1e-9)
    nominal = rcmdp.lyapunov.descent_check(m, V, pi, robust=False)
    np.testing.assert_allclose(nominal.delta, P @ V - V[:, None], atol=1e-12)
    with pytest.raises(ValueError, match="^model"):
        rcmdp.lyapunov.goal_lyapunov(m, [0])


def test_the_nominal_lp_refuses_a_model_with_bounds():
    rng = np.random.default_rng(12)
    P = random_kernel(rng)
    lower, upper = random_bounds(rng, P, np.ones(P.shape, bool))
    m = rcmdp.RCMDP(P, rng.normal(size=(S, A)), GAMMA, 0.0, d=rng.normal(size=(S, A)),
                    beta=-10.0, ambiguity="linf", bounds=(lower, upper))  # fmt: skip
    with pytest.raises(ValueError, match="^method: 'lp'.*bounds"):
        m.solve_constrained("lp")
