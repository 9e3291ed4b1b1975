"""RCPG's default theta step where its defaults still miss 1% (benches/RESULTS.md, "RCPG's
defaults where they still miss 1%"): the inventory experiment's estimate (seed 1) and
``kitamura_garnet(seed=0)``, 2000 iterations, ``zeta_theta=Schedule(z)`` for a few ``z``.

    python benches/bench_rcpg_step.py            # z = 1 (the default), 3, 10
    python benches/bench_rcpg_step.py --grow     # grow=1 (constant step) against grow=2
                                                 # (default) for pg, rpg, cpg, rcpg on the
                                                 # cases of bench_algorithms --only defaults
    python benches/bench_rcpg_step.py --scenario # rcpg and rpg on kitamura_garnet seeds 0-3:
                                                 # the scenario defaults against the general
                                                 # ones and against smooth=0 alone

The inventory gap is to the better of ``solve_constrained("epigraph")`` and ``"lagrangian"``;
the garnet's to the best of four SLSQP runs of the smooth epigraph programme (the tests'
reference, ``tests/reference.py``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rcmdp
from rcmdp.algorithms._common import Schedule
from rcmdp.domains import kitamura_garnet
from rcmdp.experiments import DOMAINS, protocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import scenario_returns, slsqp_scenario_cmdp  # noqa: E402

STEPS = (1.0, 3.0, 10.0)


def inventory(z: float, grow: float = 2.0) -> str:
    domain = DOMAINS["inventory"]()
    m = protocol.build(domain.name, domain.truth, domain.n_per_pair, domain.delta, 1, 0).estimate
    ref = max(m.solve_constrained("epigraph").value, m.solve_constrained("lagrangian").value)
    res = rcmdp.train(m, "rcpg", iterations=2000, seed=1, progress=False,
                      zeta_theta=Schedule(z), grow=grow)  # fmt: skip
    got = m.robust_return(res.policy, reward="r")
    return f"{100 * (ref - got) / abs(ref):.2f}% below {ref:.2f}, feasible {res.satisfied(m)}"


def garnet(z: float, grow: float = 2.0) -> str:
    m = kitamura_garnet(seed=0)
    ref, _ = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0)
    res = rcmdp.train(m, "rcpg", iterations=2000, seed=0, progress=False,
                      zeta_theta=Schedule(z), grow=grow)  # fmt: skip
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    return f"{100 * (ref - got) / abs(ref):.2f}% below {ref:.2f}, feasible {res.satisfied(m)}"


def grow_table() -> None:
    """Gap to the reference and worst violation, constant against growing step, 2000
    iterations, seed 0, everything else default."""
    import numpy as np
    from bench_algorithms import _default_cases, _problem, _robust_reference

    for name, case in (("inventory", inventory), ("garnet", garnet)):
        for grow in (1.0, 2.0):
            print(f"rcpg, {name}, grow={grow:g}: {case(1.0, grow)}", flush=True)
    print("| problem | algorithm | gap, grow=1 | gap, grow=2 | worst violation, 1 / 2 |")
    print("| --- | --- | --- | --- | --- |")
    for name, model in _default_cases():
        for algorithm in ("pg", "rpg", "cpg", "rcpg"):
            on, ref, constrained = _problem(model, algorithm) if algorithm != "rcpg" else (
                model, _robust_reference(model), True)  # fmt: skip
            cells = []
            for grow in (1.0, 2.0):
                res = rcmdp.train(model, algorithm, iterations=2000, seed=0, progress=False,
                                  grow=grow)  # fmt: skip
                got = on.robust_return(res.policy, reward="r")
                viol = 0.0
                if constrained:
                    d = np.atleast_1d(on.robust_return(res.policy, reward="d"))
                    beta = np.atleast_1d(on.beta)
                    viol = max(0.0, float(np.max((beta - d) / np.abs(beta))))
                cells.append((100 * (ref - got) / abs(ref), 100 * viol))
            print(f"| {name} | {algorithm} | {cells[0][0]:+.3f}% | {cells[1][0]:+.3f}% | "
                  f"{cells[0][1]:.2f}% / {cells[1][1]:.2f}% |", flush=True)  # fmt: skip


#: The general defaults (what a scenario set got before it had its own), and the scenario
#: defaults without the soft minimum.
GENERAL = dict(smooth=0.0, zeta_theta=Schedule(1.0), lam_kp=0.5, grow=2.0)
DANSKIN = dict(smooth=0.0)


def scenario_table(seeds=(0, 1, 2, 3), iterations=2000) -> None:
    """Gap to the best of four SLSQP runs (constrained for rcpg, unconstrained for rpg),
    feasibility and wall time, three settings side by side, seed 0 of the algorithm."""
    import numpy as np

    print("| garnet seed | algorithm | general defaults | scenario defaults, smooth=0 | "
          "scenario defaults |")  # fmt: skip
    print("| --- | --- | --- | --- | --- |")
    for seed in seeds:
        m = kitamura_garnet(seed=seed)
        for algorithm in ("rcpg", "rpg"):
            ds, beta = (m.d, m.beta) if algorithm == "rcpg" else ([], np.zeros(0))
            ref, _ = slsqp_scenario_cmdp(m.Ps, m.r, ds, beta, m.gamma, m.p0)
            cells = []
            for kw in (GENERAL, DANSKIN, {}):
                t0 = time.perf_counter()
                res = rcmdp.train(m, algorithm, iterations=iterations, seed=0, progress=False,
                                  **kw)  # fmt: skip
                wall = time.perf_counter() - t0
                got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
                ok = "" if algorithm == "rpg" or res.satisfied(m) else ", infeasible"
                cells.append(f"{100 * (ref - got) / abs(ref):.2f}%{ok} ({wall:.0f} s)")
            print(f"| {seed} | {algorithm} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grow", action="store_true", help="the grow=1 / grow=2 table")
    ap.add_argument("--scenario", action="store_true", help="the scenario-defaults table")
    args = ap.parse_args()
    if args.grow:
        grow_table()
        return
    if args.scenario:
        scenario_table()
        return
    for z in STEPS:
        for name, case in (("inventory", inventory), ("garnet", garnet)):
            t0 = time.perf_counter()
            print(f"zeta_theta {z:g}, {name}: {case(z)}, {time.perf_counter() - t0:.0f} s",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
