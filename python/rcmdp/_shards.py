"""The on-disk format of a sharded model (:mod:`rcmdp.distributed`), and a shard's arrays.

A directory holds ``manifest.json``, ``global.npz`` and one ``shard-KKKK.npz`` per shard
(format ``"rcmdp-shards"``, version 1; docs/distributed.md documents it):

- ``manifest.json``: ``format``, ``version``, ``n_states`` S, ``n_actions`` A, ``gamma``,
  ``support``, ``ambiguity``, ``rectangular``, ``kernel`` (``"dense"`` or ``"sparse"``),
  ``r_kind`` and ``d_kind`` (``"sa"`` or ``"transition"``; ``d_kind`` null without ``d``),
  ``budget`` (a float, or ``"array"``: each shard holds its part), ``beta``, ``weights``
  (null, ``"per_next_state"``: (S,) in ``global.npz``, or ``"per_transition"``: each
  shard's part), ``bounds`` (bool), ``shaping_r`` / ``shaping_d`` (the next-state
  coefficient, or null), and ``shards``: a list of ``{"file", "lo", "hi"}`` in state order.
- ``global.npz``: ``p0`` (S,); ``phi_r`` / ``phi_d`` (S,) with shaping; ``weights`` (S,)
  per next state; for a dense KL model ``hint_rows`` and ``hint_p``, ``hint_budget``: eight
  rows of P that every shard's sweep reads as the whole model's does (KL's shared start).
- ``shard-KKKK.npz``, the rows ``s*A + a`` of the states ``[lo, hi)``, with global column
  indices: ``lo``, ``hi``; P as ``indptr`` (uint64, starting at 0), ``indices`` (uint32),
  ``data`` (sparse) or ``p`` ((hi - lo) * A * S, dense); ``r`` (and ``d``) in P's layout
  (``"sa"``: (hi - lo) * A; ``"transition"``: one per stored entry); ``budget`` ((hi - lo) * A,
  or (hi - lo) for ``rectangular="s"``) when the manifest says ``"array"``; ``weights``,
  ``lower``, ``upper`` on the shard's stored entries, when the model has them.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

FORMAT, VERSION = "rcmdp-shards", 1
MANIFEST, GLOBAL = "manifest.json", "global.npz"


def shard_file(k: int) -> str:
    return f"shard-{k:04d}.npz"


def even_ranges(n_states: int, n_shards: int) -> list[tuple[int, int]]:
    """``n_shards`` contiguous ranges of states, their sizes within one of each other."""
    bounds = [k * n_states // n_shards for k in range(n_shards + 1)]
    return [(bounds[k], bounds[k + 1]) for k in range(n_shards)]


def check_ranges(ranges, n_states: int) -> None:
    """The ranges ``[lo, hi)`` in shard order tile ``[0, S)``; ValueError naming the shard."""
    expect = 0
    for k, (lo, hi) in enumerate(ranges):
        if not (isinstance(lo, (int, np.integer)) and isinstance(hi, (int, np.integer))):
            raise ValueError(f"shard {k}: range bounds must be integers, got ({lo!r}, {hi!r})")
        if not lo < hi:
            raise ValueError(f"shard {k}: empty or reversed range [{lo}, {hi})")
        if hi > n_states:
            raise ValueError(f"shard {k}: range [{lo}, {hi}) reaches past S = {n_states}")
        if lo < expect:
            raise ValueError(
                f"shard {k}: range [{lo}, {hi}) overlaps shard {k - 1} (which ends at {expect})"
            )
        if lo > expect:
            raise ValueError(
                f"shard {k}: range [{lo}, {hi}) leaves states [{expect}, {lo}) in no shard"
            )
        expect = hi
    if expect != n_states:
        raise ValueError(f"shards: states [{expect}, {n_states}) are in no shard")


def _entries(arrays: dict, lo: int, hi: int, n_states: int, n_actions: int) -> slice:
    """The positions of the rows of states ``[lo, hi)`` in P's stored entries."""
    if arrays["kernel"] == "dense":
        return slice(lo * n_actions * n_states, hi * n_actions * n_states)
    indptr = arrays["indptr"]
    return slice(int(indptr[lo * n_actions]), int(indptr[hi * n_actions]))


def cut(arrays: dict, lo: int, hi: int, n_states: int, n_actions: int) -> dict:
    """The shard ``[lo, hi)`` of a whole model's flat arrays (``arrays``: ``kernel``, ``p`` or
    ``indptr`` / ``indices`` / ``data``, ``r``, ``r_kind``, ``d``, ``d_kind``, ``budget``,
    ``rectangular``, ``weights``, ``bounds``), in the shard file's layout."""
    A = n_actions
    ent = _entries(arrays, lo, hi, n_states, A)
    rows = slice(lo * A, hi * A)
    out = {"lo": np.int64(lo), "hi": np.int64(hi)}
    if arrays["kernel"] == "dense":
        out["p"] = arrays["p"][ent]
    else:
        indptr = arrays["indptr"][lo * A : hi * A + 1]
        out["indptr"] = (indptr - indptr[0]).astype(np.uint64)
        out["indices"] = arrays["indices"][ent]
        out["data"] = arrays["p"][ent]
    for name in ("r", "d"):
        if arrays.get(name) is not None:
            out[name] = arrays[name][rows if arrays[name + "_kind"] == "sa" else ent]
    if not isinstance(arrays["budget"], float):
        states = slice(lo, hi) if arrays["rectangular"] == "s" else rows
        out["budget"] = arrays["budget"][states]
    weights = arrays.get("weights")
    if weights is not None and weights.shape[0] != n_states:
        out["weights"] = weights[ent]
    if arrays.get("bounds") is not None:
        out["lower"], out["upper"] = (b[ent] for b in arrays["bounds"])
    return out


def _atomic_savez(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def write(directory, manifest: dict, global_arrays: dict, shards) -> None:
    """Writes the shards (an iterable of :func:`cut` dicts, in state order), ``global.npz``
    and, last, the manifest (so that a directory with a manifest is complete)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    entries = []
    for k, shard in enumerate(shards):
        _atomic_savez(d / shard_file(k), shard)
        entries.append({"file": shard_file(k), "lo": int(shard["lo"]), "hi": int(shard["hi"])})
    _atomic_savez(d / GLOBAL, global_arrays)
    manifest = dict(manifest, format=FORMAT, version=VERSION, shards=entries)
    tmp = d / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, d / MANIFEST)


MANIFEST_KEYS = (
    "n_states", "n_actions", "gamma", "support", "ambiguity", "rectangular", "kernel", "r_kind",
    "d_kind", "budget", "beta", "weights", "bounds", "shaping_r", "shaping_d", "shards",
)  # fmt: skip


def read_manifest(directory) -> tuple[dict, dict]:
    """``(manifest, global arrays)``; ValueError naming the file on anything malformed."""
    d = Path(directory)
    path = d / MANIFEST
    if not path.is_file():
        raise ValueError(f"directory: {d} holds no {MANIFEST} (written by RCMDP.save_shards)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: not an {FORMAT} manifest")
    if manifest.get("version") != VERSION:
        raise ValueError(f"{path}: format version {manifest.get('version')}, expected {VERSION}")
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise ValueError(f"{path}: missing entries {missing}")
    glob = load_npz(d / GLOBAL, "global.npz")
    return manifest, glob


def load_npz(path: Path, what: str) -> dict:
    """Every array of an ``.npz`` file, read in full (its CRCs checked); ValueError naming
    ``what`` when the file is missing or corrupt."""
    if not path.is_file():
        raise ValueError(f"{what}: file {path} is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{what}: file {path} is corrupt ({type(exc).__name__}: {exc})") from None


def _want(arrays: dict, name: str, n: int, dtype, where: str) -> np.ndarray:
    if name not in arrays:
        raise ValueError(f"{where}: no {name!r} array")
    x = np.asarray(arrays[name])
    if x.ndim != 1 or x.shape[0] != n:
        raise ValueError(f"{where}: {name!r} holds {x.size} entries of shape {x.shape}, expected ({n},)")
    if x.dtype != dtype:
        if np.dtype(dtype).kind == "u":
            if x.dtype.kind not in "iu" or (x.size and x.min() < 0):
                raise ValueError(f"{where}: {name!r} must hold non-negative integers")
        elif x.dtype.kind not in "fiu":
            raise ValueError(f"{where}: {name!r} must hold numbers, got dtype {x.dtype}")
    return np.ascontiguousarray(x, dtype=dtype)


def check_shard(k: int, arrays: dict, manifest: dict, lo: int, hi: int) -> dict:
    """A shard's arrays checked against the manifest (shapes, the number of actions, CSR
    structure; rows and values are checked by the core): ValueError naming the shard."""
    S, A = manifest["n_states"], manifest["n_actions"]
    where = f"shard {k} (states [{lo}, {hi}))"
    n = hi - lo
    out = {}
    if manifest["kernel"] == "dense":
        p = np.asarray(arrays.get("p", np.empty(0)))
        if p.size != n * A * S:
            if p.size % (n * S) == 0:
                raise ValueError(
                    f"{where}: P has {p.size // (n * S)} actions a state, the manifest says A = {A}"
                )
            raise ValueError(f"{where}: P holds {p.size} entries, expected (hi - lo) * A * S = {n * A * S}")
        out["p"] = _want(arrays, "p", n * A * S, np.float64, where)
        nnz = n * A * S
    else:
        ip = np.asarray(arrays.get("indptr", np.empty(0)))
        if ip.ndim != 1 or ip.size < 1 or (ip.size - 1) != n * A:
            rows = ip.size - 1
            if rows > 0 and rows % n == 0:
                raise ValueError(
                    f"{where}: P has {rows // n} actions a state, the manifest says A = {A}"
                )
            raise ValueError(f"{where}: P's indptr holds {ip.size} entries, expected (hi - lo) * A + 1 = {n * A + 1}")
        indptr = _want(arrays, "indptr", n * A + 1, np.uint64, where)
        if indptr[0] != 0 or np.any(np.diff(indptr.astype(np.int64)) < 0):
            raise ValueError(f"{where}: P's indptr must start at 0 and be non-decreasing")
        nnz = int(indptr[-1])
        out["indptr"] = indptr
        out["indices"] = _want(arrays, "indices", nnz, np.uint32, where)
        out["data"] = _want(arrays, "data", nnz, np.float64, where)
        big = np.flatnonzero(out["indices"] >= S)
        if big.size:
            e = int(big[0])
            row = int(np.searchsorted(indptr, e, side="right")) - 1
            raise ValueError(
                f"{where}: row (s={lo + row // A}, a={row % A}) references state "
                f"{out['indices'][e]} >= S = {S}"
            )
    for name in ("r", "d"):
        kind = manifest[name + "_kind"]
        if name == "d" and kind is None:
            if "d" in arrays:
                raise ValueError(f"{where}: holds d, the manifest's model has none")
            continue
        out[name] = _want(arrays, name, n * A if kind == "sa" else nnz, np.float64, where)
    if manifest["budget"] == "array":
        out["budget"] = _want(
            arrays, "budget", n if manifest["rectangular"] == "s" else n * A, np.float64, where
        )
    if manifest["weights"] == "per_transition":
        out["weights"] = _want(arrays, "weights", nnz, np.float64, where)
    if manifest["bounds"]:
        out["lower"] = _want(arrays, "lower", nnz, np.float64, where)
        out["upper"] = _want(arrays, "upper", nnz, np.float64, where)
    return out


def block_args(shard: dict, manifest: dict, glob: dict, lo: int, hi: int) -> dict:
    """Keyword arguments of ``rcmdp._core.BlockModel`` for a checked shard: its arrays padded
    to the whole model's layout (rows of other shards empty or zero; see rcmdp_core::block)."""
    S, A = manifest["n_states"], manifest["n_actions"]
    dense = manifest["kernel"] == "dense"
    rows = slice(lo * A, hi * A)

    def pad_sa(x, fill=0.0):
        full = np.full(S * A, fill)
        full[rows] = x
        return full

    def pad_cells(x, fill=0.0):  # dense P's layout
        full = np.full(S * A * S, fill)
        full[lo * A * S : hi * A * S] = x
        return full

    entries = pad_cells if dense else (lambda x, fill=0.0: x)
    if dense:
        p = pad_cells(shard["p"])
        indptr = indices = None
    else:
        nnz = int(shard["indptr"][-1])
        indptr = np.full(S * A + 1, nnz, dtype=np.uint64)
        indptr[: lo * A] = 0
        indptr[lo * A : hi * A + 1] = shard["indptr"]
        p, indices = shard["data"], shard["indices"]
    budget = float(manifest["budget"]) if manifest["budget"] != "array" else None
    if budget is None:
        if manifest["rectangular"] == "s":
            budget = np.zeros(S)
            budget[lo:hi] = shard["budget"]
        else:
            budget = pad_sa(shard["budget"])
    if dense and "hint_rows" in glob:
        for row, prow, psi in zip(glob["hint_rows"], glob["hint_p"], glob["hint_budget"]):
            row = int(row)
            if not lo * A <= row < hi * A:
                p[row * S : (row + 1) * S] = prow
                if isinstance(budget, np.ndarray) and budget.size == S * A:
                    budget[row] = psi

    def reward(name):
        if manifest[name + "_kind"] is None:
            return None, "sa"
        x = shard[name]
        return (pad_sa(x) if manifest[name + "_kind"] == "sa" else entries(x)), manifest[name + "_kind"]

    r, r_kind = reward("r")
    d, d_kind = reward("d")
    weights = None
    if manifest["weights"] == "per_next_state":
        weights = np.ascontiguousarray(glob["weights"], dtype=np.float64)
    elif manifest["weights"] == "per_transition":
        weights = entries(shard["weights"], 1.0)
    bounds = None
    if manifest["bounds"]:
        bounds = (entries(shard["lower"]), entries(shard["upper"]))

    def shaping(name):
        nxt = manifest[name]
        if nxt is None:
            return None
        return (np.ascontiguousarray(glob["phi_" + name[-1]], dtype=np.float64), float(nxt))

    return dict(
        lo=lo, hi=hi, n_states=S, n_actions=A, p=p, indptr=indptr, indices=indices, r=r,
        r_kind=r_kind, d=d, d_kind=d_kind, budget=budget, gamma=float(manifest["gamma"]),
        support=manifest["support"], shaping_r=shaping("shaping_r"),
        shaping_d=shaping("shaping_d"), ambiguity=manifest["ambiguity"], weights=weights,
        rectangular=manifest["rectangular"], bounds=bounds,
    )  # fmt: skip


def hint_rows(n_rows: int) -> np.ndarray:
    """The rows a dense KL sweep samples for its shared start (``Sweep::new``: ``k * rows / 8``)."""
    return np.array([k * n_rows // 8 for k in range(8)], dtype=np.int64)


def shard_ranges(n_states: int, n_shards=None, ranges=None) -> list[tuple[int, int]]:
    """``ranges`` as given (checked to tile ``[0, S)``), or ``n_shards`` even ones."""
    if (n_shards is None) == (ranges is None):
        raise TypeError("n_shards: pass n_shards or ranges (one of them)")
    if ranges is None:
        if isinstance(n_shards, bool) or not isinstance(n_shards, (int, np.integer)):
            raise TypeError(f"n_shards: expected an integer, got {type(n_shards).__name__}")
        if not 1 <= n_shards <= n_states:
            raise ValueError(f"n_shards: expected 1 <= n_shards <= S = {n_states}, got {n_shards}")
        return even_ranges(n_states, int(n_shards))
    if isinstance(ranges, (str, bytes)) or not hasattr(ranges, "__iter__"):
        raise TypeError(f"ranges: expected a list of (lo, hi) pairs, got {type(ranges).__name__}")
    pairs = []
    for item in ranges:
        if isinstance(item, (str, bytes)) or not hasattr(item, "__len__") or len(item) != 2:
            raise TypeError(f"ranges: expected (lo, hi) pairs, got {item!r}")
        lo, hi = item
        if any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) for x in (lo, hi)):
            raise TypeError(f"ranges: range bounds must be integers, got {item!r}")
        pairs.append((int(lo), int(hi)))
    try:
        check_ranges(pairs, n_states)
    except ValueError as exc:
        raise ValueError(f"ranges: {exc}") from None
    return pairs


def check_directory(directory) -> Path:
    """``directory`` as a Path; TypeError naming it unless it is a non-empty path."""
    if not isinstance(directory, (str, os.PathLike)) or str(directory) == "":
        raise TypeError(f"directory: expected a path (str or os.PathLike), got {directory!r}")
    return Path(directory)


def write_model(directory, ranges, arrays: dict, fields: dict) -> None:
    """Writes a whole model's flat ``arrays`` (see :func:`cut`) as shards; ``fields``: the
    manifest's scalars (``n_states``, ``n_actions``, ``gamma``, ``support``, ``ambiguity``,
    ``beta``) and ``p0``, ``shaping_r``, ``shaping_d`` ((phi, next) or None)."""
    S, A = fields["n_states"], fields["n_actions"]
    weights = arrays.get("weights")
    manifest = {
        "n_states": S, "n_actions": A, "gamma": fields["gamma"], "support": fields["support"],
        "ambiguity": fields["ambiguity"], "rectangular": arrays["rectangular"],
        "kernel": arrays["kernel"], "r_kind": arrays["r_kind"],
        "d_kind": arrays["d_kind"] if arrays.get("d") is not None else None,
        "budget": arrays["budget"] if isinstance(arrays["budget"], float) else "array",
        "beta": fields["beta"],
        "weights": None if weights is None else (
            "per_next_state" if weights.shape[0] == S else "per_transition"),
        "bounds": arrays.get("bounds") is not None,
        "shaping_r": None if fields["shaping_r"] is None else float(fields["shaping_r"][1]),
        "shaping_d": None if fields["shaping_d"] is None else float(fields["shaping_d"][1]),
    }  # fmt: skip
    glob = {"p0": np.asarray(fields["p0"], dtype=np.float64)}
    for name in ("shaping_r", "shaping_d"):
        if fields[name] is not None:
            glob["phi_" + name[-1]] = np.asarray(fields[name][0], dtype=np.float64)
    if manifest["weights"] == "per_next_state":
        glob["weights"] = weights
    if arrays["kernel"] == "dense" and fields["ambiguity"] == "kl":
        glob.update(dense_hints(arrays, S, A))
    shards = (cut(arrays, lo, hi, S, A) for lo, hi in ranges)
    write(directory, manifest, glob, shards)


def dense_hints(arrays: dict, n_states: int, n_actions: int) -> dict:
    """The rows of a dense model that a KL sweep samples, with their budgets (see
    :func:`hint_rows`)."""
    rows = hint_rows(n_states * n_actions)
    p = arrays["p"].reshape(-1, n_states)
    budget = arrays["budget"]
    psi = np.full(rows.size, budget) if isinstance(budget, float) else budget[rows]
    return {"hint_rows": rows, "hint_p": p[rows], "hint_budget": np.asarray(psi, dtype=np.float64)}
