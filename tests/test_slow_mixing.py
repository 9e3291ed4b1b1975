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


def mixed_kernel(model, kernel, pi):
    """``K_pi = sum_a pi(s, a) K(s, a, .)`` of an (S*A, S) kernel, as a CSR matrix."""
    import scipy.sparse as sp

    S, A = model.n_states, model.n_actions
    mix = sp.csr_array((pi.ravel(), np.arange(S * A), np.arange(0, S * A + 1, A)), shape=(S, S * A))
    return (mix @ sp.csr_array(kernel)).tocsr()


@pytest.mark.parametrize("support", ["simplex", "nominal"])
@pytest.mark.parametrize("budget", [0.1, 2.0])
@pytest.mark.parametrize("start", ["none", "zeros", "far"])
def test_robust_evaluation_through_gmres_is_natures_fixed_point(budget, support, start):
    """A randomised policy's robust value on 2500 states (nature's kernels solved by GMRES, all
    but the last only roughly) against scipy's direct solve of nature's kernel at the answer:
    the two agree to ``tol``, and that kernel is nature's best response (the q sweep's fixed
    point)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    model, tol, gamma = grid(budget, support, 0.99), 1e-8, 0.99
    rng = np.random.default_rng(7)
    pi = rng.dirichlet(np.ones(model.n_actions), size=model.n_states)
    v0 = {"none": None, "zeros": np.zeros(model.n_states),
          "far": 50 * rng.standard_normal(model.n_states)}[start]  # fmt: skip
    v = model.evaluate(pi, tol=tol, start=v0)
    k_pi = mixed_kernel(model, model.worst_case(v), pi)
    r_pi = np.sum(pi * model.r, axis=1)
    x = spla.spsolve(sp.identity(model.n_states, format="csc") - gamma * k_pi.tocsc(), r_pi)
    assert np.max(np.abs(v - x)) <= tol
    t_pi_x = np.sum(pi * np.asarray(model.q(x)), axis=1)
    assert np.max(np.abs(t_pi_x - x)) <= 1e-9 * max(1.0, np.max(np.abs(x)))


def test_pi_takes_few_iterations_on_grids_of_any_slip():
    """Regression (issue 12): from v = 0 every action of the grid ties (Q = r), and the first
    maximiser everywhere walked into a wall; policy iteration then won a few cells per iteration,
    and how many depended on rounding (170 iterations on these nine solves, 15 to 29 each).
    Steered towards the goal, the first policy already reaches it (106 in all, 10 to 15). Then
    the plain greedy step still fixed the far corner one row per iteration, each row's better
    action paying only once the row below it had switched; the Gauss-Seidel greedy step passes
    such chains on in one iteration (73 in all, 6 to 10)."""
    total = 0
    for slip in (0.09, 0.1, 0.11):
        base = navigation(n=100, slip=slip)
        for budget, support in ((0.0, "simplex"), (0.1, "simplex"), (0.1, "nominal")):
            model = rcmdp.RCMDP(base.P, base.r, 0.99, budget, support=support)
            sol = model.solve(method="pi", tol=1e-7)
            assert sol.converged and sol.residual <= 1e-7
            total += sol.iterations
    assert total <= 85, total
