"""Hoeffding against Bayesian ambiguity sets on the data-driven protocol (issue: Russel & Petrik,
NeurIPS 2019, "Beyond Confidence Regions: Tight Bayesian Ambiguity Sets for Robust MDPs").

For every seed, one data set is drawn from the true model (:func:`rcmdp.domains.sample_counts`)
and three estimates are built from the same counts:

* ``"hoeffding"``: empirical frequencies, :func:`rcmdp.hoeffding_budget` budgets (the paper's);
* ``"bayes"``: posterior-mean kernel, :func:`rcmdp.bayesian_budget` budgets (the same ``delta``);
* ``"nominal"``: empirical frequencies, no ambiguity (budget 0), for contrast.

Each data set gets two constraint thresholds (:data:`THRESHOLDS`), each shared by the three
estimates so that their rows answer the same question. Each estimate is solved exactly with
``solve_constrained()`` (its default: the occupancy LP for the nominal estimate, the epigraph
method for the others; a set that admits no feasible policy is reported as not certified) and the policy is evaluated with
:func:`rcmdp.experiments.protocol.evaluate`: the return the set promises (``robust_r``), the
return on the true model, and whether the constraint holds on the true model and on the
posterior draws of the Hoeffding estimate's counts. A smaller set promises more (``robust_r``
closer to ``true_r``); the question is whether it still keeps the constraint.
"""

from __future__ import annotations

import time

import numpy as np

from .. import _progress
from ..constrained import InfeasibleError
from ..domains import sample_counts
from ..model import RCMDP
from . import protocol

METHODS = ("hoeffding", "bayes", "nominal")


def _estimate(truth: RCMDP, counts, delta: float, method: str, seed: int) -> RCMDP:
    """The model the learner trusts, built from ``counts`` by ``method`` (see the module)."""
    zero = np.zeros((truth.n_states, truth.n_actions))
    kind = "hoeffding" if method == "nominal" else method
    base = RCMDP.from_counts(counts, zero, truth.gamma, delta, support=truth.support,
                             method=kind, seed=seed)  # fmt: skip
    budget = 0.0 if method == "nominal" else base.budget_array()
    return RCMDP(base.P, truth.r, truth.gamma, budget, d=truth.d, p0=truth.p0,
                 support=truth.support)  # fmt: skip


#: Where the constraint threshold comes from: ``"loose"`` is
#: :func:`~rcmdp.experiments.protocol.active_beta` on the Hoeffding estimate (a quarter of the
#: way, as the comparison does: feasible for every set), ``"tight"`` half of the way on the
#: nominal estimate (active without ambiguity: a large set may certify no policy).
THRESHOLDS = {"loose": ("hoeffding", 0.25), "tight": ("nominal", 0.5)}


def _solve(estimate: RCMDP):
    """The exact robust constrained policy, or (if the set admits none) the robust
    ``d``-optimal one, flagged ``solved=False``."""
    try:
        return estimate.solve_constrained().policy, True
    except InfeasibleError:
        safest = estimate.replace(r=estimate.d, d=None, shaping_r=None, shaping_d=None)
        return safest.solve(method="pi").policy, False


def set_comparison(domain, seeds, n_models: int = 100, progress=None) -> list:
    """One row per (seed, threshold of :data:`THRESHOLDS`, method of :data:`METHODS`) on
    ``domain`` (a :class:`rcmdp.experiments.comparison.Domain`): mean budget, time to build and
    to solve, whether a policy was certified, and the evaluations of
    :func:`rcmdp.experiments.protocol.evaluate`."""
    rows = []
    seeds = list(seeds)
    runs = len(THRESHOLDS) * len(METHODS) * len(seeds)
    bar = _progress.bar(runs, f"{domain.name} sets", progress, unit="run")
    for seed in seeds:
        counts = sample_counts(domain.truth, domain.n_per_pair, seed)
        estimates, build_s = {}, {}
        for method in METHODS:
            t0 = time.perf_counter()
            estimates[method] = _estimate(domain.truth, counts, domain.delta, method, seed)
            build_s[method] = time.perf_counter() - t0
        plausible = protocol.plausible_models(estimates["hoeffding"], counts, n_models, seed + 1)
        for threshold, (source, fraction) in THRESHOLDS.items():
            beta = protocol.active_beta(estimates[source], fraction)
            truth = domain.truth.replace(beta=beta)
            for method in METHODS:
                estimate = estimates[method].replace(beta=beta)
                setup = protocol.Setup(domain.name, truth, counts, estimate, plausible,
                                       domain.delta, domain.n_per_pair)  # fmt: skip
                t0 = time.perf_counter()
                policy, solved = _solve(estimate)
                rows.append({"domain": domain.name, "threshold": threshold, "method": method,
                             "seed": seed, "beta": beta,
                             "mean_budget": float(estimate.budget_array().mean()),
                             "build_s": build_s[method], "solve_s": time.perf_counter() - t0,
                             "solved": solved, **protocol.evaluate(setup, policy)})  # fmt: skip
                bar.update()
    bar.close()
    return rows


def set_summary(rows) -> list:
    """Means over seeds, per threshold and method."""
    out = []
    for key in dict.fromkeys((r["threshold"], r["method"]) for r in rows):
        mine = [r for r in rows if (r["threshold"], r["method"]) == key]
        row = {"threshold": key[0], "method": key[1], "seeds": len(mine)}
        for name in ("beta", "mean_budget", "robust_r", "true_r", "true_d",
                     "plausible_satisfied", "solve_s"):  # fmt: skip
            row[name] = float(np.mean([r[name] for r in mine]))
        for name in ("true_satisfied", "solved"):
            row[name] = int(sum(bool(r[name]) for r in mine))
        out.append(row)
    return out


def set_table(rows) -> str:
    """:func:`set_summary` rows as a markdown table."""
    lines = ["| threshold (mean beta) | set | mean budget | certified | promised r (worst case) | "
             "true r | true d | true ok | posterior models ok |\n|" + " --- |" * 9]  # fmt: skip
    for r in rows:
        n = r["seeds"]
        lines.append(
            f"| {r['threshold']} ({r['beta']:.3f}) | {r['method']} | {r['mean_budget']:.4f} | "
            f"{r['solved']}/{n} | {r['robust_r']:.2f} | {r['true_r']:.2f} | {r['true_d']:.3f} | "
            f"{r['true_satisfied']}/{n} | {100 * r['plausible_satisfied']:.0f}% |"
        )
    return "\n".join(lines) + "\n"
