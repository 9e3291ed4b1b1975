"""pymdptoolbox (and mdptoolbox-hiive) arrays to :class:`rcmdp.RCMDP`.

Their conventions, with ``A`` actions and ``S`` states:

* transitions ``P``: a dense ``(A, S, S)`` array (``P[a, s, s']``), or a list / tuple / 1-D object
  array of ``A`` matrices of shape ``(S, S)``, dense or scipy.sparse;
* rewards ``R``: ``(S, A)`` (dense or sparse), ``(S,)`` (state rewards, the same for every
  action), ``(A, S, S)`` (per transition, ``R[a, s, s']``) or a list of ``A`` ``(S, S)`` matrices.

Ours: ``P`` dense ``(S, A, S)`` or sparse ``(S*A, S)`` with row ``s*A + a`` equal to ``P[a][s]``.
Sparse transitions stay sparse (never densified); per-transition rewards with a sparse ``P``
become a sparse matrix with ``P``'s pattern (rewards on transitions of probability 0 are dropped,
as they do not count in pymdptoolbox's expected reward ``sum_s' P R`` either).
"""

from __future__ import annotations

from .._mdptoolbox import mdptoolbox_arrays  # noqa: F401  (the arrays alone, no model)
from ..model import RCMDP


def from_mdptoolbox(P, R, discount, budget=0.0, **kwargs) -> RCMDP:
    """An :class:`rcmdp.RCMDP` from pymdptoolbox's ``(P, R, discount)``.

    Parameters
    ----------
    P : (A, S, S) array, or a sequence of A (S, S) matrices (dense or scipy.sparse)
        Transition probabilities ``P[a][s, s']``. Any sparse matrix makes the model sparse.
    R : (S, A), (S,), (A, S, S) array, or a sequence of A (S, S) matrices
        Rewards (see the module docstring); with a sparse ``P``, per-transition rewards are kept
        on ``P``'s pattern only.
    discount : float in [0, 1)
        The discount factor ``gamma``.
    budget : float or (S, A) array
        L1 radius of the ambiguity sets; 0 (the default) gives their nominal MDP.
    **kwargs
        ``d``, ``beta``, ``p0``, ``support``, passed on to :class:`rcmdp.RCMDP` (in our layout).

    Integer or boolean arrays are converted to float64. With ``budget=0`` the robust solution
    is pymdptoolbox's: ``solve(method="pi")`` matches ``PolicyIteration(P, R, discount)``.
    """
    return RCMDP.from_mdptoolbox(P, R, discount, budget, **kwargs)
