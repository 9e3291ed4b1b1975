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

**Default: the exact critic** (``critic="exact"``, chosen by measurement,
``benches/bench_algorithms.py --only defaults``: the TD critic of Algorithm 2 ends 3-10% from the
optimum and violates the constraint on small random CMDPs within a few thousand iterations).
The model is known, so the critic of steps 4-5 is the expectation the TD error estimates: the
exact robust q-values of ``r`` and of every ``d_k``, each on its own worst case (the core);
the actor takes, in every state a walker visits,
the all-actions step ``pi(a|s) A_lam(s, a)`` (the expectation over ``a_t`` of
``A_lam(s, a_t) grad log pi(a_t|s)``; Allen et al. 2017, "Mean Actor-Critic") weighed by the
share of walkers there; ``A_lam = A_r + lam . A_d``, with one group of walkers per part
(``r`` and every ``d_k``) moving under that part's own worst case. The multiplier sees the exact robust
constraint values and is damped (``lam_kp``), and the best recorded feasible iterate is
returned (``select="best"``). ``critic="td"``, ``lam_kp=0``, ``select="last"`` is Algorithm 2
as printed (with the constraint critic above).
"""

from __future__ import annotations

import numpy as np

from .._validate import check_count
from ..model import RCMDP
from ..policy import score_sum, softmax
from ..sampler import Sampler
from . import options
from ._common import Recorder, TrainResult, check_actor, iteration_seed, nature_kernel
from .options import CriticEstimator, Recording, Steps, resolve_rcac

#: Default step sizes of the TD critic: critics, actor, multiplier (fastest to slowest); those
#: of the exact critic. Every default is resolved in :func:`~rcmdp.algorithms.options.resolve_rcac`.
ZETA_W, ZETA_THETA, ZETA_LAM = options.RCAC_ZETA_W, options.RCAC_ZETA_THETA, options.RCAC_ZETA_LAM
EXACT_ZETA_THETA, EXACT_ZETA_LAM = options.RCAC_EXACT_ZETA_THETA, options.RCAC_EXACT_ZETA_LAM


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
    zeta_theta=None,
    zeta_lam=None,
    lam0: float = 0.0,
    lam_max: float | None = None,
    normalize: bool = True,
    constrained: bool = True,
    robust: bool = True,
    kernel_every: int = 1,
    critic: str = "exact",
    lam_kp: float = 0.5,
    theta0=None,
    terminal=None,
    record_every: int | None = None,
    select: str = "best",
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
    :func:`~rcmdp.algorithms.rcpg.rcpg`. The keywords are grouped into
    :class:`~rcmdp.algorithms.options.Steps`, :class:`~rcmdp.algorithms.options.CriticEstimator`
    and :class:`~rcmdp.algorithms.options.Recording`, whose critic-dependent defaults are
    resolved (and every option checked) by :func:`~rcmdp.algorithms.options.resolve_rcac`.
    """
    iterations = check_count(iterations, "iterations")
    steps, estimator, recording = resolve_rcac(
        model,
        Steps(zeta_w=zeta_w, zeta_theta=zeta_theta, zeta_lam=zeta_lam, theta0=theta0,
              lam0=lam0, lam_max=lam_max, lam_kp=lam_kp, normalize=normalize,
              constrained=constrained),
        CriticEstimator(critic=critic, walkers=walkers, horizon=horizon, robust=robust,
                        kernel_every=kernel_every, terminal=terminal),
        Recording(record_every=record_every, select=select, callback=callback,
                  progress=progress, report_on=report_on, label=label),
    )  # fmt: skip
    run = _rcac_exact if estimator.critic == "exact" else _rcac_td
    return run(model, iterations, seed, steps, estimator, recording, threads)


def _rcac_td(model, iterations: int, seed: int, steps: Steps, estimator: CriticEstimator,
             recording: Recording, threads) -> TrainResult:  # fmt: skip
    """Algorithm 2 with its TD critic, on options resolved by
    :func:`~rcmdp.algorithms.options.resolve_rcac`."""
    zeta_w, zeta_theta, zeta_lam = steps.zeta_w, steps.zeta_theta, steps.zeta_lam
    constrained, robust, walkers = steps.constrained, estimator.robust, estimator.walkers
    S, A, gamma = model.n_states, model.n_actions, model.gamma
    theta = np.zeros((S, A)) if steps.theta0 is None else np.array(steps.theta0, dtype=np.float64)
    if theta.shape != (S, A):
        raise ValueError(f"theta0: expected shape ({S}, {A})")
    terminal = estimator.terminal
    stop_at = np.zeros(S, dtype=bool) if terminal is None else np.asarray(terminal, dtype=bool)
    w = np.zeros(S)  # Lagrangian critic (Algorithm 2's w(s, f), tabular f)
    u = np.zeros(S)  # constraint critic, for the lam update
    units = steps.units(model)
    lam = float(steps.lam0) if constrained else 0.0
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    try:
        s = _draw(rng, np.broadcast_to(model.p0, (walkers, S)))
        age = np.zeros(walkers, dtype=np.int64)
    except MemoryError:
        raise ValueError(f"walkers: {walkers} walkers do not fit in memory") from None
    sampler = None if robust else Sampler(model)
    recorder = Recorder(recording.report_on or model, iterations, recording.record_every,
                        recording.callback, recording.progress, recording.label,
                        objective="robust" if robust else "nominal",
                        constrained=constrained)  # fmt: skip

    for k in range(iterations):
        recorder.start()
        pi = softmax(theta)
        a = _draw(rng, pi[s])  # step 1
        if robust and k % estimator.kernel_every == 0:  # step 2: worst case against the critic
            sampler = Sampler(model, nature_kernel(model, w, pi, lam, "lagrangian", threads))
        nxt, r, d = sampler.transitions(s, a, iteration_seed(seed, k), threads=threads)  # 3
        done = stop_at[nxt]
        delta = r + lam * d + gamma * np.where(done, 0.0, w[nxt]) - w[s]  # step 4
        delta_d = d + gamma * np.where(done, 0.0, u[nxt]) - u[s]
        # Step 5: critics (fastest), then the actor, each averaged over walkers per state.
        visited = np.bincount(s, minlength=S) > 0
        w[visited] += zeta_w(k) * _state_mean(s, delta, S)[visited]
        u[visited] += zeta_w(k) * _state_mean(s, delta_d, S)[visited]
        step = zeta_theta(k) / (walkers * units.theta_divisor(lam))
        theta = check_actor(theta + step * score_sum(pi, s, a, delta), k)
        if constrained:  # step 6: slowest time scale
            lam = lam - zeta_lam(k) * units.lam_factor() * (model.p0 @ u - model.beta)
            lam = float(np.clip(lam, 0.0, steps.lam_max))
        # Walkers that end their episode restart from p0.
        age += 1
        restart = done | (age >= estimator.horizon)
        s = nxt
        if restart.any():
            s[restart] = _draw(rng, np.broadcast_to(model.p0, (int(restart.sum()), S)))
            age[restart] = 0
        if recorder(k, theta, lam):
            break

    if recording.select == "best" and recorder.best_theta is not None:
        theta = recorder.best_theta
    return TrainResult(
        algorithm=recording.label,
        policy=softmax(theta),
        theta=theta,
        lam=lam,
        history=recorder.history(),
        hyperparameters=dict(
            walkers=walkers,
            horizon=estimator.horizon,
            zeta_w=zeta_w,
            zeta_theta=zeta_theta,
            zeta_lam=zeta_lam,
            lam0=steps.lam0,
            lam_max=steps.lam_max,
            constrained=constrained,
            robust=robust,
            kernel_every=estimator.kernel_every,
            critic=w,
            constraint_critic=u,
        ),  # fmt: skip
    )


def _rcac_exact(model, iterations: int, seed: int, steps: Steps, estimator: CriticEstimator,
                recording: Recording, threads) -> TrainResult:  # fmt: skip
    """RC-AC with the exact critic (see the module docstring), on options resolved by
    :func:`~rcmdp.algorithms.options.resolve_rcac`."""
    zeta_theta, zeta_lam = steps.zeta_theta, steps.zeta_lam
    lam_max, lam_kp, constrained = steps.lam_max, steps.lam_kp, steps.constrained
    robust, walkers, horizon = estimator.robust, estimator.walkers, estimator.horizon
    S, A, K, gamma = model.n_states, model.n_actions, model.n_constraints, model.gamma
    theta = np.zeros((S, A)) if steps.theta0 is None else np.array(steps.theta0, dtype=np.float64)
    if theta.shape != (S, A) or not np.all(np.isfinite(theta)):
        raise ValueError(f"theta0: expected finite values of shape ({S}, {A})")
    terminal = estimator.terminal
    stop_at = np.zeros(S, dtype=bool) if terminal is None else np.asarray(terminal, dtype=bool)
    units = steps.units(model)
    lam = np.zeros(K)
    if constrained:
        lam = np.broadcast_to(np.asarray(steps.lam0, dtype=np.float64), (K,)).copy()
    beta = np.atleast_1d(np.asarray(model.beta, dtype=np.float64)) if K else np.zeros(0)
    keys = ["r"] + ([("d", k) for k in range(K)] if model.several_constraints else ["d"] * K)
    nature = "same" if robust else "nominal"
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    n_parts = 1 + (K if constrained else 0)
    # One group of walkers per part (r, d_1..d_K), each moving under its part's own worst case
    # (the analogue of RCPG's separate trajectory sets).
    s = _draw(rng, np.broadcast_to(model.p0, (n_parts * walkers, S))).reshape(n_parts, walkers)
    age = np.zeros((n_parts, walkers), dtype=np.int64)
    recorder = Recorder(recording.report_on or model, iterations, recording.record_every,
                        recording.callback, recording.progress, recording.label,
                        objective="robust" if robust else "nominal",
                        constrained=constrained)  # fmt: skip

    def model_lam(x):
        return x if model.several_constraints else float(x[0]) if K else 0.0

    for k in range(iterations):
        recorder.start()
        pi = softmax(theta)
        # Critic: exact robust q-values of r and of every d_k, each on its own worst case.
        parts = [model.policy_gradient(pi, reward=key, nature=nature, tol=1e-8, threads=threads)
                 for key in keys[:n_parts]]  # fmt: skip
        g_d = np.array([p.value for p in parts[1:]])
        lam_theta = lam
        if constrained and lam_kp:
            lam_theta = np.clip(lam + lam_kp * units.lam_factor() * (beta - g_d), 0.0, lam_max)
        # Actor: the all-actions step in every state a walker of a part occupies, by its share.
        weights = np.concatenate(([1.0], lam_theta))
        step = np.zeros((S, A))
        for i, p in enumerate(parts):
            share = np.bincount(s[i], minlength=S) / walkers
            step += weights[i] * share[:, None] * pi * (p.q - p.v[:, None])
        scale = units.theta_divisor(float(np.sum(lam_theta)) if K else 0.0) * (1.0 - gamma)
        theta = check_actor(theta + zeta_theta(k) * step / scale, k)
        if constrained:
            lam = np.clip(lam - zeta_lam(k) * units.lam_factor() * (g_d - beta), 0.0, lam_max)
        # Walkers: one step under their part's worst case, restarts from p0.
        for i, p in enumerate(parts):
            a = _draw(rng, pi[s[i]])
            nxt, _, _ = Sampler(model, p.kernel).transitions(
                s[i], a, iteration_seed(seed, k, i), threads=threads)  # fmt: skip
            age[i] += 1
            restart = stop_at[nxt] | (age[i] >= horizon)
            s[i] = nxt
            if restart.any():
                s[i, restart] = _draw(rng, np.broadcast_to(model.p0, (int(restart.sum()), S)))
                age[i, restart] = 0
        if recorder(k, theta, model_lam(lam)):
            break

    select = recording.select
    if select == "best" and recorder.best_theta is not None:
        theta = recorder.best_theta
    return TrainResult(
        algorithm=recording.label, policy=softmax(theta), theta=theta, lam=model_lam(lam),
        history=recorder.history(),
        hyperparameters=dict(walkers=walkers, horizon=horizon, zeta_theta=zeta_theta,
                             zeta_lam=zeta_lam, lam0=steps.lam0, lam_max=lam_max,
                             constrained=constrained, robust=robust, critic="exact",
                             lam_kp=lam_kp, select=select,
                             selected_iteration=recorder.best_iteration),
    )  # fmt: skip
