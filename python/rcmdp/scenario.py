"""Finite scenario sets: a non-rectangular ambiguity set of K kernels, one of which nature picks
for the whole run (the setting of Kitamura et al., ICLR 2025, "Near-Optimal Policy
Identification in Robust Constrained MDPs via Epigraph Form", section 7).

The robust return of a function ``f`` (``r``, a constraint ``d_j`` or a Lagrangian) is
``rho_hat(pi, f) = min_k p0 . v_k(pi, f)``, ``v_k = (I - gamma P_k,pi)^{-1} f_pi`` the exact value
on kernel ``k``. Nature's choice is not state by state, so the robust Bellman operator and dynamic
programming do not apply: :class:`ScenarioRCMDP` refuses ``solve``, ``q``, ``bellman`` and
``worst_case``, and offers evaluation, robust returns, Danskin gradients and training
(:func:`rcmdp.train` with ``"rcpg"``, ``"epirc"``, ``"pg"``, ``"rpg"``, ``"cpg"``), built on K
nominal :class:`rcmdp.RCMDP` models (budget 0) that share ``r``, ``d``, ``beta`` and ``p0``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import _seams
from ._convert import kernel_arrays
from ._validate import choice
from .model import RCMDP, REWARDS

#: The methods of :class:`RCMDP` that are dynamic programming and have no scenario-set form.
DP_METHODS = ("solve", "q", "bellman", "worst_case")


def _renamed(exc: Exception, k: int) -> Exception:
    """A kernel's error (``"P: ..."``) as the scenario's (``"Ps[k]: ..."``)."""
    msg = str(exc)
    if msg.startswith("P:"):
        return type(exc)(f"Ps[{k}]:{msg[2:]}")
    return exc


def _kernel_list(Ps) -> list:
    if isinstance(Ps, np.ndarray) and Ps.ndim == 4:
        return list(Ps)
    if sp.issparse(Ps) or (isinstance(Ps, np.ndarray) and Ps.ndim == 3):
        raise ValueError("Ps: expected a list of K kernels, got a single kernel (pass [P])")
    if not isinstance(Ps, (list, tuple)):
        raise TypeError(
            f"Ps: expected a list of K >= 1 kernels (each a dense (S, A, S) array or a sparse "
            f"(S*A, S) matrix), got {type(Ps).__name__}"
        )
    if len(Ps) == 0:
        raise ValueError("Ps: expected at least one kernel (K >= 1), got an empty list")
    return list(Ps)


def _check_shapes(kernels: list) -> None:
    """Every kernel a valid one for the same ``S`` and ``A`` (errors name ``Ps[k]``)."""
    first = None
    for k, P in enumerate(kernels):
        try:
            S, A, *_ = kernel_arrays(P)
        except (TypeError, ValueError) as exc:
            raise _renamed(exc, k) from None
        if first is None:
            first = (S, A)
        elif (S, A) != first:
            raise ValueError(
                f"Ps: kernel {k} has S={S}, A={A} but kernel 0 has S={first[0]}, A={first[1]}: "
                f"every scenario must share the states and actions"
            )


def _mean_kernel(models):
    """The uniform mixture of the scenarios' kernels, dense if every kernel is, else CSR."""
    if not any(m.is_sparse for m in models):
        return sum(m.P for m in models) / len(models)
    S, A = models[0].n_states, models[0].n_actions
    total = sum(m.P if m.is_sparse else sp.csr_array(m.P.reshape(S * A, S)) for m in models)
    return sp.csr_array(total / len(models))


class ScenarioRCMDP:
    """A robust constrained MDP whose ambiguity set is a finite list of kernels (non-rectangular).

    Nature picks one kernel of ``Ps`` for the whole run, separately for every function it is
    asked to minimise: ``r``, each constraint ``d_j`` and a Lagrangian each have their own
    minimising scenario (as ``worst_case="separate"`` and EpiRC use on an :class:`RCMDP`).

    Parameters
    ----------
    Ps : list of K >= 1 kernels
        Each in a layout :class:`RCMDP` accepts for ``P`` (dense (S, A, S) or sparse (S*A, S);
        a stacked (K, S, A, S) array also works); all for the same S and A.
    r, gamma, d, beta, p0
        As for :class:`RCMDP` (``d = -cost``, the constraints ``rho_hat(pi, d_j) >= beta_j``;
        ``d`` a list or stacked array for several, ``beta`` then (J,)); shared by every scenario.

    ``evaluate`` returns the values on the minimising scenario, ``robust_return`` the minimum
    over the scenarios of ``p0 . v_k``, ``policy_gradient`` the gradient on the minimising
    scenario (Danskin) and :meth:`worst_scenario` its index. Ties (scenarios whose returns agree
    to the evaluations' ``tol``) go to the first index; at a tie the robust return is not
    differentiable and the gradient is that of one active scenario (an element of its Clarke
    subdifferential). ``solve``, ``q``, ``bellman`` and ``worst_case`` raise TypeError: dynamic
    programming does not apply to a non-rectangular set. The nominal model
    (:meth:`with_budget` ``(0)``, used by the ``"pg"`` / ``"cpg"`` baselines and the
    ``nominal_*`` records of training) is the uniform mixture of the kernels.
    """

    #: Not rectangular: nature picks one kernel for the whole run (``RCMDP`` says "sa" or "s").
    rectangular = None

    def __init__(self, Ps, r, gamma, *, d=None, beta=0.0, p0=None):
        kernels = _kernel_list(Ps)
        _check_shapes(kernels)
        models = []
        for k, P in enumerate(kernels):
            try:
                models.append(RCMDP(P, r, gamma, 0.0, d=d, beta=beta, p0=p0))
            except (TypeError, ValueError) as exc:
                raise _renamed(exc, k) from None
        self._models = tuple(models)
        first = models[0]
        self.gamma, self.n_states, self.n_actions = first.gamma, first.n_states, first.n_actions
        self.p0, self.beta, self.n_constraints = first.p0, first.beta, first.n_constraints
        self.shaping_r = self.shaping_d = None
        self._nominal = None

    # -- views ------------------------------------------------------------------------------
    @property
    def scenarios(self) -> tuple[RCMDP, ...]:
        """The K scenarios as nominal :class:`RCMDP` models (budget 0)."""
        return self._models

    @property
    def n_scenarios(self) -> int:
        return len(self._models)

    @property
    def Ps(self) -> list:
        """The kernels, each in its canonical :attr:`RCMDP.P` layout."""
        return [m.P for m in self._models]

    @property
    def r(self):
        return self._models[0].r

    @property
    def d(self):
        return self._models[0].d

    @property
    def has_constraint(self) -> bool:
        return self.n_constraints > 0

    @property
    def nominal(self) -> RCMDP:
        """The uniform mixture of the scenarios' kernels as an :class:`RCMDP` (budget 0)."""
        if self._nominal is None:
            self._nominal = self._models[0].replace(P=_mean_kernel(self._models))
        return self._nominal

    def with_budget(self, budget) -> RCMDP:
        """``with_budget(0)``: the nominal model, :attr:`nominal` (a scenario set has no budget)."""
        if isinstance(budget, bool) or not isinstance(budget, (int, float, np.integer,
                                                               np.floating)) or budget != 0:
            raise ValueError(
                f"budget: a scenario set has no budget; only with_budget(0), the nominal (mixture) "
                f"model, exists, got {budget!r}"
            )  # fmt: skip
        return self.nominal

    def __repr__(self) -> str:
        return (
            f"ScenarioRCMDP(S={self.n_states}, A={self.n_actions}, gamma={self.gamma}, "
            f"scenarios={self.n_scenarios}, constraints={self.n_constraints})"
        )

    # -- the interface of the solvers and learners, shared with RCMDP (the scenarios share r, d)
    def check_discounted(self) -> None:
        """As :meth:`rcmdp.RCMDP.check_discounted`."""
        self._models[0].check_discounted()

    def core_policy(self, policy):
        """As :meth:`rcmdp.RCMDP.core_policy`."""
        return self._models[0].core_policy(policy)

    def check_reward(self, reward):
        """As :meth:`rcmdp.RCMDP.check_reward`."""
        return self._models[0].check_reward(reward)

    def flat_reward(self, reward="r"):
        """As :meth:`rcmdp.RCMDP.flat_reward` (every scenario holds the same rewards)."""
        return self._models[0].flat_reward(reward)

    @property
    def several_constraints(self) -> bool:
        """As :attr:`rcmdp.RCMDP.several_constraints`."""
        return self._models[0].several_constraints

    def _scenario_values(self, policy, lam, reward, tol, max_iter, threads, start):
        """Every scenario's exact values: (K, S), or (K, J, S) for ``reward="d"`` with several
        constraints."""
        return np.stack([
            m.evaluate(policy, lam=lam, reward=reward, tol=tol, max_iter=max_iter,
                       threads=threads, start=start)
            for m in self._models
        ])  # fmt: skip

    # -- evaluation ------------------------------------------------------------------------------
    def evaluate(
        self, policy, lam=0.0, reward="lagrangian", tol=1e-10, max_iter=None, threads=None,
        start=None,
    ) -> np.ndarray:  # fmt: skip
        """Values (S,) of a policy on the scenario that minimises the return ``p0 . v_k`` of
        ``reward`` (``"lagrangian"`` ``r + lam . d``, ``"r"``, ``"d"``, ``("d", j)``): not a
        state-wise minimum. ``reward="d"`` on a model given several constraints gives (J, S),
        each constraint on its own minimising scenario. Arguments as in
        :meth:`RCMDP.evaluate` (``start`` warm-starts every scenario's evaluation; at budget 0
        each is one exact policy evaluation)."""
        values = self._scenario_values(policy, lam, reward, tol, max_iter, threads, start)
        returns = values @ self.p0  # (K,) or (K, J)
        worst = np.argmin(returns, axis=0)
        if values.ndim == 2:
            return values[worst]
        return values[worst, np.arange(values.shape[1])]

    def robust_return(self, policy, lam=0.0, reward="lagrangian", **kwargs):
        """``min_k p0 . v_k(policy, reward)``: the robust return; (J,) for ``reward="d"`` on a
        model given several constraints (each constraint's own minimum)."""
        v = self.evaluate(policy, lam=lam, reward=reward, **kwargs)
        return v @ self.p0 if v.ndim == 2 else float(self.p0 @ v)

    def worst_scenario(self, policy, lam=0.0, reward="lagrangian", tol=1e-10, threads=None):
        """The index of the scenario minimising the return of ``reward`` (the first at a tie);
        a (J,) integer array for ``reward="d"`` on a model given several constraints."""
        values = self._scenario_values(policy, lam, reward, tol, None, threads, None)
        worst = np.argmin(values @ self.p0, axis=0)
        return int(worst) if np.ndim(worst) == 0 else worst.astype(np.int64)

    def policy_gradient(
        self, policy, lam=0.0, reward="lagrangian", nature="same", tol=1e-10, threads=None
    ):
        """Exact gradient (:class:`rcmdp.PolicyGradient`) of ``rho(pi_theta, P_k, reward)`` for
        the softmax policy ``policy`` (S, A) on one scenario ``k``: with ``nature="same"`` the
        scenario minimising ``reward``'s own return, so that by Danskin's theorem it is the
        gradient of :meth:`robust_return` (ties: see the class docstring); with ``nature``
        ``"lagrangian"``, ``"r"``, ``"d"`` or ``("d", j)`` the scenario minimising that return
        (the gradient then holds the kernel fixed); ``"nominal"`` the mixture kernel. The
        result's ``kernel`` is the scenario's kernel."""
        self.check_discounted()
        pi = self.core_policy(policy)
        if pi.dtype == np.uint32:
            raise TypeError("policy: a softmax gradient needs (S, A) probabilities")
        self.check_reward(reward)  # one function: "d" needs ("d", j) with several
        target = self._nature(nature, reward)
        if target == "nominal":
            model = self.nominal
        else:
            model = self._models[self.worst_scenario(policy, lam, target, tol, threads)]
        return model.policy_gradient(policy, lam=lam, reward=reward, nature="same", tol=tol,
                                     threads=threads)  # fmt: skip

    def _nature(self, nature, reward):
        """The reward whose return picks the gradient's scenario (or ``"nominal"``)."""
        if isinstance(nature, tuple):
            try:
                self.check_reward(nature)
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"nature:{str(exc).split(':', 1)[1]}") from None
            return nature
        choice(nature, "nature", ("same", "nominal") + REWARDS)
        if nature == "d" and self.n_constraints > 1:
            raise ValueError(
                f"nature: 'd' is ambiguous with {self.n_constraints} constraints; pass ('d', j)"
            )
        if nature == "d" and self.n_constraints == 0:
            raise ValueError("nature: 'd' needs a model with a constraint reward d")
        return reward if nature == "same" else nature

    # -- constrained solves ----------------------------------------------------------------------
    def solve_constrained(self, method="auto", *, tol=1e-6, threads=None, **options):
        """``max rho_hat(pi, r)`` s.t. ``rho_hat(pi, d_j) >= beta_j`` by EpiRC
        (``method="epigraph"``; the default ``"auto"`` is ``"lp"`` on a set of one kernel, a
        plain CMDP, and ``"epigraph"`` otherwise: the multiplier search needs dynamic
        programming); a :class:`rcmdp.ConstrainedSolution` (see
        :meth:`RCMDP.solve_constrained`) whose ``upper`` is the smallest of the kernels' own LP
        optima (every robustly feasible policy is feasible on each kernel and does no better
        there). That bound is loose in general (2-32% on Kitamura et al.'s garnets), so a
        :class:`rcmdp.GapWarning` is the rule here, not a sign of failure."""
        return _seams.solve_constrained(self, method, tol=tol, threads=threads, **options)

    # -- dynamic programming: refused ------------------------------------------------------------
    def _refuse(self, name: str):
        raise TypeError(
            f"{name}: dynamic programming does not apply to a non-rectangular scenario set "
            f"(nature picks one kernel for the whole run, not one per state); use evaluate, "
            f"robust_return, policy_gradient, solve_constrained or rcmdp.train(model, 'epirc')"
        )

    def solve(self, *args, **kwargs):
        """Refused (TypeError): no robust Bellman operator on a scenario set."""
        self._refuse("solve")

    def q(self, *args, **kwargs):
        """Refused (TypeError): no robust Bellman operator on a scenario set."""
        self._refuse("q")

    def bellman(self, *args, **kwargs):
        """Refused (TypeError): no robust Bellman operator on a scenario set."""
        self._refuse("bellman")

    def worst_case(self, *args, **kwargs):
        """Refused (TypeError): the worst case depends on the policy, not on a value
        (:meth:`worst_scenario` gives it)."""
        self._refuse("worst_case")
