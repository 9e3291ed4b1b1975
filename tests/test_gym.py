"""gymnasium adapters: imported toy-text tables against a policy evaluation written directly on
env.P, and RCMDPEnv (env_checker, seeding, next-state frequencies against the kernels)."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.stats import chisquare

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import rcmdp  # noqa: E402
from rcmdp.adapters.gym import RCMDPEnv, from_gymnasium  # noqa: E402

ENVS = [
    ("FrozenLake-v1", {}),
    ("FrozenLake-v1", {"is_slippery": False}),
    ("FrozenLake8x8-v1", {}),
    ("Taxi-v4", {}),  # Taxi-v3 is deprecated (refused) in gymnasium 1.4
    ("Taxi-v4", {"is_rainy": True}),
    ("CliffWalking-v1", {}),
    ("CliffWalkingSlippery-v1", {}),
]


def _make(env_id, kw):
    return gym.make(env_id, **kw)


def table_evaluation(env, pi, gamma):
    """Iterative policy evaluation on the raw table env.unwrapped.P (no absorbing state, no
    merging): V(s) = sum_a pi(s, a) sum_{(p, s', r, t)} p (r + gamma (1 - t) V(s')), (S,)."""
    u = env.unwrapped
    S, A = u.observation_space.n, u.action_space.n
    rows = [(s, a, p, s2, r, t) for s in range(S) for a in range(A) for p, s2, r, t in u.P[s][a]]
    s_, a_, p_, s2_, r_, t_ = (np.array(c) for c in zip(*rows))
    w = pi[s_, a_] * p_
    v = np.zeros(S)
    for _ in range(100_000):
        new = np.bincount(s_, weights=w * (r_ + gamma * (1 - t_) * v[s2_]), minlength=S)
        if np.abs(new - v).max() <= 1e-13 * (1 - gamma) * max(1.0, np.abs(new).max()):
            return new
        v = new
    raise AssertionError("table evaluation did not converge")


@pytest.mark.parametrize("gamma", [0.9, 0.99])
@pytest.mark.parametrize("env_id,kw", ENVS)
def test_imported_values_match_table_evaluation(env_id, kw, gamma):
    env = _make(env_id, kw)
    model = from_gymnasium(env, gamma)
    S, A = env.unwrapped.observation_space.n, env.unwrapped.action_space.n
    assert (model.n_states, model.n_actions) == (S + 1, A)
    assert model.is_sparse == (S + 1 > 256)
    uniform = np.full((S + 1, A), 1.0 / A)
    ref = table_evaluation(env, uniform[:S], gamma)
    scale = max(1.0, np.abs(ref).max())
    v = model.evaluate(uniform, tol=1e-10 * scale)
    np.testing.assert_allclose(v[:S], ref, rtol=0, atol=1e-8 * scale)
    assert abs(v[S]) <= 1e-10 * scale  # within the certified tol (midpoint of the bracket)
    sol = model.solve(method="pi", tol=1e-10 * scale)
    onehot = np.eye(A)[sol.policy[:S]]
    ref = table_evaluation(env, onehot, gamma)
    np.testing.assert_allclose(sol.v[:S], ref, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(model.p0[:S], env.unwrapped.initial_state_distrib)
    assert model.p0[S] == 0.0


def test_rewards_stay_per_transition_and_matter_under_robustness():
    """FrozenLake: from state 14, 'right' (2) reaches the goal (+1, terminated) w.p. 1/3."""
    env = _make("FrozenLake-v1", {})
    S = 16
    model = from_gymnasium(env, 0.95, budget=0.3)
    assert model.r.shape == (S + 1, 4, S + 1)
    assert model.P[14, 2, S] == pytest.approx(1 / 3) and model.r[14, 2, S] == 1.0
    assert model.r[14, 2, 10] == 0.0 and model.r[14, 2, 14] == 0.0
    expected = np.einsum("sat,sat->sa", model.P, model.r)
    flat = rcmdp.RCMDP(model.P, expected, 0.95, model.budget_array(), p0=model.p0)
    pi = np.full((S + 1, 4), 0.25)
    assert np.allclose(flat.with_budget(0.0).evaluate(pi), model.with_budget(0.0).evaluate(pi))
    assert not np.allclose(flat.evaluate(pi), model.evaluate(pi), atol=1e-3)
    # Taxi's rewards depend on (s, a) only: the exact (S+1, A) form is used.
    assert from_gymnasium(_make("Taxi-v4", {}), 0.9).r.shape == (501, 6)


def test_absorbing_state_budget_dense_sparse_and_p0_fallback():
    env = _make("CliffWalking-v1", {})
    model = from_gymnasium(env, 0.9, budget=0.5)
    psi = model.budget_array()
    assert np.all(psi[:48] == 0.5) and np.all(psi[48] == 0.0)
    sol = model.solve(method="pi")
    assert abs(sol.v[48]) <= 1e-8  # nature cannot leave the absorbing state (tol 1e-8)
    sparse = from_gymnasium(env, 0.9, budget=0.5, sparse=True)
    assert sparse.is_sparse and not model.is_sparse
    np.testing.assert_allclose(sparse.solve(method="pi").v, sol.v, rtol=0, atol=1e-7)

    class Tabular:  # a table without initial_state_distrib: uniform p0 over the env's states
        observation_space = gym.spaces.Discrete(2)
        action_space = gym.spaces.Discrete(1)
        P = {0: {0: [(0.5, 1, 1.0, False), (0.5, 1, 3.0, True)]}, 1: {0: [(1.0, 1, 0.0, True)]}}
        unwrapped = property(lambda self: self)

    m = from_gymnasium(Tabular(), 0.5, d=np.array([[-1.0], [0.0]]))
    np.testing.assert_array_equal(m.p0, [0.5, 0.5, 0.0])
    np.testing.assert_array_equal(m.d, [[-1.0], [0.0], [0.0]])
    np.testing.assert_allclose(m.P[0, 0], [0, 0.5, 0.5])
    np.testing.assert_allclose(m.r[0, 0], [0, 1.0, 3.0])
    with pytest.raises(TypeError, match="^env: "):
        from_gymnasium(_make("CartPole-v1", {}), 0.9)


# -- RCMDPEnv -------------------------------------------------------------------------------------


def _model(sparse=False, seed=0, S=7, A=3, budget=0.4):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.5)
    P[np.arange(S), :, np.arange(S)] += 0.05  # no empty row
    P /= P.sum(axis=2, keepdims=True)
    r, d = rng.uniform(-1, 1, (S, A, S)), -rng.random((S, A, S))
    p0 = rng.dirichlet(np.ones(S))
    if sparse:
        Psp = sp.csr_array(P.reshape(S * A, S))
        on = (P > 0).reshape(S * A, S)
        r, d = (sp.csr_array(np.where(on, x.reshape(S * A, S), 0.0)) for x in (r, d))
        return rcmdp.RCMDP(Psp, r, 0.9, budget, d=d, p0=p0)
    return rcmdp.RCMDP(P, r, 0.9, budget, d=d, p0=p0)


def _dense(x, S, A):
    return x.toarray().reshape(S, A, S) if sp.issparse(x) else np.asarray(x)


def _no_warnings_check(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)  # no render modes; no spec to re-make from
    assert not caught, [str(w.message) for w in caught]


@pytest.mark.parametrize("sparse", [False, True])
def test_check_env_passes_without_warnings(sparse):
    model = _model(sparse)
    v = model.solve(lam=0.5).v
    _no_warnings_check(RCMDPEnv(model, lam=0.5, seed=0, horizon=50))
    _no_warnings_check(RCMDPEnv(model, lam=0.5, worst_case_v=v, seed=1))
    lake = from_gymnasium(_make("FrozenLake-v1", {}), 0.95)
    _no_warnings_check(RCMDPEnv(lake, terminal=np.arange(17) == 16, horizon=100))


def _rollout(env, actions, seed=None):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out += [obs, r, term, trunc, info["constraint"]]
    return out


def test_same_seed_same_episodes():
    model = _model(sparse=True)
    actions = np.random.default_rng(3).integers(0, 3, 300)
    a = _rollout(RCMDPEnv(model, seed=7), actions)
    b = _rollout(RCMDPEnv(model, seed=7), actions)
    c = _rollout(RCMDPEnv(model, seed=8), actions)
    assert a == b and a != c
    env = RCMDPEnv(model)
    assert _rollout(env, actions, seed=7) == a and _rollout(env, actions, seed=7) == a


def _frequencies(env, s, a, n):
    """Counts of next states and the (s', reward, constraint) triples seen from (s, a)."""
    counts = np.zeros(env.observation_space.n, dtype=np.int64)
    seen = {}
    for _ in range(n):
        env.reset(options={"state": s})
        nxt, rew, _, _, info = env.step(a)
        counts[nxt] += 1
        seen[nxt] = (rew, info["constraint"])
    return counts, seen


def _assert_matches(counts, probs):
    """Chi-square (p-value > 1e-4, seeds fixed) and every frequency within 5 sigma."""
    n = counts.sum()
    keep = probs > 0
    assert counts[~keep].sum() == 0, "a next state of probability 0 was drawn"
    assert chisquare(counts[keep], n * probs[keep]).pvalue > 1e-4
    sigma = np.sqrt(n * probs * (1 - probs))
    assert np.all(np.abs(counts - n * probs) <= 5 * sigma + 1e-12)


@pytest.mark.parametrize("sparse", [False, True])
def test_nominal_frequencies_and_rewards_match_the_model(sparse):
    model = _model(sparse)
    S, A = model.n_states, model.n_actions
    P, r, d = (_dense(x, S, A) for x in (model.P, model.r, model.d))
    env = RCMDPEnv(model, seed=11)
    for s, a in [(0, 0), (4, 2)]:
        counts, seen = _frequencies(env, s, a, 20_000)
        _assert_matches(counts, P[s, a])
        for nxt, (rew, con) in seen.items():
            assert rew == r[s, a, nxt] and con == d[s, a, nxt]


@pytest.mark.parametrize("sparse", [False, True])
def test_worst_case_frequencies_match_model_worst_case(sparse):
    model = _model(sparse, budget=0.6)
    S, A = model.n_states, model.n_actions
    v = model.solve(lam=0.5).v
    K = _dense(model.worst_case(v, lam=0.5), S, A)
    P, r = _dense(model.P, S, A), _dense(model.r, S, A)
    env = RCMDPEnv(model, lam=0.5, worst_case_v=v, seed=5)
    outside = 0  # draws of a state nature added outside P's pattern
    for s, a in [(1, 0), (6, 0)]:
        assert np.abs(K[s, a] - P[s, a]).sum() > 0.5  # the modes differ visibly
        counts, seen = _frequencies(env, s, a, 20_000)
        _assert_matches(counts, K[s, a])
        assert np.abs(counts / counts.sum() - P[s, a]).sum() > 0.4  # not the nominal row
        for nxt, (rew, _) in seen.items():  # 0 outside a sparse reward's pattern
            assert rew == (r[s, a, nxt] if P[s, a, nxt] > 0 or not sparse else 0.0)
            outside += P[s, a, nxt] == 0
    assert outside > 0


def test_s_rectangular_worst_case_kernel_is_sampled():
    model = _model(False, budget=0.6).replace(rectangular="s")
    S, A = model.n_states, model.n_actions
    v = model.solve(lam=0.5).v
    K, policy = model.worst_case(v, lam=0.5)
    assert policy.shape == (S, A)
    K = _dense(K, S, A)
    env = RCMDPEnv(model, lam=0.5, worst_case_v=v, seed=7)
    moved = [(s, a) for s in range(S) for a in range(A)
             if np.abs(K[s, a] - _dense(model.P, S, A)[s, a]).sum() > 0.2]  # fmt: skip
    assert moved  # nature answers the policy somewhere
    for s, a in moved[:2]:
        counts, _ = _frequencies(env, s, a, 20_000)
        _assert_matches(counts, K[s, a])


def test_terminal_horizon_and_bad_calls():
    lake = from_gymnasium(_make("FrozenLake-v1", {"is_slippery": False}), 0.95)
    env = RCMDPEnv(lake, terminal=np.arange(17) == 16, horizon=20, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset()
    steps = [env.step(a) for a in (1, 1, 2, 1, 2, 2)]  # down, down, right, down, right, right
    assert [s[0] for s in steps] == [4, 8, 9, 13, 14, 16]
    assert steps[-1][1:3] == (1.0, True) and not any(s[2] for s in steps[:-1])
    env.reset(options={"state": 0})
    flags = [env.step(0)[3] for _ in range(20)]  # 'left' in a corner: stays, never terminates
    assert flags == [False] * 19 + [True]
    with pytest.raises(ValueError, match="^action: "):
        env.step(4)
    with pytest.raises(ValueError, match="^options: "):
        env.reset(options={"state": 17})
    with pytest.raises(ValueError, match="^horizon: "):
        RCMDPEnv(lake, horizon=0)


def test_policies_map_between_the_env_and_its_model():
    """The model's robust-optimal policy, cut to the env's 16 states by ``to_env_states``, runs
    in gymnasium's own FrozenLake: at budget 0 its Monte-Carlo discounted return matches the
    model's value. An env's 16-entry policy is refused with a message that says why and how to
    pad it; ``from_env_policy`` pads it, for actions and probabilities alike."""
    from rcmdp.adapters.gym import from_env_policy, to_env_states

    env = gym.make("FrozenLake-v1")
    model = from_gymnasium(env, 0.9)
    sol = model.solve()
    policy = to_env_states(sol.policy, model)
    assert policy.shape == (16,) and to_env_states(sol.v).shape == (16,)
    rng = np.random.default_rng(0)
    returns = []
    for _ in range(3000):
        s, _ = env.reset(seed=int(rng.integers(2**31)))
        total, discount, done = 0.0, 1.0, False
        while not done:
            s, r, terminated, truncated, _ = env.step(int(policy[s]))
            total, discount, done = total + discount * r, discount * 0.9, terminated or truncated
        returns.append(total)
    returns = np.array(returns)
    se = returns.std() / np.sqrt(returns.size)
    # FrozenLake's time limit (100 steps) truncates: 0.9**100 makes it negligible
    assert abs(returns.mean() - model.p0 @ sol.v) < 4 * se + 1e-4
    with pytest.raises(ValueError, match=r"one state short.*absorbing state, index 16.*from_env_policy"):
        model.evaluate(policy)
    with pytest.raises(ValueError, match="one state short"):
        model.evaluate(np.full((16, 4), 0.25))
    padded = from_env_policy(policy, model)
    np.testing.assert_array_equal(padded, np.r_[policy, 0])
    assert model.robust_return(padded) == pytest.approx(model.p0 @ sol.v, abs=1e-8)
    uniform = from_env_policy(np.full((16, 4), 0.25), model)
    assert uniform.shape == (17, 4) and np.allclose(uniform.sum(axis=1), 1)
    with pytest.raises(ValueError, match=r"policy: expected the env's 16 integer actions"):
        from_env_policy(np.zeros(17, dtype=int), model)
    with pytest.raises(ValueError, match=r"x: expected 17 entries"):
        to_env_states(policy, model)
