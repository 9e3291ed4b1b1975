"""Command line: ``rcmdp demo``."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def demo(args) -> int:
    """Data-driven robust inventory control: nominal vs robust policies, judged three ways."""
    from .domains import inventory, sample_counts
    from .model import RCMDP

    truth = inventory()
    counts = sample_counts(truth, args.samples, seed=args.seed)
    r = truth.r
    estimate = RCMDP.from_counts(counts, r, truth.gamma, delta=args.delta, support="simplex")
    nominal_model = estimate.with_budget(0.0)
    t0 = time.perf_counter()
    nominal = nominal_model.solve(method="pi")
    robust = estimate.solve(method="pi")
    elapsed = time.perf_counter() - t0
    psi = estimate.budget_array()
    print(
        f"Inventory: S={truth.n_states}, A={truth.n_actions}, gamma={truth.gamma}; "
        f"{args.samples} samples per (s, a), Hoeffding budgets at delta={args.delta} "
        f"(psi mean {psi.mean():.3f})"
    )
    print(f"{'policy':<10}{'estimated model':>18}{'worst case':>14}{'true model':>14}")
    for name, sol in (("nominal", nominal), ("robust", robust)):
        row = [
            nominal_model.robust_return(sol.policy),
            estimate.robust_return(sol.policy),
            truth.robust_return(sol.policy),
        ]
        print(f"{name:<10}" + "".join(f"{x:>{w}.2f}" for x, w in zip(row, (18, 14, 14))))
    print(f"(two solves in {elapsed:.3f} s; the robust return is a lower bound on the true one")
    print(" with probability >= 1 - delta)")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="rcmdp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_demo = sub.add_parser("demo", help="robust vs nominal inventory control from data")
    p_demo.add_argument("--samples", type=int, default=50, help="samples per state-action pair")
    p_demo.add_argument("--delta", type=float, default=0.05, help="confidence level")
    p_demo.add_argument("--seed", type=int, default=0)
    p_demo.set_defaults(func=demo)
    args = parser.parse_args(argv)
    np.set_printoptions(precision=4)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
