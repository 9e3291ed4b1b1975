"""Data in the shapes users have: transition tables and logged samples.

A *transition table* has one row per transition ``(s, a, s_next, p, r[, d])`` (the CRAAM
convention; what R and pandas users have): state, action, next state (integers from 0), the
nominal probability ``pbar[s, a, s_next]``, the reward and optionally the constraint reward of
that transition. It is a numpy array of 5 or 6 columns in that order, or anything with named
columns (a pandas DataFrame, a dict of arrays) called ``s, a, s_next, p, r, d`` (CRAAM's
``idstatefrom, idaction, idstateto, probability, reward`` also work; ``columns=`` maps others).

* :func:`from_transitions` (``RCMDP.from_transitions``) builds a model: duplicate
  ``(s, a, s_next)`` rows are merged (probabilities summed, rewards averaged with the
  probabilities as weights, which keeps the expected reward), every pair ``(s, a)`` must have
  rows summing to 1 (within 1e-9), and the kernel is sparse when that takes less memory.
  Rows with ``p = 0`` are kept as explicit zeros: with a sparse kernel they belong to the
  nominal support (``support="nominal"``) and carry their rewards.
* A reward column that is the same on every row of each pair becomes an ``(S, A)`` reward: it
  does not depend on the next state, also where nature moves mass outside the table's rows.
  Otherwise it is per transition, and transitions not in the table earn 0 (as with sparse
  ``P``). ``reward_kind="sa"`` or ``"transition"`` forces either.
* :func:`to_transitions` (``model.to_transitions()``) writes the table back, sorted by
  ``(s, a, s_next)``: the stored entries of a sparse kernel (explicit zeros included), the
  nonzero entries of a dense one (plus the zero-probability transitions whose per-transition
  reward is nonzero). ``from_transitions`` of it rebuilds bit-identical ``P``, ``r``, ``d``
  (pass the model's layout as ``sparse=``); the other arguments (``gamma``, ``budget``, ...)
  are not part of a table.
* :func:`counts_from_samples` counts logged transitions ``(s_t, a_t, s_{t+1})`` into the
  ``counts`` of :meth:`RCMDP.from_counts` (the first step of the paper's data pipeline).

Every bad table raises ValueError naming the column and the (0-based) row.
"""

from __future__ import annotations

from ._tables import (  # noqa: F401  (the public names of rcmdp.transitions)
    ALIASES,
    COLUMNS,
    REWARD_KINDS,
    ROW_SUM_TOL,
    counts_from_samples,
    kernel_from_transitions,
    read_csv,
    to_transitions,
)
from .model import RCMDP


def from_transitions(table, gamma, budget, *, n_states=None, n_actions=None, beta=0.0, p0=None,
                     support="simplex", sparse=None, columns=None, reward_kind="auto") -> RCMDP:  # fmt: skip
    """An :class:`rcmdp.RCMDP` from a transition table ``(s, a, s_next, p, r[, d])``, or the
    path of a CSV file of one (:func:`read_csv`).

    ``n_states`` / ``n_actions`` default to the largest index + 1; ``sparse`` (None: whichever
    takes less memory) picks the kernel's layout; ``gamma``, ``budget``, ``beta``, ``p0`` and
    ``support`` are the model's (see :class:`rcmdp.RCMDP`). See :mod:`rcmdp.transitions`.
    """
    return RCMDP.from_transitions(table, gamma, budget, n_states=n_states, n_actions=n_actions,
                                  beta=beta, p0=p0, support=support, sparse=sparse,
                                  columns=columns, reward_kind=reward_kind)  # fmt: skip
