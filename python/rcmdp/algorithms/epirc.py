"""EpiRC: the epigraph form of the robust constrained problem (Kitamura, Kozuno, Kumagai et al.,
ICLR 2025, "Near-Optimal Policy Identification in Robust Constrained MDPs via Epigraph Form"),
restated for rewards: maximise ``rho_hat(pi, r)`` subject to ``rho_hat(pi, d_k) >= beta_k``.

Robust CMDPs lack strong duality in general, and a Lagrangian with one shared worst case can be
trapped (the paper's Proposition 2; :mod:`rcmdp.algorithms.rcpg`). The epigraph form avoids
multipliers: the best level ``b`` of the return is the largest one at which

    Delta_b(pi) = max( b - rho_hat(pi, r),  max_k beta_k - rho_hat(pi, d_k) )

can be brought to ``<= 0``. One run:

1. bracket ``[lo, hi]``: ``hi`` the certified upper bound of
   :func:`rcmdp.bounds.upper_bound` (no robustly feasible policy does better: the LP's
   dual bound on a nominal model, weak duality by robust dynamic programming on a rectangular
   set, the best kernel's LP on a scenario set); ``lo`` the return of the warm start when it is
   feasible (default: the best robustly feasible deterministic policy of the multiplier search,
   ``solve_constrained(method="lagrangian")``), else ``min r / (1-gamma)``;
2. bisection on ``[lo, top]``, ``top`` (at first ``hi``) the lowest level the search has
   failed to reach: ``b = (lo + top) / 2``;
3. inner loop at ``b`` (from the best iterate so far), at most ``inner`` steps: every
   function's exact robust value, each on **its own** worst case (on a scenario set each
   scenario's value is a piece of its own); stop as soon as every constraint holds and the
   return is within half the final bracket width of ``b``;
4. level reached: ``lo`` = the return reached (often above ``b``). Missed: ``top = b``, a
   search bound only: it is not a proof that ``b`` is out of reach, so ``hi`` stays. On a
   rectangular set the inner problem's multipliers (the duals of the step below) are tried as a
   certificate: ``U(mu) < hi`` lowers ``hi`` (weak duality, as in step 1);
5. when ``[lo, top]`` has closed but ``[lo, hi]`` has not, ``top`` is retried from other
   starts (uniform; the multiplier search's policy; the LP optima of the nominal model or of
   each scenario where they are not the answer itself); a start that reaches it raises ``lo``
   and reopens ``top`` to the lowest level missed above the new ``lo`` (``hi`` when none is):
   the levels above it were missed from another start, and each costs a full inner loop; if
   no start reaches ``top``, the run ends with the gap open;
6. stop when ``hi - lo <= tol * max(1, |hi|)`` (certified), when the retries fail, or when the
   step budget ``iterations`` is spent; return the best robustly feasible iterate met.

The step (``step="auto"``, default: ``"trust"``, chosen by measurement,
``benches/bench_algorithms.py --only epigraph``): a trust-region linear programme on the
linearised pieces, ``min_{pi'} max_i [gap_i - sum_s x_i(s) (pi'(s) - pi(s)) . q_i(s)]`` with
``|pi' - pi| <= rho`` entrywise (Danskin's gradient ``x_{P_i}(s) q_{P_i}(s, a)`` of every
piece ``i`` on its own worst case ``P_i``), accepted when the exact ``Delta_b`` falls by at
least a tenth of the predicted fall, ``rho`` doubled after a good step on the boundary and
quartered after a rejected one. It handles the corners of ``Delta_b`` (several pieces active)
and the boundary of the simplex exactly, where projected steps stall. On a rectangular set
under ambiguity a worst case has kinks where the linear model fails: where the trust region
stalls short of a level, ``inner`` projected steps follow (``"gradient"`` with one constraint,
``"bundle"`` with more) before the level counts as missed. The authors' step is
``step="gradient"``: the projected step ``pi + alpha x q`` on the single active piece, ``alpha``
by Polyak's rule (the first-order gain equals ``relax`` times ``Delta_b``, capped at ``eta``
gradient spreads); ``"bundle"`` the min-norm combination of the near-active pieces' gradients,
Polyak-sized and projected; ``"pmd"`` the gradient step without the occupancy weight ``x(s)``.
They measured 0.5-26% below the LP optimum on the authors' one-kernel garnets
(``benches/RESULTS.md``), where ``"trust"`` ends at it.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from .._core import polyak_step as core_polyak_step
from .._core import project_simplex as core_project_simplex
from .._validate import check_count, check_seed, choice, real_scalar
from ..bounds import UpperBound, upper_bound
from ..certify import (
    InfeasibleError,
    as_probabilities,
    betas,
    certify,
    constraint_keys,
    dual_bound,
    is_nominal,
    raise_infeasible,
    with_upper,
)
from ..model import RCMDP
from ..multiplier_search import multiplier_search
from ..scenario import ScenarioRCMDP
from ._common import TrainResult, check_options

STEPS = ("auto", "trust", "gradient", "bundle", "pmd")
#: Pieces whose gap is within this fraction of the largest take part in a bundle step.
NEAR_ACTIVE = 0.5
#: A level counts as reached when every constraint holds and the return is within this
#: fraction of the final bracket's width (``tol * max(1, |hi|)``) below it: the bisection
#: cannot resolve levels closer than its width anyway. The bracket's lower end is then the
#: return actually reached, not the level.
REACHED = 0.5
#: Accuracy of the exact robust values inside the loop (far below the level bracket's tol).
VALUE_TOL = 1e-9
#: The trust region's first radius (policy entries move by at most this much a step) and the
#: smallest one before a level is given up.
TRUST_START, TRUST_MIN = 0.5, 1e-8
#: After the trust region stalls on a rectangular set, ``inner // FALLBACK_SHARE`` projected
#: steps more (a quarter of them ended 0.1-0.2% lower on the random CMDPs at budget 0.1-0.3).
FALLBACK_SHARE = 1
#: A level is given up once ``Delta_b`` fell by less than this fraction over that many steps
#: (a stationary point of the inner problem; more steps there only creep).
STALL_FRACTION, STALL_STEPS = 0.01, 8
#: ``record_every`` of a solve that keeps no history (only the first step is recorded).
UNRECORDED = 2**62
#: Halvings of a projected step's size in search of Polyak's target gain.
POLYAK_HALVINGS = 30


def project_simplex(y: np.ndarray) -> np.ndarray:
    """Euclidean projection of every row of ``y`` (S, A) on the probability simplex
    (sort-based, O(A log A) a row; Held, Wolfe & Crowder 1974; the core's
    ``simplex::project_simplex``).

    Each row is first shifted by its maximum (the projection does not change when a row moves
    along ``(1, ..., 1)``): near gamma = 1 the steps reach 1e16, where ``tau`` computed from the
    raw row loses the 0.5 that separates two equal entries (rows summing to 2 came back)."""
    y = np.ascontiguousarray(y, dtype=np.float64)
    return core_project_simplex(y.ravel(), y.shape[1]).reshape(y.shape)


class _Pieces:
    """The smooth pieces of ``Delta_b``: every function (``r``, each ``d_k``) on the model, or on
    every scenario of a scenario set (a function's robust value is its smallest piece). Each
    piece comes with its exact value and Danskin's gradient ``x(s) q(s, a)`` of the direct
    policy, on its own worst case."""

    def __init__(self, model, threads):
        self.threads = threads
        self.keys = ["r"] + constraint_keys(model)
        self.models = model.scenarios if isinstance(model, ScenarioRCMDP) else (model,)
        #: ``owner[i]``: the function of piece ``i`` (0: r, 1 + k: d_k).
        self.owner = np.tile(np.arange(len(self.keys)), len(self.models))
        self.evaluations = 0

    def __call__(self, pi) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(values (n,), gradients (n, S, A), q (n, S, A), occupancies (n, S))`` of every
        piece at ``pi`` (the gradient is ``occupancy[:, None] * q``)."""
        values, qs, xs = [], [], []
        for m in self.models:
            for key in self.keys:
                g = m.policy_gradient(pi, reward=key, nature="same", tol=VALUE_TOL,
                                      threads=self.threads)  # fmt: skip
                values.append(g.value)
                qs.append(g.q)
                xs.append(g.occupancy)
        self.evaluations += len(values)
        q, x = np.array(qs), np.array(xs)
        return np.array(values), x[:, :, None] * q, q, x

    def robust(self, values: np.ndarray) -> np.ndarray:
        """Each function's robust value (1 + K,): its smallest piece."""
        return values.reshape(len(self.models), len(self.keys)).min(axis=0)

    def gaps(self, values: np.ndarray, b: float, beta: np.ndarray) -> np.ndarray:
        """Every piece's part of ``Delta_b``: ``b - value`` (r) or ``beta_k - value`` (d_k)."""
        return np.concatenate(([b], beta))[self.owner] - values


def _trust_step(pi, gaps, grads, rho):
    """The trust-region linear programme ``min_{d, t} t`` s.t. ``t >= gaps_i - <grads_i, d>``,
    ``pi + d`` on the simplex, ``|d| <= rho``: ``(pi + d, predicted Delta, weights)``, the
    weights being the pieces' duals (a combination of gradients that stops the step), or None
    when the programme fails."""
    n, S, A = grads.shape
    N = S * A
    cost = np.zeros(N + 1)
    cost[-1] = 1.0
    A_ub = np.hstack([-grads.reshape(n, N), -np.ones((n, 1))])
    rows = sp.csr_array((np.ones(N), (np.repeat(np.arange(S), A), np.arange(N))), shape=(S, N + 1))
    flat = pi.ravel()
    bounds = np.column_stack([np.maximum(-flat, -rho), np.minimum(1.0 - flat, rho)])
    bounds = np.vstack([bounds, [-np.inf, np.inf]])
    res = linprog(cost, A_ub=A_ub, b_ub=-gaps, A_eq=rows, b_eq=np.zeros(S), bounds=bounds,
                  method="highs")  # fmt: skip
    if res.status != 0:
        return None
    moved = np.maximum(pi + res.x[:N].reshape(S, A), 0.0)
    moved /= moved.sum(axis=1, keepdims=True)
    return moved, float(res.x[-1]), np.maximum(-np.asarray(res.ineqlin.marginals), 0.0)


def _polyak_step(pi, q, x, target, eta, step):
    """The projected step along ``q`` (``pmd``) or ``x q`` (``gradient``) whose first-order gain
    ``sum_s x(s) (pi'(s) - pi(s)) . q(s)`` reaches ``target``, at most ``eta`` q-spreads
    (the step size by 30 halvings, in the core: ``simplex::PolyakStep``)."""
    direction = q if step == "pmd" else x[:, None] * q
    spread = float(np.max(direction.max(axis=1) - direction.min(axis=1)))
    if spread <= 0.0:
        return pi
    flat = [np.ascontiguousarray(a, dtype=np.float64).ravel() for a in (pi, direction, x, q)]
    moved = core_polyak_step(*flat, pi.shape[1], float(target), eta / spread, POLYAK_HALVINGS)
    return moved.reshape(pi.shape)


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


def _bundle_step(pi, gaps, grads, target):
    """One step on ``Delta_b`` along the min-norm element of the near-active pieces'
    gradients (tangent to the simplex), the steepest ascent direction of their minimum, sized
    by Polyak's rule and projected."""
    near = np.flatnonzero(gaps >= gaps.max() - NEAR_ACTIVE * abs(gaps.max()))
    G = grads[near]
    G = (G - G.mean(axis=2, keepdims=True)).reshape(near.size, -1)
    direction = (_min_norm_combination(G) @ G).reshape(pi.shape)
    norm2 = float(np.sum(direction * direction))
    if norm2 <= 0.0:
        return pi
    return project_simplex(pi + (target / norm2) * direction)


def _lower_level(model) -> float:
    """A return no policy falls below: the smallest one-step reward (shaping included) for
    ever (nature may move mass anywhere, so per-transition minima count)."""
    flat_r = model.flat_reward("r")[0]
    low = float(np.min(flat_r)) if flat_r.size else 0.0
    if model.shaping_r is not None:
        phi, nxt = model.shaping_r
        low += float(np.min(phi)) - max(nxt * float(np.max(phi)), nxt * float(np.min(phi)))
    lo = low / (1.0 - model.gamma)
    return lo - 1e-9 * max(1.0, abs(lo))


def _uniform(model) -> np.ndarray:
    return np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)


def _warm_start(model, warm_start, cands):
    """The first policy: the multiplier search's best feasible one (``"lagrangian"``, when it
    found one; uniform on a scenario set, which has no search), uniform (None), or the user's."""
    if warm_start is None:
        return _uniform(model)
    if isinstance(warm_start, str):
        if warm_start != "lagrangian":
            raise ValueError(
                f"warm_start: expected 'lagrangian', None or a policy, got {warm_start!r}"
            )
        if cands is None or cands.best is None:
            return _uniform(model)
        return as_probabilities(model, cands.best[1]).astype(np.float64)
    try:
        model.core_policy(warm_start)  # validates
    except (TypeError, ValueError) as exc:  # the model names it "policy"; here it is warm_start
        raise type(exc)(f"warm_start: {str(exc).removeprefix('policy: ')}") from None
    return as_probabilities(model, warm_start).astype(np.float64)


def _restarts(model, bound, cands, threads) -> list:
    """Starts for a level the search failed to reach: uniform, the multiplier search's policy,
    and the exact optima of easier problems (each scenario's LP, the nominal CMDP's LP), never
    the answer itself (on a nominal model the LP optimum is not used)."""
    starts = [_uniform(model)]
    if cands is not None and cands.best is not None:
        starts.append(as_probabilities(model, cands.best[1]).astype(np.float64))
    if is_nominal(model):
        return starts
    starts += [np.asarray(pi, dtype=np.float64) for pi in bound.policies]
    try:
        nominal = model.with_budget(0.0)
        if getattr(nominal, "bounds", None) is None:
            starts.append(nominal.solve_constrained("lp", threads=threads).policy)
    except ValueError:  # the nominal CMDP is infeasible: no start from it
        pass
    return starts


class _Search:
    """The inner loops of one run: the pieces, the step rule, the records and the best
    iterates (the best robustly feasible one, the least violating one)."""

    def __init__(self, model, step, eta, relax, threads, on_step, iterations):
        self.step, self.eta, self.relax = step, eta, relax
        self.pieces = _Pieces(model, threads)
        self.beta = betas(model)
        self.on_step, self.iterations = on_step, iterations
        self.steps, self.stopped, self.levels = 0, False, []
        self.best = None  # (return, pi): the best robustly feasible iterate
        self.least = None  # (violation, pi)
        # Where min-norm steps stall on a level, single-piece steps may still reach it; where
        # the trust region stalls at a kink of a rectangular worst case (its linear model fails
        # there), projected steps still creep past it.
        rectangular = not isinstance(model, ScenarioRCMDP) and not is_nominal(model)
        self.fallback = {"bundle": "gradient"}.get(step)
        if step == "trust" and rectangular:
            self.fallback = "gradient" if model.n_constraints == 1 else "bundle"

    def meets(self, robust: np.ndarray) -> bool:
        """Every constraint holds by more than the evaluations' accuracy: the exact values
        meet ``beta``, so ``TrainResult.satisfied`` accepts the policy."""
        return bool(np.all(robust[1:] >= self.beta + VALUE_TOL))

    def note(self, pi, robust) -> None:
        if self.meets(robust) and (self.best is None or robust[0] > self.best[0]):
            self.best = (float(robust[0]), pi)
        violation = float(np.max(self.beta - robust[1:]))
        if self.least is None or violation < self.least[0]:
            self.least = (violation, pi)

    def level(self, pi, b, budget, reach, lo, top, hi, step=None):
        """The inner loop at level ``b`` from ``pi``, at most ``budget`` steps, then, on a
        rectangular set where the trust region stalled short of the level (a kink of a worst
        case), ``budget`` projected steps more (:attr:`fallback`): ``(pi, robust values,
        reached, weights)`` with ``pi`` the iterate of smallest ``Delta_b``."""
        found = self._inner(pi, b, budget, reach, step or self.step)
        steps, smallest = found[4], found[5]
        if not found[2] and not self.stopped and step is None and self.fallback is not None:
            found = self._inner(found[0], b, max(1, budget // FALLBACK_SHARE), reach, self.fallback)
            steps, smallest = steps + found[4], min(smallest, found[5])
        pi, values, reached, weights = found[:4]
        self.levels.append(dict(level=b, inner=steps, delta=smallest, reached=reached, lo=lo,
                                top=top, hi=hi))  # fmt: skip
        return pi, self.pieces.robust(values), reached, weights

    def _inner(self, pi, b, budget, reach, step):
        """``(pi, values, reached, weights, steps taken, smallest Delta_b)``: the last iterate
        when the level is reached, else the one of smallest ``Delta_b``."""
        values, grads, q, x = self.pieces(pi)
        rho, history, weights = TRUST_START, [], None
        best = (np.inf, pi, values)
        t = 0
        while True:
            robust = self.pieces.robust(values)
            gaps = self.pieces.gaps(values, b, self.beta)
            delta = float(gaps.max())
            self.note(pi, robust)
            if delta < best[0]:
                best = (delta, pi, values)
            history.append(delta)
            if self.on_step(self.steps, pi, robust, b, delta):
                self.stopped = True
                break
            if self.meets(robust) and b - robust[0] <= reach:
                return pi, values, True, weights, t, best[0]
            stalled = (
                step == "trust"
                and len(history) > STALL_STEPS
                and (
                    history[-1 - STALL_STEPS] - delta
                    <= STALL_FRACTION * abs(history[-1 - STALL_STEPS])
                )
            )
            if t >= budget or self.steps >= self.iterations or stalled or rho < TRUST_MIN:
                break
            t += 1
            self.steps += 1
            if step != "trust":
                pi = self._first_order(pi, gaps, grads, q, x, delta, step)
                values, grads, q, x = self.pieces(pi)
                continue
            found = _trust_step(pi, gaps, grads, rho)
            if found is None or delta - found[1] <= 1e-14 * max(1.0, abs(b)):
                break  # no predicted decrease: a stationary point of the linearised problem
            moved, predicted, weights = found
            new_values, new_grads, new_q, new_x = self.pieces(moved)
            ratio = (delta - float(self.pieces.gaps(new_values, b, self.beta).max())) / (
                delta - predicted
            )
            if ratio > 0.1:
                if ratio > 0.75 and np.max(np.abs(moved - pi)) >= 0.99 * rho:
                    rho = min(1.0, 2.0 * rho)
                pi, values, grads, q, x = moved, new_values, new_grads, new_q, new_x
            else:
                rho /= 4.0
        return best[1], best[2], False, weights, t, best[0]

    def _first_order(self, pi, gaps, grads, q, x, delta, step):
        """The projected step on the pieces of largest gap: all near-active ones
        (``"bundle"``), else the active one (``"gradient"``, ``"pmd"``)."""
        if step == "bundle":
            return _bundle_step(pi, gaps, grads, self.relax * delta)
        i = int(np.argmax(gaps))
        return _polyak_step(pi, q[i], x[i], self.relax * delta, self.eta, step)


def _return_bound(model, threads) -> float:
    """``U(0)``, the best robust return of ``r`` alone (over every policy, feasible or not):
    ``min_k max_pi rho_k(pi, r)`` on a scenario set."""
    if isinstance(model, ScenarioRCMDP):
        return min(_return_bound(m, threads) for m in model.scenarios)
    return dual_bound(model, np.zeros(model.n_constraints), threads)


def _certify_level(model, weights, hi, threads) -> float:
    """On a rectangular set, the inner problem's weights as multipliers ``mu_k = w_k / w_r``
    (the pieces' duals at the last step): ``U(mu)`` bounds the optimum (weak duality)."""
    if weights is None or isinstance(model, ScenarioRCMDP) or weights[0] <= 0.0:
        return hi
    mu = weights[1:] / weights[0]
    if not np.all(np.isfinite(mu)):
        return hi
    return min(hi, dual_bound(model, mu, threads))


def _run(model, iterations, inner, step, eta, tol, warm_start, threads, on_step, relax=1.0):
    """The bisection, its inner loops and the retries; returns ``(policy, levels, steps,
    evaluations, hi)``: the best feasible (or least infeasible) policy met and the certified
    upper end of the final bracket."""
    cands = None
    lagrangian = isinstance(warm_start, str) and warm_start == "lagrangian"
    if not isinstance(model, ScenarioRCMDP) and (lagrangian or not is_nominal(model)):
        cands = multiplier_search(model, threads)
    try:
        bound = upper_bound(model, threads, cands)
    except InfeasibleError:  # the run still returns the least violating policy it meets
        bound = UpperBound(_return_bound(model, threads), None)
    search = _Search(model, step, eta, relax, threads, on_step, iterations)
    pi = _warm_start(model, warm_start, cands)
    hi = bound.upper
    robust = search.pieces.robust(search.pieces(pi)[0])
    search.note(pi, robust)
    lo = min(robust[0], hi) if search.meets(robust) else _lower_level(model)
    top, restarts, missed = hi, None, []

    def width():
        return tol * max(1.0, abs(hi))

    while not search.stopped and search.steps < iterations and hi - lo > width():
        if top - lo <= width():  # the search failed at `top` and nothing certifies it
            restarts = _restarts(model, bound, cands, threads) if restarts is None else restarts
            if not restarts:
                break
            start = restarts.pop(0)
            # a restart escapes a local solution: trust-region steps (they give up fast)
            found, robust, reached, _ = search.level(start, top, inner, REACHED * width(), lo, top,
                                                     hi, step="trust")  # fmt: skip
            if reached:
                # reopened up to the next level missed above (each cost a full inner loop)
                pi, lo = found, max(lo, min(robust[0], hi))
                top = min([m for m in missed if m > lo], default=hi)
            continue
        b = 0.5 * (lo + top)
        pi, robust, reached, weights = search.level(pi, b, inner, REACHED * width(), lo, top, hi)
        if reached:
            lo = max(lo, min(robust[0], hi))
        else:
            top = b
            missed.append(b)
            hi = _certify_level(model, weights, hi, threads)
            top = min(top, hi)
    final = search.best[1] if search.best is not None else search.least[1]
    return final, search.levels, search.steps, search.pieces.evaluations, hi


def _auto_step(model) -> str:
    """Measured (``benches/bench_algorithms.py --only epigraph``): trust-region steps end at
    the optimum where projected steps stall (nominal models, scenario sets); on rectangular
    sets under ambiguity, whose worst cases have kinks that break the linear model, they are
    followed by projected steps where they stall (:attr:`_Search.fallback`)."""
    return "trust"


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
    """EpiRC on ``model`` (see the module docstring): ``iterations`` bounds the inner
    steps in all, ``inner`` those of one level; ``tol`` the relative width of the final level
    bracket. Exact values and gradients: nothing is random, ``seed`` is accepted for the common
    interface. ``history`` has one row per recorded inner step (``iteration``, ``level``,
    ``delta`` and the usual ``robust_r``, ``robust_d``, ``nominal_r``, ``nominal_d``, ``lam``
    (NaN: no multiplier), ``time``, ``record_time``) and ``hyperparameters["levels"]`` the bisection (level,
    inner steps, best ``Delta_b``, reached, bracket).

    ``hyperparameters["upper"]`` is the certified upper end of the final bracket (an upper
    bound on the best robust return over robustly feasible policies, at most the bound that
    ``TrainResult.certify`` computes for the model).

    On a :class:`rcmdp.ScenarioRCMDP` (finite scenario set) every scenario's value of every
    function is a piece of its own (a function's robust value is its smallest piece); the upper
    level is the smallest of the kernels' own LP optima and ``warm_start="lagrangian"`` starts
    from the uniform policy (the multiplier search needs dynamic programming).
    """
    iterations = check_count(iterations, "iterations")
    check_seed(seed)
    inner = check_count(inner, "inner")
    choice(step, "step", STEPS)
    if step == "auto":
        step = _auto_step(model)
    eta = _positive(eta, "eta", "a finite step cap > 0")
    tol = _positive(tol, "tol", "a relative tolerance > 0")
    relax = _positive(relax, "relax", "a finite step factor > 0")
    if model.n_constraints == 0:
        raise ValueError("model: EpiRC needs a model with a constraint reward d")
    model.check_discounted()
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

    pi, levels, steps, evaluations, upper = _run(model, iterations, inner, step, eta, tol,
                                                 warm_start, threads, on_step, relax)  # fmt: skip
    history = {key: np.array([row[key] for row in rows]) for key in
               ("iteration", "level", "delta", "robust_r", "robust_d", "nominal_r", "nominal_d",
                "lam", "time", "record_time")}  # fmt: skip
    if not model.several_constraints:
        for key in ("robust_d", "nominal_d"):
            if history[key].ndim == 2:
                history[key] = history[key][:, 0]
    with np.errstate(divide="ignore"):
        theta = np.log(pi)
    return TrainResult(
        algorithm=label, policy=pi, theta=theta, lam=np.nan, history=history,
        hyperparameters=dict(inner=inner, step=step, eta=eta, tol=tol, levels=levels,
                             steps=steps, evaluations=evaluations, upper=upper),
    )  # fmt: skip


def epigraph_solve(model: RCMDP, *, tol=1e-6, threads=None, iterations=20_000, **options):
    """``solve_constrained(method="epigraph")``: EpiRC to ``tol``, certified by the run's upper
    bound (the upper end of its final bracket). A solution has no history: unless a callback
    asks for them, the steps after the first are not recorded (their values on the nominal
    model cost a fifth of the run)."""
    if options.get("callback") is None:
        options.setdefault("record_every", UNRECORDED)
    res = epirc(model, iterations=iterations, seed=0, tol=tol, threads=threads, **options)
    sol = certify(model, res.policy, "epigraph", None, res.hyperparameters["steps"], threads)
    if not sol.feasible:
        raise_infeasible(model, threads, np.atleast_1d(sol.constraints))
    return with_upper(sol, res.hyperparameters["upper"], tol)
