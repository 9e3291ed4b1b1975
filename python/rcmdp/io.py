"""Model files: :func:`save` and :func:`load` (``RCMDP.save`` / ``RCMDP.load``), an exact round trip.

Format (version 1): one ``numpy.savez_compressed`` archive, written to exactly the given path
(no ``.npz`` is appended) and read with ``allow_pickle=False``. Every value is a numpy array;
"str" is a 0-d unicode array, a scalar a 0-d array. ``S`` states, ``A`` actions, ``nnz`` stored
entries of a sparse kernel.

=================  =========  ==================  ============================================
key                dtype      shape               meaning
=================  =========  ==================  ============================================
``rcmdp_format``   int64      ()                  format version, 1
``layout``         str        ()                  ``"dense"`` or ``"sparse"``
``n_states``       int64      ()                  ``S``
``n_actions``      int64      ()                  ``A``
``gamma``          float64    ()                  discount factor
``beta``           float64    ()                  constraint threshold
``support``        str        ()                  ``"simplex"`` or ``"nominal"``
``p0``             float64    (S,)                initial distribution
``budget``         float64    () or (S, A)        L1 radius: a scalar or one per pair
``P``              float64    (S, A, S)           dense layout: the nominal kernel
``P_data``         float64    (nnz,)              sparse layout: canonical CSR of the
``P_indices``      int32/64   (nnz,)              ``(S*A, S)`` kernel (sorted indices, no
``P_indptr``       int32/64   (S*A + 1,)          duplicates, explicit zeros kept; the index
                                                  dtype is the model's own)
``r``              float64    see ``r_kind``      rewards
``r_kind``         str        ()                  ``"sa"``: ``r`` is (S, A); ``"transition"``:
                                                  (S, A, S) (dense) or (nnz,), the values on
                                                  the stored entries of ``P`` in ``P_data``'s
                                                  order (sparse)
``d``, ``d_kind``  as ``r``                       constraint rewards; both absent: no ``d``
``n_constraints``  int64      ()                  optional: K, for a model given several
                                                  constraints (``d`` a list); then ``d0``,
                                                  ``d0_kind``, ... ``d{K-1}`` hold them and
                                                  ``beta`` is (K,)
``shaping_r_phi``  float64    (S,)                optional: potential shaping of ``r`` (the
``shaping_r_next`` float64    ()                  model's ``shaping_r = (phi, next)``)
``shaping_d_phi``, ``shaping_d_next``             the same for ``d``
``ambiguity``      str        ()                  optional: the set (absent: ``"l1"``)
``weights``        float64    (S, A, S) or (nnz,) optional: weighted-L1 weights in P's layout
                              or (S,)             (a dense P given per-next-state weights)
``bounds_lower``,  float64    (S, A, S) or (nnz,) optional, together: explicit L-infinity
``bounds_upper``                                  bounds (``ambiguity="linf"``) in P's layout
``rectangular``    str        ()                  optional: ``"s"`` for s-rectangular sets (then
                                                  ``budget`` is () or (S,); absent: ``"sa"``)
=================  =========  ==================  ============================================

Arrays are the model's own float64 data, so a loaded model has bit-identical ``P``, ``r``,
``d``, ``budget``, ``p0``, the same kinds, sparse pattern (explicit zeros included) and support,
and solves to the same results. Any other file raises ValueError naming the path and what is
wrong (FileNotFoundError for a missing file).
"""

from __future__ import annotations

from ._archive import FORMAT_VERSION, INDEX_DTYPES, KNOWN_KEYS  # noqa: F401  (public names)
from .model import RCMDP


def save(model, path) -> None:
    """Write ``model`` (an :class:`rcmdp.RCMDP`) to the ``.npz`` file ``path`` (format above)."""
    if not isinstance(model, RCMDP):
        raise TypeError(f"model: expected an RCMDP, got {type(model).__name__}")
    model.save(path)


def load(path) -> RCMDP:
    """Read the :class:`rcmdp.RCMDP` that :func:`save` wrote to ``path`` (format above)."""
    return RCMDP.load(path)
