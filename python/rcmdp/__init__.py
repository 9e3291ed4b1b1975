"""rcmdp: fast robust and robust-constrained dynamic programming on tabular MDPs.

The first implementation of Russel, Benosman, van Baar, Corcodel, "Lyapunov Robust
Constrained-MDPs: Soft-Constrained Robustly Stable Policy Optimization under Model Uncertainty",
arXiv:2108.02701 (2021): s,a-rectangular L1 ambiguity sets, robust and RCMDP Bellman operators
(``r' = r + lam * d``), certified robust value and policy iteration, on a Rust core.
"""

from . import constrained as _constrained  # noqa: F401  (provides RCMDP.solve_constrained's solver)
from . import lyapunov
from ._convert import AMBIGUITIES, row_weights
from ._core import __version__, get_num_threads
from ._core import set_num_threads as _set_num_threads
from ._core import worst_case as _worst_case
from ._core import worst_case_l1 as _worst_case_l1
from ._validate import float_array, threads_value
from .algorithms import TrainResult, train
from .ambiguity import bayesian_budget, hoeffding_budget
from .certify import ConstrainedSolution, GapWarning, InfeasibleError
from .model import RCMDP, FiniteHorizonSolution, PolicyGradient, Solution
from .scenario import ScenarioRCMDP
from .transitions import counts_from_samples

__all__ = [
    "RCMDP",
    "ScenarioRCMDP",
    "Solution",
    "FiniteHorizonSolution",
    "PolicyGradient",
    "ConstrainedSolution",
    "InfeasibleError",
    "GapWarning",
    "TrainResult",
    "train",
    "lyapunov",
    "hoeffding_budget",
    "counts_from_samples",
    "bayesian_budget",
    "worst_case_l1",
    "worst_case",
    "set_num_threads",
    "get_num_threads",
    "__version__",
]


def worst_case_l1(pbar, z, budget, support=None):
    """Exact ``argmin { p @ z : p in simplex, ||p - pbar||_1 <= budget }``: returns ``(p, value)``.

    ``support``, a boolean mask, restricts where ``p`` may put mass (it must contain every state
    with ``pbar > 0``). Sort-based, O(S log S); ties in ``z`` are broken by index.
    """
    import numpy as np

    from ._validate import real_scalar

    pbar = float_array(pbar, "pbar", ndim=(1,))
    z = float_array(z, "z", ndim=(1,))
    psi = real_scalar(budget, "budget")
    mask = None
    if support is not None:
        mask = np.asarray(support)
        if mask.dtype != np.bool_:
            raise TypeError(f"support: expected a boolean mask, got dtype {mask.dtype}")
        mask = np.ascontiguousarray(mask)
    return _worst_case_l1(pbar, z, psi, mask)


def worst_case(pbar, z, budget, *, ambiguity="l1", weights=None, support=None):
    """Exact ``argmin { p @ z : p in simplex, p in the set around pbar }`` for one row: ``(p, value)``.

    ``ambiguity``: ``"l1"`` (``||p - pbar||_1 <= budget``), ``"l1w"`` (``sum_j weights_j
    |p_j - pbar_j| <= budget``, ``weights`` of shape ``(S,)``, finite and > 0), ``"linf"``
    (``|p_j - pbar_j| <= budget`` for every ``j``), ``"kl"`` (``KL(p || pbar) <= budget``; ``p``
    keeps ``pbar``'s zeros) or ``"kl_penalty"`` (``budget`` a temperature ``tau >= 0``: ``p``
    minimises ``p @ z + tau KL(p || pbar)``, the Gibbs tilt ``p ~ pbar exp(-z / tau)``, and
    ``value`` is that penalised minimum ``-tau log sum_j pbar_j exp(-z_j / tau)``, not ``p @ z``;
    ``tau = 0``: the minimum of ``z`` over ``pbar``'s support), ``"l2"`` (``||p - pbar||_2 <=
    budget``) or ``"burg"`` (``sum_j pbar_j log(pbar_j / p_j) <= budget``, i.e. ``KL(pbar ||
    p)``; ``p`` keeps ``pbar``'s zeros). ``support``, a boolean mask, restricts where ``p`` may put mass (it
    must contain every state with ``pbar > 0``). All exact, without an LP; see
    the user guide (docs/ambiguity-sets.md) for the algorithms.
    """
    import numpy as np

    from ._validate import choice, real_scalar

    ambiguity = choice(ambiguity, "ambiguity", AMBIGUITIES)
    pbar = float_array(pbar, "pbar", ndim=(1,))
    z = float_array(z, "z", ndim=(1,))
    psi = real_scalar(budget, "budget")
    w = row_weights(weights, ambiguity, pbar.shape[0])
    mask = None
    if support is not None:
        mask = np.asarray(support)
        if mask.dtype != np.bool_:
            raise TypeError(f"support: expected a boolean mask, got dtype {mask.dtype}")
        mask = np.ascontiguousarray(mask)
    return _worst_case(pbar, z, psi, ambiguity, w, mask)


def set_num_threads(n: int) -> None:
    """Default number of threads of every later heavy call (``threads=None``)."""
    if n is None:
        raise TypeError("threads: expected a positive integer")
    _set_num_threads(threads_value(n))
