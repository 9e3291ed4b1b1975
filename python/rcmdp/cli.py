"""Command line: ``rcmdp demo | solve | train | experiment`` (``rcmdp COMMAND --help``), also
``python -m rcmdp``. Help texts are plain text (:data:`DESCRIPTIONS`), not these docstrings."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

DEMO_ALGORITHMS = (("PG", "pg", {}), ("CPG", "cpg", {}), ("RCPG", "rcpg", {}),
                   ("EpiRC", "epirc", {}))  # fmt: skip
DEMO_TITLES = {"navigation": "Safe navigation (8 x 8 grid, 20% hazards)",
               "inventory": "Constrained inventory"}  # fmt: skip

#: What ``--help`` prints for the program and each command (plain text: argparse shows it as is).
DESCRIPTIONS = {
    "rcmdp": "Robust and robust-constrained MDPs (Russel et al., arXiv:2108.02701). "
             "Run 'rcmdp COMMAND --help' for the options of a command.",
    "demo": "Why robustness matters: trains PG, CPG, RCPG and EpiRC on a model estimated from "
            "samples (navigation by default) and judges them on its worst case, where the "
            "nominal constrained policy (CPG) breaks the constraint that RCPG and EpiRC keep.",
    "solve": "Robust solve of a model: an .npz file written by RCMDP.save, a .csv table of "
             "transitions with columns s, a, s_next, p, r (and optionally d), with or without "
             "a header row (see rcmdp.transitions; needs --gamma and --budget), or, with "
             "--delta, a .csv log of observed transitions s, a, s_next, r (and optionally d), "
             "one row per sample (needs --gamma).",
    "train": "Train one algorithm on a built-in domain (its true model with the given budget).",
    "experiment": "Run one of the paper's experiments (see rcmdp.experiments): tables, "
                  "figures and their CSV files under --out.",
}  # fmt: skip


def demo(args) -> int:
    """The paper's point on a model estimated from data: the nominal constrained policy (CPG)
    breaks the constraint on the model's worst case, the robust ones (RCPG, EpiRC) keep it."""
    from .algorithms import train
    from .experiments import DOMAINS, plots, protocol

    t0 = time.perf_counter()
    domain = DOMAINS[args.domain]()
    samples = domain.n_per_pair if args.samples is None else args.samples
    setup = protocol.build(args.domain, domain.truth, samples, args.delta, args.seed, n_models=0)
    model = setup.estimate
    print(
        f"{DEMO_TITLES[args.domain]}: S={model.n_states}, A={model.n_actions}, "
        f"gamma={model.gamma}; {samples} samples per (s, a), Hoeffding budgets at "
        f"delta={args.delta} (mean psi {model.budget_array().mean():.3f}); constraint "
        f"rho(pi, d) >= beta = {model.beta:.3f} (d = -cost)"
    )
    curves, rows = [], []
    for label, algorithm, hyper in DEMO_ALGORITHMS:
        res = train(model, algorithm, iterations=args.iterations, seed=args.seed,
                    progress=args.progress, **hyper)  # fmt: skip
        rows.append((label, protocol.evaluate(setup, res.policy)))
        h = res.history
        curves += [{"algorithm": label, "seed": args.seed, "iteration": int(i), "robust_r": r,
                    "robust_d": d, "lam": lam} for i, r, d, lam in
                   zip(h["iteration"], h["robust_r"], h["robust_d"], h["lam"])]  # fmt: skip
    print(f"{'algorithm':<10}{'nominal return':>16}{'worst-case return':>19}"
          f"{'nominal constraint':>20}{'worst-case constraint':>23}{'satisfied':>11}"
          f"{'true model d':>14}")  # fmt: skip
    for label, ev in rows:
        print(f"{label:<10}{ev['nominal_r']:>16.2f}{ev['robust_r']:>19.2f}{ev['nominal_d']:>20.3f}"
              f"{ev['robust_d']:>23.3f}{'yes' if ev['robust_satisfied'] else 'no':>11}"
              f"{ev['true_d']:>14.3f}")  # fmt: skip
    print(_demo_verdict(rows, model.beta))
    figure = Path(args.out)
    figure.parent.mkdir(parents=True, exist_ok=True)
    plots.learning_curves(curves, model.beta, figure, f"rcmdp demo: {DEMO_TITLES[args.domain]}")
    print(f"figure: {figure} (numbers: {figure.with_suffix('.csv')}); "
          f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    return 0


def _demo_verdict(rows, beta) -> str:
    """One line: which policies keep the worst-case constraint, and which only look safe."""
    kept = [label for label, ev in rows if ev["robust_satisfied"]]
    broken = [label for label, ev in rows if not ev["robust_satisfied"]]
    fooled = [label for label, ev in rows
              if not ev["robust_satisfied"] and ev["nominal_satisfied"]]  # fmt: skip
    if not broken:
        return f"Every policy keeps the worst-case constraint (beta = {beta:.3f})."
    line = (f"{', '.join(broken)} break{'s' if len(broken) == 1 else ''} the worst-case "
            f"constraint (beta = {beta:.3f})")  # fmt: skip
    if fooled == broken:
        line += f", though {'it meets' if len(fooled) == 1 else 'they meet'} it nominally"
    elif fooled:
        line += f", though {', '.join(fooled)} meet{'s' if len(fooled) == 1 else ''} it nominally"
    return line + (f"; {', '.join(kept)} keep it." if kept else ".")


def _load_model(args):
    """The model of ``rcmdp solve``: an ``.npz`` model file, a ``.csv`` transitions table, or
    (``--delta``) a ``.csv`` log of observed transitions; and whether gamma and budget came
    from the command line already."""
    from .model import RCMDP

    is_csv = Path(args.model).suffix.lower() == ".csv"
    if args.delta is not None:
        if not is_csv:
            raise ValueError(f"{args.model}: --delta reads a .csv log of samples")
        return _model_from_log(args), True
    if not is_csv:
        return RCMDP.load(args.model), False
    from .transitions import read_csv

    if args.gamma is None or args.budget is None:
        raise ValueError(f"{args.model}: a .csv transitions table needs --gamma and --budget")
    return RCMDP.from_transitions(read_csv(args.model), args.gamma, args.budget), True


def _log_indices(column, name: str, path) -> np.ndarray:
    """A log's state or action column (read as floats) as int64, naming the first bad row."""
    x = np.asarray(column, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(x) | (x < 0) | (x != np.round(x)))
    if bad.size:
        raise ValueError(f"{path}: column {name}, sample {bad[0]}: expected an index >= 0, "
                         f"got {x[bad[0]]!r}")  # fmt: skip
    return x.astype(np.int64)


def _model_from_log(args):
    """A log of samples ``s, a, s_next, r[, d]`` (one row per observed transition) as the
    paper's data-driven model: empirical kernel, Hoeffding budgets at ``--delta``
    (:meth:`RCMDP.from_counts`), the mean observed reward of each pair (0 where unseen)."""
    from .model import RCMDP
    from .transitions import counts_from_samples, read_csv

    if args.gamma is None:
        raise ValueError(f"{args.model}: a log of samples needs --gamma")
    if args.budget is not None:
        raise ValueError(f"{args.model}: --budget and --delta exclude each other (a log's "
                         "budgets come from its counts at confidence --delta)")  # fmt: skip
    log = read_csv(args.model)
    names = ("s", "a", "s_next", "r", "d")
    if not isinstance(log, dict):
        if log.shape[1] not in (4, 5):
            raise ValueError(f"{args.model}: a log without a header needs 4 or 5 columns "
                             f"(s, a, s_next, r[, d]), got {log.shape[1]}")  # fmt: skip
        log = dict(zip(names, log.T))
    missing = [n for n in names[:4] if n not in log]
    if missing:
        raise ValueError(f"{args.model}: a log of samples needs columns s, a, s_next, r "
                         f"(and optionally d); missing {', '.join(missing)}")  # fmt: skip
    s, a, s_next = (_log_indices(log[n], n, args.model) for n in names[:3])
    if s.size == 0:
        raise ValueError(f"{args.model}: the log holds no samples")
    S = int(max(s.max(), s_next.max())) + 1
    A = int(a.max()) + 1
    counts = counts_from_samples(s, a, s_next, S, A)
    pair = s.astype(np.int64) * A + a.astype(np.int64)
    seen = np.maximum(np.bincount(pair, minlength=S * A), 1)

    def per_pair(x):
        return (np.bincount(pair, weights=np.asarray(x, dtype=np.float64), minlength=S * A)
                / seen).reshape(S, A)  # fmt: skip

    d = per_pair(log["d"]) if "d" in log else None
    return RCMDP.from_counts(counts, per_pair(log["r"]), args.gamma, args.delta, d=d)


def solve(args) -> int:
    """Robust solve of a model file (``RCMDP.save``) or a transitions table (``.csv``)."""
    model, from_table = _load_model(args)
    if args.gamma is not None and not from_table:
        model = model.replace(gamma=args.gamma)
    changes = {}
    if args.budget is not None and not from_table:
        changes["budget"] = args.budget
    if args.support is not None:
        changes["support"] = args.support
    if changes:
        model = model.replace(**changes)
    if args.beta is not None:
        return _solve_constrained(model.replace(beta=args.beta), args)
    if args.horizon is not None:
        return _solve_horizon(model, args)
    t0 = time.perf_counter()
    sol = model.solve(lam=args.lam, method=args.method, tol=1e-8 if args.tol is None else args.tol)
    elapsed = time.perf_counter() - t0
    print(f"{model!r}: {args.method} in {elapsed:.3f} s, {sol.iterations} iterations, "
          f"residual {sol.residual:.2e}, converged {sol.converged}")  # fmt: skip
    print(f"robust return p0 . v = {model.p0 @ sol.v:.6g}")
    if args.output:
        kernel = model.worst_case(sol.v, lam=args.lam)
        if hasattr(kernel, "tocsr"):  # sparse models: the kernel's CSR arrays
            k = kernel.tocsr()
            arrays = dict(kernel_data=k.data, kernel_indices=k.indices, kernel_indptr=k.indptr)
        else:
            arrays = dict(kernel=kernel)
        np.savez(args.output, v=sol.v, policy=sol.policy, q=sol.q, **arrays)
        print(f"values, policy, q and nature's worst-case kernel written to {args.output}")
    else:
        _print(v=sol.v, policy=sol.policy)
    return 0


def _print(**arrays) -> None:
    with np.printoptions(precision=4, threshold=40):
        for name, x in arrays.items():
            print(f"{name} =", x)


def _solve_horizon(model, args) -> int:
    """``--horizon T``: robust backward induction (exact, no iteration)."""
    sol = model.solve(horizon=args.horizon, lam=args.lam)
    print(f"{model!r}: backward induction over {args.horizon} stages")
    print(f"robust return p0 . v[0] = {model.p0 @ sol.v[0]:.6g}")
    if args.output:
        np.savez(args.output, v=sol.v, policy=sol.policy)
        print(f"values (T + 1, S) and stage policies (T, S) written to {args.output}")
    else:
        _print(v0=sol.v[0], policy0=sol.policy[0])
    return 0


def _solve_constrained(model, args) -> int:
    """``--beta``: the robust constrained problem with the model's d (solve_constrained())."""
    if model.n_constraints == 0:
        raise ValueError(f"{args.model}: --beta needs a constraint reward (a d column or array)")
    sol = model.solve_constrained(tol=1e-6 if args.tol is None else args.tol)
    print(f"{model!r}: solve_constrained ({sol.method})")
    print(f"robust return {sol.value:.6g}, constraint {np.round(sol.constraints, 6)} >= beta "
          f"{np.round(sol.beta, 6)}: feasible {sol.feasible}; upper bound {sol.upper:.6g} "
          f"(gap {sol.gap:.3g})")  # fmt: skip
    if args.output:
        np.savez(args.output, policy=sol.policy, value=sol.value, constraints=sol.constraints,
                 upper=sol.upper)  # fmt: skip
        print(f"policy, value, constraints and upper bound written to {args.output}")
    else:
        _print(policy=sol.policy)
    return 0


def _domain(name: str, size: int | None, budget: float):
    from . import domains

    makers = {
        "inventory": lambda: domains.inventory(**({"capacity": size} if size else {})),
        "constrained-inventory": lambda: domains.constrained_inventory(
            **({"capacity": size} if size else {})
        ),
        "navigation": lambda: domains.navigation(n=size or 10),
        "riverswim": lambda: domains.riverswim(**({"n": size} if size else {})),
        "machine": lambda: domains.machine_replacement(**({"n": size} if size else {})),
    }
    if name not in makers:
        raise SystemExit(f"--domain: expected one of {', '.join(makers)}, got {name!r}")
    return makers[name]().with_budget(budget)


def train_command(args) -> int:
    """Train one algorithm on a built-in domain (its true model with the given budget)."""
    from .algorithms import ALGORITHMS, train

    if args.algorithm not in ALGORITHMS:
        raise SystemExit(f"--algorithm: expected one of {', '.join(ALGORITHMS)}")
    model = _domain(args.domain, args.size, args.budget)
    if args.beta is not None:
        model = model.replace(beta=args.beta)
    extra = {"goal": [model.n_states - 1]} if args.algorithm == "lrcpg" else {}
    if model.d is None and args.algorithm in ("cpg", "rcpg", "rcac", "epirc"):
        raise SystemExit(f"--algorithm {args.algorithm}: domain {args.domain} has no constraint")
    res = train(model, args.algorithm, iterations=args.iterations, seed=args.seed,
                progress=args.progress, **extra)  # fmt: skip
    h = res.history
    # The returned policy (the best feasible iterate by default), evaluated exactly.
    r = model.robust_return(res.policy, reward="r")
    d = model.robust_return(res.policy, reward="d") if model.d is not None else float("nan")
    print(f"{args.algorithm} on {args.domain} ({model!r}), {args.iterations} iterations, seed "
          f"{args.seed}: robust return of r {r:.4g}, of d {d:.4g}, "
          f"lam {res.lam:.4g}, {h['time'][-1]:.2f} s")  # fmt: skip
    if args.output:
        np.savez(args.output, policy=res.policy, theta=res.theta, lam=res.lam, **{
            f"history_{k}": v for k, v in h.items()})  # fmt: skip
        print(f"policy and history written to {args.output}")
    return 0


def experiment(args) -> int:
    """One of the paper's experiments (see rcmdp.experiments)."""
    from .experiments import run

    run(args.name, out=args.out, seeds=args.seeds, quick=args.quick, progress=args.progress,
        parts=args.parts)
    return 0


def _progress_flag(p) -> None:
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: only on a terminal)")  # fmt: skip


def main(argv=None) -> int:
    from .algorithms import ALGORITHMS
    from .experiments import EXPERIMENTS, PARTS

    parser = argparse.ArgumentParser(prog="rcmdp", description=DESCRIPTIONS["rcmdp"])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="why robustness matters: PG, CPG, RCPG, EpiRC from data",
                       description=DESCRIPTIONS["demo"])  # fmt: skip
    p.add_argument("--domain", choices=sorted(DEMO_TITLES), default="navigation",
                   help="the true model the samples come from (default: navigation)")
    p.add_argument("--samples", type=int, default=None,
                   help="samples per state-action pair (default: the domain's, as in "
                        "'rcmdp experiment': navigation 20000, inventory 1000)")
    p.add_argument("--delta", type=float, default=0.05, help="confidence level of the budgets")
    p.add_argument("--iterations", type=int, default=400, help="training iterations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="rcmdp-demo.png", help="figure path (a .csv goes next to it)")
    _progress_flag(p)
    p.set_defaults(func=demo)

    p = sub.add_parser("solve", help="robust solve of a model file (.npz) or transitions (.csv)",
                       description=DESCRIPTIONS["solve"])  # fmt: skip
    p.add_argument("model", help="an .npz file written by RCMDP.save, or a .csv transitions table")
    p.add_argument("--budget", type=float, help="L1 budget (overrides an .npz file's)")
    p.add_argument("--delta", type=float,
                   help="the .csv is a log of observed transitions (s, a, s_next, r[, d]): "
                        "empirical kernel and Hoeffding budgets at confidence delta, the mean "
                        "observed rewards (needs --gamma)")
    p.add_argument("--gamma", type=float, help="discount factor (overrides an .npz file's)")
    p.add_argument("--support", choices=["simplex", "nominal"], help="override the support")
    p.add_argument("--method", choices=["vi", "pi"], default="vi",
                   help="value iteration (the default, as RCMDP.solve) or policy iteration")
    p.add_argument("--lam", type=float, default=0.0, help="Lagrange multiplier: r + lam d")
    p.add_argument("--tol", type=float, default=None,
                   help="certified accuracy of v in the sup norm (default 1e-8; with --beta, "
                        "the constrained solve's relative tolerance, default 1e-6)")
    p.add_argument("--horizon", type=int, help="T stages of robust backward induction instead")
    p.add_argument("--beta", type=float,
                   help="constraint threshold: solve the robust constrained problem "
                        "(needs a d column or array)")
    p.add_argument("--output", help="write v, policy, q and nature's worst-case kernel (or the "
                                    "constrained policy) to this .npz instead of printing")
    p.set_defaults(func=solve)

    p = sub.add_parser("train", help="train an algorithm on a built-in domain",
                       description=DESCRIPTIONS["train"])  # fmt: skip
    p.add_argument("--domain", default="constrained-inventory",
                   help="inventory, constrained-inventory, navigation, riverswim, machine")  # fmt: skip
    p.add_argument("--size", type=int, help="domain size (capacity, grid side, chain length)")
    p.add_argument("--budget", type=float, default=0.05, help="L1 budget of every pair")
    p.add_argument("--beta", type=float, help="constraint threshold (default: the domain's)")
    p.add_argument("--algorithm", default="rcpg", help=", ".join(ALGORITHMS))
    p.add_argument("--iterations", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", help="write policy, theta, lam and history to this .npz")
    _progress_flag(p)
    p.set_defaults(func=train_command)

    p = sub.add_parser("experiment", help="run one of the paper's experiments",
                       description=DESCRIPTIONS["experiment"])  # fmt: skip
    p.add_argument("name", choices=EXPERIMENTS)
    p.add_argument("--out", default="rcmdp-results", help="output directory (a folder per name)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="a few iterations only (smoke test)")
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="which parts to run (default: all)")  # fmt: skip
    _progress_flag(p)
    p.set_defaults(func=experiment)

    args = parser.parse_args(argv)
    np.set_printoptions(precision=4)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError) as exc:  # bad input: a message, not a traceback
        print(f"rcmdp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
