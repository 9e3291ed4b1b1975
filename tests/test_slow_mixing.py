"""Policy iteration's preconditioned evaluations (systems above the dense-LU size, 2048 states)
against value iteration, an independent solver with its own certificate: values, policies and
certificates on slowly mixing navigation grids, both supports, budgets 0, 0.1 and 2, gamma up to
0.999, sparse and dense kernels; results identical on 1 and 2 threads."""

import numpy as np
import pytest

import rcmdp
from rcmdp.domains import navigation

N = 50  # 2500 states: above the dense-LU size, so evaluations run GMRES


def grid(budget, support, gamma, dense=False):
    m = navigation(n=N, gamma=gamma, budget=budget)
    P = m.P.toarray().reshape(m.n_states, m.n_actions, m.n_states) if dense else m.P
    return rcmdp.RCMDP(P, m.r, gamma, budget, support=support)


def check_against_vi(model, tol):
    pi = model.solve(method="pi", tol=tol)
    vi = model.solve(method="vi", tol=tol)
    assert pi.converged and vi.converged
    assert pi.residual <= tol
    bound = pi.residual + vi.residual
    gap = np.max(np.abs(pi.v - vi.v))
    assert gap <= bound, (gap, bound)
    # PI's greedy policy is optimal for VI's q-values up to the two certificates.
    q = np.asarray(vi.q)
    chosen = q[np.arange(model.n_states), pi.policy]
    assert np.all(q.max(axis=1) - chosen <= 2 * model.gamma * bound + 1e-9)
    # The robust value of PI's policy is the optimum (evaluation runs the same solves).
    v_policy = model.evaluate(pi.policy, tol=tol)
    assert np.max(np.abs(v_policy - vi.v)) <= tol + vi.residual + 2 * model.gamma * bound / (
        1 - model.gamma
    )
    return pi


@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("budget", [0.0, 0.1, 2.0])
def test_pi_matches_vi_on_a_slow_grid(budget, support):
    check_against_vi(grid(budget, support, 0.99), 1e-7)


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_pi_matches_vi_at_gamma_0999(support):
    check_against_vi(grid(0.1, support, 0.999), 1e-6)


def test_dense_kernel_matches_sparse():
    sparse = grid(0.1, "nominal", 0.99)
    dense = grid(0.1, "nominal", 0.99, dense=True)
    a = check_against_vi(dense, 1e-7)
    b = sparse.solve(method="pi", tol=1e-7)
    assert np.max(np.abs(a.v - b.v)) <= a.residual + b.residual


@pytest.mark.parametrize("support", ["simplex", "nominal"])
def test_pi_is_bit_identical_on_one_and_two_threads(support):
    model = grid(0.1, support, 0.99)
    one = model.solve(method="pi", tol=1e-8, threads=1)
    two = model.solve(method="pi", tol=1e-8, threads=2)
    assert np.array_equal(one.v, two.v)
    assert np.array_equal(one.policy, two.policy)
    assert one.residual == two.residual
    rng = np.random.default_rng(0)
    pi = rng.random((model.n_states, model.n_actions))
    pi /= pi.sum(axis=1, keepdims=True)
    assert np.array_equal(model.evaluate(pi, threads=1), model.evaluate(pi, threads=2))
