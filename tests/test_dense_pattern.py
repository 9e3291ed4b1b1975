"""A dense P with few nonzeros is swept as the sparse pattern of its nonzeros (and of its
per-transition rewards'): bit for bit the model given as that sparse P (q-values, sweeps,
worst-case kernels, solves, evaluations, gradients, episodes), for every set and both
rectangularities where the sparse layout holds the set exactly; values against independent
references (HiGHS LPs, the KL dual, the Gibbs closed form, the L2 projection path) and against
the dense path itself (the pattern switched off)."""

import numpy as np
import pytest
import scipy.sparse as sp
from reference import (
    kl_dual_value,
    lp_robust_q,
    lp_worst_case_bounds,
    lp_worst_case_sets,
    numpy_project_simplex,
)

import rcmdp
from rcmdp import _convert
from rcmdp.sampler import Sampler

S, A, GAMMA = 64, 2, 0.9


def bits(x):
    return np.ascontiguousarray(x, dtype=np.float64).tobytes()


def kernel_model(seed, *, k=3, extra=0, trans=True):
    """P with 1..k next states a row (masses with ties, deterministic rows among them), r on
    them (zeros among them), and ``extra`` entries per row where r != 0 but P = 0."""
    rng = np.random.default_rng(seed)
    P = np.zeros((S, A, S))
    r = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            n = int(rng.integers(1, k + 1))
            cols = rng.choice(S, n, replace=False)
            w = rng.integers(1, 4, n).astype(float)
            P[s, a, cols] = w / w.sum()
            r[s, a, cols] = rng.integers(-2, 3, n)
            if extra:
                off = rng.choice(np.flatnonzero(P[s, a] == 0), extra, replace=False)
                r[s, a, off] = rng.integers(1, 3, extra) * rng.choice([-1.0, 1.0], extra)
    if not trans:
        r = rng.integers(-2, 3, (S, A)).astype(float)
    v = rng.integers(0, 6, S).astype(float)  # ties
    return P, r, v


def twin(P, r, extra_mask=None):
    """The sparse P (explicit zeros where r != 0 but P = 0), r on its pattern, and the flat
    positions of its entries in the dense layout."""
    mask = P != 0
    if r.ndim == 3:
        mask |= r != 0
    if extra_mask is not None:
        mask |= extra_mask
    flat = mask.reshape(S * A, S)
    pos = np.flatnonzero(flat)
    rows, cols = np.divmod(pos, S)
    indptr = np.concatenate(([0], np.cumsum(np.bincount(rows, minlength=S * A))))
    shape = (S * A, S)
    Ps = sp.csr_array((P.reshape(-1)[pos], cols, indptr), shape=shape)
    rs = r
    if r.ndim == 3:
        rs = sp.csr_array((r.reshape(-1)[pos], cols.copy(), indptr.copy()), shape=shape)
    return Ps, rs, pos


def same(dense, sparse, v):
    """The dense model and its sparse twin agree bit for bit."""
    assert "swept as its sparse pattern" in repr(dense), repr(dense)
    assert bits(dense.q(v)) == bits(sparse.q(v))
    tv, pol = dense.bellman(v)
    tv2, pol2 = sparse.bellman(v)
    assert bits(tv) == bits(tv2) and np.array_equal(pol, pol2)
    k, k2 = dense.worst_case(v), sparse.worst_case(v)
    assert isinstance(k, tuple) == isinstance(k2, tuple)
    if isinstance(k, tuple):  # s-rectangular and robust: nature answers a policy
        (k, pi), (k2, pi2) = k, k2
        assert bits(pi) == bits(pi2)
    assert isinstance(k, np.ndarray) and k.shape == (S, A, S)
    assert bits(k) == bits(k2.toarray().reshape(S, A, S))
    for method in ("vi", "pi"):
        a, b = dense.solve(method=method), sparse.solve(method=method)
        assert bits(a.v) == bits(b.v) and bits(a.policy) == bits(b.policy)
        assert bits(a.q) == bits(b.q) and a.iterations == b.iterations
    rng = np.random.default_rng(0)
    pi = rng.dirichlet(np.ones(A), S)
    pi[::3] = np.eye(A)[rng.integers(0, A, S)][::3]
    assert bits(dense.evaluate(pi)) == bits(sparse.evaluate(pi))


def dense_path(monkeypatch, *args, **kw):
    """``RCMDP(*args, **kw)`` on today's dense path (the pattern switched off)."""
    with monkeypatch.context() as mp:
        mp.setattr(_convert, "PATTERN_MIN_STATES", 10**9)
        model = rcmdp.RCMDP(*args, **kw)
    assert "pattern" not in repr(model)
    return model


def rows_of(P, r, v):
    """Each row's pbar and z = r(s, a, .) + gamma v."""
    z = (r if r.ndim == 3 else np.zeros((S, A, S))) + GAMMA * v[None, None, :]
    return P.reshape(S * A, S), z.reshape(S * A, S)


def l2_value(pbar, z, psi):
    """min{p.z : p in simplex, ||p - pbar||_2 <= psi}: the end of the path proj(pbar - t z)
    where the ball stops it, by bisection on t (the path's distance grows with t)."""
    def proj(y):
        return numpy_project_simplex(y[None])[0]

    if psi == 0:
        return pbar @ z
    arg = z == z.min()
    end = np.where(arg, pbar + (1 - pbar[arg].sum()) / arg.sum(), 0.0)
    if np.linalg.norm(end - pbar) <= psi:
        return z.min()
    lo, hi = 0.0, 1.0
    while np.linalg.norm(proj(pbar - hi * z) - pbar) < psi:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(proj(pbar - mid * z) - pbar) < psi:
            lo = mid
        else:
            hi = mid
    return proj(pbar - hi * z) @ z


def offset(r):
    return r.reshape(-1) if r.ndim == 2 else np.zeros(S * A)


BUDGETS = [0.0, 1e-3, 0.3, 2.0]


@pytest.mark.parametrize("trans", [True, False])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("psi", BUDGETS)
def test_l1_against_its_sparse_twin_and_the_lp(psi, support, trans):
    for seed in range(3):
        # Without rewards per transition the pattern pays (and is taken) at 1/32 of the entries.
        extra = 2 if support == "simplex" else 0
        P, r, v = kernel_model(seed, k=3 if trans else 2, extra=extra, trans=trans)
        budget = np.full((S, A), psi)
        budget[::5, 0] = 0.0
        Ps, rs, _ = twin(P, r)
        m = rcmdp.RCMDP(P, r, GAMMA, budget, support=support)
        ms = rcmdp.RCMDP(Ps, rs, GAMMA, budget, support=support)
        same(m, ms, v)
        mask = None if support == "simplex" else P > 0
        ref = lp_robust_q(P, r, GAMMA, budget, v, mask)
        np.testing.assert_allclose(m.q(v), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("ambiguity", ["linf", "kl", "kl_penalty", "l1w", "l2"])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_other_sets_against_their_sparse_twin_and_references(ambiguity, support, monkeypatch):
    if support == "simplex" and ambiguity == "l2":
        pytest.skip("dense path: the sparse layout holds L2 in nominal support only")
    for seed in range(2):
        P, r, v = kernel_model(10 + seed, extra=2 if support == "simplex" else 0)
        rng = np.random.default_rng(seed)
        budgets = [np.where(rng.random((S, A)) < 0.2, 0.0, b) for b in (0.05, 0.4, 3.0)]
        for budget in budgets:
            Ps, rs, pos = twin(P, r)
            kw = dict(support=support, ambiguity=ambiguity)
            kws = dict(kw)
            w = None
            if ambiguity == "l1w" and support == "simplex":
                # One weight per next state: the states off the pattern keep theirs.
                kw["weights"] = kws["weights"] = rng.choice([0.5, 1.0, 2.0], size=S)
                w = np.broadcast_to(kw["weights"], (S, A, S))
            elif ambiguity == "l1w":
                w = rng.choice([0.5, 1.0, 2.0], size=(S, A, S))
                kw["weights"] = w
                kws["weights"] = sp.csr_array((w.reshape(-1)[pos], Ps.indices, Ps.indptr),
                                              shape=Ps.shape)  # fmt: skip
            m = rcmdp.RCMDP(P, r, GAMMA, budget, **kw)
            ms = rcmdp.RCMDP(Ps, rs, GAMMA, budget, **kws)
            same(m, ms, v)
            q = m.q(v).reshape(-1)
            pbar, z = rows_of(P, r, v)
            psi = budget.reshape(-1)
            keep = ambiguity in ("kl", "kl_penalty") or support == "nominal"
            if ambiguity in ("linf", "l1w"):
                rows = [(pbar[i], z[i], psi[i], None if w is None else w.reshape(S * A, S)[i],
                         pbar[i] > 0 if keep else None) for i in range(S * A)]  # fmt: skip
                ref = lp_worst_case_sets(rows, ambiguity)
            elif ambiguity == "kl":
                ref = [kl_dual_value(pbar[i], z[i], psi[i]) for i in range(S * A)]
            elif ambiguity == "kl_penalty":
                ref = []
                for i in range(S * A):
                    on, tau = pbar[i] > 0, GAMMA * psi[i]
                    zi = z[i][on]
                    if tau == 0:
                        ref.append(zi.min())
                        continue
                    lo = zi.min()
                    ref.append(lo - tau * np.log(pbar[i][on] @ np.exp(-(zi - lo) / tau)))
            else:
                ref = []
                for i in range(S * A):
                    on = pbar[i] > 0
                    ref.append(l2_value(pbar[i][on], z[i][on], psi[i]))
            np.testing.assert_allclose(q, np.asarray(ref) + offset(r), rtol=0, atol=1e-7)
            # Today's dense path of the same model: the same values (other bits).
            old = dense_path(monkeypatch, P, r, GAMMA, budget, **kw)
            np.testing.assert_allclose(q, old.q(v).reshape(-1), rtol=0, atol=1e-9)


@pytest.mark.parametrize("ambiguity", ["l1", "linf", "l1w"])
@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_s_rectangular_against_its_sparse_twin_and_the_dense_path(ambiguity, support, monkeypatch):
    for seed in range(2):
        P, r, v = kernel_model(20 + seed, extra=1 if support == "simplex" else 0)
        w = np.random.default_rng(seed).choice([0.5, 1.0, 2.0], size=S)
        for kappa in (0.0, 0.02, 0.5, 4.0):
            kw = dict(support=support, ambiguity=ambiguity, rectangular="s")
            Ps, rs, _ = twin(P, r)
            kws = dict(kw)
            if ambiguity == "l1w":
                kw["weights"] = kws["weights"] = w
            budget = np.full(S, kappa)
            budget[::7] = 0.0
            m = rcmdp.RCMDP(P, r, GAMMA, budget, **kw)
            ms = rcmdp.RCMDP(Ps, rs, GAMMA, budget, **kws)
            same(m, ms, v)
            old = dense_path(monkeypatch, P, r, GAMMA, budget, **kw)
            np.testing.assert_allclose(m.bellman(v)[0], old.bellman(v)[0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(m.solve().v, old.solve().v, rtol=0, atol=1e-7)


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_bounds_against_their_sparse_twin_and_the_lp(support):
    for seed in range(3):
        P, r, v = kernel_model(30 + seed, extra=1 if support == "simplex" else 0)
        rng = np.random.default_rng(seed)
        room = (P > 0) | (rng.random(P.shape) < 0.03)  # a few states P misses have room
        lower = np.maximum(P - rng.choice([0.0, 0.1, 1.0], P.shape), 0.0)
        upper = np.where(room, np.minimum(P + rng.choice([0.0, 0.2, 1.0], P.shape), 1.0), 0.0)
        m = rcmdp.RCMDP(P, r, GAMMA, 0.0, support=support, ambiguity="linf", bounds=(lower, upper))
        # The sparse twin stores where nature may go: nominal support on that pattern.
        Ps, rs, pos = twin(P, r, upper > 0 if support == "simplex" else None)
        lo, hi = lower.reshape(-1)[pos], upper.reshape(-1)[pos]
        ms = rcmdp.RCMDP(Ps, rs, GAMMA, 0.0, support="nominal", ambiguity="linf", bounds=(lo, hi))
        same(m, ms, v)
        pbar, z = rows_of(P, r, v)
        keep = (P > 0).reshape(S * A, S) if support == "nominal" else np.ones((S * A, S), bool)
        lo2, hi2 = lower.reshape(S * A, S) * keep, upper.reshape(S * A, S) * keep
        ref = lp_worst_case_bounds([(lo2[i], hi2[i], z[i]) for i in range(S * A)])
        np.testing.assert_allclose(m.q(v).reshape(-1), ref, rtol=0, atol=1e-9)


def test_constraints_gradients_and_episodes_match_the_sparse_twin(monkeypatch):
    P, r, v = kernel_model(40, extra=1)
    rng = np.random.default_rng(4)
    d1 = np.where(P > 0, rng.integers(-1, 2, P.shape), 0.0)
    d2 = rng.normal(size=(S, A))
    Ps, rs, pos = twin(P, r, d1 != 0)
    d1s = sp.csr_array((d1.reshape(-1)[pos], Ps.indices, Ps.indptr), shape=Ps.shape)
    m = rcmdp.RCMDP(P, r, GAMMA, 0.2, d=[d1, d2], beta=[0.0, 0.0])
    ms = rcmdp.RCMDP(Ps, rs, GAMMA, 0.2, d=[d1s, d2], beta=[0.0, 0.0])
    pi = rng.dirichlet(np.ones(A), S)
    for lam in ([0.5, 0.0], [0.3, -1.2]):
        assert bits(m.q(v, lam=lam)) == bits(ms.q(v, lam=lam))
        g, gs = m.policy_gradient(pi, lam=lam), ms.policy_gradient(pi, lam=lam)
        assert bits(g.grad) == bits(gs.grad) and bits(g.v) == bits(gs.v)
    assert bits(m.evaluate(pi, reward="d")) == bits(ms.evaluate(pi, reward="d"))
    # Episodes: stored zeros are never drawn, so the draws are those of the dense path.
    old = dense_path(monkeypatch, P, r, GAMMA, 0.2, d=[d1, d2], beta=[0, 0])
    kernel = m.worst_case(v)
    for sampler_kernel in (None, kernel):
        a = Sampler(m, sampler_kernel).episodes(pi, 30, 50, seed=7)
        b = Sampler(old, sampler_kernel).episodes(pi, 30, 50, seed=7)
        assert np.array_equal(a.states, b.states) and bits(a.rewards) == bits(b.rewards)
        assert bits(a.constraint) == bits(b.constraint)


def test_dense_models_keep_the_dense_path_where_the_pattern_does_not_pay_or_fit():
    rng = np.random.default_rng(5)
    full = rng.random((S, A, S)) + 0.01
    full /= full.sum(axis=2, keepdims=True)
    P, r, v = kernel_model(50)
    small = P[:8, :, :8] + 0.0
    small[..., 0] += 1.0 - small.sum(axis=2)
    cases = [
        rcmdp.RCMDP(full, rng.normal(size=(S, A)), GAMMA, 0.1),  # fully dense
        rcmdp.RCMDP(small, np.zeros((8, A)), GAMMA, 0.1),  # below PATTERN_MIN_STATES
        # weighted L1 in simplex support with weights per transition
        rcmdp.RCMDP(P, r, GAMMA, 0.1, ambiguity="l1w", weights=rng.choice([1.0, 2.0], (S, A, S))),
        rcmdp.RCMDP(P, r, GAMMA, 0.1, ambiguity="l2"),  # simplex l2
        # nominal support with rewards where P = 0 (the sampler reads them)
        rcmdp.RCMDP(
            P, r + (P == 0) * 1.0 * (rng.random(P.shape) < 0.01), GAMMA, 0.1, support="nominal"
        ),  # fmt: skip
        # rewards on every transition: the pattern would be dense
        rcmdp.RCMDP(P, r + 1.0, GAMMA, 0.1),
    ]
    for m in cases:
        assert "pattern" not in repr(m), repr(m)
    m = rcmdp.RCMDP(P, r, GAMMA, 0.1)
    assert "swept as its sparse pattern" in repr(m)
    # The model's own arrays stay dense: P, r, kernels and round trips in P's layout.
    assert not m.is_sparse and m.P.shape == (S, A, S) and m.r.shape == (S, A, S)
    assert isinstance(m.worst_case(v), np.ndarray)
    m2 = m.replace(budget=0.3)
    assert "swept as its sparse pattern" in repr(m2)


@pytest.mark.parametrize("trans", [False, True])
@pytest.mark.parametrize("rectangular", ["sa", "s"])
def test_sparse_weighted_l1_in_the_simplex_against_the_lp_and_the_dense_path(trans, rectangular):
    """Weighted L1 on a sparse P in simplex support (per-next-state weights): the states off
    each row's pattern receive mass as in the dense model of the same P."""
    n, a_n = 7, 3
    for seed in range(30):
        rng = np.random.default_rng(seed)
        P = rng.random((n, a_n, n)) * (rng.random((n, a_n, n)) < 0.35)
        P[..., 0] += (P.sum(axis=2) == 0) * 1.0
        P /= P.sum(axis=2, keepdims=True)
        r = (
            np.where(P > 0, rng.integers(-2, 3, P.shape), 0.0)
            if trans
            else rng.normal(size=(n, a_n))
        )
        w = rng.choice([0.25, 0.5, 1.0, 2.0, 4.0], size=n)
        v = rng.integers(0, 4, n).astype(float)  # ties
        psi = [0.0, 0.01, 0.3, 1.0, 8.0][seed % 5]
        budget = psi if rectangular == "s" else np.where(rng.random((n, a_n)) < 0.2, 0.0, psi)
        flat = P.reshape(n * a_n, n)
        Ps = sp.csr_array(flat)
        rs = r
        if trans:  # r on P's pattern, explicit zeros included
            rs = sp.csr_array(
                (r.reshape(n * a_n, n)[flat > 0], Ps.indices, Ps.indptr), shape=Ps.shape
            )
        kw = dict(ambiguity="l1w", weights=w, rectangular=rectangular)
        ms = rcmdp.RCMDP(Ps, rs, 0.9, budget, **kw)
        md = rcmdp.RCMDP(P, r, 0.9, budget, **kw)
        assert "pattern" not in repr(md)
        np.testing.assert_allclose(ms.bellman(v)[0], md.bellman(v)[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(ms.solve().v, md.solve().v, rtol=0, atol=1e-7)
        if rectangular == "s":
            if psi == 0:
                continue  # the nominal model: no policy to answer
            kernel, pi = ms.worst_case(v)
            kernel = kernel.toarray().reshape(n, a_n, n)
            q = ms.q(v)
            for s_, a in np.ndindex(n, a_n):
                if pi[s_, a] > 0:
                    z = (r[s_, a] if trans else 0.0) + 0.9 * v
                    c = 0.0 if trans else r[s_, a]
                    assert abs(c + kernel[s_, a] @ z - q[s_, a]) <= 1e-10
            continue
        q = ms.q(v).reshape(-1)
        z = ((r if trans else np.zeros((n, a_n, n))) + 0.9 * v).reshape(n * a_n, n)
        rows = [(flat[i], z[i], np.broadcast_to(budget, (n, a_n)).reshape(-1)[i], w, None)
                for i in range(n * a_n)]  # fmt: skip
        ref = lp_worst_case_sets(rows, "l1w") + (0.0 if trans else r.reshape(-1))
        np.testing.assert_allclose(q, ref, rtol=0, atol=1e-9)
        kernel = ms.worst_case(v).toarray()
        assert np.allclose(kernel.sum(axis=1), 1.0) and kernel.min() >= 0
        dist = (np.abs(kernel - flat) * w).sum(axis=1)
        assert np.all(dist <= np.broadcast_to(budget, (n, a_n)).reshape(-1) + 1e-12)
        attained = (kernel * z).sum(axis=1) + (0.0 if trans else r.reshape(-1))
        np.testing.assert_allclose(attained, q, rtol=0, atol=1e-12)
