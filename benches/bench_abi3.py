"""Stable-ABI (abi3) build against the per-version build, in one process, calls interleaved.

    maturin build --release -o WHEELS_CP        # pyo3 without the abi3 feature
    maturin build --release -o WHEELS_ABI3      # pyo3 feature abi3-py39 (rust/py/Cargo.toml)
    pip install --no-deps --target SITE_CP WHEELS_CP/*.whl    # and the same for SITE_ABI3
    python benches/bench_abi3.py SITE_CP/rcmdp/_core.cpython-*.so SITE_ABI3/rcmdp/_core.abi3.so

Both compiled modules are loaded side by side (under different names) and every measurement
alternates between them, A B B A A B ..., so that the load of a shared machine falls on both
alike and neither always runs second (each module has its own thread pool, whose threads spin
for a while after a call and slow down the other module's next tiny call); the figure to read
is the median of the per-pair ratios B / A. The calls: the dense
robust sweep of ``bench_python.py --only sweep`` (S = 2000, A = 8, budget 0.1), a robust VI solve
of a sparse model (S = 20,000, A = 4, 10 successors), and three tiny calls where only the binding's
own cost (argument conversion, GIL, result arrays) shows.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import statistics
import time

import numpy as np
import scipy.sparse as sp

from rcmdp._convert import _kernel, _reward


def load(path: str, name: str):
    """The compiled module at ``path`` under the name ``name._core`` (its init is PyInit__core)."""
    loader = importlib.machinery.ExtensionFileLoader(f"{name}._core", path)
    spec = importlib.util.spec_from_file_location(f"{name}._core", path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def core_model(core, P, r, gamma, budget):
    """``core.Model`` exactly as :class:`rcmdp.RCMDP` builds it (same validated arrays)."""
    S, A, data, indptr, indices, csr = _kernel(P)
    r_flat, r_kind = _reward(r, "r", S, A, csr)
    return core.Model(S, A, data, indptr, indices, r_flat, r_kind, None, "sa", budget, gamma,
                      "simplex", None, None)  # fmt: skip


def calls(cores):
    """name -> [a callable per build]; each callable is one timed unit."""
    rng = np.random.default_rng(1)
    S, A = 2000, 8
    P = rng.random((S, A, S))
    P /= P.sum(axis=2, keepdims=True)
    R, v = rng.random((S, A)), rng.random(S)
    dense = [core_model(c, P, R, 0.95, 0.1) for c in cores]
    rows, succ = 20_000 * 4, 10
    cols = np.sort(rng.integers(0, 20_000, (rows, succ)), axis=1).ravel()
    data = rng.random((rows, succ))
    data /= data.sum(axis=1, keepdims=True)
    Psp = sp.csr_array((data.ravel(), cols, np.arange(0, rows * succ + 1, succ)),
                       shape=(rows, 20_000))  # fmt: skip
    Psp.sum_duplicates()
    sparse = [core_model(c, Psp, rng.random((20_000, 4)), 0.99, 0.1) for c in cores]
    small_P = rng.dirichlet(np.ones(4), size=(4, 2))
    small = [core_model(c, small_P, rng.random((4, 2)), 0.9, 0.1) for c in cores]
    v4, pbar, z = rng.random(4), rng.dirichlet(np.ones(4)), rng.random(4)
    policy = np.zeros(4, dtype=np.uint32)

    def repeated(f, n):
        return lambda: [f() for _ in range(n)]

    return {
        "dense robust sweep (S=2000, A=8)": [lambda m=m: m.bellman(v, 1.0, 0.0, None)
                                             for m in dense],
        "sparse robust VI solve (S=20000)": [
            lambda m=m: m.solve(1.0, 0.0, 1e-6, "vi", None, None) for m in sparse],
        "tiny bellman (S=4), per 1000 calls": [
            repeated(lambda m=m: m.bellman(v4, 1.0, 0.0, None), 1000) for m in small],
        "tiny evaluate (S=4), per 1000 calls": [
            repeated(lambda m=m: m.evaluate(policy, 1.0, 0.0, 1e-10, None, None, None), 1000)
            for m in small],
        "worst_case_l1 (S=4), per 1000 calls": [
            repeated(lambda c=c: c.worst_case_l1(pbar, z, 0.1, None), 1000) for c in cores],
    }  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a", help="the per-version build's _core .so (the reference)")
    parser.add_argument("b", help="the abi3 build's _core .so")
    parser.add_argument("--pairs", type=int, default=15, help="A/B pairs per call")
    args = parser.parse_args()
    cores = [load(args.a, "build_a"), load(args.b, "build_b")]
    print(f"A = {args.a}\nB = {args.b}")
    for name, (fa, fb) in calls(cores).items():
        fa(), fb()  # warm up
        ta, tb = [], []
        for i in range(args.pairs):
            order = ((fa, ta), (fb, tb)) if i % 2 == 0 else ((fb, tb), (fa, ta))
            for f, out in order:
                t0 = time.perf_counter()
                f()
                out.append(time.perf_counter() - t0)
        ratio = statistics.median(b / a for a, b in zip(ta, tb))
        print(f"{name:<38} A {statistics.median(ta) * 1e3:9.3f} ms  B "
              f"{statistics.median(tb) * 1e3:9.3f} ms  median ratio B/A {ratio:.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
