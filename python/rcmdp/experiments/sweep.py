"""Experiment sweeps: algorithms x seeds x budgets x delta x domains, serially or on Ray.

:func:`sweep` builds every (domain, delta, budget, seed) data-driven model once, trains every
algorithm on it and evaluates the policy (:mod:`rcmdp.experiments.protocol`). With
``backend="ray"`` the models are put in Ray's object store once each (not once per task) and the
trainings run as Ray tasks; the rows come back in the same order and, apart from the
``wall_s`` column, with the same content as a serial run (every random choice derives from the
task's seed; results do not depend on the process or thread count).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from pathlib import Path

from .. import _progress
from ..algorithms import train
from ..lyapunov import goal_lyapunov
from . import protocol
from .settings import DOMAINS

BACKENDS = ("serial", "ray")


@dataclass(frozen=True)
class Task:
    domain: str
    delta: float
    budget_scale: float
    seed: int
    algorithm: str
    iterations: int


def _setup(domain: str, delta: float, budget_scale: float, seed: int, n_models: int):
    """The data-driven setup of one grid point; ``budget_scale`` multiplies the Hoeffding
    budgets (1: the paper's; 0: the nominal estimate)."""
    d = DOMAINS[domain]()
    setup = protocol.build(domain, d.truth, d.n_per_pair, delta, seed, n_models)
    if budget_scale != 1.0:
        est = setup.estimate
        scaled = est.with_budget(est.budget_array() * budget_scale)
        setup.estimate = scaled.replace(beta=protocol.active_beta(scaled))
    return setup


def _hyper(setup, algorithm: str) -> dict:
    hyper = {}  # the algorithms' defaults
    if algorithm == "lrcpg":
        hyper["lyapunov"] = goal_lyapunov(setup.estimate, DOMAINS[setup.name]().goal)
    return hyper


def run_task(task: Task, setup) -> dict:
    """Train ``task.algorithm`` on ``setup`` and evaluate it: one row of the sweep's table."""
    t0 = time.perf_counter()
    res = train(setup.estimate, task.algorithm, iterations=task.iterations, seed=task.seed,
                progress=False, **_hyper(setup, task.algorithm))  # fmt: skip
    row = {**task.__dict__, "beta": setup.estimate.beta, "lam": res.lam,
           **protocol.evaluate(setup, res.policy)}  # fmt: skip
    row["wall_s"] = time.perf_counter() - t0
    return row


def sweep(
    domains=("inventory",), algorithms=("cpg", "rcpg"), seeds=range(3), budget_scales=(1.0,),
    deltas=(0.05,), iterations=500, n_models=100, backend="serial", out=None, progress=None,
) -> list[dict]:  # fmt: skip
    """Run the grid; returns one row per task (and writes them to ``out`` as CSV if given).

    ``progress`` shows a bar over the tasks (default: on a terminal or in a notebook).

    ``backend="ray"`` needs Ray (``pip install ".[ray]"``) and uses the running Ray instance,
    or starts a local one (``ray.init()``); everything else is the same as ``"serial"``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    points = list(itertools.product(domains, deltas, budget_scales, list(seeds)))
    tasks = [(p, Task(*p, algorithm=a, iterations=iterations)) for p in points for a in algorithms]
    bar = _progress.bar(len(tasks), "sweep", progress, unit="task")
    if backend == "serial":
        setups = {p: _setup(*p, n_models) for p in points}
        rows = []
        for p, task in tasks:
            rows.append(run_task(task, setups[p]))
            bar.update()
    else:
        rows = _ray_rows(points, tasks, n_models, bar)
    bar.close()
    if out is not None:
        from .plots import write_csv

        write_csv(Path(out), rows)
    return rows


def _ray_rows(points, tasks, n_models, bar):
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError('backend "ray" needs Ray: pip install ".[ray]"') from exc
    if not ray.is_initialized():
        ray.init(include_dashboard=False, log_to_driver=False)
    build = ray.remote(_setup)
    # Each setup (the big arrays) is built once, in a worker, and lives in the object store;
    # tasks receive a reference, which Ray resolves without copying it per task.
    refs = {p: build.remote(*p, n_models) for p in points}
    remote_task = ray.remote(run_task)
    futures = [remote_task.remote(task, refs[p]) for p, task in tasks]
    rows = []
    for future in futures:  # in task order, so the table's order does not depend on timing
        rows.append(ray.get(future))
        bar.update()
    return rows
