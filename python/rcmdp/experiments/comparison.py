"""The paper's comparison (PG, RPG, CPG, RCPG, RC-AC, L-RCPG, Lyapunov-shaped RCPG, plus EpiRC and
RCPG exactly as the paper states it) and the Lyapunov shaping speed-up, on one domain, over several seeds; results as CSV, figures, a table.

Each function returns plain rows (lists of dicts) and writes nothing; :func:`run` writes the
files (see :mod:`rcmdp.experiments`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import _progress
from ..algorithms import Schedule, train
from ..lyapunov import goal_lyapunov
from ..model import RCMDP
from . import protocol

#: The Monte-Carlo settings of the first experiments (before exact gradients became the
#: default): the paper's estimator with reward-to-go and the exact robust value as baseline
#: (both unbiased; the plain full-return estimator's variance stalls the softmax policies well
#: below the optimum: on the inventory estimate RPG reaches a robust return of 328 of 410 with
#: it, 403 with these), and a larger theta step that the lower variance allows.
PG_SETTINGS = dict(gradient="mc", reward_to_go=True, baseline=True,
                   zeta_theta=Schedule(3.0, 0.6, 100.0))  # fmt: skip
#: RCPG as the paper states it (Algorithm 1 with Proposition 2's shared Lagrangian worst case,
#: Monte-Carlo gradients, the plain multiplier, the last iterate), with the estimator above.
PAPER_RCPG = dict(PG_SETTINGS, worst_case="lagrangian", lam_kp=0.0, select="last")


@dataclass
class Domain:
    """A domain's experiment settings."""

    name: str
    truth: RCMDP
    goal: list  # goal set of the Lyapunov function (for L-RCPG and the shaping)
    n_per_pair: int
    delta: float = 0.05
    iterations: int = 2000
    rcac_iterations: int = 2000
    horizon: int | None = None
    hyper: dict = field(default_factory=dict)  # on top of the algorithms' defaults


def algorithms(domain: Domain, V: np.ndarray) -> list:
    """The comparison set: (label, algorithm, hyperparameters, iterations)."""
    it, hp = domain.iterations, dict(domain.hyper)
    return [
        ("PG", "pg", hp, it),
        ("RPG", "rpg", hp, it),
        ("CPG", "cpg", hp, it),
        ("RCPG", "rcpg", hp, it),
        ("RCPG (paper: shared worst case, MC)", "rcpg", {**hp, **PAPER_RCPG}, it),
        ("RC-AC", "rcac", hp, domain.rcac_iterations),
        ("L-RCPG", "lrcpg", {**hp, "lyapunov": V}, it),
        ("Lyapunov-shaped RCPG", "rcpg", {**hp, "shaping": V}, it),
        ("EpiRC", "epirc", hp, it),
    ]


def _train(model, algorithm, hyper, iterations, seed):
    hyper = dict(hyper)
    shaping = hyper.pop("shaping", None)
    if hyper.get("gradient") == "mc":  # cheap iterations: record a hundred of them
        hyper.setdefault("record_every", max(1, iterations // 100))
    t0 = time.perf_counter()
    res = train(model, algorithm, iterations=iterations, seed=seed, shaping=shaping,
                progress=False, **hyper)  # fmt: skip
    return res, time.perf_counter() - t0


def comparison(domain: Domain, seeds, n_models: int = 100, quick: bool = False, progress=None):
    """Train every algorithm on the data-driven model of every seed; evaluate (protocol step 4).

    ``progress`` shows a bar over the runs (default: on a terminal or in a notebook).

    Returns ``(results, curves)``: one row per (algorithm, seed) with the evaluations, and one
    row per record of every run (iteration, robust returns of ``r`` and ``d`` on the estimate,
    ``lam``).
    """
    results, curves = [], []
    seeds = list(seeds)
    runs = len(algorithms(domain, None)) * len(seeds)
    bar = _progress.bar(runs, f"{domain.name} comparison", progress, unit="run")
    for seed in seeds:
        setup = protocol.build(domain.name, domain.truth, domain.n_per_pair, domain.delta, seed,
                               n_models)  # fmt: skip
        V = goal_lyapunov(setup.estimate, domain.goal)
        for label, alg, hyper, iterations in algorithms(domain, V):
            bar.set_postfix_str(f"seed {seed}, {label}")
            if quick:
                iterations = max(2, iterations // 200)
            if domain.horizon is not None and hyper.get("gradient") == "mc":
                hyper = {**hyper, "horizon": domain.horizon}
            res, wall = _train(setup.estimate, alg, hyper, iterations, seed)
            row = {"domain": domain.name, "algorithm": label, "seed": seed, "beta": setup.estimate.beta,
                   "iterations": iterations, "wall_s": wall, "lam": res.lam,
                   "mean_budget": float(setup.estimate.budget_array().mean()),
                   **protocol.evaluate(setup, res.policy)}  # fmt: skip
            results.append(row)
            h = res.history
            for i in range(len(h["iteration"])):
                curves.append({"algorithm": label, "seed": seed, "iteration": int(h["iteration"][i]),
                               "robust_r": h["robust_r"][i], "robust_d": h["robust_d"][i],
                               "lam": h["lam"][i]})  # fmt: skip
            bar.update()
    bar.close()
    return results, curves


def iterations_to_fraction(iterations, values, fraction=0.95):
    """First iteration at which ``values`` has made ``fraction`` of its progress from the first
    record to the last (returns are often negative, so progress, not ratio)."""
    start, final = values[0], values[-1]
    if final <= start:
        return int(iterations[0])
    hit = np.flatnonzero(values >= start + fraction * (final - start))
    return int(iterations[hit[0]])


def shaping_speedup(domain: Domain, seeds, quick: bool = False, progress=None):
    """RCPG without shaping, with the potential form and with the paper's form; iterations and
    wall time to 95% of the final robust return, per seed (``progress``: a bar over the runs)."""
    rows = []
    seeds = list(seeds)
    bar = _progress.bar(3 * len(seeds), f"{domain.name} shaping", progress, unit="run")
    iterations = max(2, domain.iterations // 200) if quick else domain.iterations
    for seed in seeds:
        setup = protocol.build(domain.name, domain.truth, domain.n_per_pair, domain.delta, seed, 0)
        V = goal_lyapunov(setup.estimate, domain.goal)
        for label, shaping in (("none", None), ("potential", (V, "potential")),
                               ("paper", (V, "paper"))):  # fmt: skip
            hyper = {**domain.hyper, "shaping": shaping, "record_every": 1}
            res, wall = _train(setup.estimate, "rcpg", hyper, iterations, seed)
            h = res.history
            k95 = iterations_to_fraction(h["iteration"], h["robust_r"])
            t95 = float(h["time"][np.searchsorted(h["iteration"], k95)])
            rows.append({"domain": domain.name, "shaping": label, "seed": seed,
                         "iterations_to_95": k95, "time_to_95_s": t95,
                         "final_robust_r": float(h["robust_r"][-1]),
                         "final_robust_d": float(h["robust_d"][-1]), "wall_s": wall})  # fmt: skip
            bar.update()
    bar.close()
    return rows


def summary(results) -> list:
    """Mean and standard deviation over seeds, per algorithm."""
    out = []
    labels = list(dict.fromkeys(r["algorithm"] for r in results))
    for label in labels:
        rows = [r for r in results if r["algorithm"] == label]
        row = {"algorithm": label, "seeds": len(rows)}
        for key in ("nominal_r", "robust_r", "robust_d", "true_r", "true_d", "plausible_r_mean",
                    "plausible_satisfied", "wall_s"):  # fmt: skip
            vals = np.array([r[key] for r in rows], dtype=float)
            row[key] = float(vals.mean())
            row[key + "_std"] = float(vals.std())
        for key in ("robust_satisfied", "true_satisfied", "nominal_satisfied"):
            row[key] = int(sum(bool(r[key]) for r in rows))
        row["beta"] = float(np.mean([r["beta"] for r in rows]))
        out.append(row)
    return out
