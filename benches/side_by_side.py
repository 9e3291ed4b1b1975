"""Two builds of rcmdp side by side: each measurement in a fresh process, the old build's and
the new build's alternating, so that both see the same machine load.

    python benches/side_by_side.py OLD_PYTHONPATH NEW_PYTHONPATH [--only constrained,sweeps]

``OLD_PYTHONPATH`` / ``NEW_PYTHONPATH``: directories holding an ``rcmdp`` package (e.g. a copy
of a previous build made with ``pip install --no-deps --target DIR .`` from a worktree of that
commit, and ``python`` of this checkout with its compiled module). ``constrained``: the value
and time of ``solve_constrained()`` and of ``train(model, "epirc", iterations=2000, seed=0)``
on every problem of ``bench_algorithms.py --only defaults``; ``sweeps``: dense L1 / KL /
L-infinity sweeps (S = 2000, A = 8), a sparse L1 sweep (2 x 10^5 states) and a navigation
solve, median times in ms.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent


def _child_constrained(name: str, what: str) -> dict:
    import time
    import warnings

    sys.path.insert(0, str(HERE))
    warnings.simplefilter("ignore")
    from bench_algorithms import _default_cases

    import rcmdp

    model = dict(_default_cases())[name]
    t = time.perf_counter()
    if what == "solve":
        value = model.solve_constrained().value
    else:
        res = rcmdp.train(model, "epirc", iterations=2000, seed=0, progress=False)
        value = model.robust_return(res.policy, reward="r")
    return {"value": float(value), "time": time.perf_counter() - t}


def _median_ms(f, n: int) -> float:
    import statistics
    import time

    times = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def _child_sweeps() -> dict:
    import numpy as np
    import scipy.sparse as sp

    import rcmdp
    from rcmdp.domains import navigation

    rng = np.random.default_rng(0)
    S, A = 2000, 8
    P = rng.random((S, A, S))
    P /= P.sum(axis=2, keepdims=True)
    r, v = rng.random((S, A)), rng.random(S)
    out = {}
    for amb in ("l1", "kl", "linf"):
        m = rcmdp.RCMDP(P, r, 0.95, 0.1 if amb == "kl" else 0.2, ambiguity=amb)
        m.bellman(v)
        out[f"dense {amb}"] = _median_ms(lambda m=m: m.bellman(v), 15)
    S2, A2, k = 200_000, 4, 10
    rows = S2 * A2
    idx = rng.integers(0, S2, size=(rows, k))
    data = rng.random((rows, k))
    data /= data.sum(axis=1, keepdims=True)
    Psp = sp.csr_array((data.ravel(), idx.ravel(), np.arange(0, rows * k + 1, k)), shape=(rows, S2))
    Psp.sum_duplicates()
    ms = rcmdp.RCMDP(Psp, rng.random((S2, A2)), 0.95, 0.2)
    v2 = rng.random(S2)
    ms.bellman(v2)
    out["sparse l1"] = _median_ms(lambda: ms.bellman(v2), 7)
    grid = navigation(n=150, gamma=0.99, budget=0.1, seed=0)
    out["navigation 150 solve"] = _median_ms(grid.solve, 3)
    return out


def _run(path: str, *args: str) -> dict:
    env = dict(os.environ, PYTHONPATH=path, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, __file__, "--child", *args], env=env, cwd="/",
                          capture_output=True, text=True, timeout=1800)  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"{path}: {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--only", default="constrained,sweeps")
    args = ap.parse_args()
    parts = args.only.split(",")
    if "constrained" in parts:
        sys.path.insert(0, str(HERE))
        from bench_algorithms import _default_cases

        print("| run | problem | old value (s) | new value (s) | new / old time |")
        print("| --- | --- | --- | --- | --- |")
        for what in ("solve", "train"):
            for name, _ in _default_cases():
                old, new = (_run(p, "constrained", name, what) for p in (args.old, args.new))
                print(f"| {what} | {name} | {old['value']:.6f} ({old['time']:.2f}) | "
                      f"{new['value']:.6f} ({new['time']:.2f}) | "
                      f"{new['time'] / old['time']:.2f} |", flush=True)  # fmt: skip
    if "sweeps" in parts:
        for round_ in (1, 2):
            for tag, path in (("old", args.old), ("new", args.new)):
                cells = ", ".join(f"{k} {v:.2f}" for k, v in _run(path, "sweeps").items())
                print(f"{tag}, run {round_}: {cells} (ms)", flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        kind = sys.argv[2]
        result = _child_constrained(*sys.argv[3:5]) if kind == "constrained" else _child_sweeps()
        print(json.dumps(result))
    else:
        main()
