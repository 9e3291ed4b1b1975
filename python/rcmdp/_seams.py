"""The one seam where a model's method runs code above it (dependency inversion).

``RCMDP.solve_constrained`` and ``ScenarioRCMDP.solve_constrained`` are methods of the models,
but the constrained solvers are written against the models and sit above them. So the models
call the solver through this slot, which :mod:`rcmdp.constrained` fills when it is imported
(``import rcmdp`` imports it, and every ``rcmdp.*`` import runs ``rcmdp/__init__.py`` first): the
imports run one way, and the models never name the layers above them.
"""

from __future__ import annotations

_constrained_solver = None


def provide_constrained_solver(solve) -> None:
    """Called once by :mod:`rcmdp.constrained` with its ``solve_constrained``."""
    global _constrained_solver
    _constrained_solver = solve


def solve_constrained(model, method, **options):
    """Run the constrained solver that :mod:`rcmdp.constrained` provided on ``model``."""
    if _constrained_solver is None:  # pragma: no cover - rcmdp/__init__ imports the solvers
        raise RuntimeError("solve_constrained: rcmdp.constrained is not imported (import rcmdp)")
    return _constrained_solver(model, method, **options)
