"""The model archive's arrays and checks (the implementation of :mod:`rcmdp.io`, which
documents the format; this module never builds a model)."""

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
        arr = flat.reshape(nnz) if model.is_sparse else flat.reshape(S, A, S)
    return {name: arr, f"{name}_kind": np.array(kind)}


def model_arrays(model) -> dict:
    """The archive's arrays of ``model`` (an :class:`rcmdp.RCMDP`, read through its public
    names), keyed as in the format table of :mod:`rcmdp.io`."""
    S, A = model.n_states, model.n_actions
    out = {
        "rcmdp_format": np.int64(FORMAT_VERSION),
        "layout": np.array("sparse" if model.is_sparse else "dense"),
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
    P = model.P
    if model.is_sparse:
        nnz = P.data.size
        out["P_data"] = P.data
        out["P_indices"] = P.indices
        out["P_indptr"] = P.indptr
    else:
        nnz = P.size
        out["P"] = P
    out.update(_reward_arrays("r", *model.flat_reward("r"), model, nnz))
    if model.several_constraints:
        out["n_constraints"] = np.int64(model.n_constraints)
        out["beta"] = np.asarray(model.beta, dtype=np.float64)
        for k in range(model.n_constraints):
            out.update(_reward_arrays(f"d{k}", *model.flat_reward(("d", k)), model, nnz))
    elif model.has_constraint:
        out.update(_reward_arrays("d", *model.flat_reward("d"), model, nnz))
    for name in ("shaping_r", "shaping_d"):
        spec = getattr(model, name, None)
        if spec is not None:
            out[f"{name}_phi"] = np.asarray(spec[0], dtype=np.float64)
            out[f"{name}_next"] = np.float64(spec[1])
    if model.ambiguity != "l1":
        out["ambiguity"] = np.array(model.ambiguity)
    if model.rectangular != "sa":
        out["rectangular"] = np.array(model.rectangular)
    w = model.weights_array()
    if w is not None:
        out["weights"] = w.reshape(S, A, S) if not model.is_sparse and w.size != S else w
    bounds = model.bounds_arrays()
    if bounds is not None:
        for name, flat in zip(("bounds_lower", "bounds_upper"), bounds):
            out[name] = flat if model.is_sparse else flat.reshape(S, A, S)
    return out


def write(path, arrays: dict) -> None:
    """``arrays`` as one compressed ``.npz`` archive at exactly ``path``."""
    with open(_path(path), "wb") as f:
        np.savez_compressed(f, **arrays)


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


def read_arguments(path):
    """``(path, (P, r, gamma, budget), kwargs)``: the :class:`rcmdp.RCMDP` arguments of the
    archive at ``path``, every key checked (ValueError naming the path and the key)."""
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
    return path, (P, r, gamma, budget.item() if budget.ndim == 0 else budget), kwargs
