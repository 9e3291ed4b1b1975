"""Process-level behaviour: Ctrl-C during a long solve, thread pools across fork(), threads."""

import multiprocessing as mp
import os
import textwrap
import threading

import numpy as np
import pytest
from conftest import assert_sigint_stops

import rcmdp


def _interruptible(setup: str, call: str) -> str:
    """A script that builds its model (``setup``), prints "ready", runs ``call`` (hours of
    work) and, on KeyboardInterrupt, prints "interrupted" and shows the process still solves."""
    tail = f"""
    print("ready", flush=True)
    try:
        {call}
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        # The process is still usable afterwards.
        small = rcmdp.RCMDP(np.full((2, 1, 2), 0.5), np.ones((2, 1)), 0.9, 0.1)
        print("usable", small.solve(tol=1e-6).converged, flush=True)
        sys.exit(0)
    sys.exit(3)
    """
    return textwrap.dedent(setup) + textwrap.dedent(tail)


LONG_SOLVE = _interruptible(
    """
    import sys, time
    import numpy as np
    import rcmdp
    # A chain: 'stay' earns 0.1, 'right' moves on, the end pays 1. Value information travels one
    # state per improvement (PI) and the chain mixes slowly (VI): both run for hours.
    n = 1500
    P = np.zeros((n, 2, n)); r = np.zeros((n, 2))
    for s in range(n):
        P[s, 0, s] = 1.0; P[s, 1, min(s + 1, n - 1)] = 1.0; r[s, 0] = 0.1
    r[n - 1] = 1.0
    # Every row dense (1e-12 to every state), so that the model stays on the dense path: a
    # P this sparse would otherwise be swept as its sparse pattern, where PI stops early.
    P += 1e-12; P /= P.sum(axis=2, keepdims=True)
    model = rcmdp.RCMDP(P, r, 0.999999, 0.01)
    """,
    'model.solve(method="{method}", tol=1e-9, max_iter=10**9)',
)


@pytest.mark.parametrize("method", ["vi", "pi"])
def test_sigint_stops_a_long_solve_quickly(method):
    assert_sigint_stops(LONG_SOLVE.format(method=method), wait=1.0, usable="usable True")


LONG_EVALUATION = _interruptible(
    """
    import sys
    import numpy as np
    import scipy.sparse as sp
    import rcmdp
    # A fair walk on a ring of 2 x 10^5 states with gamma = 1 - 1e-12: (I - gamma K) is all but
    # singular, and the evaluation's GMRES runs its products for hours in the pool.
    n = 200_000
    s = np.arange(n)
    cols = np.stack([(s - 1) % n, (s + 1) % n], 1).ravel()
    P = sp.csr_matrix((np.full(2 * n, 0.5), (np.repeat(s, 2), cols)), shape=(n, n))
    model = rcmdp.RCMDP(P, np.cos(2 * np.pi * s / n)[:, None], 1 - 1e-12, 0.0)
    """,
    "model.evaluate(np.ones((n, 1)), tol=1e-13, max_iter=10**6)",
)


def test_sigint_stops_a_long_linear_solve_quickly():
    assert_sigint_stops(LONG_EVALUATION, wait=1.0, usable="usable True")


def test_sigint_reaches_a_child_that_inherited_an_ignored_sigint():
    """Started from a background job, the suite's children inherit an ignored SIGINT (Python
    then installs no handler): the Ctrl-C scripts set their handler themselves, so the
    interrupt still stops them, and a child that never answers fails within its timeout."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert_sigint_stops(LONG_SOLVE.format(method="vi"), wait=0.5, usable="usable True")
    finally:
        signal.signal(signal.SIGINT, previous)


def _small_model(seed=0, S=60, A=3):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) ** 3
    P /= P.sum(axis=2, keepdims=True)
    return rcmdp.RCMDP(P, rng.random((S, A)), 0.95, 0.2)


def _solve_in_child(queue):
    queue.put(_small_model().solve(tol=1e-10).v)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_forked_child_can_solve_after_the_parent_used_the_pool():
    expected = _small_model().solve(tol=1e-10).v  # parent starts its thread pool first
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_solve_in_child, args=(queue,))
    child.start()
    got = queue.get(timeout=60)
    child.join(timeout=60)
    assert child.exitcode == 0
    np.testing.assert_array_equal(got, expected)


def test_python_threads_calling_concurrently_get_the_serial_results():
    from rcmdp.sampler import Sampler

    model = _small_model(seed=1, S=120)
    policy = np.zeros(model.n_states, dtype=np.int64)
    sampler = Sampler(model)  # shared by the threads, like the model

    def calls():
        return (
            model.solve(tol=1e-10).v,
            model.evaluate(policy),
            model.solve(method="pi").v,
            sampler.episodes(policy, 50, 200, seed=3).states,
        )

    serial = calls()
    results, errors = [], []

    def work():
        try:
            for _ in range(5):
                results.append(calls())
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors
    assert len(results) == 20
    for got in results:
        for a, b in zip(got, serial):
            np.testing.assert_array_equal(a, b)
