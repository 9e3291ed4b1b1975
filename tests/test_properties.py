"""Hypothesis properties of the oracle, the robust Bellman operator and the solvers.

(a) ``worst_case_l1`` returns a distribution in the L1 ball and the support mask whose value is
    no larger than that of any feasible point we build, and equals the LP optimum (HiGHS).
(b) ``model.bellman(v)[0]`` and ``model.q(v)`` are monotone, gamma-contractions in the sup norm
    and shift-equivariant (``T(v + c) = T v + gamma c``), dense and sparse, both supports.
(c) robust values (``solve().v``, ``evaluate(policy)``) do not increase with the budget, and at
    budget 2 in simplex support ``evaluate`` is the closed form "all mass to argmin v".
(d) ``method="vi"`` and ``method="pi"`` agree within ``2 * tol``.

Random models come from ``conftest.random_model`` seeded by a hypothesis-drawn integer, so
every failure is reproducible from the printed seed.
"""

import numpy as np
from conftest import random_model, sparse_like, to_sparse
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from reference import lp_worst_case, policy_matrix, simplex_budget_policy_value

import rcmdp

EPS = 1e-12  # relative slack for identities that hold exactly in real arithmetic
SETTINGS = {"deadline": None, "derandomize": True, "suppress_health_check": [HealthCheck.too_slow]}

# ---------------------------------------------------------------------------
# (a) the oracle
# ---------------------------------------------------------------------------


@st.composite
def oracle_instances(draw):
    n = draw(st.integers(1, 7))
    w = np.array(
        draw(st.lists(st.sampled_from([0.0, 0.0, 0.1, 0.5, 1.0, 2.0, 7.0]), min_size=n, max_size=n))
    )
    if w.sum() == 0:
        w[draw(st.integers(0, n - 1))] = 1.0
    pbar = w / w.sum()
    if draw(st.booleans()):  # many ties
        z = np.array(draw(st.lists(st.integers(-2, 2), min_size=n, max_size=n)), float)
    else:
        z = np.array(draw(st.lists(st.floats(-50.0, 50.0), min_size=n, max_size=n)))
    psi = draw(st.one_of(st.sampled_from([0.0, 1e-9, 1.0, 2.0, 2.5]), st.floats(0.0, 2.2)))
    mask = None
    if draw(st.booleans()):
        extra = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        mask = (pbar > 0) | extra
    return pbar, z, psi, mask


def _feasible_by_moves(draw, pbar, psi, allowed):
    """A feasible point: up to 3 moves of mass from state i to an allowed state j, the total
    moved at most psi / 2 (each unit moved changes the L1 distance by at most 2)."""
    n = len(pbar)
    q = pbar.copy()
    left = psi / 2
    targets = np.flatnonzero(allowed)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, n - 1))
        j = int(targets[draw(st.integers(0, len(targets) - 1))])
        amount = min(q[i], left) * draw(st.floats(0.0, 1.0))
        q[i] -= amount
        q[j] += amount
        left -= amount
    return q


@settings(max_examples=300, **SETTINGS)
@given(oracle_instances(), st.data())
def test_oracle_feasible_and_below_every_feasible_point(inst, data):
    pbar, z, psi, mask = inst
    n = len(pbar)
    p, value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)
    scale = max(1.0, np.abs(z).max())
    tol = EPS * scale
    # a distribution, in the ball, in the support, achieving the returned value
    assert p.shape == (n,) and p.dtype == np.float64
    assert np.all(p >= 0.0)
    assert abs(p.sum() - 1.0) <= 1e-12
    assert np.abs(p - pbar).sum() <= psi + 1e-12
    allowed = np.ones(n, bool) if mask is None else mask
    assert np.all(p[~allowed] == 0.0)
    assert abs(p @ z - value) <= tol
    # no larger than any feasible point: pbar itself ...
    assert value <= pbar @ z + tol
    # ... pbar moved toward a random allowed vertex as far as the budget allows ...
    j = int(np.flatnonzero(allowed)[data.draw(st.integers(0, int(allowed.sum()) - 1))])
    e = np.eye(n)[j]
    dist = np.abs(e - pbar).sum()
    theta = 1.0 if dist <= psi else psi / dist
    toward = (1 - theta) * pbar + theta * e
    assert np.abs(toward - pbar).sum() <= psi + 1e-12
    assert value <= toward @ z + tol
    # ... and random mass moves of total at most psi / 2
    for _ in range(3):
        q = _feasible_by_moves(data.draw, pbar, psi, allowed)
        assert np.all(q >= 0) and abs(q.sum() - 1) <= 1e-12
        assert np.abs(q - pbar).sum() <= psi + 1e-12
        assert value <= q @ z + tol


@settings(max_examples=150, **SETTINGS)
@given(oracle_instances())
def test_oracle_equals_lp_optimum(inst):
    pbar, z, psi, mask = inst
    value = rcmdp.worst_case_l1(pbar, z, psi, support=mask)[1]
    ref = lp_worst_case(pbar, z, psi, mask)[1]
    assert abs(value - ref) <= 1e-9 * max(1.0, np.abs(z).max())


# ---------------------------------------------------------------------------
# Random small models
# ---------------------------------------------------------------------------


@st.composite
def models(draw, max_states=5, support=None, sparse=None, reward=None):
    """(model, dict of dense arrays, support) for a random small model."""
    seed = draw(st.integers(0, 2**32 - 1))
    S = draw(st.integers(1, max_states))
    A = draw(st.integers(1, 3))
    reward = draw(st.sampled_from(["sa", "sas"])) if reward is None else reward
    support = draw(st.sampled_from(["simplex", "nominal"])) if support is None else support
    sparse = draw(st.booleans()) if sparse is None else sparse
    gamma = draw(st.sampled_from([0.0, 0.5, 0.9, 0.95]))
    rng = np.random.default_rng(seed)
    m = random_model(rng, S, A, density=draw(st.sampled_from([1.0, 0.5])), reward=reward)
    P, r, d = m["P"], m["r"], m["d"]
    if sparse:
        P = to_sparse(m["P"])
        if reward == "sas":
            # per-transition rewards live on P's pattern (0 elsewhere)
            m["r"], m["d"] = (np.where(m["P"] > 0, x, 0.0) for x in (m["r"], m["d"]))
            r, d = sparse_like(P, m["r"]), sparse_like(P, m["d"])
    model = rcmdp.RCMDP(P, r, gamma, m["budget"], d=d, p0=m["p0"], support=support)
    m["gamma"], m["rng"] = gamma, rng
    return model, m


def _vectors(rng, S):
    v = rng.normal(scale=3.0, size=S)
    kind = rng.integers(3)
    if kind == 0:  # ties
        v = np.round(v)
    w = v + np.where(rng.random(S) < 0.5, 0.0, rng.exponential(2.0, size=S))  # w >= v
    return v, w


# ---------------------------------------------------------------------------
# (b) the robust Bellman operator
# ---------------------------------------------------------------------------


@settings(max_examples=300, **SETTINGS)
@given(models(), st.floats(-100.0, 100.0), st.sampled_from([0.0, 0.6, -1.3]))
def test_bellman_monotone_contraction_shift(mm, c, lam):
    model, m = mm
    S, gamma, rng = model.n_states, m["gamma"], m["rng"]
    v, w = _vectors(rng, S)
    r_max = np.abs(m["r"]).max() + abs(lam) * np.abs(m["d"]).max()
    tol = EPS * max(1.0, r_max + np.abs(w).max() + abs(c))

    tv, pol_v = model.bellman(v, lam)
    tw, _ = model.bellman(w, lam)
    qv, qw = model.q(v, lam), model.q(w, lam)
    # T v is max_a q(v) and the policy is a maximiser
    assert np.array_equal(tv, qv.max(axis=1))
    assert np.array_equal(qv[np.arange(S), pol_v], tv)
    # monotone
    assert np.all(tv <= tw + tol)
    assert np.all(qv <= qw + tol)
    # gamma-contraction in the sup norm, for the ordered pair and an arbitrary one
    gap = np.abs(v - w).max()
    assert np.abs(tv - tw).max() <= gamma * gap + tol
    assert np.abs(qv - qw).max() <= gamma * gap + tol
    u = rng.normal(scale=5.0, size=S)
    tu = model.bellman(u, lam)[0]
    assert np.abs(tu - tv).max() <= gamma * np.abs(u - v).max() + tol
    # shift-equivariant
    assert np.abs(model.bellman(v + c, lam)[0] - (tv + gamma * c)).max() <= tol
    assert np.abs(model.q(v + c, lam) - (qv + gamma * c)).max() <= tol


@settings(max_examples=100, **SETTINGS)
@given(models(max_states=4))
def test_bellman_operator_contracts_to_the_solution(mm):
    """The fixed point of the checked operator is what solve returns: T v* = v*."""
    model, m = mm
    sol = model.solve(tol=1e-10)
    assert sol.converged
    tv = model.bellman(sol.v)[0]
    assert np.abs(tv - sol.v).max() <= (1 + m["gamma"]) * 1e-10 + 1e-12


# ---------------------------------------------------------------------------
# (c) monotone in the budget, closed form at budget 2
# ---------------------------------------------------------------------------


@st.composite
def budget_pairs(draw):
    """Two budgets lo <= hi (elementwise for arrays), as (lo, hi) in a common form."""
    if draw(st.booleans()):
        a, b = sorted([draw(st.floats(0.0, 2.5)), draw(st.floats(0.0, 2.5))])
        return a, b
    return "array", draw(st.integers(0, 2**32 - 1))


@settings(max_examples=150, **SETTINGS)
@given(models(max_states=5), budget_pairs(), st.booleans())
def test_robust_values_non_increasing_in_budget(mm, pair, randomized):
    model, m = mm
    S, A, rng = model.n_states, model.n_actions, m["rng"]
    if pair[0] == "array":
        brng = np.random.default_rng(pair[1])
        lo = brng.uniform(0.0, 2.5, size=(S, A)) * (brng.random((S, A)) < 0.8)
        hi = lo + brng.uniform(0.0, 1.0, size=(S, A)) * (brng.random((S, A)) < 0.7)
    else:
        lo, hi = pair
    m_lo, m_hi = model.with_budget(lo), model.with_budget(hi)
    tol = 1e-9
    s_lo, s_hi = m_lo.solve(tol=tol), m_hi.solve(tol=tol)
    assert s_lo.converged and s_hi.converged
    assert np.all(s_hi.v <= s_lo.v + 2 * tol)
    pol = rng.dirichlet(np.ones(A), size=S) if randomized else rng.integers(0, A, size=S)
    for reward in ("lagrangian", "r", "d"):
        e_lo = m_lo.evaluate(pol, lam=0.4 if reward == "lagrangian" else 0.0, reward=reward)
        e_hi = m_hi.evaluate(pol, lam=0.4 if reward == "lagrangian" else 0.0, reward=reward)
        assert np.all(e_hi <= e_lo + 2e-10)
    # the nominal model is the top of the chain
    assert np.all(s_lo.v <= model.with_budget(0.0).solve(tol=tol).v + 2 * tol)


@settings(max_examples=100, **SETTINGS)
@given(
    models(max_states=6, support="simplex", reward="sa"),
    st.sampled_from([2.0, 2.5, "array"]),
    st.booleans(),
)
def test_budget_two_simplex_closed_form(mm, budget, randomized):
    model, m = mm
    S, A, rng, gamma = model.n_states, model.n_actions, m["rng"], m["gamma"]
    psi = rng.uniform(2.0, 5.0, size=(S, A)) if budget == "array" else budget
    model = model.with_budget(psi)
    pol = rng.dirichlet(np.ones(A), size=S) if randomized else rng.integers(0, A, size=S)
    ref = simplex_budget_policy_value(m["r"], gamma, pol)
    scale = max(1.0, np.abs(ref).max())
    assert np.abs(model.evaluate(pol, tol=1e-11) - ref).max() <= 1e-11 + 1e-13 * scale
    # the worst case against the policy's value sends every row to argmin v
    v = model.evaluate(pol, tol=1e-11)
    assume(np.sum(v == v.min()) == 1)
    K = model.worst_case(v)
    if model.is_sparse:
        K = K.toarray().reshape(S, A, S)
    assert np.abs(K[:, :, int(np.argmin(v))] - 1.0).max() <= 1e-15
    # and the value is the policy's reward plus gamma times that minimum
    r_pi = np.einsum("sa,sa->s", policy_matrix(pol, S, A), m["r"])
    assert np.abs(r_pi + gamma * v.min() - v).max() <= 1e-11 + 1e-13 * scale


# ---------------------------------------------------------------------------
# (d) value iteration and policy iteration agree
# ---------------------------------------------------------------------------


@settings(max_examples=200, **SETTINGS)
@given(models(max_states=6), st.sampled_from([1e-4, 1e-7, 1e-10]), st.sampled_from([0.0, 0.5]))
def test_vi_and_pi_agree(mm, tol, lam):
    model, m = mm
    vi = model.solve(lam=lam, tol=tol, method="vi")
    pi = model.solve(lam=lam, tol=tol, method="pi")
    assert vi.converged and pi.converged
    assert vi.residual <= tol and pi.residual <= tol
    assert np.abs(vi.v - pi.v).max() <= 2 * tol
    # each policy is greedy for its value; both values are fixed points up to the certificate
    for sol in (vi, pi):
        assert np.array_equal(sol.q, model.q(sol.v, lam))
        assert np.array_equal(sol.policy, model.bellman(sol.v, lam)[1])
