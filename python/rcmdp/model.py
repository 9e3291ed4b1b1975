"""The robust constrained MDP: model construction, robust solves and evaluation.

Conventions (see README):

* ``P`` is the nominal kernel ``pbar``: a dense ``(S, A, S)`` array, or a scipy.sparse matrix of
  shape ``(S*A, S)`` whose row ``s*A + a`` is ``pbar[s, a]``. Sparse input is canonicalised once
  (CSR, sorted indices, duplicates summed) on a copy: the caller's matrix is never modified.
* ``r`` and ``d`` are rewards, ``(S, A)`` or ``(S, A, S)`` (with sparse ``P``: ``(S, A)`` or a sparse
  matrix with ``P``'s pattern). ``d = -cost`` as in the paper: the constraint is
  ``rho(pi, d) >= beta``.
* ``budget`` is the L1 radius ``psi`` of the s,a-rectangular set
  ``{p in simplex : ||p - pbar[s, a]||_1 <= psi[s, a]}``.
* ``support="simplex"``: the paper's set, nature may move mass to any state.
  ``support="nominal"``: only to states in the nominal support (nonzero entries of dense ``P``;
  stored entries, even explicit zeros, of sparse ``P``), the convention of CRAAM.

The model keeps references to the validated float64 arrays (no copy when they are already
contiguous float64): do not modify them afterwards.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from . import _core
from ._convert import _budget, _kernel, _reward, _shaping
from ._validate import (
    check_finite,
    choice,
    distribution,
    finite_scalar,
    float_array,
    gamma_value,
    max_iter_value,
    real_scalar,
    threads_value,
    tol_value,
)
from .ambiguity import hoeffding_budget
from .results import FiniteHorizonSolution, PolicyGradient, Solution

SUPPORTS = ("simplex", "nominal")
METHODS = ("vi", "pi")
REWARDS = ("lagrangian", "r", "d")
#: The core's default cap on nature's policy-iteration steps in :meth:`RCMDP.evaluate`.
EVALUATE_MAX_ITER = 10_000


def _rebuild(args: dict) -> RCMDP:
    return RCMDP(**args)


class RCMDP:
    """A robust constrained MDP with s,a-rectangular L1 ambiguity sets (Russel et al., section 2).

    Parameters
    ----------
    P : (S, A, S) float64 array, or scipy.sparse (S*A, S)
        Nominal transition probabilities ``pbar``; each row a distribution (within 1e-9).
    r : (S, A) or (S, A, S) float64 array (sparse P: (S, A) or sparse with P's pattern)
        Rewards.
    gamma : float in [0, 1]
        Discount factor; ``gamma = 1`` only with a finite horizon (``solve(horizon=T)``).
    budget : float or (S, A) float64 array
        L1 radius ``psi`` of every ambiguity ball.
    d : like ``r``, optional
        Constraint rewards, ``d = -cost``; the constraint is ``rho(pi, d) >= beta``.
    beta : float
        Constraint threshold (used by the learning algorithms).
    p0 : (S,) float64, optional
        Initial distribution; uniform by default.
    support : "simplex" or "nominal"
        Where nature may move mass (see module docstring).
    shaping_r, shaping_d : (phi, next), optional
        Potential shaping of ``r`` (or ``d``): every transition earns
        ``phi[s] - next * phi[s']`` on top (paper, eq. "shape_reward", with ``next = 1``;
        ``next = gamma`` is the optimal-policy-preserving potential form of Ng et al. 1999).
        ``phi`` is (S,) float64. Sweeps keep their single shared sort. Built by
        :func:`rcmdp.lyapunov.shape` and :func:`rcmdp.lyapunov.stability_constraint`.
    """

    def __init__(
        self, P, r, gamma, budget, d=None, beta=0.0, p0=None, support="simplex",
        shaping_r=None, shaping_d=None,
    ):  # fmt: skip
        self.support = choice(support, "support", SUPPORTS)
        self.gamma = gamma_value(gamma)
        n_states, n_actions, data, indptr, indices, csr = _kernel(P)
        self.n_states, self.n_actions = n_states, n_actions
        self._csr = csr
        self._p_flat = data
        r_flat, r_kind = _reward(r, "r", n_states, n_actions, csr)
        d_flat, d_kind = (None, "sa") if d is None else _reward(d, "d", n_states, n_actions, csr)
        self._r, self._r_kind, self._d, self._d_kind = r_flat, r_kind, d_flat, d_kind
        self._budget = _budget(budget, n_states, n_actions)  # float, or flat (S*A,)
        self.beta = finite_scalar(beta, "beta")
        self.p0 = (
            np.full(n_states, 1.0 / n_states) if p0 is None else distribution(p0, "p0", n_states)
        )
        self.shaping_r = _shaping(shaping_r, "shaping_r", n_states)
        self.shaping_d = _shaping(shaping_d, "shaping_d", n_states)
        if self.shaping_d is not None and d_flat is None:
            raise ValueError("shaping_d: needs a model with a constraint reward d (zeros are fine)")
        self._model = _core.Model(
            n_states, n_actions, data, indptr, indices, r_flat, r_kind, d_flat, d_kind,
            self._budget, self.gamma, self.support, self.shaping_r, self.shaping_d,
        )  # fmt: skip

    # -- construction helpers -------------------------------------------------------------
    @classmethod
    def from_counts(cls, counts, r, gamma, delta, d=None, beta=0.0, p0=None, support="simplex"):
        """The paper's data-driven model: empirical frequencies and Hoeffding budgets.

        ``counts`` is ``(S, A, S)`` (dense) or ``(S*A, S)`` (sparse). Pairs never visited get a
        self-loop as nominal row and budget 2 (anything goes in the simplex support).
        """
        budget = hoeffding_budget(counts, delta)
        n_states, n_actions = budget.shape
        if sp.issparse(counts):
            c = sp.csr_array(counts, dtype=np.float64)
            n = np.asarray(c.sum(axis=1)).ravel()
            unseen = np.flatnonzero(n == 0)
            loops = sp.csr_array(
                (np.ones(unseen.size), (unseen, unseen // n_actions)), shape=c.shape
            )
            scale = sp.diags_array(1.0 / np.where(n > 0, n, 1.0))
            P = sp.csr_array(scale @ c + loops)
        else:
            c = np.asarray(counts, dtype=np.float64)
            n = c.sum(axis=2, keepdims=True)
            P = np.divide(c, n, out=np.zeros_like(c), where=n > 0)
            s_idx, a_idx = np.nonzero(n[..., 0] == 0)
            P[s_idx, a_idx, s_idx] = 1.0
        return cls(P, r, gamma, budget, d=d, beta=beta, p0=p0, support=support)

    @classmethod
    def from_mdptoolbox(cls, P, R, discount, budget=0.0, **kwargs) -> RCMDP:
        """A model from pymdptoolbox / mdptoolbox-hiive arrays (see :mod:`rcmdp.adapters`)."""
        from .adapters.mdptoolbox import from_mdptoolbox

        return from_mdptoolbox(P, R, discount, budget, **kwargs)

    def save(self, path) -> None:
        """Write the model to an ``.npz`` file (format: :mod:`rcmdp.io`); exact round trip."""
        from .io import save

        save(self, path)

    @classmethod
    def load(cls, path) -> RCMDP:
        """Read a model written by :meth:`save` (format: :mod:`rcmdp.io`)."""
        from .io import load

        return load(path)

    def _constructor_args(self) -> dict:
        return dict(
            P=self.P, r=self.r, gamma=self.gamma, budget=self.budget, d=self.d, beta=self.beta,
            p0=self.p0, support=self.support, shaping_r=self.shaping_r, shaping_d=self.shaping_d,
        )  # fmt: skip

    def replace(self, **changes) -> RCMDP:
        """A copy with some constructor arguments changed (arrays are shared, not copied)."""
        args = self._constructor_args()
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace: unknown argument(s) {sorted(unknown)}")
        args.update(changes)
        return RCMDP(**args)

    def __reduce__(self):
        # Pickled as its constructor arguments (numpy / scipy arrays), so that models cross
        # process boundaries (multiprocessing, Ray's object store); rebuilt and revalidated.
        return (_rebuild, (self._constructor_args(),))

    def with_budget(self, budget) -> RCMDP:
        """The same model with another budget (0 gives the nominal MDP)."""
        return self.replace(budget=budget)

    # -- views ------------------------------------------------------------------------------
    @property
    def is_sparse(self) -> bool:
        return self._csr is not None

    @property
    def P(self):
        """The nominal kernel: (S, A, S) array or (S*A, S) CSR array (canonical)."""
        if self._csr is not None:
            return self._csr
        return self._p_flat.reshape(self.n_states, self.n_actions, self.n_states)

    def _reward_view(self, flat, kind):
        if flat is None:
            return None
        if kind == "sa":
            return flat.reshape(self.n_states, self.n_actions)
        if self._csr is None:
            return flat.reshape(self.n_states, self.n_actions, self.n_states)
        return sp.csr_array((flat, self._csr.indices, self._csr.indptr), shape=self._csr.shape)

    @property
    def r(self):
        return self._reward_view(self._r, self._r_kind)

    @property
    def d(self):
        return self._reward_view(self._d, self._d_kind)

    def budget_array(self) -> np.ndarray:
        """The budget as an (S, A) array."""
        if isinstance(self._budget, float):
            return np.full((self.n_states, self.n_actions), self._budget)
        return self._budget.reshape(self.n_states, self.n_actions)

    @property
    def budget(self):
        """The L1 budget as given: a float, or an (S, A) array (a view; do not modify)."""
        if isinstance(self._budget, float):
            return self._budget
        return self._budget.reshape(self.n_states, self.n_actions)

    def __repr__(self) -> str:
        kind = f"sparse, nnz={self._p_flat.size}" if self.is_sparse else "dense"
        return (
            f"RCMDP(S={self.n_states}, A={self.n_actions}, gamma={self.gamma}, {kind}, "
            f"support={self.support!r}, constraint={'yes' if self._d is not None else 'no'})"
        )

    # -- internals ----------------------------------------------------------------------------
    def _weights(self, lam, reward="lagrangian") -> tuple[float, float]:
        choice(reward, "reward", REWARDS)
        lam = real_scalar(lam, "lam")
        if not np.isfinite(lam):
            raise ValueError(f"lam: expected a finite number, got {lam}")
        if reward == "r":
            return 1.0, 0.0
        if reward == "d":
            if self._d is None:
                raise ValueError("reward: 'd' needs a model with a constraint reward d")
            return 0.0, 1.0
        if lam != 0.0 and self._d is None:
            raise ValueError("lam: a nonzero lam needs a model with a constraint reward d")
        return 1.0, lam

    def _value(self, v) -> np.ndarray:
        v = float_array(v, "v", shape=(self.n_states,))
        check_finite(v, "v")
        return v

    def _policy(self, policy):
        """uint32 actions (S,) or flat float64 probabilities (S*A,)."""
        pol = np.asarray(policy)
        if pol.ndim == 1:
            if not np.issubdtype(pol.dtype, np.integer):
                raise TypeError(
                    f"policy: a 1-D policy must hold integer actions, got dtype {pol.dtype}"
                )
            if pol.shape != (self.n_states,):
                raise ValueError(f"policy: expected shape ({self.n_states},), got {pol.shape}")
            bad = np.flatnonzero((pol < 0) | (pol >= self.n_actions))
            if bad.size:
                raise ValueError(
                    f"policy: state {bad[0]} has action {pol[bad[0]]}, expected 0..{self.n_actions - 1}"
                )
            return np.ascontiguousarray(pol, dtype=np.uint32)
        if pol.ndim == 2:
            pi = float_array(pol, "policy", shape=(self.n_states, self.n_actions))
            check_finite(pi, "policy")
            if np.any(pi < 0):
                raise ValueError("policy: probabilities must be >= 0")
            sums = pi.sum(axis=1)
            bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
            if bad.size:
                raise ValueError(
                    f"policy: row {bad[0]} sums to {sums[bad[0]]}, expected a distribution"
                )
            return pi.reshape(-1)
        raise ValueError(
            f"policy: expected actions of shape ({self.n_states},) or probabilities of shape "
            f"({self.n_states}, {self.n_actions}), got shape {pol.shape}"
        )

    # -- the operators -------------------------------------------------------------------------
    def q(self, v, lam=0.0, reward="lagrangian", threads=None) -> np.ndarray:
        """Robust q-values of ``v``, (S, A): ``r'(s,a) + min_{p in P_sa} p . (r'_sa + gamma v)``.

        ``r' = r + lam * d`` (paper, eq. "rcmdp_bellman_optimality"), or ``r`` / ``d`` alone.
        """
        w_r, w_d = self._weights(lam, reward)
        q = self._model.q(self._value(v), w_r, w_d, threads_value(threads))
        return q.reshape(self.n_states, self.n_actions)

    def bellman(self, v, lam=0.0, reward="lagrangian", threads=None):
        """One robust Bellman optimality sweep: ``(T v, greedy policy)``, both (S,).

        ``(T v)(s) = max_a q(s, a)`` with :meth:`q`'s robust q-values (paper, eq.
        "rcmdp_bellman_optimality"); the policy is the first maximiser.
        """
        w_r, w_d = self._weights(lam, reward)
        tv, policy = self._model.bellman(self._value(v), w_r, w_d, threads_value(threads))
        return tv, policy.astype(np.int64)

    def worst_case(self, v, lam=0.0, reward="lagrangian", threads=None):
        """The worst-case kernel against ``v`` for ``r + lam * d``, in P's layout.

        Dense models give an (S, A, S) array; sparse ones an (S*A, S) CSR array whose pattern is
        P's plus, in simplex support, the state that receives mass.
        """
        w_r, w_d = self._weights(lam, reward)
        indptr, indices, data = self._model.worst_case(
            self._value(v), w_r, w_d, threads_value(threads)
        )
        return self._kernel_from_csr(indptr, indices, data)

    def solve(
        self, lam=0.0, tol=1e-8, method="vi", max_iter=None, threads=None, horizon=None,
        terminal=None,
    ) -> Solution | FiniteHorizonSolution:  # fmt: skip
        """Robust optimal value and policy for ``r' = r + lam * d``.

        ``method="vi"``: synchronous (Jacobi) value iteration, stopped by the MacQueen bounds
        (valid for the robust operator, which is monotone and shift-equivariant), so that
        ``||v - v*||_inf <= tol``. ``method="pi"``: partial policy iteration (Ho, Petrik &
        Wiesemann 2021) with exact robust evaluation by policy iteration for nature and linear
        solves (faer LU for S <= 2048, GMRES above, preconditioned by an upwind symmetric
        Gauss-Seidel sweep when a plain probe converges slowly), under the same certificate.
        ``max_iter`` caps sweeps (VI) or improvements (PI); when it is hit, ``converged`` is
        False and ``residual`` says how far the certificate got. Ctrl-C stops between sweeps.

        ``horizon=T`` solves the ``T``-stage problem instead, by robust backward induction from
        the terminal value ``terminal`` (S,) (zeros by default); ``gamma`` may then be 1.
        Returns a :class:`FiniteHorizonSolution` (``tol``, ``method`` and ``max_iter`` unused).
        """
        if horizon is not None:
            return self._solve_horizon(lam, horizon, terminal, threads)
        if terminal is not None:
            raise ValueError("terminal: only meaningful with a finite horizon")
        self._check_discounted()
        choice(method, "method", METHODS)
        w_r, w_d = self._weights(lam)
        v, policy, q, iterations, residual, converged = self._model.solve(
            w_r, w_d, tol_value(tol), method, max_iter_value(max_iter), threads_value(threads)
        )
        return Solution(
            v=v,
            policy=policy.astype(np.int64),
            q=q.reshape(self.n_states, self.n_actions),
            iterations=int(iterations),
            residual=float(residual),
            converged=bool(converged),
        )

    def _check_discounted(self) -> None:
        if self.gamma >= 1.0:
            raise ValueError(
                "gamma: gamma = 1 needs a finite horizon (solve(horizon=T)); infinite-horizon "
                "solves, evaluations and gradients need gamma < 1"
            )

    def _solve_horizon(self, lam, horizon, terminal, threads) -> FiniteHorizonSolution:
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0:
            raise ValueError(f"horizon: expected an integer >= 0, got {horizon!r}")
        w_r, w_d = self._weights(lam)
        if terminal is not None:
            terminal = float_array(terminal, "terminal", shape=(self.n_states,))
            check_finite(terminal, "terminal")
        v, policy = self._model.finite_horizon(
            w_r, w_d, int(horizon), terminal, threads_value(threads)
        )
        t, n = int(horizon), self.n_states
        return FiniteHorizonSolution(
            v=v.reshape(t + 1, n), policy=policy.reshape(t, n).astype(np.int64), horizon=t
        )

    def policy_gradient(
        self, policy, lam=0.0, reward="lagrangian", nature="same", tol=1e-10, threads=None
    ) -> PolicyGradient:
        """Exact gradient of ``rho(pi_theta, K, reward)`` for the softmax policy ``policy``
        (its (S, A) probabilities; the gradient is with respect to the logits ``theta``).

        ``nature`` picks the kernel ``K``: ``"same"`` (nature's worst case for ``reward``
        itself: by Danskin's theorem the gradient of the robust return
        ``robust_return(policy, lam, reward)``), ``"lagrangian"``, ``"r"`` or ``"d"`` (the worst
        case against that value, the paper's choice of trajectory set in Proposition 1; the
        gradient then holds ``K`` fixed: it is what the Monte-Carlo estimator of Theorem
        "lagrange_gradient_rule" estimates from episodes drawn from ``K``), or ``"nominal"``.
        Policy-gradient theorem: ``grad[s, a] = x(s) pi(a|s) (q(s, a) - v(s))``, ``x`` the
        discounted occupancy; the linear solves are faer LU (S <= 2048) or GMRES, to ``tol``.
        """
        self._check_discounted()
        choice(nature, "nature", ("same", "nominal") + REWARDS)
        pi = self._policy(policy)
        if pi.dtype == np.uint32:
            raise TypeError("policy: a softmax gradient needs (S, A) probabilities")
        w_r, w_d = self._weights(lam, reward)
        if nature == "same":
            nat = (w_r, w_d)
        elif nature == "nominal":
            nat = None
        else:
            nat = self._weights(lam, nature)
        grad, v, q, occ, (indptr, indices, data) = self._model.gradient(
            pi, self.p0, w_r, w_d, nat, tol_value(tol), threads_value(threads)
        )
        return PolicyGradient(
            grad=grad.reshape(self.n_states, self.n_actions),
            v=v,
            q=q.reshape(self.n_states, self.n_actions),
            occupancy=occ,
            kernel=self._kernel_from_csr(indptr, indices, data),
            value=float(self.p0 @ v),
        )

    def _kernel_from_csr(self, indptr, indices, data):
        shape = (self.n_states * self.n_actions, self.n_states)
        csr = sp.csr_array((data, indices.astype(np.int64), indptr.astype(np.int64)), shape=shape)
        if self._csr is None:
            return csr.toarray().reshape(self.n_states, self.n_actions, self.n_states)
        return csr

    def evaluate(
        self, policy, lam=0.0, reward="lagrangian", tol=1e-10, max_iter=None, threads=None,
        start=None,
    ) -> np.ndarray:  # fmt: skip
        """Robust value (S,) of a policy: deterministic (S,) actions or randomized (S, A).

        Nature picks its worst case for the chosen reward alone: ``"lagrangian"`` is
        ``r + lam * d`` (paper, Proposition 2), ``"r"`` and ``"d"`` the reward and constraint
        values. Certified to ``tol`` in the sup norm; where ``tol`` lies below what float64 can
        certify (about ``4 eps max|v| / (1 - gamma)``) a RuntimeWarning gives the reached bound,
        and hitting ``max_iter`` raises RuntimeError. ``start`` (S,) warm-starts nature's policy
        iteration (e.g. from the previous value of a slowly changing policy): same certificate.
        """
        self._check_discounted()
        pol = self._policy(policy)
        w_r, w_d = self._weights(lam, reward)
        if start is not None:
            start = float_array(start, "start", shape=(self.n_states,))
            check_finite(start, "start")
        v, _iterations, residual, converged = self._model.evaluate(
            pol, w_r, w_d, tol_value(tol), max_iter_value(max_iter), threads_value(threads), start
        )
        if not converged:
            cap = max_iter if max_iter is not None else EVALUATE_MAX_ITER
            if _iterations >= cap:
                raise RuntimeError(
                    f"evaluate: did not reach tol={tol} within max_iter={cap} "
                    f"(certified residual {residual:.3g})"
                )
            warnings.warn(
                f"evaluate: tol={tol} lies below float64 resolution for this model; the value is "
                f"certified to {residual:.3g} only",
                RuntimeWarning,
                stacklevel=2,
            )
        return v

    def robust_return(self, policy, lam=0.0, reward="lagrangian", **kwargs) -> float:
        """``p0 @ evaluate(policy, ...)``: the robust return ``rho_hat(pi, P, reward)``."""
        return float(self.p0 @ self.evaluate(policy, lam=lam, reward=reward, **kwargs))
