"""Figures of the experiments (matplotlib, PNG); every figure writes its numbers as CSV next to it."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def write_csv(path: Path, rows: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _plt():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display needed
    import matplotlib.pyplot as plt

    return plt


def _bands(curves, key):
    """Per algorithm: iterations, mean and std over seeds of ``key``."""
    out = {}
    for label in dict.fromkeys(c["algorithm"] for c in curves):
        rows = [c for c in curves if c["algorithm"] == label]
        its = sorted({c["iteration"] for c in rows})
        by = {it: [c[key] for c in rows if c["iteration"] == it] for it in its}
        keep = [it for it in its if len(by[it]) == len(by[its[0]])]
        out[label] = (np.array(keep), np.array([np.mean(by[i]) for i in keep]),
                      np.array([np.std(by[i]) for i in keep]))  # fmt: skip
    return out


def learning_curves(curves, beta, path: Path, title: str) -> None:
    """Robust return of r and of d (on the estimate) over iterations, mean +- std over seeds.

    ``curves``: records ``{"algorithm", "seed", "iteration", "robust_r", "robust_d"}``, or a
    :class:`~rcmdp.TrainResult` or a list of them (one curve per algorithm). The constraint
    panels' y-axes cover the last 90% of training (and beta), where the story is: the first
    iterates, often far below, are clipped.
    """
    curves = _records(curves)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, name, also in ((axes[0], "robust_r", "robust return of r", []),
                                (axes[1], "robust_d", "robust return of d", [beta])):  # fmt: skip
        tails = [np.atleast_1d(np.asarray(also, dtype=float))]
        for label, (it, mean, std) in _bands(curves, key).items():
            frac = it / max(it.max(), 1)  # RC-AC runs more, shorter iterations
            ax.plot(frac, mean, label=label)
            ax.fill_between(frac, mean - std, mean + std, alpha=0.2)
            tails.append(mean[frac >= 0.1])
        ax.set_ylim(*_focus(np.concatenate(tails)))
        ax.set_xlabel("fraction of training")
        ax.set_ylabel(name)
    axes[1].axhline(beta, color="k", ls="--", lw=1, label="beta")
    axes[1].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    write_csv(path.with_suffix(".csv"), [
        {"algorithm": c["algorithm"], "seed": c["seed"], "iteration": c["iteration"],
         "robust_r": c["robust_r"], "robust_d": c["robust_d"]} for c in curves
    ])  # fmt: skip


def _focus(values: np.ndarray) -> tuple[float, float]:
    """Y-limits around ``values`` (their finite range, padded by a tenth, never empty)."""
    values = values[np.isfinite(values)]
    if values.size == 0:
        return -1.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    pad = 0.1 * (hi - lo) or 0.05 * max(abs(lo), 1.0)
    return lo - pad, hi + pad


def _records(curves) -> list:
    """Curve records from records, a TrainResult or a list of TrainResults."""
    from ..algorithms import TrainResult

    results = [curves] if isinstance(curves, TrainResult) else curves
    if isinstance(results, (list, tuple)) and results and all(
        isinstance(r, TrainResult) for r in results
    ):
        return [
            {"algorithm": res.algorithm, "seed": 0, "iteration": int(i), "robust_r": float(r),
             "robust_d": float(np.ravel(d)[0]) if np.size(d) else np.nan}
            for res in results
            for i, r, d in zip(res.history["iteration"], res.history["robust_r"],
                               res.history.get("robust_d", [np.nan] * len(res.history["iteration"])))
        ]  # fmt: skip
    if not isinstance(results, (list, tuple)) or not all(isinstance(c, dict) for c in results):
        raise TypeError(
            "curves: expected a TrainResult, a list of TrainResults, or a list of records "
            f"(dicts with algorithm, seed, iteration, robust_r, robust_d), got {type(curves).__name__}"
        )
    return list(results)


def lambda_curves(curves, path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, (it, mean, std) in _bands(curves, "lam").items():
        if np.all(mean == 0):
            continue
        frac = it / max(it.max(), 1)
        ax.plot(frac, mean, label=label)
        ax.fill_between(frac, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("fraction of training")
    ax.set_ylabel("lam")
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    write_csv(path.with_suffix(".csv"), [
        {"algorithm": c["algorithm"], "seed": c["seed"], "iteration": c["iteration"],
         "lam": c["lam"]} for c in curves
    ])  # fmt: skip


def satisfaction(summary_rows, path: Path, title: str) -> None:
    """Fraction of plausible models on which the constraint holds, per algorithm (mean over
    seeds), with the seeds whose policy meets it on the true model and on the worst case."""
    plt = _plt()
    labels = [r["algorithm"] for r in summary_rows]
    frac = [r["plausible_satisfied"] for r in summary_rows]
    err = [r["plausible_satisfied_std"] for r in summary_rows]
    fig, ax = plt.subplots(figsize=(8, 4))
    x = np.arange(len(labels))
    frac, err = np.array(frac), np.array(err)
    yerr = np.vstack([np.minimum(err, frac), np.minimum(err, 1.0 - frac)])  # stay within [0, 1]
    ax.bar(x, frac, yerr=yerr, color="tab:blue", alpha=0.8, label="plausible models (+- std)")
    seeds = np.array([r["seeds"] for r in summary_rows], dtype=float)
    ax.plot(x, np.array([r["true_satisfied"] for r in summary_rows]) / seeds, "k^",
            label="true model (share of seeds)")  # fmt: skip
    ax.plot(x, np.array([r["robust_satisfied"] for r in summary_rows]) / seeds, "rv",
            label="worst case (share of seeds)")  # fmt: skip
    ax.set_xticks(x, labels, rotation=25, ha="right", fontsize=8)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel("constraint satisfied")
    ax.legend(fontsize=7, loc="upper center", ncol=3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    write_csv(path.with_suffix(".csv"), [
        {k: r[k] for k in ("algorithm", "seeds", "plausible_satisfied", "plausible_satisfied_std",
                           "true_satisfied", "robust_satisfied")} for r in summary_rows
    ])  # fmt: skip


def shaping(rows, path: Path, title: str) -> None:
    """Iterations to 95% of the final robust return, with and without Lyapunov shaping."""
    plt = _plt()
    labels = list(dict.fromkeys(r["shaping"] for r in rows))
    its = [[r["iterations_to_95"] for r in rows if r["shaping"] == s] for s in labels]
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.bar(labels, [np.mean(v) for v in its], yerr=[np.std(v) for v in its], alpha=0.8)
    ax.set_ylabel("iterations to 95% of final robust return")
    ax.set_xlabel("shaping")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    write_csv(path.with_suffix(".csv"), rows)
