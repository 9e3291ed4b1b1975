"""The paper's data-driven protocol: data from a true model, an ambiguity set at confidence
``delta``, training on it, and evaluation of every learned policy four ways.

1. ``n_per_pair`` transitions are sampled from every ``(s, a)`` of the true model;
2. ``RCMDP.from_counts(counts, ..., delta)``: empirical nominal kernel, Hoeffding budgets;
3. the constraint threshold ``beta`` is set on that estimate so that the robust constraint is
   active and feasible: a quarter of the way from the robust constraint return of the robust
   reward-optimal policy to the best robust constraint return (a tighter constraint is out of
   reach of the paper's policy gradient within the experiment's iterations; see docs/experiments.md);
4. each learned policy is evaluated (a) on the estimated nominal model, (b) on the worst case in
   the ambiguity set, (c) on the true model and on ``n_models`` plausible models drawn from the
   posterior ``Dirichlet(counts + prior)`` of every observed row (entries never observed keep
   probability 0: the posterior of a prior concentrated on the observed support), reporting the
   returns and whether (the fraction of models on which) ``rho(pi, d) >= beta``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..domains import sample_counts
from ..model import RCMDP


@dataclass
class Setup:
    """A domain's true model, the data, the estimated RCMDP and the plausible models."""

    name: str
    truth: RCMDP
    counts: object
    estimate: RCMDP
    plausible: list
    delta: float
    n_per_pair: int


def active_beta(model: RCMDP, fraction: float = 0.25) -> float:
    """``fraction`` of the way from the robust ``d``-return of the robust reward-optimal policy
    to the best robust ``d``-return (both on ``model``): an active, robustly feasible
    constraint for ``0 < fraction < 1``."""
    d_of_r_opt = model.robust_return(model.solve(method="pi").policy, reward="d")
    d_only = model.replace(r=model.d, d=None, shaping_r=None, shaping_d=None)
    best_d = float(model.p0 @ d_only.solve(method="pi").v)
    return d_of_r_opt + fraction * (best_d - d_of_r_opt)


def _posterior_rows(counts_rows: np.ndarray, prior: float, rng) -> np.ndarray:
    """One Dirichlet draw per row over its observed entries."""
    observed = counts_rows > 0
    alpha = np.where(observed, counts_rows + prior, 0.0)
    g = rng.standard_gamma(np.where(observed, alpha, 1.0)) * observed
    return g / g.sum(axis=1, keepdims=True)


def plausible_models(estimate: RCMDP, counts, n_models: int, seed: int, prior: float = 0.5):
    """``n_models`` nominal models (budget 0) drawn from the posterior around the estimate."""
    rng = np.random.default_rng(seed)
    S, A = estimate.n_states, estimate.n_actions
    models = []
    if sp.issparse(counts):
        c = sp.csr_array(counts, dtype=np.float64)
        n = np.asarray(c.sum(axis=1)).ravel()
        for _ in range(n_models):
            data = c.data.copy()
            g = rng.standard_gamma(data + prior)
            row = np.repeat(np.arange(c.shape[0]), np.diff(c.indptr))
            sums = np.bincount(row, weights=g, minlength=c.shape[0])
            data = g / np.where(sums[row] > 0, sums[row], 1.0)
            P = sp.csr_array((data, c.indices, c.indptr), shape=c.shape)
            # Unsampled pairs keep the estimate's self-loop.
            P = sp.csr_array(P + sp.csr_array(estimate.P).multiply((n == 0)[:, None]))
            models.append(estimate.replace(P=P, budget=0.0))
        return models
    flat = np.asarray(counts, dtype=np.float64).reshape(S * A, S)
    seen = flat.sum(axis=1) > 0
    est_flat = np.asarray(estimate.P).reshape(S * A, S)
    for _ in range(n_models):
        P = est_flat.copy()  # unsampled pairs keep the estimate's self-loop
        P[seen] = _posterior_rows(flat[seen], prior, rng)
        models.append(estimate.replace(P=P.reshape(S, A, S), budget=0.0))
    return models


def build(name, truth: RCMDP, n_per_pair: int, delta: float, seed: int, n_models: int = 100,
          beta_fraction: float = 0.25):  # fmt: skip
    """Steps 1 to 3 (``beta`` by :func:`active_beta` with ``beta_fraction``) and the plausible
    models of step 4."""
    counts = sample_counts(truth, n_per_pair, seed)
    zero = np.zeros((truth.n_states, truth.n_actions))
    base = RCMDP.from_counts(counts, zero, truth.gamma, delta, support=truth.support)
    estimate = RCMDP(base.P, truth.r, truth.gamma, base.budget_array(), d=truth.d, p0=truth.p0,
                     support=truth.support)  # fmt: skip
    estimate = estimate.replace(beta=active_beta(estimate, beta_fraction))
    plausible = plausible_models(estimate, counts, n_models, seed + 1)
    return Setup(name, truth.replace(beta=estimate.beta), counts, estimate, plausible, delta,
                 n_per_pair)  # fmt: skip


def evaluate(setup: Setup, policy) -> dict:
    """Step 4 for one policy: returns and constraint verdicts."""
    est, beta, tol = setup.estimate, setup.estimate.beta, 1e-8
    nominal = est.with_budget(0.0)
    out = {
        "nominal_r": nominal.robust_return(policy, reward="r", tol=tol),
        "nominal_d": nominal.robust_return(policy, reward="d", tol=tol),
        "robust_r": est.robust_return(policy, reward="r", tol=tol),
        "robust_d": est.robust_return(policy, reward="d", tol=tol),
        "true_r": setup.truth.robust_return(policy, reward="r", tol=tol),
        "true_d": setup.truth.robust_return(policy, reward="d", tol=tol),
    }
    r_m = np.array([m.robust_return(policy, reward="r", tol=tol) for m in setup.plausible])
    d_m = np.array([m.robust_return(policy, reward="d", tol=tol) for m in setup.plausible])
    has = r_m.size > 0
    out.update(
        plausible_r_mean=float(r_m.mean()) if has else np.nan,
        plausible_r_p05=float(np.quantile(r_m, 0.05)) if has else np.nan,
        plausible_satisfied=float((d_m >= beta).mean()) if has else np.nan,
        robust_satisfied=bool(out["robust_d"] >= beta - 1e-9),
        true_satisfied=bool(out["true_d"] >= beta - 1e-9),
        nominal_satisfied=bool(out["nominal_d"] >= beta - 1e-9),
    )
    return out
