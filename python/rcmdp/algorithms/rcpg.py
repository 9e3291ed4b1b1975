"""Robust-Constrained Policy Gradient, RCPG (paper, Algorithm 1), and its baselines.

One iteration ``k`` (the paper's loop over ``k``):

1. ``pi = softmax(theta)``; the robust value ``v_hat`` of ``pi`` is computed exactly by the
   core (the ambiguity set is known), for the value nature minimises: the Lagrangian
   ``w = r + lam d`` (Proposition 2, ``worst_case="lagrangian"``, default), ``r`` or ``d``
   (the appendix's choice between the trajectory sets of ``p~`` and ``q~``);
2. nature's kernel ``p_hat = argmin_{p in P_sa} p^T v_hat`` (Algorithm 1, "worst-case
   transitions") and a batch of episodes from it (Rust sampler);
3. the Monte-Carlo gradient of the Lagrangian (Theorem "lagrange_gradient_rule")
   ``grad_theta L = mean_xi (g(xi, r) + lam g(xi, d)) sum_t grad log pi(a_t | s_t)`` and
   ``grad_lam L = mean_xi g(xi, d) - beta``;
4. ``theta <- theta + zeta_2(k) grad_theta L`` (ascent, fast time scale) and
   ``lam <- clip(lam - zeta_1(k) grad_lam L, 0, lam_max)`` (projected descent, slow time scale).
   With ``normalize=True`` (default) both steps are measured in the model's reward units
   (:class:`~rcmdp.algorithms._common.Units`: positive factors on ``zeta_2`` and ``zeta_1``);
   ``normalize=False`` is the update exactly as written.

Options beyond the paper, all off by default: ``reward_to_go`` and ``baseline`` (the exact
value, on the batch's kernel, of the reward the batch weighs, as a state baseline) for
variance; ``gradient="exact"`` replaces the Monte-Carlo estimate by its expectation, computed by the core (policy-gradient theorem on the
same kernel; Danskin's theorem makes it the robust gradient when nature minimises the
objective itself); ``lam_kp``, a proportional term on the constraint violation that damps the
primal-dual oscillation (Stooke, Achiam & Abbeel 2020): the multiplier used in step 4's theta
update is ``clip(lam + lam_kp (beta - g_d), 0, lam_max)``, while ``lam`` integrates as in the
paper.

A finding worth knowing: with the shared Lagrangian worst case (the default, Proposition 2)
the multiplier sees ``rho(pi, p_w, d)`` on the kernel that minimises ``r + lam d``, which can
lie above the robust constraint value ``rho_hat(pi, d)``; when ``lam`` is small nature then
attacks ``r`` only and the learned policy can violate the robust constraint. Taking the worst
case against ``d`` (the appendix's ``q~``) or ``"separate"`` makes the multiplier see
``rho_hat(pi, d)`` itself (tests/test_train.py shows both behaviours).

The baselines are the same loop with parts switched off: PG (nominal kernel, no constraint),
RPG (worst case against the reward value, no constraint), CPG (nominal kernel, Lagrangian).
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

NATURES = ("lagrangian", "r", "d", "separate", "nominal")
#: Default step sizes (assumption A2: both Robbins-Monro, zeta_1 = o(zeta_2)).
ZETA_THETA = Schedule(1.0, 0.6, 100.0)
ZETA_LAM = Schedule(0.1, 0.9, 100.0)
#: Accuracy of the exact robust values the algorithm computes (step 1).
VALUE_TOL = 1e-8


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``g(xi, .) = sum_t gamma^t x_t`` for every episode (rows of ``rewards``)."""
    return rewards @ (gamma ** np.arange(rewards.shape[1]))


def rewards_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``sum_{t' >= t} gamma^t' x_t'`` per step (the discount kept from time 0)."""
    disc = rewards * gamma ** np.arange(rewards.shape[1])
    return np.cumsum(disc[:, ::-1], axis=1)[:, ::-1]


def monte_carlo_gradient(pi, gamma, rewards, episodes, reward_to_go=False, baseline=None):
    """The paper's estimator ``mean_xi g(xi, x) sum_t grad log pi(a_t | s_t)`` for the
    per-step rewards ``x = rewards`` (n, T) of ``episodes`` (steps past an episode's length
    are ignored). ``reward_to_go`` weighs step ``t`` by ``sum_{t' >= t} gamma^t' x_t'``;
    ``baseline`` (S,), if given, is subtracted as ``gamma^t b(s_t)`` (unbiased: the score has
    zero mean given ``s_t``).
    """
    n, horizon = rewards.shape
    steps = np.arange(horizon)[None, :] < episodes.lengths[:, None]
    if reward_to_go:
        weights = rewards_to_go(rewards, gamma)
    else:
        weights = np.repeat(discounted_returns(rewards, gamma)[:, None], horizon, axis=1)
    s, a = episodes.states[:, :-1], episodes.actions
    if baseline is not None:
        weights = weights - (gamma ** np.arange(horizon))[None, :] * baseline[s]
    return score_sum(pi, s[steps], a[steps], weights[steps]) / n


def _nature_value(model, pi, lam, nature, start, threads):
    """Step 1: the exact value nature minimises, warm-started from the previous iteration's
    value (the policy moves little per step)."""
    return model.evaluate(pi, lam=lam, reward=nature, tol=VALUE_TOL, threads=threads,
                          start=start)  # fmt: skip


def _exact(model, pi, lam, reward, nature, threads):
    """``(grad, value)`` of ``rho(pi, K, reward)`` on nature's kernel ``K`` (core, exact)."""
    g = model.policy_gradient(pi, lam=lam, reward=reward, nature=nature, tol=VALUE_TOL,
                              threads=threads)  # fmt: skip
    return g.grad, g.value


def rcpg(
    model: RCMDP,
    *,
    iterations: int,
    seed: int,
    episodes: int = 64,
    horizon: int | None = None,
    zeta_theta=ZETA_THETA,
    zeta_lam=ZETA_LAM,
    lam0: float = 0.0,
    lam_max: float | None = None,
    normalize: bool = True,
    worst_case: str = "lagrangian",
    constrained: bool = True,
    gradient: str = "mc",
    reward_to_go: bool = False,
    baseline: bool = False,
    lam_kp: float = 0.0,
    theta0=None,
    terminal=None,
    record_every: int = 1,
    callback=None,
    progress=None,
    threads=None,
    report_on: RCMDP | None = None,
    label: str = "rcpg",
) -> TrainResult:
    """Algorithm 1 on ``model`` (its ``beta`` is the constraint threshold).

    ``worst_case`` is the value nature minimises (``"lagrangian"``, ``"r"``, ``"d"``),
    ``"separate"`` (each part of the Lagrangian on its own worst case: the exact robust
    Lagrangian of eq. "rcmdp_lagrange", before Proposition 1 merges the trajectory sets; two
    batches per iteration) or ``"nominal"`` (no adversary: CPG / PG). ``constrained=False`` fixes ``lam = 0`` (PG / RPG).
    Default schedules: ``zeta_2(k) = 1 / (1 + k/100)^0.6`` and ``zeta_1(k) = 0.1 / (1 + k/100)^0.9``
    satisfy A2 (``zeta_1 = o(zeta_2)``). ``normalize=True`` (default) measures both steps in the
    model's reward units (:class:`~rcmdp.algorithms._common.Units`: the theta step divides by
    the per-step scale ``r_max + lam d_max``, a positive step-size factor, so still ascent),
    so that the defaults work whatever the rewards' size; ``normalize=False`` is the paper's
    raw step (``lam_max`` then defaults to 100). Episodes have ``horizon`` steps (default: until
    ``gamma^T < 1e-3``) and stop early in ``terminal`` states.
    """
    iterations = check_count(iterations, "iterations")
    episodes = check_count(episodes, "episodes")
    horizon = default_horizon(model.gamma) if horizon is None else check_count(horizon, "horizon")
    check_options(model, lam0=lam0, lam_max=lam_max, lam_kp=lam_kp, normalize=normalize,
                  constrained=constrained, reward_to_go=reward_to_go, baseline=baseline,
                  theta0=theta0, terminal=terminal, record_every=record_every, callback=callback,
                  progress=progress, report_on=report_on, label=label, worst_case=worst_case,
                  gradient=gradient)  # fmt: skip
    if worst_case not in NATURES:
        raise ValueError(f"worst_case: expected one of {NATURES}, got {worst_case!r}")
    if gradient not in ("mc", "exact"):
        raise ValueError(f"gradient: expected 'mc' or 'exact', got {gradient!r}")
    if constrained and model.d is None:
        raise ValueError("constrained: the model has no constraint reward d (use 'pg' / 'rpg')")
    zeta_theta, zeta_lam = schedule(zeta_theta, "zeta_theta"), schedule(zeta_lam, "zeta_lam")
    S, A = model.n_states, model.n_actions
    theta = np.zeros((S, A)) if theta0 is None else np.array(theta0, dtype=np.float64)
    if theta.shape != (S, A) or not np.all(np.isfinite(theta)):
        raise ValueError(f"theta0: expected finite values of shape ({S}, {A})")
    units = Units.of(model) if normalize else Units.raw()
    lam_max = units.lam_max() if lam_max is None else float(lam_max)
    lam = float(lam0) if constrained else 0.0
    beta = model.beta
    # Which kernel each part of the Lagrangian is taken on: one shared trajectory set
    # (Proposition 1's simplification), or r's and d's own worst cases ("separate").
    part_nature = ("r", "d") if worst_case == "separate" else (worst_case, worst_case)
    if model.d is None:
        part_nature = (part_nature[0], part_nature[0])
    nominal_sampler = Sampler(model) if "nominal" in part_nature else None
    v_hat = {}  # nature's exact values, kept to warm-start the next evaluation
    recorder = Recorder(report_on or model, iterations, record_every, callback, progress, label)

    for k in range(iterations):
        recorder.start()
        pi = softmax(theta)
        if gradient == "exact":
            # The expectation of step 3's estimator, from the core (same kernels).
            grad_r, _ = _exact(model, pi, lam, "r", part_nature[0], threads)
            grad_d, g_d = np.zeros_like(theta), 0.0
            if model.d is not None:
                grad_d, g_d = _exact(model, pi, lam, "d", part_nature[1], threads)
        else:
            # Steps 1-2: exact robust value for nature's objective, its worst-case kernel, and
            # a batch of episodes from it (one batch per distinct kernel).
            batch, base = {}, {}
            shared = part_nature[0] == part_nature[1]
            for stream, nature in enumerate(dict.fromkeys(part_nature)):
                if baseline:
                    # The baseline is the exact value, on this kernel, of the reward the batch
                    # weighs (the core returns it with the kernel).
                    objective = "lagrangian" if shared else ("r" if stream == 0 else "d")
                    g = model.policy_gradient(pi, lam=lam, reward=objective, nature=nature,
                                              tol=VALUE_TOL, threads=threads)  # fmt: skip
                    base[nature], kernel = g.v, g.kernel
                elif nature != "nominal":
                    v_hat[nature] = _nature_value(model, pi, lam, nature, v_hat.get(nature),
                                                  threads)  # fmt: skip
                    kernel = model.worst_case(v_hat[nature], lam=lam, reward=nature,
                                              threads=threads)  # fmt: skip
                sampler = nominal_sampler if nature == "nominal" else Sampler(model, kernel)
                batch[nature] = sampler.episodes(
                    pi, horizon, episodes, iteration_seed(seed, k, stream), terminal=terminal,
                    threads=threads,
                )  # fmt: skip
            batch_r, batch_d = batch[part_nature[0]], batch[part_nature[1]]
            g_d = float(discounted_returns(batch_d.constraint, model.gamma).mean())

        # Step 4: theta ascent on the fast time scale, projected lam descent on the slow one.
        lam_theta = lam
        if constrained and lam_kp:
            lam_theta = lam + lam_kp * units.lam_factor() * (beta - g_d)
            lam_theta = float(np.clip(lam_theta, 0.0, lam_max))
        if gradient == "exact":
            grad = grad_r + lam_theta * grad_d
        elif batch_r is batch_d:
            # Step 3: the Monte-Carlo gradient of the Lagrangian r + lam d.
            b = base.get(part_nature[0])
            x = batch_r.rewards + lam_theta * batch_r.constraint
            grad = monte_carlo_gradient(pi, model.gamma, x, batch_r, reward_to_go, b)
        else:
            b_r, b_d = base.get(part_nature[0]), base.get(part_nature[1])
            grad = monte_carlo_gradient(
                pi, model.gamma, batch_r.rewards, batch_r, reward_to_go, b_r
            )
            grad = grad + lam_theta * monte_carlo_gradient(
                pi, model.gamma, batch_d.constraint, batch_d, reward_to_go, b_d
            )
        theta = theta + zeta_theta(k) * grad / units.theta_divisor(lam_theta)
        if constrained:
            lam = lam - zeta_lam(k) * units.lam_factor() * (g_d - beta)
            lam = float(np.clip(lam, 0.0, lam_max))
        if recorder(k, theta, lam):
            break

    return TrainResult(
        algorithm=label,
        policy=softmax(theta),
        theta=theta,
        lam=lam,
        history=recorder.history(),
        hyperparameters=dict(
            episodes=episodes,
            horizon=horizon,
            zeta_theta=zeta_theta,
            zeta_lam=zeta_lam,
            lam0=lam0,
            lam_max=lam_max,
            worst_case=worst_case,
            constrained=constrained,
            gradient=gradient,
            reward_to_go=reward_to_go,
            baseline=baseline,
            lam_kp=lam_kp,
        ),  # fmt: skip
    )
