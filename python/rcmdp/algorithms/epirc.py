"""EpiRC-PGS: the epigraph form of the robust constrained problem (Kitamura, Kozuno, Kumagai et
al., ICLR 2025, "Near-Optimal Policy Identification in Robust Constrained MDPs via Epigraph
Form"), restated for rewards: maximise ``rho_hat(pi, r)`` subject to ``rho_hat(pi, d_k) >= beta_k``.

Robust CMDPs lack strong duality in general, and a Lagrangian with one shared worst case can be
trapped (the paper's Proposition 2; :mod:`rcmdp.algorithms.rcpg`). The epigraph form avoids
multipliers: the best level ``b`` of the return is the largest one at which

    Delta_b(pi) = max( b - rho_hat(pi, r),  max_k beta_k - rho_hat(pi, d_k) )

can be brought to ``<= 0``. One run:

1. bracket ``[lo, hi]``: ``hi`` the robust optimum of ``r`` alone (no constrained policy does
   better), ``lo`` the return of the warm start when it is feasible (default: the best robustly
   feasible deterministic policy of the multiplier search,
   :meth:`rcmdp.RCMDP.solve_constrained` with ``method="lagrangian"``), else ``min r / (1-gamma)``;
2. outer bisection: ``b = (lo + hi) / 2``;
3. inner loop (warm-started from the previous level's best iterate), at most ``inner`` steps:
   every function's exact robust value, each on **its own** worst-case kernel (the core);
   ``Delta_b`` and its active function ``f*``; stop as soon as every constraint holds and the
   return is within half the final bracket width of ``b`` (Polyak steps approach
   ``Delta_b = 0`` from above without crossing it); otherwise one
   projected ascent step on ``f*`` alone, with Danskin's gradient ``x_{P_f*}(s) q_{P_f*}(s, a)``
   of the direct tabular policy ``pi(a|s)`` on ``f*``'s worst case ``P_f*``;
4. level reached: ``lo`` = the return reached; else ``hi = b``;
5. stop when ``hi - lo <= tol * max(1, |hi|)`` or the step budget ``iterations`` is spent; return
   the best robustly feasible iterate met (largest ``rho_hat(pi, r)``).

The step (``step="auto"``, default, chosen by measurement, ``benches/bench_algorithms.py --only
defaults``): with one constraint ``"gradient"``, the authors' projected step
``pi + alpha x q`` on the single active function, ``alpha`` by Polyak's rule for a known target
(the step whose first-order gain ``sum_s x(s) (pi'(s) - pi(s)) . q(s)`` equals ``relax``
times ``Delta_b``, found by bisection since the projected gain is monotone in it, capped at
``eta`` in units of the gradient's spread); with two or more, ``"bundle"``: the min-norm
combination of the near-active functions' gradients (tangent to the simplex), the steepest
direction for their minimum, Polyak-sized, since single-function steps zigzag between three or
more functions; a level the bundle has not reached after ``inner`` steps gets ``inner`` more
``"gradient"`` steps before it is declared unreachable (measured: bundle steps alone closed
the bracket 1.2% below the LP optimum on a sparse two-constraint CMDP and 4% below the SLSQP
reference on ``kitamura_garnet(seed=1)``; with the fallback and the reach rule of step 3 both
end within 0.3%; an explicit ``step="bundle"`` has no fallback). ``step="pmd"`` is the policy-mirror form of step 3 with a
Euclidean mirror map: every state moves along ``q_{P_f*}(s, .)`` without the occupancy weight ``x(s)`` (so states that are rarely visited are
not starved), projected, sized by the same rule; it measured worse than both at budget > 0.
"""

from __future__ import annotations

import time

import numpy as np

from .._validate import choice, real_scalar
from ..constrained import (
    CERT_TOL,
    as_probabilities,
    betas,
    certify,
    constraint_keys,
    solve_lagrangian,
)
from ..model import RCMDP
from ..scenario import ScenarioRCMDP
from ._common import TrainResult, check_count, check_options, check_seed

STEPS = ("auto", "bundle", "gradient", "pmd")
#: Functions whose gap is within this fraction of the largest take part in a bundle step.
NEAR_ACTIVE = 0.5
#: A level counts as reached when every constraint holds and the return is within this
#: fraction of the final bracket's width (``tol * max(1, |hi|)``) below it: Polyak steps aim
#: at ``Delta_b = 0`` and approach the level set geometrically, from above, without crossing
#: it; the bisection cannot resolve levels closer than its width anyway. The bracket's lower
#: end is then the return actually reached, not the level.
REACHED = 0.5
#: Accuracy of the exact robust values inside the loop (far below the level bracket's tol).
VALUE_TOL = 1e-9


def project_simplex(y: np.ndarray) -> np.ndarray:
    """Euclidean projection of every row of ``y`` (S, A) on the probability simplex
    (sort-based, O(A log A) a row; Held, Wolfe & Crowder 1974).

    Each row is first shifted by its maximum (the projection does not change when a row moves
    along ``(1, ..., 1)``): near gamma = 1 the steps reach 1e16, where ``tau`` computed from the
    raw row loses the 0.5 that separates two equal entries (rows summing to 2 came back)."""
    n = y.shape[1]
    y = y - y.max(axis=1, keepdims=True)
    u = -np.sort(-y, axis=1)
    css = np.cumsum(u, axis=1) - 1.0
    k = np.arange(1, n + 1)
    cond = u - css / k > 0
    rho = n - 1 - np.argmax(cond[:, ::-1], axis=1)
    tau = css[np.arange(y.shape[0]), rho] / (rho + 1.0)
    return np.maximum(y - tau[:, None], 0.0)


class _Functions:
    """Exact robust values of ``r`` and every ``d_k`` for a policy, each on its own worst case,
    warm-started from the previous policy's values."""

    def __init__(self, model: RCMDP, threads):
        self.model, self.threads = model, threads
        self.keys = ["r"] + constraint_keys(model)
        self.starts: dict = {}
        self.evaluations = 0

    def values(self, pi) -> np.ndarray:
        out = np.empty(len(self.keys))
        for i, key in enumerate(self.keys):
            v = self.model.evaluate(pi, reward=key, tol=VALUE_TOL, threads=self.threads,
                                    start=self.starts.get(i))  # fmt: skip
            self.starts[i] = v
            out[i] = self.model.p0 @ v
        self.evaluations += len(self.keys)
        return out

    def gradient(self, pi, i):
        """``(q (S, A), x (S,))`` of function ``i`` on its own worst case (Danskin)."""
        g = self.model.policy_gradient(pi, reward=self.keys[i], nature="same", tol=VALUE_TOL,
                                       threads=self.threads)  # fmt: skip
        return g.q, g.occupancy


def _delta(values: np.ndarray, b: float, beta: np.ndarray) -> tuple[float, int]:
    """``Delta_b`` and the index of its active function (0: r, 1 + k: d_k)."""
    gaps = np.concatenate(([b - values[0]], beta - values[1:]))
    i = int(np.argmax(gaps))
    return float(gaps[i]), i


def _polyak_step(pi, q, x, target, eta, step):
    """The projected step along ``q`` (``pmd``) or ``x q`` (``gradient``) whose first-order gain
    ``sum_s x(s) (pi'(s) - pi(s)) . q(s)`` reaches ``target``, at most ``eta`` q-spreads."""
    direction = q if step == "pmd" else x[:, None] * q
    spread = float(np.max(direction.max(axis=1) - direction.min(axis=1)))
    if spread <= 0.0:
        return pi
    alpha_max = eta / spread

    def moved(alpha):
        return project_simplex(pi + alpha * direction)

    def gain(p):
        return float(np.sum(x[:, None] * (p - pi) * q))

    if gain(moved(alpha_max)) <= target:
        return moved(alpha_max)
    lo, hi = 0.0, alpha_max
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if gain(moved(mid)) < target:
            lo = mid
        else:
            hi = mid
    return moved(hi)


def _min_norm_combination(G: np.ndarray) -> np.ndarray:
    """Weights ``mu`` on the simplex minimising ``||sum_i mu_i G_i||`` (Frank-Wolfe on the
    Gram matrix; G is (n, m), n small)."""
    n = G.shape[0]
    gram = G @ G.T
    mu = np.full(n, 1.0 / n)
    for _ in range(100):
        grad = gram @ mu
        i = int(np.argmin(grad))
        d = -mu
        d[i] += 1.0
        curvature = d @ gram @ d
        if curvature <= 0:
            break
        gamma = float(np.clip(-(grad @ d) / curvature, 0.0, 1.0))
        if gamma <= 1e-12:
            break
        mu = mu + gamma * d
    return mu


def _bundle_step(pi, funcs, vals, b, beta, target):
    """One step on ``Delta_b`` along the min-norm element of the near-active functions'
    gradients (each on its own worst case; tangent to the simplex), the steepest ascent
    direction of their minimum, sized by Polyak's rule and projected."""
    gaps = np.concatenate(([b - vals[0]], beta - vals[1:]))
    near = np.flatnonzero(gaps >= gaps.max() - NEAR_ACTIVE * abs(gaps.max()))
    grads = []
    for i in near:
        q, x = funcs.gradient(pi, int(i))
        g = x[:, None] * q
        grads.append((g - g.mean(axis=1, keepdims=True)).ravel())
    G = np.array(grads)
    direction = (_min_norm_combination(G) @ G).reshape(pi.shape)
    norm2 = float(np.sum(direction * direction))
    if norm2 <= 0.0:
        return pi
    return project_simplex(pi + (target / norm2) * direction)


def _upper_level(model, threads) -> float:
    """The robust optimum of ``r`` alone: no constrained policy's return is above it. On a
    scenario set (no dynamic programming) ``min_k max_pi rho_k(pi, r)``, each scenario solved
    exactly: an upper bound, since ``max_pi min_k <= min_k max_pi``."""
    if isinstance(model, ScenarioRCMDP):
        return min(_upper_level(m, threads) for m in model.scenarios)
    sol = model.solve(lam=np.zeros(model.n_constraints) if model._d_vector else 0.0,
                      method="pi", tol=CERT_TOL, threads=threads)  # fmt: skip
    return float(model.p0 @ sol.v) + CERT_TOL


def _lower_level(model) -> float:
    """A return no policy falls below: the smallest one-step reward (shaping included) for
    ever (nature may move mass anywhere, so per-transition minima count)."""
    low = float(np.min(model._r)) if model._r.size else 0.0
    if model.shaping_r is not None:
        phi, nxt = model.shaping_r
        low += float(np.min(phi)) - max(nxt * float(np.max(phi)), nxt * float(np.min(phi)))
    lo = low / (1.0 - model.gamma)
    return lo - 1e-9 * max(1.0, abs(lo))


def _warm_start(model, warm_start, threads):
    if warm_start is None:
        return np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
    if isinstance(warm_start, str):
        if warm_start != "lagrangian":
            raise ValueError(f"warm_start: expected 'lagrangian', None or a policy, got {warm_start!r}")
        if isinstance(model, ScenarioRCMDP):  # the multiplier search needs robust solves
            return np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
        try:
            return solve_lagrangian(model, threads=threads).policy
        except ValueError:  # infeasible for deterministic policies: start uniform
            return np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
    try:
        model._policy(warm_start)  # validates
    except (TypeError, ValueError) as exc:  # the model names it "policy"; here it is warm_start
        raise type(exc)(f"warm_start: {str(exc).removeprefix('policy: ')}") from None
    return as_probabilities(model, warm_start).astype(np.float64)


def _run(model, iterations, inner, step, eta, tol, warm_start, threads, on_step, relax=1.0,
         fallback=None):  # fmt: skip
    """The bisection and its inner loops; returns the best feasible (or least infeasible)
    policy, the bisection's history and the number of inner steps taken. With ``fallback``
    (a step), a level that ``inner`` steps of ``step`` did not reach gets ``inner`` more steps
    of ``fallback`` before it is declared unreachable. ``on_step`` returning True stops the run
    there (with the best policy met so far)."""
    beta = betas(model)
    funcs = _Functions(model, threads)
    pi = _warm_start(model, warm_start, threads)
    hi = _upper_level(model, threads)
    vals = funcs.values(pi)
    feasible = bool(np.all(vals[1:] >= beta))
    lo = min(vals[0], hi) if feasible else _lower_level(model)
    best = (vals[0], pi) if feasible else None
    least = (float(np.max(beta - vals[1:])), pi)
    levels, steps, stopped = [], 0, False
    while not stopped and steps < iterations and hi - lo > tol * max(1.0, abs(hi)):
        b = 0.5 * (lo + hi)
        best_delta, best_pi, reached, t = np.inf, pi, False, 0
        level_step, budget = step, inner
        while True:  # vals are pi's values
            delta, active = _delta(vals, b, beta)
            violation = float(np.max(beta - vals[1:]))
            meets = bool(np.all(vals[1:] >= beta))  # strictly: the user checks d >= beta
            if meets and (best is None or vals[0] > best[0]):
                best = (vals[0], pi)
            if violation < least[0]:
                least = (violation, pi)
            if delta < best_delta:
                best_delta, best_pi = delta, pi
            if on_step(steps, pi, vals, b, delta):
                stopped = True
                break
            if meets and b - vals[0] <= REACHED * tol * max(1.0, abs(hi)):
                reached = True
                break
            if t >= budget and fallback is not None and level_step != fallback:
                level_step, budget = fallback, budget + inner
            if t >= budget or steps >= iterations:
                break
            if level_step == "bundle":
                pi = _bundle_step(pi, funcs, vals, b, beta, relax * delta)
            else:
                q, x = funcs.gradient(pi, active)
                pi = _polyak_step(pi, q, x, relax * delta, eta, level_step)
            vals = funcs.values(pi)
            t += 1
            steps += 1
        levels.append(dict(level=b, inner=t, delta=best_delta, reached=reached, lo=lo, hi=hi))
        if stopped:
            break
        if reached:
            lo = max(lo, min(vals[0], hi))
        else:
            hi = b
            if best_pi is not pi:
                pi = best_pi
                vals = funcs.values(pi)
    final = best[1] if best is not None else least[1]
    return final, levels, steps, funcs.evaluations


def _positive(x, name: str, expected: str) -> float:
    """A finite real number > 0 (numpy floats and 0-d arrays included), as a float."""
    value = real_scalar(x, name)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name}: expected {expected}, got {x!r}")
    return value


def epirc(
    model: RCMDP,
    *,
    iterations: int,
    seed: int,
    inner: int = 200,
    step: str = "auto",
    eta: float = 1.0,
    tol: float = 1e-5,
    warm_start="lagrangian",
    relax: float = 1.5,
    record_every: int = 1,
    callback=None,
    progress=None,
    threads=None,
    report_on: RCMDP | None = None,
    label: str = "epirc",
) -> TrainResult:
    """EpiRC-PGS on ``model`` (see the module docstring): ``iterations`` bounds the inner
    steps in all, ``inner`` those of one level; ``tol`` the relative width of the final level
    bracket. Exact values and gradients: nothing is random, ``seed`` is accepted for the common
    interface. ``history`` has one row per recorded inner step (``iteration``, ``level``,
    ``delta`` and the usual ``robust_r``, ``robust_d``, ``nominal_r``, ``nominal_d``, ``lam``
    (NaN: no multiplier), ``time``, ``record_time``) and ``hyperparameters["levels"]`` the bisection (level,
    inner steps, best ``Delta_b``, reached, bracket).

    On a :class:`rcmdp.ScenarioRCMDP` (finite scenario set) every value is the minimum over the
    scenarios and every gradient the minimising scenario's; the upper level is ``min_k max_pi
    rho_k(pi, r)`` and ``warm_start="lagrangian"`` starts from the uniform policy (the
    multiplier search needs dynamic programming).
    """
    iterations = check_count(iterations, "iterations")
    check_seed(seed)
    inner = check_count(inner, "inner")
    choice(step, "step", STEPS)
    fallback = None
    if step == "auto":  # measured: the single-active step wins with one constraint, not more
        step = "gradient" if model.n_constraints == 1 else "bundle"
        # measured: where the bundle stalls on a level, single-active steps still reach it
        fallback = "gradient" if step == "bundle" else None
    eta = _positive(eta, "eta", "a finite step cap > 0")
    tol = _positive(tol, "tol", "a relative tolerance > 0")
    relax = _positive(relax, "relax", "a finite step factor > 0")
    if model.n_constraints == 0:
        raise ValueError("model: EpiRC needs a model with a constraint reward d")
    model._check_discounted()
    check_options(model, record_every=record_every, callback=callback, progress=progress,
                  report_on=report_on, label=label)  # fmt: skip
    rows, t0, spent = [], time.perf_counter(), [0.0]
    every = int(record_every)
    nominal = (report_on or model).with_budget(0.0)
    reported = report_on or model
    keys = ["r"] + constraint_keys(model)

    def on_step(k, pi, vals, b, delta):
        if k % every:
            return False
        t_rec = time.perf_counter()
        # The values of the model the user asked to report on (the shaped one's are vals).
        own = vals if reported is model else np.array(
            [reported.robust_return(pi, reward=key, tol=1e-8) for key in keys])  # fmt: skip
        nom = [nominal.robust_return(pi, reward=key, tol=1e-8) for key in keys]
        record_time = time.perf_counter() - t_rec
        spent[0] += record_time
        rows.append(dict(iteration=k, level=b, delta=delta, robust_r=own[0],
                         robust_d=own[1:].copy(), nominal_r=nom[0], nominal_d=np.array(nom[1:]),
                         lam=np.nan, time=time.perf_counter() - t0 - spent[0],
                         record_time=record_time))  # fmt: skip
        return callback is not None and bool(callback(k, dict(rows[-1])))

    pi, levels, steps, evaluations = _run(model, iterations, inner, step, eta, tol, warm_start,
                                          threads, on_step, relax, fallback)  # fmt: skip
    history = {key: np.array([row[key] for row in rows]) for key in
               ("iteration", "level", "delta", "robust_r", "robust_d", "nominal_r", "nominal_d",
                "lam", "time", "record_time")}  # fmt: skip
    if not model._d_vector:
        for key in ("robust_d", "nominal_d"):
            if history[key].ndim == 2:
                history[key] = history[key][:, 0]
    with np.errstate(divide="ignore"):
        theta = np.log(pi)
    return TrainResult(
        algorithm=label, policy=pi, theta=theta, lam=np.nan, history=history,
        hyperparameters=dict(inner=inner, step=step, fallback=fallback, eta=eta, tol=tol, levels=levels,
                             steps=steps, evaluations=evaluations),
    )  # fmt: skip


def epigraph_solve(model: RCMDP, *, tol=1e-6, threads=None, iterations=20_000, **options):
    """``solve_constrained(method="epigraph")``: EpiRC to ``tol``, certified."""
    from ..constrained import raise_infeasible

    res = epirc(model, iterations=iterations, seed=0, tol=tol, threads=threads, **options)
    sol = certify(model, res.policy, "epigraph", None, res.hyperparameters["steps"], threads)
    if not sol.feasible:
        raise_infeasible(model, threads, sol.constraints)
    return sol
