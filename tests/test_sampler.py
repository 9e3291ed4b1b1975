"""Sampler: reproducibility across thread counts, frequencies against the kernel (chi-square)."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.stats import chisquare

import rcmdp
from rcmdp.sampler import Sampler


def _model(seed=0, S=8, A=3, sparse=False):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6)
    P[:, :, 0] += 1e-3
    P /= P.sum(axis=2, keepdims=True)
    r, d = rng.random((S, A)), -rng.random((S, A))
    PP = sp.csr_array(P.reshape(S * A, S)) if sparse else P
    return rcmdp.RCMDP(PP, r, 0.9, 0.3, d=d), P, r, d


def _policy(S, A, seed=1):
    pi = np.random.default_rng(seed).random((S, A))
    return pi / pi.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("sparse", [False, True])
def test_same_seed_same_episodes_for_every_thread_count(sparse):
    model, *_ = _model(sparse=sparse)
    sampler = Sampler(model)
    pi = _policy(model.n_states, model.n_actions)
    a = sampler.episodes(pi, 50, 300, seed=7, threads=1)
    b = sampler.episodes(pi, 50, 300, seed=7, threads=2)
    c = sampler.episodes(pi, 50, 300, seed=8, threads=2)
    for x, y in zip(
        (a.states, a.actions, a.rewards, a.constraint),
        (b.states, b.actions, b.rewards, b.constraint),
    ):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.states, c.states)
    np.testing.assert_array_equal(
        sampler.step(np.zeros(100, int), np.ones(100, int), 3, threads=1),
        sampler.step(np.zeros(100, int), np.ones(100, int), 3, threads=2),
    )


def _chi2_pvalue(counts, probs):
    keep = probs > 0
    assert counts[~keep].sum() == 0, "a state with probability 0 was sampled"
    return chisquare(counts[keep], counts.sum() * probs[keep]).pvalue


@pytest.mark.parametrize("sparse", [False, True])
def test_step_frequencies_match_the_kernel(sparse):
    model, P, *_ = _model(sparse=sparse)
    sampler = Sampler(model)
    n = 40_000
    pvalues = []
    for s, a in [(0, 0), (3, 1), (7, 2)]:
        nxt = sampler.step(np.full(n, s), np.full(n, a), seed=11)
        pvalues.append(_chi2_pvalue(np.bincount(nxt, minlength=model.n_states), P[s, a]))
    assert min(pvalues) > 1e-4, pvalues


def test_worst_case_kernel_frequencies_and_rewards():
    model, P, r, d = _model(sparse=True)
    v = np.random.default_rng(2).normal(size=model.n_states)
    K = model.worst_case(v).toarray().reshape(P.shape)
    sampler = Sampler(model, model.worst_case(v))
    n = 40_000
    nxt = sampler.step(np.full(n, 2), np.full(n, 1), seed=5)
    assert _chi2_pvalue(np.bincount(nxt, minlength=model.n_states), K[2, 1]) > 1e-4
    # Episodes: transitions follow the worst case, and rewards are r[s, a], d[s, a].
    pi = _policy(model.n_states, model.n_actions)
    ep = sampler.episodes(pi, 30, 2000, seed=9)
    s, a = ep.states[:, :-1], ep.actions
    np.testing.assert_array_equal(ep.rewards, r[s, a])
    np.testing.assert_array_equal(ep.constraint, d[s, a])
    assert np.all(K[s, a, ep.states[:, 1:]] > 0)


def test_start_states_follow_p0_and_terminal_states_stop_episodes():
    model, P, *_ = _model()
    sampler = Sampler(model)
    p0 = np.random.default_rng(4).dirichlet(np.ones(model.n_states))
    pi = _policy(model.n_states, model.n_actions)
    ep = sampler.episodes(pi, 1, 50_000, seed=1, p0=p0)
    counts = np.bincount(ep.states[:, 0], minlength=model.n_states)
    assert _chi2_pvalue(counts, p0) > 1e-4
    terminal = np.zeros(model.n_states, bool)
    terminal[0] = True
    ep = sampler.episodes(pi, 40, 500, seed=2, terminal=terminal)
    for states, length in zip(ep.states, ep.lengths):
        hits = np.flatnonzero(states[: length + 1] == 0)
        # An episode ends exactly when it first enters the terminal state (or at the horizon).
        if hits.size:
            assert hits[0] == length
            assert np.all(states[length:] == 0)
        else:
            assert length == 40
    assert np.all(ep.rewards[np.arange(40)[None, :] >= ep.lengths[:, None]] == 0.0)


def test_episode_returns_estimate_the_nominal_value():
    """Monte Carlo returns from the nominal kernel against the exact nominal value."""
    model, P, r, d = _model(S=5, A=2)
    pi = _policy(5, 2)
    v = model.with_budget(0.0).evaluate(pi, reward="r")
    ep = Sampler(model).episodes(pi, 150, 20_000, seed=3)
    g = (ep.rewards * 0.9 ** np.arange(150)).sum(axis=1)
    se = g.std() / np.sqrt(g.size)
    assert abs(g.mean() - model.p0 @ v) < 4 * se + 0.9**150 * 10


def test_bad_sampler_input():
    model, *_ = _model()
    sampler = Sampler(model)
    pi = _policy(model.n_states, model.n_actions)
    with pytest.raises(ValueError, match="policy"):
        sampler.episodes(pi[:-1], 5, 5, seed=0)
    with pytest.raises(TypeError, match="seed"):
        sampler.episodes(pi, 5, 5, seed=1.5)
    with pytest.raises(ValueError, match="states"):
        sampler.step(np.array([99]), np.array([0]), seed=0)
    bad = np.full((model.n_states, model.n_actions, model.n_states), 0.5)
    with pytest.raises(ValueError, match="kernel"):
        Sampler(model, bad)


def test_horizon_zero_episodes_start_from_p0():
    """Regression (found by rust/core/tests/mutants.rs): with horizon 0 no episode was
    sampled at all and every start state read 0, whatever p0."""
    P = np.full((2, 1, 2), 0.5)
    model = rcmdp.RCMDP(P, np.zeros((2, 1)), 0.9, 0.0, p0=np.array([0.0, 1.0]))
    ep = Sampler(model).episodes(np.zeros(2, dtype=np.int64), 0, 5, seed=3)
    assert ep.states.shape == (5, 1) and np.all(ep.states == 1)
    assert ep.actions.shape == (5, 0) and np.all(ep.lengths == 0)
