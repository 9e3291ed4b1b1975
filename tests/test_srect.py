"""s-rectangular sets (RCMDP(..., rectangular="s")): one budget per state shared by its actions,
``sum_a ||p_a - pbar_a|| <= kappa_s``, for the L1, weighted-L1 and L-infinity norms.

Everything is checked against LPs written here (scipy.optimize.linprog, HiGHS), independent of
the core's algorithm:

* the robust Bellman update of one state, ``max_pi min_{(p_a)} sum_a pi_a (c_a + z_a . p_a)``, as
  one LP (the inner minimisation dualised, the policy a variable of the dual);
* nature's minimisation against a fixed policy (the primal inner LP), for the returned
  randomised policy (it attains the update's value) and for random policies (none does better);
* fixed points: the solved value satisfies the LP update, and a randomised policy's robust value
  satisfies the inner LP of every state.

Models have zeros in ``pbar`` away from the minimum of ``z`` (a known trap), both supports,
dense and sparse kernels, and per-transition rewards.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

import rcmdp

S, A, GAMMA = 5, 3, 0.9
NORMS = ["l1", "l1w", "linf"]


def model_arrays(seed, transition_reward=False):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.55)
    P[..., 0] += 1e-3 * (P.sum(axis=2) == 0)
    P /= P.sum(axis=2, keepdims=True)
    P[1, 0] = [0.0, 0.5, 0.0, 0.5, 0.0]  # zeros above and below the row's z
    r = rng.normal(size=(S, A, S)) if transition_reward else rng.normal(size=(S, A))
    kappa = rng.random(S) * 0.9
    kappa[2] = 0.0
    w = rng.choice([0.5, 1.0, 2.0], size=(S, A, S))
    return P, r, kappa, w


def reference_reward(P, r, sparse):
    """Per-transition rewards as the model sees them: off a sparse pattern they earn 0."""
    return np.where(P > 0, r, 0.0) if sparse and r.ndim == 3 else r


def build(P, r, kappa, w, ambiguity, *, sparse, support):
    weights = w if ambiguity == "l1w" else None
    if not sparse:
        return rcmdp.RCMDP(P, r, GAMMA, kappa, support=support, ambiguity=ambiguity,
                           weights=weights, rectangular="s")  # fmt: skip
    Ps = sp.csr_array(P.reshape(S * A, S))
    if r.ndim == 3:
        r = sp.csr_array(np.where(P > 0, r, 0.0).reshape(S * A, S))
    if weights is not None:
        weights = sp.csr_array(np.where(P > 0, w, 0.0).reshape(S * A, S))
    return rcmdp.RCMDP(Ps, r, GAMMA, kappa, support=support, ambiguity=ambiguity,
                       weights=weights, rectangular="s")  # fmt: skip


def state_data(P, r, v, s):
    """``(c, z)``: per-action constants and next-state costs of state ``s`` against ``v``."""
    if r.ndim == 3:
        return np.zeros(A), r[s] + GAMMA * v[None, :]
    return r[s].copy(), np.broadcast_to(GAMMA * v, (A, S)).copy()


def inner_lp_matrices(pbar, allowed, kappa, ambiguity, w):
    """The inner problem's constraints in ``x >= 0`` form. ``x = [p (A*S), t (A*S), m (A)]``,
    ``t >= |p - pbar|``; ``m_a`` is the action's norm for L-infinity (unused otherwise)."""
    A, S = pbar.shape
    n = A * S
    nx = 2 * n + A
    ub_rows, ub_rhs = [], []
    for k in range(n):
        for sign in (1.0, -1.0):
            row = np.zeros(nx)
            row[k], row[n + k] = sign, -1.0
            ub_rows.append(row)
            ub_rhs.append(sign * pbar.flat[k])
    budget = np.zeros(nx)
    if ambiguity == "linf":
        for a in range(A):
            for j in range(S):
                row = np.zeros(nx)
                row[n + a * S + j], row[2 * n + a] = 1.0, -1.0
                ub_rows.append(row)
                ub_rhs.append(0.0)
        budget[2 * n:] = 1.0
    else:
        budget[n:2 * n] = 1.0 if ambiguity == "l1" else w.reshape(-1)
    ub_rows.append(budget)
    ub_rhs.append(kappa)
    eq_rows, eq_rhs = [], []
    for a in range(A):
        row = np.zeros(nx)
        row[a * S:(a + 1) * S] = 1.0
        eq_rows.append(row)
        eq_rhs.append(1.0)
    for k in np.flatnonzero(~allowed.reshape(-1)):
        row = np.zeros(nx)
        row[k] = 1.0
        eq_rows.append(row)
        eq_rhs.append(0.0)
    return np.array(ub_rows), np.array(ub_rhs), np.array(eq_rows), np.array(eq_rhs)


def inner_lp(pi, c, z, pbar, allowed, kappa, ambiguity, w):
    """Nature's value against the fixed policy ``pi`` of one state (the primal LP)."""
    A_ub, b_ub, A_eq, b_eq = inner_lp_matrices(pbar, allowed, kappa, ambiguity, w)
    A, S = pbar.shape
    cost = np.zeros(A_ub.shape[1])
    cost[: A * S] = (pi[:, None] * z).reshape(-1)
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(0, None),
                  method="highs")  # fmt: skip
    assert res.status == 0, res.message
    return res.fun + pi @ c


def update_lp(c, z, pbar, allowed, kappa, ambiguity, w):
    """``max_pi min_p``: the dual of the inner LP, with ``pi`` a variable. Variables
    ``[pi (A), y_ub (<= 0), y_eq (free)]``; the dual constraint ``A_ub^T y_ub + A_eq^T y_eq <=
    C pi`` for the cost ``C pi`` of ``x``."""
    A_ub, b_ub, A_eq, b_eq = inner_lp_matrices(pbar, allowed, kappa, ambiguity, w)
    A, S = pbar.shape
    nx, n_ub, n_eq = A_ub.shape[1], len(b_ub), len(b_eq)
    C = np.zeros((nx, A))  # cost of x as a linear function of pi
    for a in range(A):
        C[a * S:(a + 1) * S, a] = z[a]
    obj = -np.concatenate([c, b_ub, b_eq])  # maximise
    G = np.hstack([-C, A_ub.T, A_eq.T])
    eq = np.concatenate([np.ones(A), np.zeros(n_ub + n_eq)])[None, :]
    bounds = [(0, None)] * A + [(None, 0)] * n_ub + [(None, None)] * n_eq
    res = linprog(obj, A_ub=G, b_ub=np.zeros(nx), A_eq=eq, b_eq=[1.0], bounds=bounds,
                  method="highs")  # fmt: skip
    assert res.status == 0, res.message
    return -res.fun


def allowed_mask(P, support, sparse):
    if support == "simplex":
        return np.ones_like(P, dtype=bool)
    return P > 0  # the dense test kernels store exactly their nonzeros


def dense(kernel):
    return kernel.toarray().reshape(S, A, S) if sp.issparse(kernel) else kernel


CASES = [
    (amb, sparse, support, trans)
    for amb in NORMS
    for sparse in [False, True]
    for support in ["simplex", "nominal"]
    for trans in [False, True]
    if not (amb == "l1w" and sparse and support == "simplex")
]


@pytest.mark.parametrize("ambiguity,sparse,support,trans", CASES)
def test_update_value_and_policy_against_lps(ambiguity, sparse, support, trans):
    P, r, kappa, w = model_arrays(3, transition_reward=trans)
    m = build(P, r, kappa, w, ambiguity, sparse=sparse, support=support)
    r = reference_reward(P, r, sparse)
    allowed = allowed_mask(P, support, sparse)
    rng = np.random.default_rng(0)
    v = rng.normal(size=S) * 3
    tv, _ = m.bellman(v)
    kernel, pi = m.worst_case(v)
    K = dense(kernel)
    assert pi.shape == (S, A)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0, atol=1e-12)
    for s in range(S):
        c, z = state_data(P, r, v, s)
        args = (P[s], allowed[s], kappa[s], ambiguity, w[s])
        best = update_lp(c, z, *args)
        assert tv[s] == pytest.approx(best, abs=1e-8), s
        # The returned policy attains the update's value against nature's LP ...
        assert inner_lp(pi[s], c, z, *args) == pytest.approx(best, abs=1e-8), s
        # ... no sampled policy does better ...
        for trial in rng.dirichlet(np.ones(A), size=20):
            assert inner_lp(trial, c, z, *args) <= best + 1e-8
        # ... and the kernel is nature's answer to it, inside the set.
        assert pi[s] @ (c + np.sum(K[s] * z, axis=1)) == pytest.approx(best, abs=1e-8)
        assert np.all(K[s] >= -1e-15) and np.allclose(K[s].sum(axis=1), 1.0)
        assert np.all(K[s][~allowed[s]] == 0.0)
        dev = np.abs(K[s] - P[s])
        norm = {"l1": dev.sum(axis=1), "l1w": (w[s] * dev).sum(axis=1), "linf": dev.max(axis=1)}
        assert norm[ambiguity].sum() <= kappa[s] + 1e-12


@pytest.mark.parametrize("ambiguity,sparse,support,trans", CASES)
def test_solve_is_the_lp_fixed_point_and_vi_pi_agree(ambiguity, sparse, support, trans):
    P, r, kappa, w = model_arrays(7, transition_reward=trans)
    m = build(P, r, kappa, w, ambiguity, sparse=sparse, support=support)
    r = reference_reward(P, r, sparse)
    allowed = allowed_mask(P, support, sparse)
    vi = m.solve(tol=1e-10)
    pi_sol = m.solve(tol=1e-10, method="pi")
    assert vi.converged and pi_sol.converged
    np.testing.assert_allclose(vi.v, pi_sol.v, atol=1e-9)
    assert vi.policy.shape == (S, A)
    for s in range(S):
        c, z = state_data(P, r, vi.v, s)
        args = (P[s], allowed[s], kappa[s], ambiguity, w[s])
        assert update_lp(c, z, *args) == pytest.approx(vi.v[s], abs=1e-8)
        assert inner_lp(vi.policy[s], c, z, *args) == pytest.approx(vi.v[s], abs=1e-8)
    # The optimal randomised policy's robust value is the optimal value.
    np.testing.assert_allclose(m.evaluate(vi.policy, tol=1e-11), vi.v, atol=1e-8)
    np.testing.assert_allclose((vi.policy * vi.q).sum(axis=1), vi.v, atol=1e-8)


@pytest.mark.parametrize("ambiguity,sparse,support,trans", CASES)
def test_evaluation_of_a_randomised_policy_is_the_lp_fixed_point(ambiguity, sparse, support, trans):
    P, r, kappa, w = model_arrays(11, transition_reward=trans)
    m = build(P, r, kappa, w, ambiguity, sparse=sparse, support=support)
    r = reference_reward(P, r, sparse)
    allowed = allowed_mask(P, support, sparse)
    pi = np.random.default_rng(5).dirichlet(np.ones(A) * 0.7, size=S)
    pi[0] = [0.0, 1.0, 0.0]  # a deterministic row: all of kappa on one action
    v = m.evaluate(pi, tol=1e-12)
    for s in range(S):
        c, z = state_data(P, r, v, s)
        got = inner_lp(pi[s], c, z, P[s], allowed[s], kappa[s], ambiguity, w[s])
        assert got == pytest.approx(v[s], abs=1e-8), s
    # Nature's kernel against pi reproduces the value.
    kernel, answered = m.worst_case(v, policy=pi)
    np.testing.assert_array_equal(answered, pi)
    K = dense(kernel)
    rew = r if r.ndim == 2 else np.sum(K * r, axis=2)
    K_pi = np.einsum("sa,sat->st", pi, K)
    r_pi = np.sum(pi * (rew if r.ndim == 3 else r), axis=1)
    np.testing.assert_allclose(np.linalg.solve(np.eye(S) - GAMMA * K_pi, r_pi), v, atol=1e-8)


def test_zero_budget_is_the_nominal_mdp_and_deterministic_rows_match_sa():
    P, r, kappa, w = model_arrays(2)
    nominal = rcmdp.RCMDP(P, r, GAMMA, 0.0, rectangular="s").solve(tol=1e-11)
    ref = rcmdp.RCMDP(P, r, GAMMA, 0.0).solve(tol=1e-11)
    np.testing.assert_allclose(nominal.v, ref.v, atol=1e-10)
    assert set(np.unique(nominal.policy)) <= {0.0, 1.0}
    # A deterministic policy gets the whole state budget on its action: s,a with psi = kappa.
    pol = np.array([0, 2, 1, 1, 0])
    s_val = rcmdp.RCMDP(P, r, GAMMA, kappa, rectangular="s").evaluate(pol, tol=1e-12)
    sa_val = rcmdp.RCMDP(P, r, GAMMA, np.repeat(kappa[:, None], A, axis=1)).evaluate(pol, tol=1e-12)
    np.testing.assert_allclose(s_val, sa_val, atol=1e-10)


def test_randomisation_pays_and_s_rect_lies_between_sa_bounds():
    """s-rectangular sets contain the s,a set of budget kappa / A and lie inside the one of
    budget kappa, so the optimal values are ordered; and on this model the optimal policy mixes."""
    P, r, kappa, w = model_arrays(4)
    kappa = np.full(S, 0.6)
    s_sol = rcmdp.RCMDP(P, r, GAMMA, kappa, rectangular="s").solve(tol=1e-11)
    wide = rcmdp.RCMDP(P, r, GAMMA, 0.6).solve(tol=1e-11).v
    narrow = rcmdp.RCMDP(P, r, GAMMA, 0.6 / A).solve(tol=1e-11).v
    assert np.all(wide <= s_sol.v + 1e-9) and np.all(s_sol.v <= narrow + 1e-9)
    assert np.any((s_sol.policy > 1e-6).sum(axis=1) > 1)


def test_hand_built_state_with_zeros_above_the_minimum():
    """One state, two actions, rows with zero entries that are not argmin z: the update's
    value and policy against the LP."""
    P = np.zeros((3, 2, 3))
    P[0, 0] = [0.0, 0.7, 0.3]
    P[0, 1] = [0.6, 0.0, 0.4]
    P[1:, :, 1] = 1.0
    r = np.array([[1.0, 0.8], [0.0, 0.0], [0.0, 0.0]])
    v = np.array([0.0, 2.0, 5.0])  # z = gamma v: the zeros sit at the cheapest and the middle
    for amb in NORMS:
        w = np.full((3, 2, 3), 1.5)
        m = rcmdp.RCMDP(P, r, GAMMA, 0.5, ambiguity=amb, weights=w if amb == "l1w" else None,
                        rectangular="s")  # fmt: skip
        tv, _ = m.bellman(v)
        _, pi = m.worst_case(v)
        c, z = r[0], np.broadcast_to(GAMMA * v, (2, 3))
        for support_mask in [np.ones((2, 3), dtype=bool)]:
            args = (P[0], support_mask, 0.5, amb, w[0])
            best = update_lp(c, z, *args)
            assert tv[0] == pytest.approx(best, abs=1e-10)
            assert inner_lp(pi[0], c, z, *args) == pytest.approx(best, abs=1e-10)


@pytest.mark.parametrize("ambiguity", NORMS)
def test_policy_gradient_matches_finite_differences(ambiguity):
    P, r, kappa, w = model_arrays(9)
    m = build(P, r, kappa, w, ambiguity, sparse=False, support="simplex")
    theta = np.random.default_rng(1).normal(size=(S, A))

    def softmax(t):
        e = np.exp(t - t.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    g = m.policy_gradient(softmax(theta), tol=1e-12)
    assert g.value == pytest.approx(m.robust_return(softmax(theta), tol=1e-12), abs=1e-9)
    eps = 1e-6
    for s, a in [(0, 0), (1, 2), (3, 1), (4, 0)]:
        tp, tm = theta.copy(), theta.copy()
        tp[s, a] += eps
        tm[s, a] -= eps
        fd = (m.robust_return(softmax(tp), tol=1e-13) - m.robust_return(softmax(tm), tol=1e-13))
        assert g.grad[s, a] == pytest.approx(fd / (2 * eps), abs=1e-5)


def test_results_do_not_depend_on_the_thread_count():
    P, r, kappa, w = model_arrays(6)
    for amb in NORMS:
        m = build(P, r, kappa, w, amb, sparse=False, support="simplex")
        one, two = m.solve(threads=1), m.solve(threads=2)
        np.testing.assert_array_equal(one.v, two.v)
        np.testing.assert_array_equal(one.policy, two.policy)


def test_bad_input_names_the_argument():
    P, r, kappa, w = model_arrays(1)
    # The penalised KL nature has no budget to share (s-rectangular KL, L2 and Burg:
    # tests/test_srect_smooth.py).
    with pytest.raises(ValueError, match="^rectangular: .*'kl_penalty'"):
        rcmdp.RCMDP(P, r, GAMMA, 0.1, ambiguity="kl_penalty", rectangular="s")
    with pytest.raises(ValueError, match=r"^budget: expected a float or shape \(5,\)"):
        rcmdp.RCMDP(P, r, GAMMA, np.full((S, A), 0.1), rectangular="s")
    with pytest.raises(ValueError, match="^budget: entry 3 is negative"):
        rcmdp.RCMDP(P, r, GAMMA, np.array([0.1, 0.1, 0.1, -0.1, 0.1]), rectangular="s")
    with pytest.raises(ValueError, match="^rectangular: expected one of"):
        rcmdp.RCMDP(P, r, GAMMA, 0.1, rectangular="x")
    m = rcmdp.RCMDP(P, r, GAMMA, kappa, rectangular="s")
    with pytest.raises(ValueError, match="^horizon: expected an integer >= 0"):
        m.solve(horizon=-1)
    with pytest.raises(ValueError, match="^terminal: expected shape"):
        m.solve(horizon=3, terminal=np.zeros(S + 1))
    with pytest.raises(ValueError, match="^policy: only s-rectangular"):
        rcmdp.RCMDP(P, r, GAMMA, 0.1).worst_case(np.zeros(S), policy=np.zeros(S, dtype=int))


def test_save_load_round_trip(tmp_path):
    P, r, kappa, w = model_arrays(8)
    m = rcmdp.RCMDP(P, r, GAMMA, kappa, ambiguity="linf", rectangular="s")
    m.save(tmp_path / "m.npz")
    back = rcmdp.RCMDP.load(tmp_path / "m.npz")
    assert back.rectangular == "s"
    np.testing.assert_array_equal(back.budget, kappa)
    np.testing.assert_array_equal(back.solve().v, m.solve().v)


def tied_linf_model(seed, sparse, support, n_states=37, n_actions=3):
    """Rows of small integer weights (ties and zeros in ``pbar``, many rows sharing entries
    such as 1/16), per-state budgets 0, small, medium and past the diameter (2.5)."""
    rng = np.random.default_rng(seed)
    W = rng.integers(0, 4, size=(n_states, n_actions, n_states)).astype(float)
    W[np.arange(n_states)[:, None], np.arange(n_actions)[None, :],
      rng.integers(0, n_states, size=(n_states, n_actions))] += 1.0  # fmt: skip
    P = W / W.sum(axis=2, keepdims=True)
    r = rng.integers(-3, 4, size=(n_states, n_actions)) / 2.0
    kappa = rng.choice([0.0, 0.02, 0.1, 0.5, 2.5], size=n_states)
    kernel = sp.csr_array(P.reshape(n_states * n_actions, n_states)) if sparse else P
    model = rcmdp.RCMDP(kernel, r, 0.5, kappa, support=support, ambiguity="linf",
                        rectangular="s")  # fmt: skip
    return model, P, r, kappa


def one_block_operator(model, tmp_path):
    """The core's block operators (rcmdp._core.BlockModel, as rcmdp.distributed runs them)
    over one shard holding every state: ``evaluation`` is the core's ``T_pi v``."""
    from rcmdp import _shards

    model.save_shards(tmp_path / "m", ranges=[(0, model.n_states)])
    manifest, glob = _shards.read_manifest(tmp_path / "m")
    (entry,) = manifest["shards"]
    arrays = _shards.load_npz(tmp_path / "m" / entry["file"], "shard 0")
    shard = _shards.check_shard(0, arrays, manifest, 0, model.n_states)
    return rcmdp._core.BlockModel(**_shards.block_args(shard, manifest, glob, 0, model.n_states))


@pytest.mark.parametrize("sparse,support", [(False, "simplex"), (True, "simplex"), (True, "nominal")])
def test_linf_policy_operator_and_answer_against_nature_lp(sparse, support, tmp_path):
    """Nature's answer to a fixed randomised policy on s-rectangular L-infinity rows: the
    core's ``T_pi v`` (its block operator) and the value of ``worst_case(v, policy=pi)``'s
    kernel both equal nature's LP in every state. Regression: two events of a response a few
    ulps apart made a piece of noise slope that hid the steeper pieces after it from the
    greedy allocation, which stopped short (by about 1e-1 here)."""
    n_states, n_actions = 37, 3
    checked = 0
    for seed in range(3):
        model, P, r, kappa = tied_linf_model(seed, sparse, support)
        block = one_block_operator(model, tmp_path / str(seed))
        allowed = np.ones_like(P, dtype=bool) if support == "simplex" else P > 0
        rng = np.random.default_rng(100 + seed)
        for trial in range(3):
            v = np.round(rng.normal(size=n_states) * 3, 1)  # ties
            pol = rng.dirichlet(np.ones(n_actions), size=n_states)
            if trial == 2:  # deterministic rows and zeros in the policy
                pol[::3] = np.eye(n_actions)[rng.integers(0, n_actions, size=pol[::3].shape[0])]
                pol[1::3, 0] = 0.0
                pol /= pol.sum(axis=1, keepdims=True)
            tpi = block.evaluation(v, np.ascontiguousarray(pol.reshape(-1)), 1.0, 0.0, None)
            K = dense_of(model.worst_case(v, policy=pol)[0], n_states, n_actions)
            answered = (pol * r).sum(1) + 0.5 * np.einsum("sa,sat,t->s", pol, K, v)
            for s in range(n_states):
                z = np.broadcast_to(0.5 * v, (n_actions, n_states)).copy()
                lp = inner_lp(pol[s], r[s], z, P[s], allowed[s], kappa[s], "linf", None)
                assert tpi[s] == pytest.approx(lp, abs=1e-9), (seed, trial, s, kappa[s])
                assert answered[s] == pytest.approx(lp, abs=1e-9), (seed, trial, s, kappa[s])
                dev = np.abs(K[s] - P[s]).max(axis=1)
                assert dev.sum() <= kappa[s] + 1e-12
                checked += 1
    assert checked == 3 * 3 * n_states


def dense_of(kernel, n_states, n_actions):
    return (kernel.toarray() if sp.issparse(kernel) else kernel).reshape(n_states, n_actions, n_states)
