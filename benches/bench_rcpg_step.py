"""RCPG's default theta step where its defaults still miss 1% (benches/RESULTS.md, "RCPG's
defaults where they still miss 1%"): the inventory experiment's estimate (seed 1) and
``kitamura_garnet(seed=0)``, 2000 iterations, ``zeta_theta=Schedule(z)`` for a few ``z``.

    python benches/bench_rcpg_step.py            # z = 1 (the default), 3, 10

The inventory gap is to the better of ``solve_constrained("epigraph")`` and ``"lagrangian"``;
the garnet's to the best of four SLSQP runs of the smooth epigraph programme (the tests'
reference, ``tests/reference.py``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import rcmdp
from rcmdp.algorithms._common import Schedule
from rcmdp.domains import kitamura_garnet
from rcmdp.experiments import DOMAINS, protocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference import scenario_returns, slsqp_scenario_cmdp  # noqa: E402

STEPS = (1.0, 3.0, 10.0)


def inventory(z: float) -> str:
    domain = DOMAINS["inventory"]()
    m = protocol.build(domain.name, domain.truth, domain.n_per_pair, domain.delta, 1, 0).estimate
    ref = max(m.solve_constrained("epigraph").value, m.solve_constrained("lagrangian").value)
    res = rcmdp.train(m, "rcpg", iterations=2000, seed=1, progress=False,
                      zeta_theta=Schedule(z))  # fmt: skip
    got = m.robust_return(res.policy, reward="r")
    return f"{100 * (ref - got) / abs(ref):.2f}% below {ref:.2f}, feasible {res.satisfied(m)}"


def garnet(z: float) -> str:
    m = kitamura_garnet(seed=0)
    ref, _ = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0)
    res = rcmdp.train(m, "rcpg", iterations=2000, seed=0, progress=False,
                      zeta_theta=Schedule(z))  # fmt: skip
    got = scenario_returns(m.Ps, m.r, m.gamma, m.p0, res.policy).min()
    return f"{100 * (ref - got) / abs(ref):.2f}% below {ref:.2f}, feasible {res.satisfied(m)}"


def main() -> None:
    for z in STEPS:
        for name, case in (("inventory", inventory), ("garnet", garnet)):
            t0 = time.perf_counter()
            print(f"zeta_theta {z:g}, {name}: {case(z)}, {time.perf_counter() - t0:.0f} s",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
