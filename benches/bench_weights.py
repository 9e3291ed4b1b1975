"""Dense weighted-L1 sweeps with (S,) weights, (S, A, S) weights whose rows are all equal
(stored in the (S,) form), and (S, A, S) weights with one entry off (the per-row path).

    python benches/bench_weights.py
"""

from __future__ import annotations

import time

import numpy as np

import rcmdp

S, A, REPEATS = 2000, 8, 5


def models(rng):
    P = rng.random((S, A, S))
    P /= P.sum(-1, keepdims=True)
    r = rng.random((S, A))
    w = rng.choice([0.5, 1.0, 2.0], size=S)
    tiled = np.tile(w, (S, A, 1))
    off = tiled.copy()
    off[-1, -1, 0] *= 1 + 1e-15
    return {
        "(S,) weights": rcmdp.RCMDP(P, r, 0.9, 0.1, ambiguity="l1w", weights=w),
        "(S,A,S) equal rows": rcmdp.RCMDP(P, r, 0.9, 0.1, ambiguity="l1w", weights=tiled),
        "(S,A,S) one entry off": rcmdp.RCMDP(P, r, 0.9, 0.1, ambiguity="l1w", weights=off),
    }


def main() -> None:
    rng = np.random.default_rng(0)
    ms = models(rng)
    v = rng.normal(size=S)
    for _run in range(2):
        for name, m in ms.items():
            m.bellman(v)
            times = []
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                m.bellman(v)
                times.append(time.perf_counter() - t0)
            print(f"{name}: {1e3 * np.median(times):.1f} ms, stored {m._set_weights.shape}",
                  flush=True)  # fmt: skip
    q = [m.q(v) for m in ms.values()]
    print(f"max |q - q(S,)|: equal rows {np.abs(q[1] - q[0]).max():.1e}, "
          f"one entry off {np.abs(q[2] - q[0]).max():.1e}")  # fmt: skip


if __name__ == "__main__":
    main()
