"""Lyapunov-stable RCPG, L-RCPG (paper, section 4.1, the proposition on Algorithm 1 with
``d = d_s``).

The constraint reward is the Lyapunov stability cost ``d_s = -(V(s_{t+1}) - V(s_t))`` and the
budget ``beta`` is 0 (Lyapunov stable) or > 0 (asymptotically stable); Algorithm 1 then runs
unchanged (:func:`rcmdp.algorithms.rcpg.rcpg`). ``V`` is the user's Lyapunov function, or, given
a ``goal`` set, the robust expected time to reach it (:func:`rcmdp.lyapunov.goal_lyapunov`).

The result's ``history`` reports the robust returns of ``r`` and ``d`` of the given model (of
the stability cost ``d_s`` when the model has no ``d``; ``lam`` is always the stability
multiplier); ``hyperparameters["lyapunov"]`` holds ``V``.
"""

from __future__ import annotations

import numpy as np

from .._validate import check_finite, float_array
from ..lyapunov import goal_lyapunov, stability_constraint
from ..model import RCMDP
from ._common import TrainResult
from .rcpg import rcpg


def lrcpg(
    model: RCMDP, *, iterations: int, seed: int, lyapunov=None, goal=None, beta: float = 0.0,
    **hyperparameters,
) -> TrainResult:  # fmt: skip
    """L-RCPG: RCPG on ``stability_constraint(model, V, beta)``.

    Exactly one of ``lyapunov`` (a (S,) function) and ``goal`` (mask or indices) is needed.
    Other keyword arguments go to :func:`rcpg`.
    """
    if (lyapunov is None) == (goal is None):
        raise ValueError("lyapunov: give either a Lyapunov function or a goal set (not both)")
    if lyapunov is not None:
        lyapunov = float_array(lyapunov, "lyapunov", shape=(model.n_states,))
        check_finite(lyapunov, "lyapunov")
        # shaped, its differences gamma V(s') - V(s) are summed over 1 / (1 - gamma) steps
        big = float(np.max(np.abs(lyapunov), initial=0.0))
        if model.gamma < 1.0 and not np.isfinite(big * 2.0 / (1.0 - model.gamma)):
            raise ValueError(f"lyapunov: values up to {big:.3g} overflow float64 once shaped")
    V = goal_lyapunov(model, goal) if lyapunov is None else lyapunov
    stable = stability_constraint(model, V, beta)
    hyperparameters.setdefault("label", "lrcpg")
    report = hyperparameters.get("report_on")
    if isinstance(report, RCMDP) and report.d is None and report.n_states == model.n_states:
        # (shaped training) the given model's r, and the stability cost of V on it
        hyperparameters["report_on"] = stability_constraint(report, V, beta)
    elif model.d is not None:  # report the model's own constraint, not the virtual one
        hyperparameters.setdefault("report_on", model)
    result = rcpg(stable, iterations=iterations, seed=seed, **hyperparameters)
    result.hyperparameters.update(lyapunov=stable.shaping_d[0], beta=beta)
    return result
