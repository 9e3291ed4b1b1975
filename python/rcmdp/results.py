"""Result types of the solvers and of the gradient (plain frozen dataclasses of numpy arrays)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ._repr import fields_repr


@dataclass(frozen=True)
class Solution:
    """Result of :meth:`RCMDP.solve`.

    ``v`` is within ``residual`` of the robust optimal value in the sup norm (when
    ``converged``); ``policy`` is greedy for ``v`` and ``q`` are the robust q-values of ``v``.
    s-rectangular models (``rectangular="s"``): ``policy`` is the optimal randomised policy,
    (S, A) probabilities, and ``q`` the q-values under nature's answer to it.
    """

    v: np.ndarray
    policy: np.ndarray
    q: np.ndarray
    iterations: int
    residual: float
    converged: bool

    def __repr__(self) -> str:
        S, A = self.q.shape
        return fields_repr(
            "Solution", S=S, A=A, converged=self.converged, residual=self.residual,
            iterations=self.iterations, v=self.v,
        )  # fmt: skip


@dataclass(frozen=True)
class FiniteHorizonSolution:
    """Result of :meth:`RCMDP.solve` with ``horizon=T``: robust backward induction.

    ``v[t]`` (shape ``(T + 1, S)``) is the robust optimal value with ``T - t`` stages to go
    (``v[T]`` the terminal value) and ``policy[t]`` (shape ``(T, S)``) the greedy action at stage
    ``t``. s-rectangular models (``rectangular="s"``): ``policy`` is ``(T, S, A)``, the optimal
    randomised policy of every stage (as :class:`Solution`'s ``(S, A)``), against which nature's
    worst case at stage ``t`` gives ``v[t]``. Exact: no iteration, no certificate.
    """

    v: np.ndarray
    policy: np.ndarray
    horizon: int

    def __repr__(self) -> str:
        # Exact by construction: no iteration, so no convergence flag or residual to show.
        return fields_repr(
            "FiniteHorizonSolution", S=self.v.shape[1], horizon=self.horizon, exact=True,
            v0=self.v[0],
        )  # fmt: skip


@dataclass(frozen=True)
class PolicyGradient:
    """Result of :meth:`RCMDP.policy_gradient`.

    ``grad`` (S, A) is ``d rho / d theta`` for the softmax policy; ``v`` (S,), ``q`` (S, A) the
    objective's values on ``kernel`` (P's layout), ``occupancy`` (S,) the discounted state
    occupancy from ``p0`` (sums to ``1 / (1 - gamma)``), ``value = p0 @ v``. ``kernel`` is
    built by ``make_kernel`` when first read: most callers (EpiRC's thousands of gradients)
    never read it, and a dense kernel is ``S * A * S`` values.
    """

    grad: np.ndarray
    v: np.ndarray
    q: np.ndarray
    occupancy: np.ndarray
    value: float
    make_kernel: Callable[[], object] = field(repr=False, compare=False)

    @cached_property
    def kernel(self):
        """Nature's kernel ``K`` the gradient holds fixed, in P's layout."""
        return self.make_kernel()

    def __repr__(self) -> str:
        S, A = self.grad.shape
        return fields_repr(
            "PolicyGradient", S=S, A=A, value=self.value, grad=self.grad, kernel=self.kernel,
        )  # fmt: skip
