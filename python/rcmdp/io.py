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

import os
import pickle
import zipfile

import numpy as np
import scipy.sparse as sp

FORMAT_VERSION = 1
#: Sparse index arrays are stored in the model's own dtype, one of these.
INDEX_DTYPES = (np.dtype(np.int32), np.dtype(np.int64))


def _reward_arrays(name, flat, kind, model, nnz):
    """``{name: array, name_kind: kind}`` in the file's layout (see the module table)."""
    S, A = model.n_states, model.n_actions
    if kind == "sa":
        arr = flat.reshape(S, A)
    else:
        arr = flat.reshape(S, A, S) if model._csr is None else flat.reshape(nnz)
    return {name: arr, f"{name}_kind": np.array(kind)}


def save(model, path) -> None:
    """Write ``model`` (an :class:`rcmdp.RCMDP`) to the ``.npz`` file ``path`` (format above)."""
    from .model import RCMDP

    if not isinstance(model, RCMDP):
        raise TypeError(f"model: expected an RCMDP, got {type(model).__name__}")
    S, A = model.n_states, model.n_actions
    out = {
        "rcmdp_format": np.int64(FORMAT_VERSION),
        "layout": np.array("dense" if model._csr is None else "sparse"),
        "n_states": np.int64(S),
        "n_actions": np.int64(A),
        "gamma": np.float64(model.gamma),
        "beta": np.float64(model.beta),
        "support": np.array(model.support),
        "p0": model.p0,
        "budget": (
            np.float64(model.budget)
            if np.ndim(model.budget) == 0
            else np.asarray(model.budget_array())
        ),
    }
    nnz = model._p_flat.size
    if model._csr is None:
        out["P"] = model._p_flat.reshape(S, A, S)
    else:
        out["P_data"] = model._p_flat
        out["P_indices"] = model._csr.indices
        out["P_indptr"] = model._csr.indptr
    out.update(_reward_arrays("r", model._r, model._r_kind, model, nnz))
    if model._d_vector:
        out["n_constraints"] = np.int64(model.n_constraints)
        out["beta"] = np.asarray(model.beta, dtype=np.float64)
        for k, (flat, kind) in enumerate(model._ds):
            out.update(_reward_arrays(f"d{k}", flat, kind, model, nnz))
    elif model._d is not None:
        out.update(_reward_arrays("d", model._d, model._d_kind, model, nnz))
    for name in ("shaping_r", "shaping_d"):
        spec = getattr(model, name, None)
        if spec is not None:
            out[f"{name}_phi"] = np.asarray(spec[0], dtype=np.float64)
            out[f"{name}_next"] = np.float64(spec[1])
    if model.ambiguity != "l1":
        out["ambiguity"] = np.array(model.ambiguity)
    if model.rectangular != "sa":
        out["rectangular"] = np.array(model.rectangular)
    if model._set_weights is not None:
        w = model._set_weights
        out["weights"] = w.reshape(S, A, S) if model._csr is None and w.size != S else w
    if model._bounds is not None:
        for name, flat in zip(("bounds_lower", "bounds_upper"), model._bounds):
            out[name] = flat.reshape(S, A, S) if model._csr is None else flat
    with open(_path(path), "wb") as f:
        np.savez_compressed(f, **out)


def _path(path):
    try:
        return os.fspath(path)
    except TypeError:
        raise TypeError(f"path: expected a file path (str or os.PathLike), got {path!r}") from None


def _read(path) -> dict:
    """All arrays of the archive at ``path`` (ValueError if it is not a pickle-free ``.npz``)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such model file")
    if not os.path.isfile(path) or not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not an rcmdp model file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as archive:
            return {key: archive[key] for key in archive.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as exc:
        raise ValueError(f"{path}: not an rcmdp model file ({exc})") from None


def _check(path, data: dict, key: str, dtype, shapes=None) -> np.ndarray:
    """``data[key]``, checked to exist with ``dtype`` (``str``: unicode) and one of ``shapes``."""
    if key not in data:
        raise ValueError(f"{path}: not a complete rcmdp model file (missing key {key!r})")
    arr = data[key]
    allowed = dtype if isinstance(dtype, tuple) else (dtype,)
    if (arr.dtype.kind != "U") if dtype is str else (arr.dtype not in allowed):
        expected = "str" if dtype is str else " or ".join(str(np.dtype(t)) for t in allowed)
        raise ValueError(f"{path}: key {key!r} has dtype {arr.dtype}, expected {expected}")
    if shapes is not None and arr.shape not in shapes:
        expected = " or ".join(map(str, shapes))
        raise ValueError(f"{path}: key {key!r} has shape {arr.shape}, expected {expected}")
    return arr


def _scalar(path, data, key, dtype):
    value = _check(path, data, key, dtype, [()])[()]
    return str(value) if dtype is str else value.item()


def _reward(path, data, name, S, A, csr, nnz, required=True):
    """The constructor argument for ``r`` / ``d`` (None when ``d`` is absent)."""
    if not required and name not in data and f"{name}_kind" not in data:
        return None
    kind = _scalar(path, data, f"{name}_kind", str)
    if kind == "sa":
        return _check(path, data, name, np.float64, [(S, A)])
    if kind != "transition":
        raise ValueError(f"{path}: key '{name}_kind' is {kind!r}, expected 'sa' or 'transition'")
    if csr is None:
        return _check(path, data, name, np.float64, [(S, A, S)])
    values = _check(path, data, name, np.float64, [(nnz,)])
    return sp.csr_array((values, csr.indices, csr.indptr), shape=csr.shape)


def _kernel(path, data, S, A):
    """``(P, csr or None, nnz)`` from the file's dense or sparse layout."""
    layout = _scalar(path, data, "layout", str)
    if layout == "dense":
        return _check(path, data, "P", np.float64, [(S, A, S)]), None, S * A * S
    if layout != "sparse":
        raise ValueError(f"{path}: key 'layout' is {layout!r}, expected 'dense' or 'sparse'")
    indptr = _check(path, data, "P_indptr", INDEX_DTYPES, [(S * A + 1,)])
    if indptr[0] != 0 or np.any(np.diff(indptr) < 0):
        raise ValueError(f"{path}: key 'P_indptr' is not a CSR row pointer (0, nondecreasing)")
    nnz = int(indptr[-1])
    values = _check(path, data, "P_data", np.float64, [(nnz,)])
    indices = _check(path, data, "P_indices", INDEX_DTYPES, [(nnz,)])
    if nnz and (indices.min() < 0 or indices.max() >= S):
        raise ValueError(f"{path}: key 'P_indices' has a state outside 0..{S - 1}")
    csr = sp.csr_array((values, indices, indptr), shape=(S * A, S))
    return csr, csr, nnz


KNOWN_KEYS = frozenset(
    "rcmdp_format layout n_states n_actions gamma beta support p0 budget P P_data P_indices "
    "P_indptr r r_kind d d_kind shaping_r_phi shaping_r_next shaping_d_phi shaping_d_next "
    "n_constraints ambiguity weights rectangular bounds_lower bounds_upper".split()
)


def _is_constraint_key(key: str) -> bool:
    """``d0``, ``d0_kind``, ``d1``, ...: the constraints of a model given several."""
    name = key[:-5] if key.endswith("_kind") else key
    return name[:1] == "d" and name[1:].isdigit()


def load(path):
    """Read the :class:`rcmdp.RCMDP` that :func:`save` wrote to ``path`` (format above)."""
    from .model import RCMDP

    path = _path(path)
    data = _read(path)
    if "rcmdp_format" not in data:
        raise ValueError(f"{path}: not an rcmdp model file (no 'rcmdp_format' key)")
    version = _scalar(path, data, "rcmdp_format", np.int64)
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{path}: rcmdp model format version {version}; this rcmdp reads version "
            f"{FORMAT_VERSION}"
        )
    unknown = sorted(k for k in set(data) - KNOWN_KEYS if not _is_constraint_key(k))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown} (written by a newer rcmdp?)")
    S, A = _scalar(path, data, "n_states", np.int64), _scalar(path, data, "n_actions", np.int64)
    if S < 1 or A < 1:
        raise ValueError(f"{path}: n_states = {S} and n_actions = {A}, expected >= 1")
    P, csr, nnz = _kernel(path, data, S, A)
    rectangular = _scalar(path, data, "rectangular", str) if "rectangular" in data else "sa"
    budget_shape = (S,) if rectangular == "s" else (S, A)
    budget = _check(path, data, "budget", np.float64, [(), budget_shape])
    if "n_constraints" in data:
        K = _scalar(path, data, "n_constraints", np.int64)
        if K < 1:
            raise ValueError(f"{path}: n_constraints = {K}, expected >= 1")
        d = [_reward(path, data, f"d{k}", S, A, csr, nnz) for k in range(K)]
        beta = _check(path, data, "beta", np.float64, [(K,)])
    else:
        d = _reward(path, data, "d", S, A, csr, nnz, required=False)
        beta = _scalar(path, data, "beta", np.float64)
    kwargs = dict(
        d=d,
        beta=beta,
        p0=_check(path, data, "p0", np.float64, [(S,)]),
        support=_scalar(path, data, "support", str),
    )
    for name in ("shaping_r", "shaping_d"):
        if f"{name}_phi" in data or f"{name}_next" in data:
            phi = _check(path, data, f"{name}_phi", np.float64, [(S,)])
            kwargs[name] = (phi, _scalar(path, data, f"{name}_next", np.float64))
    if "ambiguity" in data:
        kwargs["ambiguity"] = _scalar(path, data, "ambiguity", str)
    kwargs["rectangular"] = rectangular
    if "weights" in data:
        shapes = [(S,), (S, A, S)] if csr is None else [(nnz,)]
        w = _check(path, data, "weights", np.float64, shapes)
        kwargs["weights"] = w if csr is None else sp.csr_array((w, csr.indices, csr.indptr), shape=csr.shape)
    if "bounds_lower" in data or "bounds_upper" in data:
        shape = [(S, A, S) if csr is None else (nnz,)]
        kwargs["bounds"] = tuple(
            _check(path, data, name, np.float64, shape) for name in ("bounds_lower", "bounds_upper")
        )
    r = _reward(path, data, "r", S, A, csr, nnz)
    gamma = _scalar(path, data, "gamma", np.float64)
    try:
        return RCMDP(P, r, gamma, budget.item() if budget.ndim == 0 else budget, **kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: invalid model data ({exc})") from None
