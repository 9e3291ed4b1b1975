"""Robust-Constrained Actor-Critic, RC-AC (paper, appendix, Algorithm 2), over a batch of walkers.

Each iteration moves every walker one step (the inner "while s_t is not terminal" loop of
Algorithm 2, run for ``walkers`` trajectories side by side):

1. ``a_t ~ pi_theta(. | s_t)``;
2. worst-case transitions against the critic: ``p_hat = argmin_{p in P_sa} p^T w`` with the
   Lagrangian critic ``w`` (nature minimises ``r' + gamma w``, ``r' = r + lam d``); the kernel
   is recomputed every ``kernel_every`` iterations (1: exactly Algorithm 2's per-step worst
   case);
3. ``s_{t+1} ~ p_hat``, observe ``r`` and ``d``;
4. TD error ``delta_t = r'_t + gamma w(s_{t+1}) - w(s_t)`` (Algorithm 2, "TD error");
5. critic ``w(s_t) <- w(s_t) + zeta_w(k) delta_t`` (tabular ``f``: ``grad_f w(s) = e_s``),
   actor ``theta <- theta + zeta_theta(k) delta_t grad log pi(a_t | s_t)`` (the TD error is the
   standard sample of the advantage in Algorithm 2's ``delta_t grad_theta L``);
6. the multiplier on the slowest scale: ``lam <- clip(lam - zeta_lam(k) (p0 . u - beta), 0,
   lam_max)`` with a second tabular critic ``u`` of the constraint reward ``d`` (TD on ``d``
   alone): Algorithm 2 as printed leaves ``lam`` implicit; this is the three-time-scale scheme
   the text describes (critic fastest, then actor, then ``lam``).

Walkers restart from ``p0`` after ``horizon`` steps or on entering a ``terminal`` state (where
the critic's next value is 0). Updates of walkers in the same state are averaged.
"""

from __future__ import annotations

import numpy as np

from ..model import RCMDP
from ..policy import score_sum, softmax
from ..sampler import Sampler
from ._common import (
    Recorder,
    Schedule,
    TrainResult,
    Units,
    check_count,
    check_options,
    default_horizon,
    iteration_seed,
    schedule,
)

#: Default step sizes: critics, actor, multiplier (fastest to slowest).
ZETA_W = Schedule(0.5, 0.55, 1000.0)
ZETA_THETA = Schedule(0.5, 0.75, 1000.0)
ZETA_LAM = Schedule(0.01, 0.95, 1000.0)


def _draw(rng, probs):
    """One categorical draw per row of ``probs`` (n, K)."""
    u = rng.random(probs.shape[0])[:, None]
    return np.minimum((probs.cumsum(axis=1) < u).sum(axis=1), probs.shape[1] - 1)


def _state_mean(states, values, n_states):
    """Per state: the mean of ``values`` over the walkers in it (0 elsewhere)."""
    count = np.bincount(states, minlength=n_states)
    total = np.bincount(states, weights=values, minlength=n_states)
    return np.divide(total, count, out=np.zeros(n_states), where=count > 0)


def rcac(
    model: RCMDP,
    *,
    iterations: int,
    seed: int,
    walkers: int = 64,
    horizon: int | None = None,
    zeta_w=ZETA_W,
    zeta_theta=ZETA_THETA,
    zeta_lam=ZETA_LAM,
    lam0: float = 0.0,
    lam_max: float | None = None,
    normalize: bool = True,
    constrained: bool = True,
    robust: bool = True,
    kernel_every: int = 1,
    theta0=None,
    terminal=None,
    record_every: int = 100,
    callback=None,
    progress=None,
    threads=None,
    report_on: RCMDP | None = None,
    label: str = "rcac",
) -> TrainResult:
    """Algorithm 2 on ``model``: ``iterations`` steps of ``walkers`` parallel trajectories.

    ``zeta_w`` (critics), ``zeta_theta`` (actor) and ``zeta_lam`` (multiplier) are three time
    scales, fastest first; the defaults decay as ``k^-0.55``, ``k^-0.75``, ``k^-0.95``.
    ``robust=False`` samples from the nominal kernel (a constrained actor-critic baseline).
    ``normalize`` measures the actor and multiplier steps in the model's reward units, as in
    :func:`~rcmdp.algorithms.rcpg.rcpg`.
    """
    iterations = check_count(iterations, "iterations")
    walkers = check_count(walkers, "walkers")
    kernel_every = check_count(kernel_every, "kernel_every")
    horizon = default_horizon(model.gamma) if horizon is None else check_count(horizon, "horizon")
    check_options(
        model,
        lam0=lam0,
        lam_max=lam_max,
        normalize=normalize,
        constrained=constrained,
        robust=robust,
        theta0=theta0,
        terminal=terminal,
        record_every=record_every,
        callback=callback,
        progress=progress,
        report_on=report_on,
        label=label,
    )
    if constrained and model.d is None:
        raise ValueError("constrained: the model has no constraint reward d")
    zeta_w, zeta_theta = schedule(zeta_w, "zeta_w"), schedule(zeta_theta, "zeta_theta")
    zeta_lam = schedule(zeta_lam, "zeta_lam")
    S, A, gamma = model.n_states, model.n_actions, model.gamma
    theta = np.zeros((S, A)) if theta0 is None else np.array(theta0, dtype=np.float64)
    if theta.shape != (S, A):
        raise ValueError(f"theta0: expected shape ({S}, {A})")
    stop_at = np.zeros(S, dtype=bool) if terminal is None else np.asarray(terminal, dtype=bool)
    w = np.zeros(S)  # Lagrangian critic (Algorithm 2's w(s, f), tabular f)
    u = np.zeros(S)  # constraint critic, for the lam update
    units = Units.of(model) if normalize else Units.raw()
    lam_max = units.lam_max() if lam_max is None else float(lam_max)
    lam = float(lam0) if constrained else 0.0
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    try:
        s = _draw(rng, np.broadcast_to(model.p0, (walkers, S)))
        age = np.zeros(walkers, dtype=np.int64)
    except MemoryError:
        raise ValueError(f"walkers: {walkers} walkers do not fit in memory") from None
    sampler = None if robust else Sampler(model)
    recorder = Recorder(report_on or model, iterations, record_every, callback, progress, label)

    for k in range(iterations):
        recorder.start()
        pi = softmax(theta)
        a = _draw(rng, pi[s])  # step 1
        if robust and k % kernel_every == 0:  # step 2: worst case against the critic
            sampler = Sampler(model, model.worst_case(w, lam=lam, threads=threads))
        nxt, r, d = sampler.transitions(s, a, iteration_seed(seed, k), threads=threads)  # 3
        done = stop_at[nxt]
        delta = r + lam * d + gamma * np.where(done, 0.0, w[nxt]) - w[s]  # step 4
        delta_d = d + gamma * np.where(done, 0.0, u[nxt]) - u[s]
        # Step 5: critics (fastest), then the actor, each averaged over walkers per state.
        visited = np.bincount(s, minlength=S) > 0
        w[visited] += zeta_w(k) * _state_mean(s, delta, S)[visited]
        u[visited] += zeta_w(k) * _state_mean(s, delta_d, S)[visited]
        step = zeta_theta(k) / (walkers * units.theta_divisor(lam))
        theta = theta + step * score_sum(pi, s, a, delta)
        if constrained:  # step 6: slowest time scale
            lam = lam - zeta_lam(k) * units.lam_factor() * (model.p0 @ u - model.beta)
            lam = float(np.clip(lam, 0.0, lam_max))
        # Walkers that end their episode restart from p0.
        age += 1
        restart = done | (age >= horizon)
        s = nxt
        if restart.any():
            s[restart] = _draw(rng, np.broadcast_to(model.p0, (int(restart.sum()), S)))
            age[restart] = 0
        if recorder(k, theta, lam):
            break

    return TrainResult(
        algorithm=label,
        policy=softmax(theta),
        theta=theta,
        lam=lam,
        history=recorder.history(),
        hyperparameters=dict(
            walkers=walkers,
            horizon=horizon,
            zeta_w=zeta_w,
            zeta_theta=zeta_theta,
            zeta_lam=zeta_lam,
            lam0=lam0,
            lam_max=lam_max,
            constrained=constrained,
            robust=robust,
            kernel_every=kernel_every,
            critic=w,
            constraint_critic=u,
        ),  # fmt: skip
    )
