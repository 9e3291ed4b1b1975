"""Altman's occupancy LP (``solve_constrained(method="lp")``) at growing sizes. One case per
call, since a cold LP at S A = 10^5 runs for a quarter of an hour:

    python benches/bench_lp.py random 25000          # random_cmdp(25000, 4, sparse=True)
    python benches/bench_lp.py random 25000 --constraints 2   # two constraints: HiGHS
    python benches/bench_lp.py navigation 158        # navigation 158 x 158, beta binding
    python benches/bench_lp.py navigation 50 --cold highs-ipm   # scipy's HiGHS, cold start

Without ``--cold`` it times ``model.solve_constrained("lp")`` (the multiplier search, then the
parametric walk for one constraint or HiGHS' warm-started simplex for several) and,
separately, the multiplier search alone; ``--cold
METHOD`` solves the same LP with ``scipy.optimize.linprog(method=METHOD)`` from scratch, as
rcmdp did before the warm start. Prints the LP's size, the status, the value and the wall
times (results: benches/RESULTS.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from rcmdp.certify import betas, constraint_keys
from rcmdp.domains import navigation, random_cmdp
from rcmdp.experiments.protocol import active_beta
from rcmdp.occupancy_lp import expected_rewards, flow_matrix


def model_of(kind: str, size: int, constraints: int = 1):
    if kind == "random":
        return random_cmdp(size, 4, sparse=True, n_constraints=constraints,
                           tightness=0.5 if constraints == 1 else 0.3, seed=0)  # fmt: skip
    m = navigation(n=size, slip=0.1, hazard_fraction=0.2, gamma=0.95, seed=0)
    return m.replace(beta=active_beta(m, 0.9))  # nearer the best d: binds despite ties


def cold(m, method: str) -> None:
    r = expected_rewards(m, "r").ravel()
    D = np.stack([expected_rewards(m, key).ravel() for key in constraint_keys(m)])
    t0 = time.perf_counter()
    res = linprog(-r, A_ub=sp.csr_array(-D), b_ub=-betas(m), A_eq=flow_matrix(m), b_eq=m.p0,
                  bounds=(0, None), method=method)  # fmt: skip
    value = -res.fun if res.fun is not None else float("nan")
    print(f"cold {method}: status {res.status} ({res.message}), value {value:.9f}, "
          f"{time.perf_counter() - t0:.1f} s")  # fmt: skip


def warm(m) -> None:
    t0 = time.perf_counter()
    search = m.solve_constrained("lagrangian")
    t1 = time.perf_counter()
    sol = m.solve_constrained("lp")
    t2 = time.perf_counter()
    print(f"multiplier search alone: value {search.value:.9f}, {t1 - t0:.1f} s", flush=True)
    print(f"solve_constrained('lp'): value {sol.value:.9f}, constraints {sol.constraints}, "
          f"beta {sol.beta}, multipliers {sol.multipliers}, gap {sol.gap:.2e}, feasible "
          f"{sol.feasible}, {t2 - t1:.1f} s (search included)", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["random", "navigation"])
    ap.add_argument("size", type=int, help="states (random) or grid side (navigation)")
    ap.add_argument("--cold", metavar="METHOD", help="scipy linprog method, from scratch")
    ap.add_argument("--constraints", type=int, default=1, help="K (random only)")
    args = ap.parse_args()
    m = model_of(args.kind, args.size, args.constraints)
    nnz = flow_matrix(m).nnz
    print(f"{args.kind} {args.size}: S A = {m.n_states * m.n_actions}, nnz = {nnz}", flush=True)
    if args.cold:
        cold(m, args.cold)
    else:
        warm(m)


if __name__ == "__main__":
    main()
