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

from ..lyapunov import shape
from ..model import RCMDP
from ._common import Schedule, TrainResult, Units, check_seed
from .epirc import epirc
from .lrcpg import lrcpg
from .rcac import rcac
from .rcpg import rcpg

ALGORITHMS = ("pg", "rpg", "cpg", "rcpg", "rcac", "lrcpg", "epirc")


def train(model: RCMDP, algorithm: str, *, iterations: int, seed: int, shaping=None,
          **hyperparameters) -> TrainResult:  # fmt: skip
    """Train a tabular softmax policy on ``model`` with ``algorithm`` (see the table above).

    ``iterations`` and ``seed`` are required (every random choice derives from ``seed``; the
    result does not depend on the thread count). Hyperparameters go to the algorithm's
    function (:func:`rcpg`, :func:`rcac`, :func:`lrcpg`); ``callback(k, record)`` is called at
    every record (return True to stop), ``progress`` shows a tqdm progress bar (default: only on a
    terminal or in a notebook; ``False`` silences it). Ctrl-C interrupts between (and inside) core calls with KeyboardInterrupt.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm: expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    if not isinstance(model, RCMDP):
        raise TypeError(f"model: expected an rcmdp.RCMDP, got {type(model).__name__}")
    check_seed(seed)
    target = model
    if shaping is not None:
        V, form = shaping if isinstance(shaping, tuple) else (shaping, "potential")
        target = shape(model, V, form=form)
    hp = dict(hyperparameters)
    hp.setdefault("label", algorithm)
    if shaping is not None and algorithm != "lrcpg":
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


__all__ = ["ALGORITHMS", "Schedule", "TrainResult", "Units", "epirc", "lrcpg", "rcac", "rcpg", "train"]
