"""RCMDP(..., ambiguity=...) for the weighted-L1, L-infinity and KL sets: q-values, Bellman sweeps,
worst-case kernels, solves and policy evaluation on small models, dense and sparse, both
supports, against row-wise HiGHS LPs (polyhedral sets) and the KL dual (tests/reference.py)."""

import numpy as np
import pytest
import scipy.sparse as sp
from reference import kl_divergence, kl_dual_value, lp_worst_case_sets

import rcmdp

S, A, GAMMA = 5, 3, 0.9


def small_model(seed, *, sparse, ambiguity, support, transition_reward=False):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6)
    P[..., 0] += 1e-3 * (P.sum(axis=2) == 0)  # no empty row
    P /= P.sum(axis=2, keepdims=True)
    r = rng.normal(size=(S, A, S)) if transition_reward else rng.normal(size=(S, A))
    budget = rng.random((S, A)) * 0.8
    budget[0, 0] = 0.0
    w = rng.choice([0.5, 1.0, 2.0], size=(S, A, S)) if ambiguity == "l1w" else None
    if sparse:
        Ps = sp.csr_array(P.reshape(S * A, S))
        if transition_reward:
            r = sp.csr_array(np.where(P > 0, r, 0.0).reshape(S * A, S))
        ws = None
        if w is not None:
            ws = sp.csr_array(np.where(P > 0, w, 0.0).reshape(S * A, S))
        m = rcmdp.RCMDP(Ps, r, GAMMA, budget, support=support, ambiguity=ambiguity, weights=ws)
    else:
        m = rcmdp.RCMDP(P, r, GAMMA, budget, support=support, ambiguity=ambiguity, weights=w)
    return m, P, np.asarray(r.toarray()).reshape(S, A, S) if sp.issparse(r) else r, budget, w


def reference_q(P, r, budget, w, v, ambiguity, mask_of):
    """Row-wise robust q-values by the independent references."""
    q = np.empty((S, A))
    rows = []
    for s in range(S):
        for a in range(A):
            z = (r[s, a] if r.ndim == 3 else 0.0) + GAMMA * v
            z = np.broadcast_to(z, (S,)).astype(float)
            rows.append((P[s, a], z, budget[s, a], None if w is None else w[s, a], mask_of(s, a)))
    if ambiguity == "kl":
        vals = [kl_dual_value(pbar, z, psi) for pbar, z, psi, _, _ in rows]
    else:
        vals = lp_worst_case_sets(rows, ambiguity)
    for k, val in enumerate(vals):
        s, a = divmod(k, A)
        q[s, a] = val + (0.0 if r.ndim == 3 else r[s, a])
    return q


CASES = [
    (amb, sparse, support, trans)
    for amb in ["l1w", "linf", "kl"]
    for sparse in [False, True]
    for support in ["simplex", "nominal"]
    for trans in [False, True]
    if not (amb == "l1w" and sparse and support == "simplex")
]


@pytest.mark.parametrize("ambiguity, sparse, support, trans", CASES)
def test_q_bellman_worst_case_against_references(ambiguity, sparse, support, trans):
    m, P, r, budget, w = small_model(
        3, sparse=sparse, ambiguity=ambiguity, support=support, transition_reward=trans
    )
    # Where nature may put mass: a sparse P's pattern is its nonzeros here.
    nominal = support == "nominal" or ambiguity == "kl"

    def mask_of(s, a):
        return P[s, a] > 0 if nominal else None

    rng = np.random.default_rng(1)
    for _ in range(3):
        v = rng.normal(size=S) * 3
        v[1] = v[2]  # a tie
        q = m.q(v)
        ref = reference_q(P, r, budget, w, v, ambiguity, mask_of)
        np.testing.assert_allclose(q, ref, atol=1e-8)
        tv, greedy = m.bellman(v)
        np.testing.assert_allclose(tv, q.max(axis=1), atol=0)
        np.testing.assert_array_equal(greedy, q.argmax(axis=1))
        K = m.worst_case(v)
        K = K.toarray().reshape(S, A, S) if sp.issparse(K) else K
        for s in range(S):
            for a in range(A):
                p, pbar, psi = K[s, a], P[s, a], budget[s, a]
                assert abs(p.sum() - 1) < 1e-12 and p.min() >= -1e-15
                if nominal:
                    assert np.all(p[pbar == 0] == 0)
                if ambiguity == "linf":
                    assert np.abs(p - pbar).max() <= psi + 1e-12
                elif ambiguity == "l1w":
                    assert np.sum(w[s, a] * np.abs(p - pbar)) <= psi + 1e-9
                else:
                    assert kl_divergence(p, pbar) <= psi + 1e-9
                z = (r[s, a] if r.ndim == 3 else 0.0) + GAMMA * v
                rsa = 0.0 if r.ndim == 3 else r[s, a]
                assert rsa + p @ z == pytest.approx(q[s, a], abs=1e-10)


@pytest.mark.parametrize("ambiguity, sparse, support, trans", CASES[::3])
def test_solve_is_a_fixed_point_and_vi_pi_agree(ambiguity, sparse, support, trans):
    m, P, r, budget, w = small_model(
        5, sparse=sparse, ambiguity=ambiguity, support=support, transition_reward=trans
    )
    nominal = support == "nominal" or ambiguity == "kl"
    vi = m.solve(tol=1e-10)
    pi = m.solve(tol=1e-10, method="pi")
    np.testing.assert_allclose(vi.v, pi.v, atol=1e-8)
    ref = reference_q(P, r, budget, w, vi.v, ambiguity, lambda s, a: P[s, a] > 0 if nominal else None)
    np.testing.assert_allclose(vi.v, ref.max(axis=1), atol=1e-7)  # v = T v by the references
    # The optimal policy's robust value, and a randomised policy's, satisfy v = T_pi v.
    rng = np.random.default_rng(0)
    pi_rand = rng.dirichlet(np.ones(A), size=S)
    v_rand = m.evaluate(pi_rand, tol=1e-12)
    ref = reference_q(P, r, budget, w, v_rand, ambiguity, lambda s, a: P[s, a] > 0 if nominal else None)
    np.testing.assert_allclose(v_rand, (pi_rand * ref).sum(axis=1), atol=1e-7)
    assert np.all(m.evaluate(vi.policy, tol=1e-12) >= v_rand - 1e-8)


def test_default_is_l1_and_budget_zero_is_nominal():
    m, P, r, budget, _ = small_model(2, sparse=False, ambiguity="l1", support="simplex")
    v = np.arange(S, dtype=float)
    base = rcmdp.RCMDP(P, r, GAMMA, budget)
    np.testing.assert_array_equal(m.q(v), base.q(v))
    for amb, w in [("l1w", np.ones(S)), ("linf", None), ("kl", None)]:
        zero = rcmdp.RCMDP(P, r, GAMMA, 0.0, ambiguity=amb, weights=w)
        np.testing.assert_allclose(zero.q(v), r + GAMMA * P @ v, atol=1e-13)
    # Unit weights per next state: weighted L1 is L1.
    unit = rcmdp.RCMDP(P, r, GAMMA, budget, ambiguity="l1w", weights=np.ones(S))
    np.testing.assert_allclose(unit.q(v), base.q(v), atol=1e-12)


def test_model_copies_keep_the_set():
    m, *_ = small_model(2, sparse=False, ambiguity="kl", support="simplex")
    import pickle

    for copy in [m.replace(beta=1.0), pickle.loads(pickle.dumps(m))]:
        assert copy.ambiguity == "kl"
        np.testing.assert_array_equal(copy.q(np.ones(S)), m.q(np.ones(S)))


def _bad(**kwargs):
    P = np.full((2, 1, 2), 0.5)
    return rcmdp.RCMDP(P, np.zeros((2, 1)), 0.9, 0.1, **kwargs)


@pytest.mark.parametrize(
    "kwargs, arg",
    [
        ({"ambiguity": "wasserstein"}, "ambiguity"),
        ({"rectangular": "x"}, "rectangular"),
        ({"ambiguity": "l1w"}, "weights"),
        ({"ambiguity": "l1w", "weights": np.ones(3)}, "weights"),
        ({"ambiguity": "l1w", "weights": np.ones((2, 2))}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, -1.0])}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, np.nan])}, "weights"),
        ({"ambiguity": "l1w", "weights": np.array([1.0, 0.0])}, "weights"),
        ({"ambiguity": "kl", "weights": np.ones(2)}, "weights"),
    ],
)
def test_bad_set_arguments(kwargs, arg):
    with pytest.raises(ValueError, match=f"^{arg}"):
        _bad(**kwargs)


def test_bad_kl_budget_and_sparse_weighted_simplex():
    P = np.full((2, 1, 2), 0.5)
    with pytest.raises(ValueError, match="^budget"):
        rcmdp.RCMDP(P, np.zeros((2, 1)), 0.9, np.inf, ambiguity="kl")
    # Weights on the stored entries only leave the states off the pattern unweighed.
    with pytest.raises(ValueError, match="^support"):
        rcmdp.RCMDP(sp.csr_array(P.reshape(2, 2)), np.zeros((2, 1)), 0.9, 0.1, ambiguity="l1w",
                    weights=sp.csr_array(np.ones((2, 2))))  # fmt: skip
    # s-rectangular penalised KL is refused (tests/test_srect.py and test_srect_smooth.py cover
    # the s-rectangular sets).
    with pytest.raises(ValueError, match="^rectangular: .*'kl_penalty'"):
        rcmdp.RCMDP(P, np.zeros((2, 1)), 0.9, 0.1, ambiguity="kl_penalty", rectangular="s")


@pytest.mark.parametrize("ambiguity, sparse", [("l1w", True), ("linf", True), ("kl", True), ("kl", False)])
def test_thread_count_does_not_change_results(ambiguity, sparse):
    m, *_ = small_model(8, sparse=sparse, ambiguity=ambiguity, support="nominal")
    v = np.random.default_rng(2).normal(size=S)
    np.testing.assert_array_equal(m.q(v, threads=1), m.q(v, threads=2))
    one, two = m.solve(threads=1), m.solve(threads=2)
    np.testing.assert_array_equal(one.v, two.v)


@pytest.mark.parametrize("support, trans", [("simplex", False), ("simplex", True), ("nominal", False)])
def test_per_next_state_weights_on_dense_rows_against_lps(support, trans):
    # Dense P with (S,) weights: without per-transition rewards and in simplex support every row
    # walks the homotopy events shared by the sweep; the other layouts take the per-row path.
    m0, P, r, budget, _ = small_model(6, sparse=False, ambiguity="l1", support=support, transition_reward=trans)
    budget = budget.copy()
    budget[1, :] = [0.0, 3.0, 40.0]  # none, past the vertex for most rows, far past it
    w = np.array([0.5, 1.0, 2.0, 0.5, 1.0])  # ties between weights
    m = rcmdp.RCMDP(P, r, GAMMA, budget, support=support, ambiguity="l1w", weights=w)
    full = rcmdp.RCMDP(P, r, GAMMA, budget, support=support, ambiguity="l1w", weights=np.tile(w, (S, A, 1)))
    w_rows = np.broadcast_to(w, (S, A, S))
    rng = np.random.default_rng(4)
    for k in range(4):
        v = rng.normal(size=S) * 3
        v[1] = v[2]  # a tie
        if k == 3:
            v[:] = v[0]  # every value tied
        q = m.q(v)
        ref = reference_q(P, r, budget, w_rows, v, "l1w", lambda s, a: P[s, a] > 0 if support == "nominal" else None)
        np.testing.assert_allclose(q, ref, atol=1e-8)
        np.testing.assert_allclose(q, full.q(v), atol=1e-12)
        np.testing.assert_array_equal(q, m.q(v, threads=1))
        np.testing.assert_array_equal(m.bellman(v)[0], q.max(axis=1))
        K = m.worst_case(v)
        for s in range(S):
            for a in range(A):
                p, pbar = K[s, a], P[s, a]
                assert abs(p.sum() - 1) < 1e-12 and p.min() >= 0
                assert np.sum(w * np.abs(p - pbar)) <= budget[s, a] + 1e-9
                z = (r[s, a] if r.ndim == 3 else 0.0) + GAMMA * v
                rsa = 0.0 if r.ndim == 3 else r[s, a]
                assert rsa + p @ z == pytest.approx(q[s, a], abs=1e-10)


def test_dense_weights_with_equal_rows_take_the_shared_form():
    """(S, A, S) weights whose rows are all equal are stored as (S,) (the shared sweep); one
    differing entry keeps the per-row layout. Values against the LP reference either way."""
    _, P, r, budget, _ = small_model(6, sparse=False, ambiguity="l1", support="simplex")
    w = np.array([0.5, 1.0, 2.0, 0.5, 1.0])
    tiled = np.tile(w, (S, A, 1))
    odd = tiled.copy()
    odd[S - 1, A - 1, 0] = 3.0
    v = np.random.default_rng(8).normal(size=S)
    for weights, shape in ((tiled, (S,)), (odd, (S * A * S,))):
        m = rcmdp.RCMDP(P, r, GAMMA, budget, ambiguity="l1w", weights=weights)
        assert m._set_weights.shape == shape
        assert m.weights is weights  # the user's array is what the model reports
        ref = reference_q(P, r, budget, weights, v, "l1w", lambda s, a: None)
        np.testing.assert_allclose(m.q(v), ref, atol=1e-8)


def test_kl_on_longer_dense_rows_against_the_dual():
    # Dense rows share z = gamma v: the sweep tabulates the exponentials once (one pass per
    # row where the roots are alike) and declines rows near the vertex to the per-row solve.
    n, a_n = 40, 3
    rng = np.random.default_rng(11)
    P = rng.random((n, a_n, n)) * (rng.random((n, a_n, n)) < 0.7)
    P[..., 0] += 1e-3 * (P.sum(axis=2) == 0)
    P /= P.sum(axis=2, keepdims=True)
    r = rng.normal(size=(n, a_n))
    budget = np.exp(rng.uniform(np.log(1e-6), np.log(5.0), size=(n, a_n)))
    m = rcmdp.RCMDP(P, r, GAMMA, budget, ambiguity="kl")
    for k in range(3):
        v = rng.normal(size=n) * [1.0, 30.0, 0.01][k]
        q = m.q(v)
        z = GAMMA * v
        ref = np.array([[kl_dual_value(P[s, a], z, budget[s, a]) + r[s, a] for a in range(a_n)] for s in range(n)])
        np.testing.assert_allclose(q, ref, atol=1e-8)
        np.testing.assert_array_equal(q, m.q(v, threads=1))
        K = m.worst_case(v)
        for s in range(n):
            for a in range(a_n):
                p = K[s, a]
                assert kl_divergence(p, P[s, a]) <= budget[s, a] + 1e-9
                assert r[s, a] + p @ z == pytest.approx(q[s, a], abs=1e-10)


@pytest.mark.parametrize("ambiguity, sparse", [("l1w", False), ("l1w", True), ("kl", True), ("linf", False), ("l1w_state", False)])
def test_save_load_keeps_the_set(tmp_path, ambiguity, sparse):
    if ambiguity == "l1w_state":  # (S,) weights on a dense P, kept as they are
        m0, P, r, budget, _ = small_model(4, sparse=False, ambiguity="l1", support="simplex")
        m = rcmdp.RCMDP(P, r, GAMMA, budget, ambiguity="l1w", weights=np.linspace(0.5, 2.0, S))
        ambiguity = "l1w"
    else:
        m, *_ = small_model(4, sparse=sparse, ambiguity=ambiguity, support="nominal")
    m.save(tmp_path / "m.npz")
    back = rcmdp.RCMDP.load(tmp_path / "m.npz")
    assert back.ambiguity == ambiguity
    v = np.random.default_rng(0).normal(size=S)
    np.testing.assert_array_equal(back.q(v), m.q(v))


def _fd_gradient(f, theta, h=1e-5):
    g = np.zeros_like(theta)
    for idx in np.ndindex(theta.shape):
        e = np.zeros_like(theta)
        e[idx] = h
        g[idx] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g


@pytest.mark.parametrize("ambiguity, sparse", [("l1w", False), ("linf", True), ("kl", False), ("kl", True)])
def test_robust_gradient_matches_finite_differences(ambiguity, sparse):
    from rcmdp.policy import softmax

    m, *_ = small_model(6, sparse=sparse, ambiguity=ambiguity, support="nominal")
    theta = np.random.default_rng(3).normal(size=(S, A))
    exact = m.policy_gradient(softmax(theta)).grad
    fd = _fd_gradient(lambda t: m.robust_return(softmax(t), tol=1e-13), theta)
    np.testing.assert_allclose(exact, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
