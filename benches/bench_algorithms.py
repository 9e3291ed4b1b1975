"""Algorithm-quality figures quoted in the README and the closing notes (not speed).

* ``estimators``: RPG on the inventory experiment's data-driven model (seed 0), 1000 iterations,
  with the paper's full-return Monte-Carlo estimator, with reward-to-go and the exact baseline
  (``PG_SETTINGS``), with exact gradients, and with the defaults; robust returns against the
  robust optimum.
* ``lp``: CPG and RCPG with exact gradients and the damped multiplier on the two budget-0
  CMDPs of ``tests/test_train.py``, against Altman's occupancy LP (HiGHS).

* ``defaults``: every algorithm of ``rcmdp.train`` with its DEFAULT hyperparameters on random
  dense and sparse CMDPs (budgets 0 to 0.3, one and two constraints), the constrained inventory
  (the README example) and a navigation grid with an active hazard constraint: the gap of the
  return to the best reference, the worst constraint violation, iterations and wall time, and the
  wall time each run needed to first reach a feasible iterate within 1% of the reference. Each
  algorithm is judged on its own problem: ``pg`` the nominal optimum of ``r``, ``rpg`` the robust
  one, ``cpg`` the nominal CMDP (occupancy LP), ``rcpg``, ``rcac`` and ``epirc`` the robust CMDP
  (the LP at budget 0, else the better of ``solve_constrained("lagrangian")`` and
  ``("epigraph")``), ``lrcpg`` the robust CMDP of its stability constraint.

* ``srect``: as ``defaults``, on s-rectangular instances (``rectangular="s"``: random dense and
  sparse CMDPs, L1 and L-infinity, one and two constraints, the navigation grid), thresholds set
  as :func:`rcmdp.domains.random_cmdp` sets them (:func:`_s_rectangular`).

* ``epigraph``: the constrained solvers with their defaults on Kitamura et al.'s garnets (ICLR
  2025; :func:`rcmdp.domains.kitamura_garnet`, 20 seeds each): one kernel (gamma 0.99, a plain
  CMDP) against the occupancy LP, five kernels (gamma 0.995) against the best of ``--restarts``
  SLSQP runs of the smooth epigraph programme (``tests/reference.py``); ``solve_constrained()``,
  ``solve_constrained("epigraph")`` and ``train(model, "epirc", iterations=2000)``; then the
  random CMDPs of ``defaults`` at budget 0-0.3 against ``"lagrangian"``. Runs on older builds too
  (``PYTHONPATH=...``), for side-by-side tables.

Usage: ``python benches/bench_algorithms.py [--only estimators|lp|defaults|srect|epigraph]
[--family one|five|random] [--seeds N] [--restarts N]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

import rcmdp
from rcmdp.experiments import DOMAINS, protocol
from rcmdp.experiments.comparison import PG_SETTINGS


def estimators():
    domain = DOMAINS["inventory"]()
    setup = protocol.build("inventory", domain.truth, domain.n_per_pair, domain.delta, 0, 0)
    model = setup.estimate
    optimum = float(model.p0 @ model.solve(method="pi").v)
    print(f"inventory estimate (seed 0): robust optimum {optimum:.2f}")
    variants = {
        "paper's full-return estimator, A2 steps": dict(gradient="mc", reward_to_go=False,
                                                         baseline=False),
        "reward-to-go + exact baseline (PG_SETTINGS)": PG_SETTINGS,
        "exact gradient, PG_SETTINGS steps": {**PG_SETTINGS, "gradient": "exact",
                                              "direction": "vanilla"},
        "defaults (exact, preconditioned)": {},
    }
    for name, hyper in variants.items():
        res = rcmdp.train(model, "rpg", iterations=1000, seed=0, record_every=1000,
                          progress=False, **hyper)  # fmt: skip
        print(f"  RPG, {name:<46} robust return {res.history['robust_r'][-1]:8.2f}")


def lp():
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))
    from test_train import CONVERGENT, constrained_mdp, occupancy_lp

    for seed in (0, 1):
        model, (P, r, d) = constrained_mdp(seed)
        opt, _ = occupancy_lp(P, r, d, model.gamma, model.p0, model.beta)
        for algorithm in ("cpg", "rcpg"):
            res = rcmdp.train(model, algorithm, iterations=3000, seed=0, **CONVERGENT)
            got_r = model.robust_return(res.policy, reward="r")
            got_d = model.robust_return(res.policy, reward="d")
            print(f"CMDP {seed}, {algorithm}: objective {got_r:.5f} vs LP {opt:.5f} "
                  f"({100 * (opt - got_r) / abs(opt):+.3f}%), constraint {got_d:.5f} vs beta "
                  f"{model.beta:.5f} ({100 * (got_d - model.beta) / abs(model.beta):+.3f}%)")  # fmt: skip


ITERATIONS = 2000


def _navigation_cmdp(n=8, budget=0.1, tightness=0.5):
    """Navigation with hazards 20% and an active robust hazard constraint."""
    from rcmdp.domains import navigation

    model = navigation(n=n, hazard_fraction=0.2, gamma=0.95, budget=budget, seed=1)
    worst = model.robust_return(model.solve(method="pi").policy, reward="d")
    best = model.p0 @ model.replace(r=model.d).solve(method="pi").v
    return model.replace(beta=float(worst + tightness * (best - worst)))


def _default_cases():
    from rcmdp.domains import constrained_inventory, random_cmdp

    yield "random dense S=30 A=4, budget 0", random_cmdp(30, 4, budget=0.0, seed=0)
    yield "random dense S=30 A=4, budget 0.1", random_cmdp(30, 4, budget=0.1, seed=1)
    yield "random dense S=30 A=4, budget 0.3", random_cmdp(30, 4, budget=0.3, seed=2)
    yield "random sparse S=200 A=4, budget 0", random_cmdp(200, 4, sparse=True, seed=3)
    yield "random sparse S=200 A=4, budget 0.2", random_cmdp(200, 4, sparse=True, budget=0.2,
                                                            seed=4)  # fmt: skip
    yield "random dense S=20 A=3, K=2, budget 0", random_cmdp(20, 3, n_constraints=2,
                                                             tightness=0.3, seed=5)  # fmt: skip
    yield "random dense S=20 A=3, K=2, budget 0.2", random_cmdp(
        20, 3, n_constraints=2, tightness=0.3, budget=0.2, seed=6)  # fmt: skip
    yield "constrained inventory, budget 0.05, beta -9.2 (README)", constrained_inventory(
        budget=0.05, beta=-9.2)  # fmt: skip
    yield "constrained inventory, budget 0 (default beta)", constrained_inventory()
    yield "navigation 8x8, budget 0.1, hazard constraint", _navigation_cmdp()


def _robust_reference(model):
    if np.all(model.budget_array() == 0):
        return model.solve_constrained("lp").value
    best = model.solve_constrained("epigraph").value
    try:
        best = max(best, model.solve_constrained("lagrangian").value)
    except rcmdp.InfeasibleError:
        pass
    return best


def _problem(model, algorithm):
    """``(model the values are taken on, reference value, constrained?)``."""
    if algorithm == "pg":
        nominal = model.with_budget(0.0)
        return nominal, float(nominal.p0 @ nominal.solve(method="pi").v), False
    if algorithm == "rpg":
        return model, float(model.p0 @ model.solve(method="pi").v), False
    if algorithm == "cpg":
        nominal = model.with_budget(0.0)
        return nominal, nominal.solve_constrained("lp").value, True
    return model, _robust_reference(model), True


def _time_to_one_percent(history, ref, beta, constrained, prefix="robust"):
    """Wall time of the first record that is feasible and within 1% of ``ref``."""
    r = np.asarray(history[f"{prefix}_r"])
    ok = r >= ref - 0.01 * abs(ref)
    if constrained:
        d = np.asarray(history[f"{prefix}_d"]).reshape(len(r), -1)
        ok &= np.all(d >= np.atleast_1d(beta) - 1e-9 * np.maximum(1, np.abs(beta)), axis=1)
    hit = np.flatnonzero(ok)
    return float(history["time"][hit[0]]) if hit.size else float("nan")


def _s_rectangular(model, kappa, ambiguity="l1", tightness=0.5):
    """``model`` with s-rectangular sets of budget ``kappa`` (per state, shared by its
    actions) and each threshold ``tightness`` of the way from the robust constraint value of
    the robust reward-optimal (randomised) policy to the best robust value of ``d_k`` alone,
    as :func:`rcmdp.domains.random_cmdp` sets them on s,a sets."""
    m = model.replace(rectangular="s", budget=kappa, ambiguity=ambiguity)
    policy = m.solve(method="pi").policy
    beta = []
    for k in range(m.n_constraints):
        key = ("d", k)
        worst = m.robust_return(policy, reward=key)
        best = float(m.p0 @ m.solve(reward=key, method="pi").v)
        beta.append(worst + tightness * (best - worst))
    return m.replace(beta=np.array(beta) if m.several_constraints else float(beta[0]))


def _srect_cases():
    from rcmdp.domains import random_cmdp

    yield "s-rect L1 dense S=30 A=4, kappa 0.2", _s_rectangular(
        random_cmdp(30, 4, seed=1), 0.2)  # fmt: skip
    yield "s-rect Linf dense S=30 A=4, kappa 0.1", _s_rectangular(
        random_cmdp(30, 4, seed=7), 0.1, "linf")  # fmt: skip
    yield "s-rect L1 dense S=20 A=3, K=2, kappa 0.4", _s_rectangular(
        random_cmdp(20, 3, n_constraints=2, seed=6), 0.4, tightness=0.3)  # fmt: skip
    yield "navigation 8x8 s-rect L1, kappa 0.2, hazard constraint", _s_rectangular(
        _navigation_cmdp(budget=0.0), 0.2)  # fmt: skip
    yield "s-rect L1 dense S=30 A=4, kappa 0.6", _s_rectangular(
        random_cmdp(30, 4, seed=2), 0.6)  # fmt: skip
    yield "s-rect L1 sparse S=200 A=4, kappa 0.4", _s_rectangular(
        random_cmdp(200, 4, sparse=True, seed=4), 0.4)  # fmt: skip


def defaults(cases=None):
    import time

    from rcmdp.lyapunov import stability_constraint

    cases = _default_cases() if cases is None else cases
    print("| problem | algorithm | reference | return | gap | worst violation | iterations "
          "| wall time | time to 1% |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    algorithms = ("pg", "rpg", "cpg", "rcpg", "rcac", "epirc")
    for name, model in cases:
        runs = [(a, model, {}) for a in algorithms]
        if name.startswith("navigation"):
            runs.append(("lrcpg", model, {"goal": [model.n_states - 1]}))
        for algorithm, m, extra in runs:
            t0 = time.perf_counter()
            res = rcmdp.train(m, algorithm, iterations=ITERATIONS, seed=0, progress=False,
                              **extra)  # fmt: skip
            wall = time.perf_counter() - t0
            if algorithm == "lrcpg":
                judged = stability_constraint(m, res.hyperparameters["lyapunov"], beta=0.0)
                ref, constrained = _robust_reference(judged), True
                on = judged
            else:
                on, ref, constrained = _problem(m, algorithm)
            got = on.robust_return(res.policy, reward="r")
            viol = 0.0
            if constrained:
                d = np.atleast_1d(on.robust_return(res.policy, reward="d"))
                beta = np.atleast_1d(on.beta)
                viol = float(np.max((beta - d) / np.maximum(np.abs(beta), 1e-12)))
            hist = res.history
            prefix = "nominal" if algorithm in ("pg", "cpg") else "robust"
            t1 = float("nan") if algorithm == "lrcpg" else _time_to_one_percent(
                hist, ref, on.beta, constrained, prefix)  # fmt: skip
            steps = res.hyperparameters.get("steps", len(hist["iteration"]))
            print(f"| {name} | {algorithm} | {ref:.4f} | {got:.4f} | "
                  f"{100 * (ref - got) / abs(ref):+.2f}% | {100 * max(viol, 0):.2f}% | {steps} | "
                  f"{wall:.1f} s | {t1:.1f} s |", flush=True)  # fmt: skip


def _timed(fn):
    import time
    import warnings

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = fn()
    return out, time.perf_counter() - t0


def _short(ref, got):
    return 100.0 * (ref - got) / abs(ref)


def _one_kernel(seed):
    from rcmdp.domains import kitamura_garnet

    return kitamura_garnet(n_models=1, gamma=0.99, seed=seed).scenarios[0]


def _epirc_value(model):
    res = rcmdp.train(model, "epirc", iterations=2000, seed=0, progress=False)
    return model.robust_return(res.policy, reward="r"), bool(res.satisfied(model, tol=1e-9))


def _row(cells):
    print("| " + " | ".join(cells) + " |", flush=True)


def epigraph(family="all", seeds=20, restarts=200):
    from rcmdp.domains import kitamura_garnet

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))
    from reference import slsqp_scenario_cmdp

    if family in ("all", "one"):
        print("one kernel (gamma 0.99): shortfall to the LP optimum, % (time)")
        _row(["seed", "LP", "solve_constrained()", "method='epigraph'", "train epirc 2000"])
        _row(["---"] * 5)
        for seed in range(seeds):
            m = _one_kernel(seed)
            lp = m.solve_constrained("lp").value
            default, t_d = _timed(lambda m=m: m.solve_constrained().value)
            epi, t_e = _timed(lambda m=m: m.solve_constrained("epigraph").value)
            (tr, ok), t_t = _timed(lambda m=m: _epirc_value(m))
            _row([str(seed), f"{lp:.4f}", f"{_short(lp, default):+.3f}% ({t_d:.2f} s)",
                  f"{_short(lp, epi):+.3f}% ({t_e:.2f} s)",
                  f"{_short(lp, tr):+.3f}% ({t_t:.2f} s){'' if ok else ' infeasible'}"])  # fmt: skip
    if family in ("all", "five"):
        print(f"five kernels (gamma 0.995): shortfall to the best of {restarts} SLSQP runs, % (time)")
        _row(["seed", "SLSQP", "solve_constrained()", "train epirc 2000", "upper bound"])
        _row(["---"] * 5)
        for seed in range(seeds):
            m = kitamura_garnet(seed=seed)
            ref, _ = slsqp_scenario_cmdp(m.Ps, m.r, m.d, m.beta, m.gamma, m.p0, starts=restarts,
                                         seed=seed) if restarts else (np.nan, None)  # fmt: skip
            sol, t_d = _timed(lambda m=m: m.solve_constrained())
            (tr, ok), t_t = _timed(lambda m=m: _epirc_value(m))
            upper = getattr(sol, "upper", np.nan)
            _row([str(seed), f"{ref:.4f}", f"{sol.value:.4f} {_short(ref, sol.value):+.3f}% ({t_d:.1f} s)",
                  f"{tr:.4f} {_short(ref, tr):+.3f}% ({t_t:.1f} s){'' if ok else ' infeasible'}",
                  f"{upper:.4f}"])  # fmt: skip
    if family in ("all", "random"):
        print("random CMDPs and domains of --only defaults: values (time); budget 0: the LP too")
        _row(["problem", "LP", "lagrangian", "solve_constrained()", "method='epigraph'",
              "train epirc 2000", "upper bound"])  # fmt: skip
        _row(["---"] * 7)
        for name, m in _default_cases():
            nominal = bool(np.all(m.budget_array() == 0))
            lp = m.solve_constrained("lp").value if nominal else np.nan
            try:
                lag, t_l = _timed(lambda m=m: m.solve_constrained("lagrangian").value)
            except rcmdp.InfeasibleError:
                lag, t_l = np.nan, np.nan
            sol, t_d = _timed(lambda m=m: m.solve_constrained())
            epi, t_e = _timed(lambda m=m: m.solve_constrained("epigraph").value)
            (tr, ok), t_t = _timed(lambda m=m: _epirc_value(m))
            upper = getattr(sol, "upper", np.nan)
            _row([name, f"{lp:.4f}", f"{lag:.4f} ({t_l:.1f} s)", f"{sol.value:.4f} ({t_d:.1f} s)",
                  f"{epi:.4f} ({t_e:.1f} s)",
                  f"{tr:.4f} ({t_t:.1f} s){'' if ok else ' infeasible'}", f"{upper:.4f}"])  # fmt: skip


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["estimators", "lp", "defaults", "srect", "epigraph"])
    ap.add_argument("--family", choices=["all", "one", "five", "random"], default="all")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--restarts", type=int, default=200)
    args = ap.parse_args()
    if args.only == "epigraph":
        epigraph(args.family, args.seeds, args.restarts)
        sys.exit(0)
    if args.only in (None, "estimators"):
        estimators()
    if args.only in (None, "lp"):
        lp()
    if args.only in (None, "defaults"):
        defaults()
    if args.only in (None, "srect"):
        defaults(_srect_cases())
