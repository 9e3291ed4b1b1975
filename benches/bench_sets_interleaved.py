"""The sweeps of ``bench_python.py --only sets``, interleaved round by round in one process.

``--only sets`` times each set in its own block of sweeps; on a shared host whose speed drifts
from second to second, the L1 sweep (memory-bound) and the sets' sweeps (compute-bound) can then
be timed at different speeds, and their ratio moves with it. Here every round sweeps each
model once, in a fixed order, and the medians over the rounds give the ratios.

    python benches/bench_sets_interleaved.py [--rounds 30] [--srect] [--dense]

Model: ``random_sparse(10^5, 4, 10)`` (section 3 of bench_python), gamma 0.95, budget 0.1,
support "nominal"; weighted L1 with per-next-state weights from {0.5, 1, 2}. ``--dense``: the
dense model of ``--only sets`` instead (S = 2000, A = 8, uniform rows, support "simplex").
``--srect`` sweeps the s-rectangular models instead (L1 at ``kappa = psi`` and ``kappa = A psi``,
then weighted L1, L-infinity, KL and L2 at ``kappa = psi``), each round beside the s,a L1 sweep;
``--rounds`` applies to both. The s,a sets include the penalised KL nature (``kl_penalty``, its
budget the temperature) and L2.
"""

import argparse
import time

import numpy as np
from bench_python import random_sparse

import rcmdp


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--srect", action="store_true", help="the s-rectangular L1 sweeps")
    parser.add_argument("--dense", action="store_true", help="the dense S = 2000 model")
    args = parser.parse_args()
    if args.dense:
        S, A, support, label = 2000, 8, "simplex", "dense S = 2000"
        rng = np.random.default_rng(1)
        P = rng.random((S, A, S))
        P /= P.sum(axis=2, keepdims=True)
        R = rng.random((S, A))
    else:
        S, A, support, label = 100_000, 4, "nominal", "sparse 10^5"
        P, R = random_sparse(S, A, 10, seed=0)
    w = np.random.default_rng(5).choice([0.5, 1.0, 2.0], size=S)
    v = np.random.default_rng(2).random(S)

    def model(budget, **kw):
        return rcmdp.RCMDP(P, R, 0.95, budget, support=support, **kw)

    if args.srect:
        models = {
            "l1": model(0.1),
            "kappa=psi": model(0.1, rectangular="s"),
            "kappa=A psi": model(A * 0.1, rectangular="s"),
            "s-l1w": model(0.1, ambiguity="l1w", weights=w, rectangular="s"),
            "s-linf": model(0.1, ambiguity="linf", rectangular="s"),
            "s-kl": model(0.1, ambiguity="kl", rectangular="s"),
            "s-l2": model(0.1, ambiguity="l2", rectangular="s"),
        }
    else:
        models = {
            "nominal": model(0.0),
            "l1": model(0.1),
            "l1w": model(0.1, ambiguity="l1w", weights=w),
            "linf": model(0.1, ambiguity="linf"),
            "kl": model(0.1, ambiguity="kl"),
            "kl_penalty": model(0.1, ambiguity="kl_penalty"),
            "l2": model(0.1, ambiguity="l2"),
        }
    times = {name: [] for name in models}
    for model in models.values():
        model.bellman(v)  # warm up
    for _ in range(args.rounds):
        for name, model in models.items():
            t0 = time.perf_counter()
            model.bellman(v)
            times[name].append(time.perf_counter() - t0)
    ms = {name: 1e3 * float(np.median(t)) for name, t in times.items()}
    # The fastest round of each too: on a shared host the least disturbed one.
    fastest = {name: 1e3 * min(t) for name, t in times.items()}
    sweeps = ", ".join(f"{name} {t:.1f} ms" for name, t in ms.items())
    ratios = ", ".join(
        f"{name} {ms[name] / ms['l1']:.2f}x" for name in models if name not in ("nominal", "l1")
    )
    least = ", ".join(
        f"{name} {fastest[name] / fastest['l1']:.2f}x"
        for name in models
        if name not in ("nominal", "l1")
    )
    print(f"[sets interleaved] {label}, median of {args.rounds}: {sweeps}; to L1: {ratios}")
    print(f"[sets interleaved] fastest rounds to L1's fastest: {least}")


if __name__ == "__main__":
    main()
