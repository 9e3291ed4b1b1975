"""Altman's occupancy LP (``solve_constrained(method="lp")``) at growing sizes, HiGHS through
scipy. One case per call, since the large ones take a quarter of an hour:

    python benches/bench_lp.py random 2000 highs-ipm      # random_cmdp(2000, 4, sparse=True)
    python benches/bench_lp.py navigation 50 highs        # navigation 50 x 50, beta active

Prints the LP's size, HiGHS' status and the wall time (results: benches/RESULTS.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from rcmdp.constrained import betas, constraint_keys, expected_rewards, flow_matrix
from rcmdp.domains import navigation, random_cmdp
from rcmdp.experiments.protocol import active_beta


def model_of(kind: str, size: int):
    if kind == "random":
        return random_cmdp(size, 4, sparse=True, seed=0)
    m = navigation(n=size, slip=0.1, hazard_fraction=0.2, gamma=0.95, seed=0)
    return m.replace(beta=active_beta(m))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["random", "navigation"])
    ap.add_argument("size", type=int, help="states (random) or grid side (navigation)")
    ap.add_argument("method", nargs="?", default="highs", help="scipy linprog method")
    args = ap.parse_args()
    m = model_of(args.kind, args.size)
    r = expected_rewards(m, "r").ravel()
    D = np.stack([expected_rewards(m, key).ravel() for key in constraint_keys(m)])
    flow = flow_matrix(m)
    print(f"{args.kind} {args.size}: S A = {flow.shape[1]}, nnz = {flow.nnz}", flush=True)
    t0 = time.perf_counter()
    res = linprog(-r, A_ub=sp.csr_array(-D), b_ub=-betas(m), A_eq=flow, b_eq=m.p0,
                  bounds=(0, None), method=args.method)  # fmt: skip
    value = -res.fun if res.fun is not None else float("nan")
    print(f"{args.method}: status {res.status} ({res.message}), value {value:.6f}, "
          f"{time.perf_counter() - t0:.1f} s")  # fmt: skip


if __name__ == "__main__":
    main()
