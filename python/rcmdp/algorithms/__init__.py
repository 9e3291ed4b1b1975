"""Learning algorithms of the paper (one file each) and the :func:`train` entry point.

=========  ==========================================================  =====================
name       what                                                        paper
=========  ==========================================================  =====================
``pg``     policy gradient, nominal kernel, no constraint              baseline
``rpg``    robust PG: worst case against the reward value              baseline
``cpg``    constrained PG: nominal kernel, Lagrangian                  baseline
``rcpg``   robust-constrained PG                                       Algorithm 1
``rcac``   robust-constrained actor-critic                             Algorithm 2 (appendix)
``lrcpg``  Lyapunov-stable RCPG (stability constraint ``d_s``)         section 4.1
``epirc``  EpiRC-PGS, the epigraph form (bisection on the return)      Kitamura et al. 2025
=========  ==========================================================  =====================

Any of them trains on a Lyapunov-shaped reward with ``shaping=V`` or ``shaping=(V, form)``
(section 4.2; :func:`rcmdp.lyapunov.shape`); the history then still reports the returns of
the original model.
"""

from __future__ import annotations

import difflib
import inspect

from .._validate import check_finite, check_seed, choice, float_array
from ..lyapunov import FORMS, shape
from ..model import RCMDP
from ..scenario import ScenarioRCMDP
from ._common import Schedule, TrainResult, Units, check_discounted
from .epirc import epirc
from .lrcpg import lrcpg
from .rcac import rcac
from .rcpg import rcpg

ALGORITHMS = ("pg", "rpg", "cpg", "rcpg", "rcac", "lrcpg", "epirc")
#: The options each name fixes (pg is rcpg with worst_case="nominal", constrained=False, ...).
FIXED = {"pg": ("worst_case", "constrained"), "rpg": ("worst_case", "constrained"),
         "cpg": ("worst_case",)}  # fmt: skip


def _check_hyperparameters(algorithm: str, hyperparameters: dict) -> None:
    """Unknown or fixed options raise naming the option (not the inner function's TypeError)."""
    fn = {"rcac": rcac, "lrcpg": lrcpg, "epirc": epirc}.get(algorithm, rcpg)
    accepted = set(inspect.signature(fn).parameters) | (
        set(inspect.signature(rcpg).parameters) if algorithm == "lrcpg" else set()
    )
    accepted -= {"model", "iterations", "seed", "hyperparameters", *FIXED.get(algorithm, ())}
    for key in hyperparameters:
        if key in FIXED.get(algorithm, ()):
            raise TypeError(f"{key}: fixed by algorithm {algorithm!r}")
        if key not in accepted:
            near = difflib.get_close_matches(key, accepted, n=1)
            raise TypeError(
                f"{key}: not an option of algorithm {algorithm!r}"
                + (f" (did you mean {near[0]!r}?)" if near else "")
                + f"; its options: {', '.join(sorted(accepted))}"
            )


#: The algorithms that need rectangular machinery: RCAC's critic and its sampled worst-case
#: kernels come from the robust Bellman operator, L-RCPG's stability cost from a robust
#: expected-time solve; neither exists for a scenario set.
RECTANGULAR_ONLY = ("rcac", "lrcpg")


def _check_scenario(model, algorithm: str, shaping) -> None:
    if algorithm in RECTANGULAR_ONLY:
        raise TypeError(
            f"model: algorithm {algorithm!r} needs dynamic programming on an s,a-rectangular "
            f"rcmdp.RCMDP; a ScenarioRCMDP trains with 'rcpg', 'epirc', 'pg', 'rpg' or 'cpg'"
        )
    if shaping is not None:
        raise ValueError("shaping: Lyapunov shaping needs an rcmdp.RCMDP, not a ScenarioRCMDP")


def train(model: RCMDP, algorithm: str, *, iterations: int, seed: int, shaping=None,
          **hyperparameters) -> TrainResult:  # fmt: skip
    """Train a tabular softmax policy on ``model`` with ``algorithm``: ``"pg"``, ``"rpg"``,
    ``"cpg"`` (the nominal, robust and constrained baselines), ``"rcpg"`` (the paper's
    Algorithm 1), ``"rcac"`` (its actor-critic, Algorithm 2), ``"lrcpg"`` (Lyapunov-stable
    RCPG, section 4.1) or ``"epirc"`` (the epigraph form, Kitamura et al. 2025); the table in
    :mod:`rcmdp.algorithms` says more.

    ``iterations`` and ``seed`` are required (every random choice derives from ``seed``; the
    result does not depend on the thread count). Hyperparameters go to the algorithm's
    function (:func:`rcpg`, :func:`rcac`, :func:`lrcpg`); ``callback(k, record)`` is called at
    every record (return True to stop), ``progress`` shows a tqdm progress bar (default: only on a
    terminal or in a notebook; ``False`` silences it). Ctrl-C interrupts between (and inside) core calls with KeyboardInterrupt.
    ``model`` may be a :class:`rcmdp.ScenarioRCMDP` (finite scenario set) for every algorithm
    but ``"rcac"`` and ``"lrcpg"`` (they need the robust Bellman operator; TypeError), with
    exact gradients only and without ``shaping``.
    s-rectangular models (``rectangular="s"``) train with every algorithm: nature's kernel is
    its answer to the current policy (:meth:`rcmdp.RCMDP.worst_case` with ``policy``), on which
    the exact gradients are taken (Danskin's theorem: the robust gradient, as for s,a-sets) and
    the Monte-Carlo episodes and RC-AC's transitions drawn; ``"lrcpg"`` with ``goal`` builds its
    Lyapunov function on the s-rectangular set too (:func:`rcmdp.lyapunov.goal_lyapunov`).
    The model needs ``gamma < 1`` (training reports discounted returns); an option the
    algorithm does not take, or fixes (``constrained`` for ``"pg"``), raises TypeError naming it.
    """
    if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm: expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    if not isinstance(model, (RCMDP, ScenarioRCMDP)):
        raise TypeError(
            f"model: expected an rcmdp.RCMDP or rcmdp.ScenarioRCMDP, got {type(model).__name__}"
        )
    if isinstance(model, ScenarioRCMDP):
        _check_scenario(model, algorithm, shaping)
    check_seed(seed)
    check_discounted(model.gamma)
    _check_hyperparameters(algorithm, hyperparameters)
    target = model
    if shaping is not None:
        if isinstance(shaping, tuple) and len(shaping) != 2:
            raise TypeError("shaping: expected V (S,) or a pair (V, form)")
        V, form = shaping if isinstance(shaping, tuple) else (shaping, "potential")
        choice(form, "shaping", FORMS)
        V = float_array(V, "shaping", shape=(model.n_states,))
        check_finite(V, "shaping")
        target = shape(model, V, form=form)
    hp = dict(hyperparameters)
    hp.setdefault("label", algorithm)
    if shaping is not None:
        hp.setdefault("report_on", model)
    kw = dict(iterations=iterations, seed=seed, **hp)
    if algorithm == "pg":
        return rcpg(target, worst_case="nominal", constrained=False, **kw)
    if algorithm == "rpg":
        return rcpg(target, worst_case="r", constrained=False, **kw)
    if algorithm == "cpg":
        return rcpg(target, worst_case="nominal", **kw)
    if algorithm == "rcpg":
        return rcpg(target, **kw)
    if algorithm == "rcac":
        return rcac(target, **kw)
    if algorithm == "epirc":
        return epirc(target, **kw)
    return lrcpg(target, **kw)


__all__ = [
    "ALGORITHMS",
    "Schedule",
    "TrainResult",
    "Units",
    "epirc",
    "lrcpg",
    "rcac",
    "rcpg",
    "train",
]
