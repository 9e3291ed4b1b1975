"""Input checks shared by the public API. Every error names the argument and what was expected."""

from __future__ import annotations

import numbers
import os

import numpy as np

#: More threads than this is a typo, not a request: each one is an OS thread kept in a pool.
MAX_THREADS = 1024


def float_array(x, name: str, shape: tuple | None = None, ndim: tuple | None = None) -> np.ndarray:
    """A C-contiguous float64 array (copied only when `x` is non-contiguous or not an array).

    numpy arrays must already be float64: silently casting integer or float32 models hides
    mistakes, so those raise TypeError. Lists and scalars are converted.
    """
    if isinstance(x, np.ndarray):
        if x.dtype != np.float64:
            raise TypeError(
                f"{name}: expected float64 entries, got dtype {x.dtype} "
                f"(convert with .astype(np.float64))"
            )
    else:
        try:
            x = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name}: expected an array of float64 numbers ({exc})") from None
    if ndim is not None and x.ndim not in ndim:
        raise ValueError(
            f"{name}: expected {' or '.join(f'{d}-D' for d in ndim)}, got shape {x.shape}"
        )
    if shape is not None and x.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {x.shape}")
    return np.ascontiguousarray(x)


def check_finite(x: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(x)):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(x))[0])
        raise ValueError(f"{name}: entry {idx} is not finite ({x[idx]})")


def real_scalar(x, name: str) -> float:
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = x[()]
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name}: expected a real number, got {type(x).__name__}")
    return float(x)


def finite_scalar(x, name: str) -> float:
    value = real_scalar(x, name)
    if not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")
    return value


def gamma_value(gamma) -> float:
    """gamma in [0, 1]; gamma = 1 is only usable with a finite horizon (checked by the solvers)."""
    g = real_scalar(gamma, "gamma")
    if not (0.0 <= g <= 1.0):
        raise ValueError(f"gamma: expected 0 <= gamma <= 1, got {g}")
    return g


def choice(x, name: str, options: tuple) -> str:
    """``x`` if it is one of the strings ``options``. Anything else (a non-string included: a
    numpy array compared with ``in`` would raise numpy's own truth-value error) is a ValueError."""
    if not isinstance(x, str) or x not in options:
        raise ValueError(f"{name}: expected one of {', '.join(map(repr, options))}, got {x!r}")
    return x


def flag(x, name: str) -> bool:
    """True or False (Python or numpy booleans); a 0/1 integer or an array is a TypeError."""
    if not isinstance(x, (bool, np.bool_)):
        raise TypeError(f"{name}: expected True or False, got {x!r}")
    return bool(x)


def memory_bytes() -> int:
    """This machine's physical memory in bytes (2**63 - 1 where the OS does not say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return 2**63 - 1


def fits_in_memory(value, name: str, n_items: int, itemsize: int = 8) -> None:
    """Refuse a size ``value`` of argument ``name`` whose array of ``n_items`` entries of
    ``itemsize`` bytes this machine cannot hold: checked before allocating, because numpy
    raises MemoryError (or, beyond int64, OverflowError), and an over-committing OS may hand
    out a lazily zeroed array that is killed only once touched."""
    n_bytes, available = int(n_items) * itemsize, memory_bytes()
    if n_bytes > available:
        raise ValueError(
            f"{name}: {value} needs an array of {n_bytes:.3g} bytes, more than this "
            f"machine's memory ({available:.3g} bytes)"
        )


def distribution(x, name: str, n: int) -> np.ndarray:
    p = float_array(x, name, shape=(n,))
    check_finite(p, name)
    if np.any(p < 0):
        raise ValueError(f"{name}: entries must be >= 0 (entry {int(np.argmin(p))} is {p.min()})")
    if abs(p.sum() - 1.0) > 1e-9:
        raise ValueError(f"{name}: expected a distribution summing to 1, got sum {p.sum()}")
    return p


def threads_value(threads) -> int | None:
    if threads is None:
        return None
    if isinstance(threads, (bool, np.bool_)) or not isinstance(threads, numbers.Integral):
        raise TypeError(f"threads: expected a positive integer or None, got {threads!r}")
    if not 1 <= threads <= MAX_THREADS:
        raise ValueError(f"threads: expected 1 <= threads <= {MAX_THREADS}, got {threads}")
    return int(threads)


def max_iter_value(max_iter) -> int | None:
    if max_iter is None:
        return None
    if isinstance(max_iter, (bool, np.bool_)) or not isinstance(max_iter, numbers.Integral):
        raise TypeError(f"max_iter: expected a positive integer or None, got {max_iter!r}")
    if not 1 <= max_iter < 2**63:
        raise ValueError(f"max_iter: expected 1 <= max_iter < 2**63, got {max_iter}")
    return int(max_iter)


def tol_value(tol) -> float:
    t = real_scalar(tol, "tol")
    if not (t > 0 and np.isfinite(t)):
        raise ValueError(f"tol: expected a finite number > 0, got {t}")
    return t


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed: expected an integer >= 0, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed}")
    return int(seed)


def check_count(x, name: str, minimum: int = 1) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not minimum <= x < 2**63:
        raise ValueError(f"{name}: expected an integer in [{minimum}, 2**63), got {x!r}")
    return int(x)


def finite_nonnegative(x, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name}: expected a number >= 0, got {x!r}")
    value = float(x)  # an int beyond 2**64 is a valid (huge) number; np.isfinite refuses it
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{name}: expected a finite number >= 0, got {x}")
    return value
