"""Lyapunov tools for RCMDPs (paper, section 4).

* :func:`shape`: reward shaping ``r + f`` with the paper's ``f = -(V(s') - V(s))``
  (eq. "shape_reward", ``form="paper"``) or the discounted potential form
  ``f = -(gamma V(s') - V(s))`` (``form="potential"``, Ng, Harada & Russell 1999), which leaves
  the robust optimal policies unchanged for every ``gamma < 1``: nature's worst case is the
  same because ``z = r + f + gamma v`` is ``r + V(s) + gamma (v - V)(s')``, so the value of the
  shaped model is ``v + V``. The paper's form preserves optimal policies of finite-horizon
  ``gamma = 1`` problems when the terminal value compensates (``solve(horizon=T,
  terminal=V)``) or ``V`` vanishes where episodes end (Theorem "reward_shaping_policy").
* :func:`stability_constraint`: the L-RCPG model, whose only constraint reward is the stability
  cost ``d_s = -(V(s') - V(s))`` with budget ``beta`` (0: Lyapunov stable, > 0: asymptotically
  stable; section 4.1).
* :func:`goal_lyapunov`: a Lyapunov function built from a goal set: the robust expected
  (discounted) number of steps to reach the goal under the best policy, computed by the core's
  robust solver (the paper names automatic construction as future work).
* :func:`descent_check`: where ``V`` descends in expectation under a policy, against the
  kernel in the ambiguity set that makes it descend least.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ._validate import check_finite, choice, finite_scalar, float_array
from .model import RCMDP

FORMS = ("potential", "paper")


def _check_model(model) -> None:
    if not isinstance(model, RCMDP):
        raise TypeError(f"model: expected an rcmdp.RCMDP, got {type(model).__name__}")


def _check_sa(model) -> None:
    """descent_check reasons per action (s,a-rectangular worst cases)."""
    if model.rectangular == "s":
        raise ValueError(
            "model: descent_check takes s,a-rectangular models; this one has "
            "rectangular='s' (its sets lie inside rectangular='sa' with budget kappa per pair)"
        )


def _state_mask(x, name: str, n_states: int) -> np.ndarray:
    """A boolean (S,) mask from a mask or from state indices (each error names ``name``)."""
    idx = np.asarray(x)
    if idx.dtype == np.bool_:
        if idx.shape != (n_states,):
            raise ValueError(f"{name}: expected a boolean mask of shape ({n_states},)")
        return idx.copy()
    if idx.ndim > 1 or not (np.issubdtype(idx.dtype, np.integer) or idx.size == 0):
        raise TypeError(f"{name}: expected a boolean mask or integer state indices")
    idx = idx.reshape(-1).astype(np.int64)
    if idx.size and (idx.min() < -n_states or idx.max() >= n_states):
        raise ValueError(f"{name}: state indices must be in 0..{n_states - 1}")
    mask = np.zeros(n_states, dtype=bool)
    mask[idx] = True
    return mask


def _flag(x, name: str) -> bool:
    if not isinstance(x, (bool, np.bool_)):
        raise TypeError(f"{name}: expected True or False, got {x!r}")
    return bool(x)


def _potential(model: RCMDP, V, name="V") -> np.ndarray:
    _check_model(model)
    V = float_array(V, name, shape=(model.n_states,))
    check_finite(V, name)
    return V


def shape(model: RCMDP, V, form: str = "potential") -> RCMDP:
    """The model with ``r`` shaped by the Lyapunov function ``V`` (S,).

    ``form="paper"``: ``r + V(s) - V(s')``; ``form="potential"``: ``r + V(s) - gamma V(s')``.
    The core keeps its single sort per sweep for both.
    """
    choice(form, "form", FORMS)
    V = _potential(model, V)
    return model.replace(shaping_r=(V, model.gamma if form == "potential" else 1.0))


def stability_constraint(model: RCMDP, V, beta: float = 0.0) -> RCMDP:
    """The model whose constraint reward is the stability cost ``d_s = V(s) - V(s')``.

    The constraint ``rho(pi, d_s) >= beta`` asks ``V`` to decrease along trajectories in
    (discounted) expectation, against nature's worst case. Any existing ``d`` is replaced, as
    in the paper ("the only constraint cost is the stability cost").
    """
    V = _potential(model, V)
    zeros = np.zeros((model.n_states, model.n_actions))
    return model.replace(d=zeros, shaping_d=(V, 1.0), beta=beta)


def _absorbing(model: RCMDP, goal: np.ndarray):
    """P with every goal state made absorbing (same layout as ``model.P``)."""
    A = model.n_actions
    if model.is_sparse:
        P = sp.lil_array(model.P)
        for s in np.flatnonzero(goal):
            for a in range(A):
                P[s * A + a, :] = 0.0
                P[s * A + a, s] = 1.0
        return sp.csr_array(P)
    P = np.array(model.P)
    P[goal] = 0.0
    idx = np.flatnonzero(goal)
    P[idx, :, idx] = 1.0
    return P


def goal_lyapunov(model: RCMDP, goal, gamma: float = 0.999, robust: bool = True) -> np.ndarray:
    """A Lyapunov function for reaching ``goal`` (boolean (S,) mask or state indices).

    ``V(s)`` is the worst-case (over the ambiguity set, or nominal with ``robust=False``)
    expected discounted number of steps to the goal under the policy that minimises it:
    the robust value of the reward ``-1`` per step outside the goal, goal made absorbing
    (with budget 0 there), negated. ``V = 0`` on the goal, ``V >= 1`` elsewhere, and under that policy
    ``max_p E_p[V(s')] <= (V(s) - 1) / gamma <= V(s)`` (descent against every kernel in the
    set). States that cannot reach the goal get ``V`` close to ``1 / (1 - gamma)``.
    s-rectangular models: the same on the model's s-rectangular set (its norm and each
    state's shared budget), under the randomised policy that minimises it.
    """
    _check_model(model)
    robust = _flag(robust, "robust")
    mask = _state_mask(goal, "goal", model.n_states)
    if not mask.any():
        raise ValueError("goal: expected at least one goal state")
    r = np.where(mask, 0.0, -1.0)[:, None].repeat(model.n_actions, axis=1)
    if robust and getattr(model, "bounds", None) is not None:
        raise ValueError(
            "model: goal_lyapunov(robust=True) takes budgets; this model's sets are explicit "
            "bounds (pass robust=False for the nominal Lyapunov function)"
        )
    # The goal stays absorbing in every plausible model: nature may not move mass out of it.
    if robust and model.rectangular == "s":
        # The state's shared budget on the model's own norm; the minimising policy (and so the
        # descent) is randomised.
        helper = RCMDP(_absorbing(model, mask), r, gamma, model.budget_array() * ~mask,
                       support=model.support, ambiguity=model.ambiguity, weights=model.weights,
                       rectangular="s")  # fmt: skip
        return -helper.solve(method="pi", tol=1e-9).v
    budget = model.budget_array() * ~mask[:, None] if robust else 0.0
    helper = RCMDP(_absorbing(model, mask), r, gamma, budget, support=model.support)
    return -helper.solve(method="pi", tol=1e-9).v


@dataclass(frozen=True)
class DescentReport:
    """Result of :func:`descent_check`.

    ``delta[s, a] = max_{p in P_sa} E_p[V(s')] - V(s)`` (worst case: the kernel that makes
    ``V`` descend least); ``delta_policy[s] = sum_a pi(a|s) delta[s, a]``; ``satisfied[s]`` is
    ``delta_policy[s] <= tol`` (``< -tol`` for ``strict``); ``fraction`` the share of states
    where it holds, ``worst`` the largest ``delta_policy``.
    """

    delta: np.ndarray
    delta_policy: np.ndarray
    satisfied: np.ndarray
    fraction: float
    worst: float


def descent_check(
    model: RCMDP, V, policy, robust: bool = True, strict: bool = False, tol: float = 1e-9,
    exclude=None,
) -> DescentReport:  # fmt: skip
    """Where ``V`` satisfies the Lyapunov descent property (paper, eq. "descent-prop") in
    expectation under ``policy`` ((S,) actions or (S, A) probabilities), against the worst
    case in the ambiguity set (or the nominal kernel, ``robust=False``). ``exclude`` (mask)
    leaves states out of the verdict (e.g. the goal, where ``V`` is 0 and cannot descend).
    """
    V = _potential(model, V)
    _check_sa(model)
    tol = finite_scalar(tol, "tol")
    robust, strict = _flag(robust, "robust"), _flag(strict, "strict")
    pi = model.core_policy(policy)
    if pi.dtype == np.uint32:
        probs = np.zeros((model.n_states, model.n_actions))
        probs[np.arange(model.n_states), pi] = 1.0
    else:
        probs = pi.reshape(model.n_states, model.n_actions)
    # One sweep of the core's oracle on -V with a zero reward and gamma = 1:
    # q[s, a] = min_p p . (-V) = -max_p E_p[V(s')].
    # Explicit bounds carry over as they are (they do not depend on the reward or gamma).
    bounds = getattr(model, "bounds", None) if robust else None
    helper = RCMDP(
        model.P, np.zeros((model.n_states, model.n_actions)), 1.0,
        model.budget if robust else 0.0, support=model.support,
        **({} if bounds is None else {"ambiguity": "linf", "bounds": bounds}),
    )  # fmt: skip
    delta = -helper.q(-V) - V[:, None]
    delta_policy = (probs * delta).sum(axis=1)
    satisfied = delta_policy < -tol if strict else delta_policy <= tol
    keep = np.ones(model.n_states, dtype=bool)
    if exclude is not None:
        keep &= ~_state_mask(exclude, "exclude", model.n_states)
    return DescentReport(
        delta=delta,
        delta_policy=delta_policy,
        satisfied=satisfied,
        fraction=float(satisfied[keep].mean()) if keep.any() else 1.0,
        worst=float(delta_policy[keep].max()) if keep.any() else -np.inf,
    )
