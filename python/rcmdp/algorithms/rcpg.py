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
paper. ``smooth``: on a scenario set, the soft minimum over the scenarios that the exact
steps follow (:class:`_SoftMin`). ``grow``: with exact natural steps, while that multiplier
is 0, the step grows geometrically (robust natural policy gradient on ``r`` alone converges linearly so; Xiao 2022).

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

from .._validate import check_count
from ..model import RCMDP
from ..policy import score_sum, softmax
from ..sampler import Sampler
from . import options
from ._common import Recorder, TrainResult, Units, check_actor, iteration_seed, nature_kernel
from .options import Estimator, Recording, Steps, initial_lam, picks_scenarios, resolve_rcpg

# RCPG's defaults (the step sizes of assumption A2, those with exact gradients, those on a
# scenario set, the multiplier's damping, the step's growth) and their measurements live where
# its options are resolved, rcmdp.algorithms.options; here too, where the docs name them.
NATURES, ZETA_THETA, ZETA_LAM = options.NATURES, options.ZETA_THETA, options.ZETA_LAM
EXACT_ZETA_THETA, EXACT_ZETA_LAM = options.EXACT_ZETA_THETA, options.EXACT_ZETA_LAM
SCENARIO_SMOOTH, SCENARIO_ZETA_THETA = options.SCENARIO_SMOOTH, options.SCENARIO_ZETA_THETA
SCENARIO_LAM_KP, LAM_KP = options.SCENARIO_LAM_KP, options.LAM_KP
GROW, SCENARIO_GROW = options.GROW, options.SCENARIO_GROW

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


def constraint_steps(model, k, episodes) -> np.ndarray:
    """Per-step rewards of constraint ``d_k`` along ``episodes`` (n, T): read from the model's
    arrays at ``(s_t, a_t, s_{t+1})`` (the sampler returns ``d_0``'s only)."""
    flat, kind = model.flat_reward(("d", k))
    s, a, s_next = episodes.states[:, :-1], episodes.actions, episodes.states[:, 1:]
    S, A = model.n_states, model.n_actions
    if kind == "sa":
        out = flat[s * A + a]
    elif not model.is_sparse:
        out = flat[(s * A + a) * S + s_next]
    else:
        csr = model.P
        rows = s * A + a
        start = csr.indptr[rows]
        # position of s' in its row (sorted indices): a binary search per step
        pos = start + np.array([np.searchsorted(csr.indices[b:e], j) for b, e, j in
                                zip(start.ravel(), csr.indptr[rows + 1].ravel(),
                                    s_next.ravel())]).reshape(rows.shape)  # fmt: skip
        out = flat[np.minimum(pos, flat.size - 1)]
    steps = np.arange(out.shape[1])[None, :] < episodes.lengths[:, None]
    return np.where(steps, out, 0.0)


def _exact_parts(model, pi, lam, part_nature, keys, threads, smooth=0.0, units=None):
    """Step 3 in expectation (the core, exact): the gradients of r and every d_k, each on the
    kernel ``part_nature`` gives it (:class:`~rcmdp.PolicyGradient`: gradient, occupancy,
    value on that kernel). On a scenario set with ``smooth > 0`` each part on its own worst case
    is a :class:`_SoftMin` of the scenarios' gradients instead (the caller passes ``smooth=0``
    on any other model)."""
    out = []
    for key, nature in zip(["r"] + keys, part_nature):
        own = nature == "separate" or nature == key  # the part on its own worst case
        if smooth > 0.0 and own:
            scale = units.r_max if key == "r" else units.d_max
            out.append(_SoftMin.of(model, pi, key, smooth * scale * units.horizon, threads))
            continue
        out.append(model.policy_gradient(pi, lam=lam, reward=key,
                                         nature="same" if nature == "separate" else nature,
                                         tol=VALUE_TOL, threads=threads))  # fmt: skip
    return out


class _SoftMin:
    """One function's gradient on a scenario set, smoothed. The robust return
    ``min_m rho(pi, P_m, x)`` is not differentiable where two scenarios tie, and the optimum of
    a constrained scenario problem sits on such ties (on ``kitamura_garnet(seed=0)`` the
    objective and two constraints each have two scenarios within 0.01 of each other there):
    Danskin's gradient of one minimising scenario then zigzags between them. The step follows
    the soft minimum ``-tau log sum_m exp(-rho_m / tau)`` instead, whose gradient mixes the
    scenarios' gradients with weights ``softmax(-rho / tau)`` (Nesterov 2005's smoothing of a
    max). ``value`` stays the exact robust return (the minimum), which the multiplier and the
    record see."""

    def __init__(self, members, value):
        self.members, self.value = members, value  # [(PolicyGradient, weight)], min_m rho_m

    @classmethod
    def of(cls, model, pi, key, tau, threads):
        grads = [m.policy_gradient(pi, reward=key, tol=VALUE_TOL, threads=threads)
                 for m in model.scenarios]  # fmt: skip
        rho = np.array([g.value for g in grads])
        w = np.exp(-(rho - rho.min()) / tau)
        w /= w.sum()
        # weights below 1e-12 change the step by less than rounding: skip their parts
        members = [(g, float(x)) for g, x in zip(grads, w) if x > 1e-12]
        return cls(members, float(rho.min()))

    @property
    def grad(self):
        return sum(w * g.grad for g, w in self.members)


def _flat_parts(parts, weights):
    """Every (part, weight) pair, a :class:`_SoftMin` spread over its scenarios."""
    for part, w in zip(parts, weights):
        if isinstance(part, _SoftMin):
            yield from ((g, w * x) for g, x in part.members)
        else:
            yield part, w


def _natural(parts, weights, gamma):
    """The natural gradient of the softmax policy (Kakade 2001; for one part it is the advantage
    ``A(s, a) = q(s, a) - v(s)``, up to ``1 / (1 - gamma)``: Agarwal, Kakade, Lee & Mahajan 2021)
    for a Lagrangian whose parts (``r``, ``d_k``) live on different kernels: each part's
    advantage weighed by its multiplier and its occupancy ``x_p(s)``, divided by the weighted
    mix of the occupancies (a :class:`_SoftMin` part counts as its scenarios' parts). Unlike
    the plain gradient ``x(s) pi(a|s) A(s, a)`` it does not starve rarely visited states, and it does not vanish where the softmax has saturated: an action of
    probability ~0 still moves by its advantage, so a policy that has become deterministic can
    still answer a growing multiplier."""
    pairs = list(_flat_parts(parts, weights))
    total = sum(w * p.occupancy[:, None] * (p.q - p.v[:, None]) for p, w in pairs)
    mix = sum(w * p.occupancy for p, w in pairs) / sum(weights)
    floor = 1e-12 / (1.0 - gamma)
    return total / np.maximum(mix, floor)[:, None]


#: Largest logit change of one boosted step (``grow``), and the floor of the recentred logits:
#: an action ``LOGIT_FLOOR`` below its state's best has probability below 1e-26.
MAX_BOOSTED_STEP = 10.0
LOGIT_FLOOR = -60.0


def _boost(boost, grow, lam_theta, value_r, last_r, base_step):
    """The step's factor: multiplied by ``grow`` after every iteration in which no multiplier
    acts and the robust return of ``r`` rose, reset to 1 otherwise (so also before a first
    rise has been seen: ``last_r`` starts as NaN). With every
    multiplier at 0 the iteration is robust natural policy gradient on ``r`` alone, which
    converges linearly with geometrically growing steps (Xiao 2022; Li, Zhao & Lan 2022 for
    robust MDPs) where a constant step converges as 1/k; the multiplier's dynamics keep the
    base step. Capped so that one step moves no logit by more than ``MAX_BOOSTED_STEP``."""
    if np.any(lam_theta > 0.0) or not value_r > last_r:
        return 1.0, value_r
    cap = MAX_BOOSTED_STEP / base_step if base_step > 0.0 else boost
    return max(1.0, min(boost * grow, cap)), value_r


def _floor_logits(theta):
    """After a boosted step: recentre every state's logits at 0 and floor them at
    ``LOGIT_FLOOR``. The policy moves by less than 1e-26, and a later multiplier can still
    revive an action the boosted steps discarded."""
    theta = theta - theta.max(axis=1, keepdims=True)
    return np.maximum(theta, LOGIT_FLOOR)


def rcpg(
    model: RCMDP,
    *,
    iterations: int,
    seed: int,
    episodes: int = 64,
    horizon: int | None = None,
    zeta_theta=None,
    zeta_lam=None,
    lam0=0.0,
    lam_max=None,
    normalize: bool = True,
    worst_case: str = "separate",
    constrained: bool = True,
    gradient: str = "exact",
    direction: str = "natural",
    reward_to_go: bool = True,
    baseline: bool = True,
    lam_kp: float | None = None,
    grow: float | None = None,
    smooth: float | None = None,
    select: str = "best",
    theta0=None,
    terminal=None,
    record_every: int = 1,
    callback=None,
    progress=None,
    threads=None,
    report_on: RCMDP | None = None,
    label: str = "rcpg",
) -> TrainResult:
    """Algorithm 1 on ``model`` (its ``beta`` holds the constraint threshold(s)).

    **Defaults (chosen by measurement, ``benches/bench_algorithms.py --only defaults``)**: the
    model is known, so step 3 uses its expectation (``gradient="exact"``, from the core);
    every part of the Lagrangian is taken on its own worst case (``worst_case="separate"``: the
    multiplier sees the robust constraint value itself); the step is the softmax's natural
    gradient (``direction="natural"``: the parts' advantages mixed by multiplier and occupancy,
    :func:`_natural`; rarely visited states are not starved and saturated states still move;
    ``"vanilla"`` is the plain gradient); the multiplier is damped (``lam_kp=0.5``); and the
    best iterate is returned (``select="best"``: the recorded iterate with the largest robust
    return of ``r`` among those meeting every robust constraint, else the last one). Default
    steps with exact gradients: ``zeta_theta = 1`` (constant: there is no noise to average
    out) and ``zeta_lam = EXACT_ZETA_LAM = Schedule(4, 0.6, 100)``; with Monte-Carlo ones the
    A2 schedules ``ZETA_THETA``, ``ZETA_LAM`` (and the vanilla direction). While no
    multiplier acts (every constraint slack, or none: PG, RPG) the exact natural step doubles
    after every iteration that raised the robust return of ``r`` (``grow=2``; :func:`_boost`, at most ``MAX_BOOSTED_STEP`` logits
    a step, logits floored ``LOGIT_FLOOR`` below their state's best); ``grow=1`` is the
    constant step. On the inventory experiment's estimate (slack constraint) the constant step
    ended 1.77% below the optimum after 2000 iterations, the growing one at it.

    **On a scenario set** (:class:`~rcmdp.ScenarioRCMDP`, exact gradients) each part's step
    follows the soft minimum over the scenarios (``smooth=1e-3``, the temperature relative to
    the function's scale ``max|x| / (1 - gamma)``; :class:`_SoftMin`) rather than the gradient
    of the one minimising scenario, which zigzags where scenarios tie, as they do at a
    constrained optimum; the values the multiplier and the records see stay the exact minima.
    The defaults there are ``zeta_theta = SCENARIO_ZETA_THETA = Schedule(0.1)``,
    ``lam_kp = 20`` and ``grow = 1`` (measured on ``kitamura_garnet`` seeds 0-3: 0.08-0.37% below the SLSQP
    optimum after 2000 iterations, where the general defaults ended 0.75-2.20% below).
    ``smooth=0`` is Danskin's gradient of the minimising scenario.

    **The paper's literal variant** is ``gradient="mc", direction="vanilla",
    worst_case="lagrangian", reward_to_go=False, baseline=False, lam_kp=0, select="last",
    normalize=False, zeta_theta=ZETA_THETA, zeta_lam=ZETA_LAM`` (Proposition 2's shared worst
    case, the full-return estimator, the raw steps of assumption A2).

    ``worst_case`` is the value nature minimises for the episodes / gradients (``"lagrangian"``,
    ``"r"``, ``"d"``: the appendix's trajectory sets), ``"separate"`` (each part on its own worst
    case: the exact robust Lagrangian of eq. "rcmdp_lagrange", before Proposition 1 merges the
    trajectory sets) or ``"nominal"`` (no adversary: CPG / PG). ``constrained=False`` fixes
    ``lam = 0`` (PG / RPG). With several constraints ``lam`` is a (K,) vector and ``"d"`` means
    each constraint's own worst case. ``normalize=True`` measures both steps in the model's
    reward units (:class:`~rcmdp.algorithms._common.Units`), so the defaults work whatever the
    rewards' size. Episodes (``gradient="mc"``) have ``horizon`` steps (default: until
    ``gamma^T < 1e-3``) and stop early in ``terminal`` states.

    The keywords are grouped into :class:`~rcmdp.algorithms.options.Steps`,
    :class:`~rcmdp.algorithms.options.Estimator` and
    :class:`~rcmdp.algorithms.options.Recording`; every default above that depends on the model
    or on another option is resolved (and every option checked) in one place,
    :func:`~rcmdp.algorithms.options.resolve_rcpg`.
    """
    iterations = check_count(iterations, "iterations")
    steps, estimator, recording = resolve_rcpg(
        model,
        Steps(zeta_theta=zeta_theta, zeta_lam=zeta_lam, theta0=theta0, lam0=lam0,
              lam_max=lam_max, lam_kp=lam_kp, grow=grow, normalize=normalize,
              constrained=constrained),
        Estimator(gradient=gradient, direction=direction, worst_case=worst_case,
                  episodes=episodes, horizon=horizon, reward_to_go=reward_to_go,
                  baseline=baseline, smooth=smooth, terminal=terminal),
        Recording(record_every=record_every, select=select, callback=callback,
                  progress=progress, report_on=report_on, label=label),
    )  # fmt: skip
    return _rcpg(model, iterations, seed, steps, estimator, recording, threads)


def _rcpg(model, iterations: int, seed: int, steps: Steps, estimator: Estimator,
          recording: Recording, threads) -> TrainResult:  # fmt: skip
    """Algorithm 1 on options resolved by :func:`~rcmdp.algorithms.options.resolve_rcpg`."""
    zeta_theta, zeta_lam = steps.zeta_theta, steps.zeta_lam  # the paper's zeta_2, zeta_1
    lam_max, lam_kp, constrained = steps.lam_max, steps.lam_kp, steps.constrained
    worst_case = estimator.worst_case
    S, A, K = model.n_states, model.n_actions, model.n_constraints
    theta = np.zeros((S, A)) if steps.theta0 is None else np.array(steps.theta0, dtype=np.float64)
    if theta.shape != (S, A) or not np.all(np.isfinite(theta)):
        raise ValueError(f"theta0: expected finite values of shape ({S}, {A})")
    units = steps.units(model)
    scales = Units.of(model)  # the soft minimum's temperature is in reward units either way
    lam = initial_lam(steps.lam0, K) if constrained else np.zeros(K)
    beta = np.atleast_1d(np.asarray(model.beta, dtype=np.float64)) if K else np.zeros(0)
    keys = [("d", k) for k in range(K)] if model.several_constraints else ["d"] * K
    # Which kernel each part (r, d_1..d_K) is taken on: one shared trajectory set
    # (Proposition 1's simplification), or every part's own worst case ("separate").
    if worst_case == "separate":
        part_nature = ["separate"] * (K + 1)
    else:
        part_nature = [keys[0] if worst_case == "d" else worst_case] * (K + 1)
    # the soft minimum over the scenarios, where nature picks among several
    smooth = estimator.smooth if picks_scenarios(model, worst_case) else 0.0
    exact = estimator.gradient == "exact"
    nominal_sampler = Sampler(model) if "nominal" in part_nature and not exact else None
    boost, last_r = 1.0, np.nan  # no rise seen yet
    v_hat = {}  # nature's exact values, kept to warm-start the next evaluation
    recorder = Recorder(recording.report_on or model, iterations, recording.record_every,
                        recording.callback, recording.progress, recording.label,
                        objective="nominal" if worst_case == "nominal" else "robust",
                        constrained=constrained)  # fmt: skip

    def model_lam(x):
        return x if model.several_constraints else float(x[0]) if K else 0.0

    for k in range(iterations):
        recorder.start()
        pi = softmax(theta)
        if exact:
            parts = _exact_parts(model, pi, model_lam(lam), part_nature, keys, threads, smooth,
                                 scales)  # fmt: skip
            dir_r, dir_d = parts[0].grad, [p.grad for p in parts[1:]]
            g_d = np.array([p.value for p in parts[1:]])
        else:
            dir_r, dir_d, g_d = _monte_carlo_parts(
                model, pi, model_lam(lam), part_nature, keys, estimator.horizon,
                estimator.episodes, seed, k, estimator.terminal, estimator.reward_to_go,
                estimator.baseline, v_hat, nominal_sampler, threads,
            )  # fmt: skip

        # Step 4: theta ascent on the fast time scale, projected lam descent on the slow one;
        # the theta step uses the damped multiplier lam + kp (beta - g_d) (PID Lagrangian).
        lam_theta = lam
        if constrained and lam_kp:
            lam_theta = np.clip(lam + lam_kp * units.lam_factor() * (beta - g_d), 0.0, lam_max)
        weights = np.concatenate(([1.0], lam_theta))
        if estimator.direction == "natural":
            step = _natural(parts, weights, model.gamma)
        else:
            step = sum(w * g for w, g in zip(weights, [dir_r, *dir_d]))
        scale = units.theta_divisor(float(np.sum(lam_theta)) if K else 0.0)
        if steps.grow > 1.0:
            boost, last_r = _boost(boost, steps.grow, lam_theta, parts[0].value, last_r,
                                   zeta_theta(k) * np.abs(step).max() / scale)  # fmt: skip
        theta = check_actor(theta + boost * zeta_theta(k) * step / scale, k)
        if boost > 1.0:
            theta = _floor_logits(theta)
        if constrained:
            lam = np.clip(lam - zeta_lam(k) * units.lam_factor() * (g_d - beta), 0.0, lam_max)
        if recorder(k, theta, model_lam(lam)):
            break

    select = recording.select
    final_theta = recorder.best_theta if select == "best" and recorder.best_theta is not None \
        else theta  # fmt: skip
    return TrainResult(
        algorithm=recording.label,
        policy=softmax(final_theta),
        theta=final_theta,
        lam=model_lam(lam),
        history=recorder.history(),
        hyperparameters=dict(
            episodes=estimator.episodes,
            horizon=estimator.horizon,
            zeta_theta=zeta_theta,
            zeta_lam=zeta_lam,
            lam0=steps.lam0,
            lam_max=lam_max,
            worst_case=worst_case,
            constrained=constrained,
            gradient=estimator.gradient,
            direction=estimator.direction,
            reward_to_go=estimator.reward_to_go,
            baseline=estimator.baseline,
            lam_kp=lam_kp,
            grow=steps.grow,
            smooth=estimator.smooth,
            select=select,
            selected_iteration=recorder.best_iteration if select == "best" else None,
        ),  # fmt: skip
    )


def _monte_carlo_parts(model, pi, lam, part_nature, keys, horizon, episodes, seed, k, terminal,
                       reward_to_go, baseline, v_hat, nominal_sampler, threads):  # fmt: skip
    """Steps 1-3 with episodes: nature's exact value for each distinct kernel, its worst-case
    kernel, a batch of episodes from it, and the Monte-Carlo gradients of r and every d_k
    (reward-to-go and the exact baseline when asked); returns ``(grad_r, [grad_d_k], g_d)``."""
    K = len(keys)
    natures = [keys[i - 1] if n == "separate" and i else ("r" if n == "separate" else n)
               for i, n in enumerate(part_nature)]  # fmt: skip
    batches, kernels_base = {}, {}
    for stream, nature in enumerate(dict.fromkeys(natures)):
        if nature == "nominal":
            sampler = nominal_sampler
        else:
            tag = str(nature)
            v_hat[tag] = model.evaluate(pi, lam=lam, reward=nature, tol=VALUE_TOL,
                                        threads=threads, start=v_hat.get(tag))  # fmt: skip
            kernel = nature_kernel(model, v_hat[tag], pi, lam, nature, threads)
            kernels_base[nature] = kernel
            sampler = Sampler(model, kernel)
        batches[nature] = sampler.episodes(pi, horizon, episodes, iteration_seed(seed, k, stream),
                                           terminal=terminal, threads=threads)  # fmt: skip

    def part(i, key):
        batch = batches[natures[i]]
        if i == 0:
            x = batch.rewards
        elif not model.several_constraints:
            x = batch.constraint
        else:
            x = constraint_steps(model, i - 1, batch)
        b = None
        if baseline:
            nat = natures[i]
            if nat == "nominal":
                b = model.with_budget(0.0).evaluate(pi, lam=lam, reward=key, tol=VALUE_TOL,
                                                    threads=threads)  # fmt: skip
            else:
                b = model.policy_gradient(pi, lam=lam, reward=key, nature=nat, tol=VALUE_TOL,
                                          threads=threads).v  # fmt: skip
        grad = monte_carlo_gradient(pi, model.gamma, x, batch, reward_to_go, b)
        return grad, float(discounted_returns(x, model.gamma).mean())

    grad_r, _ = part(0, "r")
    grads, g_d = [], np.zeros(K)
    for i, key in enumerate(keys, start=1):
        g, g_d[i - 1] = part(i, key)
        grads.append(g)
    return grad_r, grads, g_d
