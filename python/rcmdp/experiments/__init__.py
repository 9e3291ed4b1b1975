"""The paper's experiments, each one function and one CLI command (``rcmdp experiment NAME``).

``run("inventory")`` and ``run("navigation")`` follow :mod:`rcmdp.experiments.protocol` on one
domain: data from the true model, Hoeffding ambiguity sets at ``delta``, the comparison set
(PG, RPG, CPG, RCPG with the paper's Lagrangian worst case and with the worst case against
``d``, RC-AC, L-RCPG, Lyapunov-shaped RCPG) over ``seeds``, each learned policy evaluated on the
estimate, its worst case, the true model and 100 plausible models; then RCPG with and without
Lyapunov shaping (iterations to 95% of the final robust return); then Hoeffding against
Bayesian ambiguity sets from the same data (:mod:`rcmdp.experiments.sets`). Files written to
``out``:

``results.csv`` (one row per algorithm and seed), ``summary.csv`` and ``summary.md`` (means
over seeds), ``learning_curves.png``, ``lambda.png``, ``satisfaction.png``, ``shaping.png``
(each with a ``.csv`` of its numbers), ``sets.csv`` and ``sets.md`` (the set comparison).

:func:`sweep` runs grids of algorithms x seeds x budgets x delta x domains, serially or on a Ray
cluster (``backend="ray"``), into one table.
"""

from __future__ import annotations

import time
from pathlib import Path

from . import plots
from .comparison import comparison, shaping_speedup, summary
from .sets import set_comparison, set_summary, set_table
from .settings import DOMAINS, EXPERIMENTS
from .sweep import sweep


def table(rows) -> str:
    """The summary as a markdown table."""
    head = ("| algorithm | nominal r | worst-case r | worst-case d | worst case ok | true r | "
            "true d | true ok | plausible models ok |\n|" + " --- |" * 9)  # fmt: skip
    lines = [head]
    for r in rows:
        n = r["seeds"]
        lines.append(
            f"| {r['algorithm']} | {r['nominal_r']:.2f} | {r['robust_r']:.2f} | "
            f"{r['robust_d']:.3f} | {r['robust_satisfied']}/{n} | {r['true_r']:.2f} | "
            f"{r['true_d']:.3f} | {r['true_satisfied']}/{n} | "
            f"{100 * r['plausible_satisfied']:.0f}% |"
        )
    return "\n".join(lines) + "\n"


PARTS = ("comparison", "shaping", "sets")


def run(name: str, out="rcmdp-results", seeds=5, quick: bool = False, log=print,
        progress=None, parts=PARTS) -> dict:  # fmt: skip
    """Run experiment ``name`` over ``range(seeds)`` and write its files under ``out/name``.

    ``parts``: any of :data:`PARTS`: the comparison of the algorithms, the shaping speed-up,
    and Hoeffding against Bayesian sets (:mod:`rcmdp.experiments.sets`). ``quick=True`` trains
    for a few iterations only (a smoke test of the whole pipeline); ``progress`` shows bars over
    the runs (default: on a terminal or in a notebook). Returns the rows of each part run and
    the output folder.
    """
    if not isinstance(name, str) or name not in DOMAINS:
        raise ValueError(f"name: expected one of {', '.join(EXPERIMENTS)}, got {name!r}")
    parts = [parts] if isinstance(parts, str) else list(parts)
    unknown = [p for p in parts if not isinstance(p, str) or p not in PARTS]
    if unknown or not parts:
        raise ValueError(f"parts: expected some of {', '.join(PARTS)}, got {parts!r}")
    seeds = range(seeds) if isinstance(seeds, int) else list(seeds)
    domain = DOMAINS[name]()
    out = Path(out) / name
    out.mkdir(parents=True, exist_ok=True)
    title = (
        f"{name}: S={domain.truth.n_states}, {domain.n_per_pair} samples/pair, delta={domain.delta}"
    )
    t0 = time.perf_counter()
    done: dict = {"out": out}
    if "comparison" in parts:
        log(f"[{name}] comparison over seeds {list(seeds)} ...")
        results, curves = comparison(domain, seeds, quick=quick, progress=progress)
        rows = summary(results)
        plots.write_csv(out / "results.csv", results)
        plots.write_csv(out / "summary.csv", rows)
        (out / "summary.md").write_text(table(rows))
        plots.learning_curves(curves, rows[0]["beta"], out / "learning_curves.png", title)
        plots.lambda_curves(curves, out / "lambda.png", title)
        plots.satisfaction(rows, out / "satisfaction.png", title)
        log(table(rows))
        done.update(summary=rows, results=results)
    if "shaping" in parts:
        log(f"[{name}] shaping speed-up ...")
        shaping_rows = shaping_speedup(domain, seeds, quick=quick, progress=progress)
        plots.shaping(shaping_rows, out / "shaping.png", title)
        done["shaping"] = shaping_rows
    if "sets" in parts:
        log(f"[{name}] Hoeffding against Bayesian sets ...")
        set_rows = set_comparison(domain, seeds, n_models=10 if quick else 100,
                                  progress=progress)  # fmt: skip
        set_rows_summary = set_summary(set_rows)
        plots.write_csv(out / "sets.csv", set_rows)
        (out / "sets.md").write_text(set_table(set_rows_summary))
        log(set_table(set_rows_summary))
        done.update(sets=set_rows, sets_summary=set_rows_summary)
    log(f"[{name}] done in {time.perf_counter() - t0:.0f} s; files in {out}")
    return done


__all__ = [
    "DOMAINS", "EXPERIMENTS", "PARTS", "run", "set_comparison", "set_summary", "set_table", "comparison", "shaping_speedup", "summary", "sweep", "table",
]  # fmt: skip
