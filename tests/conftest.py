"""Shared random-model generators for the rcmdp test-suite (fixed seeds everywhere)."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import scipy.sparse as sp

sys.path.insert(0, os.path.dirname(__file__))


def random_kernel(rng, S, A, density=1.0):
    """Random (S, A, S) stochastic kernel; each entry kept with prob `density` (at least one
    nonzero per row), rows renormalised."""
    P = rng.dirichlet(np.ones(S), size=(S, A))
    if density < 1.0:
        keep = rng.random((S, A, S)) < density
        forced = rng.integers(0, S, size=(S, A))
        keep[np.arange(S)[:, None], np.arange(A)[None, :], forced] = True
        P = np.where(keep, P, 0.0)
        # make sure a kept entry is not (numerically) zero
        P = np.where(keep, np.maximum(P, 1e-3), 0.0)
        P /= P.sum(axis=2, keepdims=True)
    return P


def random_budget(rng, S, A, kind="mixed"):
    """Scalar or (S, A) budgets including the edge values 0, 2 and > 2."""
    if kind == "scalar":
        return float(rng.uniform(0.0, 2.0))
    choices = np.array([0.0, 1e-12, 0.05, 2.0, 3.0])
    psi = rng.uniform(0.0, 2.0, size=(S, A))
    pick = rng.random((S, A)) < 0.4
    psi[pick] = rng.choice(choices, size=int(pick.sum()))
    return psi


def random_model(rng, S, A, *, density=1.0, reward="sa", with_d=True, budget="mixed"):
    P = random_kernel(rng, S, A, density)
    shape = (S, A) if reward == "sa" else (S, A, S)
    r = rng.uniform(-1.0, 1.0, size=shape)
    d = rng.uniform(-1.0, 1.0, size=shape) if with_d else None
    psi = random_budget(rng, S, A, budget)
    p0 = rng.dirichlet(np.ones(S))
    return {"P": P, "r": r, "d": d, "budget": psi, "p0": p0}


def flat(P):
    S, A, _ = P.shape
    return P.reshape(S * A, S)


def to_sparse(P, fmt="csr_array"):
    """Dense (S, A, S) -> scipy sparse (S*A, S) in the requested container/format. The
    pattern is exactly the nonzeros of P."""
    M = flat(P)
    return {
        "csr_array": sp.csr_array,
        "csr_matrix": sp.csr_matrix,
        "coo_array": sp.coo_array,
        "coo_matrix": sp.coo_matrix,
        "csc_array": sp.csc_array,
        "csc_matrix": sp.csc_matrix,
    }[fmt](M)


def sparse_like(Psp, R):
    """A csr matrix with exactly the pattern of csr `Psp` holding R (S, A, S) on it."""
    Psp = sp.csr_array(Psp)
    S = Psp.shape[1]
    Rf = np.asarray(R).reshape(-1, S)
    rows = np.repeat(np.arange(Psp.shape[0]), np.diff(Psp.indptr))
    data = Rf[rows, Psp.indices]
    return sp.csr_array((data, Psp.indices.copy(), Psp.indptr.copy()), shape=Psp.shape)


def pattern_dense(Psp, S, A):
    """Boolean (S, A, S) array of the STORED entries of a sparse matrix."""
    Psp = sp.csr_array(Psp)
    M = np.zeros((S * A, S), dtype=bool)
    rows = np.repeat(np.arange(Psp.shape[0]), np.diff(Psp.indptr))
    M[rows, Psp.indices] = True
    return M.reshape(S, A, S)


def dense_reward(r, lam=0.0, d=None):
    if d is None:
        return np.asarray(r, float)
    return np.asarray(r, float) + lam * np.asarray(d, float)


def ref_mask(P, support):
    return None if support == "simplex" else (P > 0)


#: The child's own SIGINT handler: a child started where SIGINT is ignored (``nohup``, ``&`` in
#: a script, some CI agents) inherits the ignore, and Python then installs no handler of its own.
SIGINT_HANDLER = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"


def assert_sigint_stops(script: str, wait: float, usable: str) -> None:
    """Run ``script`` (prints "ready", then works; on KeyboardInterrupt prints "interrupted"
    and then a line containing ``usable``), send SIGINT ``wait`` seconds after "ready", and
    check it stops within one second and exits cleanly. The child sets its SIGINT handler
    itself, and every wait on it has a timeout that fails the test with what it printed."""
    import queue
    import signal
    import subprocess
    import threading
    import time

    proc = subprocess.Popen(
        [sys.executable, "-X", "faulthandler", "-c", SIGINT_HANDLER + script],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue = queue.Queue()
    printed: list[str] = []

    def pump():
        for text in proc.stdout:
            lines.put(text.strip())
        lines.put(None)  # end of output

    threading.Thread(target=pump, daemon=True).start()

    def next_line(timeout: float, waiting_for: str):
        try:
            line = lines.get(timeout=timeout)
        except queue.Empty:
            proc.kill()
            _, err = proc.communicate(timeout=10)
            raise AssertionError(
                f"no {waiting_for} from the child within {timeout:g} s; it printed "
                f"{printed!r}, stderr: {err[-2000:]!r}"
            ) from None
        if line is not None:
            printed.append(line)
        return line

    try:
        assert next_line(120, '"ready"') == "ready", printed
        time.sleep(wait)  # well inside the work, which would run for hours
        sent = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        line = next_line(10, "line after SIGINT")
        latency = time.perf_counter() - sent
        rest = []
        while (more := next_line(60, "end of output after the interrupt")) is not None:
            rest.append(more)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    err = proc.stderr.read()
    # The exit status and stderr say how a process that printed nothing more ended.
    why = f"exit status {proc.returncode}, stderr: {err[-2000:]!r}"
    assert line == "interrupted", why
    assert latency < 1.0, f"took {latency:.2f} s to stop"
    assert any(usable in text for text in rest), why
    assert proc.returncode == 0, why


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
