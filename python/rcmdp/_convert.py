"""Conversion of the user's arrays into the flat, validated layouts the core borrows.

Dense ``P`` is viewed flat; sparse ``P`` is canonicalised once (CSR, sorted, duplicates summed) on a
copy. Rewards are brought into the kernel's layout; budgets become a float or a flat (S*A,) array.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ._validate import check_finite, finite_scalar, float_array, real_scalar


def _canonical_csr(P, name: str) -> sp.csr_array:
    """CSR float64 with sorted, unique indices; copies before any in-place canonicalisation."""
    if P.dtype != np.float64:
        raise TypeError(f"{name}: expected float64 entries, got dtype {P.dtype}")
    csr = sp.csr_array(P)
    if csr is P or not csr.has_canonical_format:
        csr = csr.copy()
        csr.sum_duplicates()
        csr.sort_indices()
    return csr


def kernel_arrays(P):
    """(S, A, flat data, indptr, indices, csr or None) from dense or sparse P."""
    if sp.issparse(P):
        csr = _canonical_csr(P, "P")
        n_rows, n_states = csr.shape
        if n_states == 0 or n_rows == 0 or n_rows % n_states:
            raise ValueError(f"P: a sparse P must have shape (S*A, S), got {csr.shape}")
        indptr = csr.indptr.astype(np.uint64)
        # int32 indices are reinterpreted in place (they are >= 0); int64 ones are narrowed.
        idx = csr.indices
        indices = idx.view(np.uint32) if idx.dtype == np.int32 else idx.astype(np.uint32)
        data = np.ascontiguousarray(csr.data)
        return n_states, n_rows // n_states, data, indptr, indices, csr
    if hasattr(P, "dtype") and not isinstance(P, np.ndarray):
        raise TypeError(
            f"P: expected a numpy array or a scipy.sparse matrix, got {type(P).__name__}"
        )
    if isinstance(P, np.ndarray) and P.ndim == 2 and P.shape[1] and P.shape[0] % P.shape[1] == 0:
        # (S*A, S) is the sparse layout; a dense one given so is most likely meant as such
        S, A = P.shape[1], P.shape[0] // P.shape[1]
        raise ValueError(
            f"P: expected a dense (S, A, S) array, got shape {P.shape}, the (S*A, S) layout of "
            f"a scipy.sparse matrix; pass P.reshape({S}, {A}, {S}) or scipy.sparse.csr_array(P)"
        )
    dense = float_array(P, "P", ndim=(3,))
    n_states, n_actions, n_next = dense.shape
    if n_states == 0 or n_actions == 0 or n_next != n_states:
        raise ValueError(f"P: expected shape (S, A, S) with S, A >= 1, got {dense.shape}")
    return n_states, n_actions, dense.reshape(-1), None, None, None


#: A dense P with at least this many states whose nonzeros (with those of the per-transition
#: rewards) fill at most ``PATTERN_SHARE`` of its ``S*A*S`` entries is swept as that sparse
#: pattern (:func:`dense_pattern`); ``PATTERN_SHARE_TRANSITION`` where a reward is per
#: transition (the dense rows then sort all S states each). The crossover is measured in
#: benches/RESULTS.md (Issue 34).
PATTERN_MIN_STATES = 64
PATTERN_SHARE = 1 / 32
PATTERN_SHARE_TRANSITION = 1 / 2


def dense_pattern(p_flat, n_states: int, n_actions: int, transition, support: str,
                  ambiguity: str, weights, bounds):  # fmt: skip
    """``(data, indptr, indices, positions)``: the CSR under which a dense P is swept as a
    sparse one, the same model; None where the dense path stays (a dense enough P, or a set
    that the sparse layout cannot hold exactly).

    ``transition`` lists the per-transition rewards (flat ``S*A*S``) of ``r`` and every ``d``;
    ``positions`` are the stored entries' flat positions in the dense layout, in CSR order.

    * Simplex support: nature may move mass to any state, and on a sparse P the transitions
      off the pattern earn 0. The pattern holds P's nonzeros and those of every
      per-transition reward (stored with ``pbar = 0``), so that every transition off it earns
      0 as in the dense model. L2, and weighted L1 with weights per transition, keep the
      dense path (no sparse row holds what lies off its pattern); weighted L1 with one weight
      per next state keeps them for the states off the pattern. Explicit bounds add the
      entries where ``upper > 0`` (no other state can receive mass), and the core then reads
      the pattern in nominal support.
    * Nominal support: a sparse P's stored entries, explicit zeros included, are the support,
      so the pattern is P's nonzeros alone, and a reward that is nonzero off them keeps the
      dense path (the sampler would read 0 there).
    """
    S = n_states
    if S < PATTERN_MIN_STATES:
        return None
    simplex = support == "simplex"
    if simplex and (ambiguity == "l2" or (ambiguity == "l1w" and weights.size != S)):
        return None
    limit = (PATTERN_SHARE_TRANSITION if transition else PATTERN_SHARE) * p_flat.size
    mask = p_flat != 0
    if np.count_nonzero(mask) > limit:
        return None
    extra = [x != 0 for x in transition]
    if simplex and bounds is not None:
        extra.append(bounds[1] > 0)
    for more in extra:
        if not simplex and np.any(more & ~mask):
            return None
        mask |= more
    pos = np.flatnonzero(mask)
    if pos.size > limit:
        return None
    rows, cols = np.divmod(pos, S)
    indptr = np.zeros(S * n_actions + 1, dtype=np.uint64)
    np.cumsum(np.bincount(rows, minlength=S * n_actions), out=indptr[1:])
    return p_flat[pos], indptr, cols.astype(np.uint32), pos


def on_pattern(flat, kind: str, pattern):
    """A flat array of the dense layout (``"transition"``: ``S*A*S``) on a pattern's entries;
    per-pair arrays (``"sa"``), None, and every array without a pattern as they are."""
    if pattern is None or flat is None or kind != "transition":
        return flat
    return np.ascontiguousarray(flat[pattern[3]])


def reward_arrays(x, name: str, n_states: int, n_actions: int, csr):
    """(flat float64 array, 'sa' | 'transition') in the kernel's layout."""
    if sp.issparse(x):
        if csr is None:
            raise TypeError(f"{name}: a sparse {name} needs a sparse P")
        if x.shape != csr.shape:
            raise ValueError(f"{name}: expected shape {csr.shape} (P's), got {x.shape}")
        xc = _canonical_csr(x, name)
        rows = np.repeat(np.arange(csr.shape[0]), np.diff(csr.indptr))
        on_pattern = np.asarray(xc[rows, csr.indices]).ravel().astype(np.float64)
        if np.count_nonzero(xc.data) != np.count_nonzero(on_pattern):
            raise ValueError(f"{name}: has nonzero entries outside P's sparsity pattern")
        check_finite(on_pattern, name)
        return np.ascontiguousarray(on_pattern), "transition"
    if np.ndim(x) == 1:
        raise ValueError(
            f"{name}: expected shape ({n_states}, {n_actions}) (per state-action) or "
            f"({n_states}, {n_actions}, {n_states}) (per transition), got {np.shape(x)}; a reward "
            f"per state is {name}[:, None].repeat({n_actions}, axis=1)"
        )
    arr = float_array(x, name, ndim=(2, 3))
    if arr.shape == (n_states, n_actions):
        check_finite(arr, name)
        return arr.reshape(-1), "sa"
    if arr.ndim == 3 and arr.shape == (n_states, n_actions, n_states):
        check_finite(arr, name)
        if csr is not None:
            raise ValueError(
                f"{name}: with a sparse P, pass per-transition rewards as a sparse matrix "
                f"with P's pattern, not a dense (S, A, S) array"
            )
        return arr.reshape(-1), "transition"
    raise ValueError(
        f"{name}: expected shape ({n_states}, {n_actions}) or ({n_states}, {n_actions}, {n_states}), "
        f"got {arr.shape}"
    )


def budget_arg(budget, n_states: int, n_actions: int, rectangular: str = "sa"):
    """A float, or a flat array: (S*A,) for s,a-rectangular sets, (S,) for s-rectangular ones."""
    if np.ndim(budget) == 0:
        psi = real_scalar(budget, "budget")
        if not (psi >= 0 and np.isfinite(psi)):
            raise ValueError(f"budget: expected a finite number >= 0, got {psi}")
        return psi
    arr = float_array(budget, "budget")
    want = (n_states,) if rectangular == "s" else (n_states, n_actions)
    if arr.shape != want:
        per = "one per state, rectangular='s'" if rectangular == "s" else "one per pair"
        raise ValueError(f"budget: expected a float or shape {want} ({per}), got {arr.shape}")
    check_finite(arr, "budget")
    if np.any(arr < 0):
        idx = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise ValueError(f"budget: entry {idx if len(idx) > 1 else idx[0]} is negative ({arr[idx]})")
    return arr.reshape(-1)


def shaping_arg(spec, name: str, n_states: int):
    if spec is None:
        return None
    try:
        phi, nxt = spec
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a pair (phi, next) or None") from None
    phi = float_array(phi, f"{name} potential", shape=(n_states,))
    check_finite(phi, f"{name} potential")
    return phi, finite_scalar(nxt, f"{name} next")


AMBIGUITIES = ("l1", "l1w", "linf", "kl", "kl_penalty", "l2", "burg")
RECTANGULARITIES = ("sa", "s")


def _positive_weights(w: np.ndarray) -> None:
    check_finite(w, "weights")
    if np.any(w <= 0):
        j = int(np.argmin(w))
        raise ValueError(
            f"weights: expected entries > 0 (a zero weight leaves a transition outside the budget, "
            f"so the budget no longer bounds the set); entry {j} is {w.flat[j]}"
        )


def row_weights(weights, ambiguity: str, n: int):
    """Weights of one row for ``worst_case``: ``(n,)`` float64 for ``"l1w"``, None otherwise."""
    if ambiguity != "l1w":
        if weights is not None:
            raise ValueError(f"weights: only ambiguity='l1w' takes weights, got ambiguity={ambiguity!r}")
        return None
    if weights is None:
        raise ValueError("weights: ambiguity='l1w' needs weights of shape (S,)")
    w = float_array(weights, "weights", shape=(n,))
    _positive_weights(w)
    return w


def model_weights(weights, ambiguity: str, n_states: int, n_actions: int, csr,
                  support: str = "nominal"):  # fmt: skip
    """Weighted-L1 weights in the kernel's layout (flat ``S*A*S``, or one per stored entry of a
    sparse P), from ``(S,)`` (per next state), ``(S, A, S)`` (dense P) or a sparse matrix with
    P's pattern; None for the other sets (which take no weights). A dense P keeps ``(S,)``
    weights as they are, and ``(S, A, S)`` weights whose rows are all equal become ``(S,)``:
    the core shares them across rows (and sweeps faster with them). A sparse P in simplex
    support keeps ``(S,)`` weights too (the states off the pattern need theirs)."""
    if ambiguity != "l1w":
        if weights is not None:
            raise ValueError(f"weights: only ambiguity='l1w' takes weights, got ambiguity={ambiguity!r}")
        return None
    if weights is None:
        raise ValueError("weights: ambiguity='l1w' needs weights, (S,) or in P's layout")
    if sp.issparse(weights):
        w, kind = reward_arrays(weights, "weights", n_states, n_actions, csr)
        if kind != "transition":
            raise ValueError("weights: expected a sparse matrix with P's pattern")
    else:
        arr = float_array(weights, "weights", ndim=(1, 3))
        if arr.shape == (n_states,):
            w = arr if csr is None or support == "simplex" else arr[csr.indices]
        elif arr.shape == (n_states, n_actions, n_states) and csr is None:
            flat = arr.reshape(-1, n_states)
            # Rows all equal: the (S,) form, which the core shares across rows (one homotopy
            # per sweep instead of one per row).
            w = flat[0] if np.array_equal(flat, np.broadcast_to(flat[0], flat.shape)) else arr.reshape(-1)
        else:
            shapes = f"({n_states},)" + ("" if csr is not None else f" or {(n_states, n_actions, n_states)}")
            raise ValueError(f"weights: expected shape {shapes} or a sparse matrix with P's pattern, got {arr.shape}")
    w = np.ascontiguousarray(w, dtype=np.float64)
    _positive_weights(w)
    return w


def _bound_array(x, name: str, n_states: int, n_actions: int, csr) -> np.ndarray:
    """One bound in the kernel's layout: (S, A, S) for a dense P; for a sparse P a sparse matrix
    with P's pattern or the (nnz,) values on P's stored entries (in P's CSR order)."""
    if csr is not None:
        if sp.issparse(x):
            return reward_arrays(x, name, n_states, n_actions, csr)[0]
        arr = float_array(x, name, shape=(csr.nnz,))
    else:
        arr = float_array(x, name, shape=(n_states, n_actions, n_states))
    check_finite(arr, name)
    return np.ascontiguousarray(arr.reshape(-1), dtype=np.float64)


def _first_violation(p_flat, lower, upper):
    """The flat index and reason of the first entry outside ``0 <= lower <= P <= upper <= 1``."""
    for bad, why in (
        (lower < 0, "lower < 0"),
        (upper > 1, "upper > 1"),
        (lower > p_flat, "lower > P (P must lie in its interval)"),
        (p_flat > upper, "P > upper (P must lie in its interval)"),
    ):
        if np.any(bad):
            return int(np.argmax(bad)), why
    return None


def model_bounds(bounds, ambiguity: str, rectangular: str, budget, p_flat, n_states, n_actions, csr):
    """Explicit L-infinity bounds ``(lower, upper)`` in the kernel's layout, or None.

    The bounds alone define the set, so the budget must be 0; they are s,a-rectangular."""
    if bounds is None:
        return None
    if ambiguity != "linf":
        raise ValueError(f"bounds: only ambiguity='linf' takes bounds, got ambiguity={ambiguity!r}")
    if rectangular != "sa":
        raise ValueError(
            "bounds: explicit bounds define s,a-rectangular sets; s-rectangular sets "
            "(rectangular='s') take a budget, not bounds"
        )
    if np.any(np.asarray(budget) != 0):
        raise ValueError("bounds: the bounds alone define the set, so the budget is not used: pass budget=0")
    try:
        lower, upper = bounds
    except (TypeError, ValueError):
        raise TypeError("bounds: expected a pair (lower, upper) of arrays in P's layout") from None
    lower = _bound_array(lower, "bounds lower", n_states, n_actions, csr)
    upper = _bound_array(upper, "bounds upper", n_states, n_actions, csr)
    bad = _first_violation(p_flat, lower, upper)
    if bad is not None:
        j, why = bad
        if csr is None:
            where = np.unravel_index(j, (n_states, n_actions, n_states))
        else:
            where = (int(np.searchsorted(csr.indptr, j, side="right")) - 1, int(csr.indices[j]))
        raise ValueError(
            f"bounds: expected 0 <= lower <= P <= upper <= 1; entry {tuple(int(i) for i in where)} "
            f"has {why} (lower {lower[j]}, P {p_flat[j]}, upper {upper[j]})"
        )
    return lower, upper
