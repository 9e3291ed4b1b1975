"""What every learning algorithm shares: step-size schedules, the result type, the per-iteration
record of exact returns, seeds, progress and callbacks."""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import _progress
from .._repr import fields_repr, summarize
from .._validate import (
    check_count,
    finite_scalar,
    fits_in_memory,
)
from ..bounds import upper_bound
from ..certify import certify, with_upper
from ..model import RCMDP
from ..policy import softmax
from ..scenario import ScenarioRCMDP


@dataclass(frozen=True)
class Schedule:
    """Step size ``zeta(k) = scale / (1 + k / offset) ** power``.

    With ``0.5 < power <= 1`` it satisfies the Robbins-Monro conditions of assumption A2
    (``sum zeta = inf``, ``sum zeta^2 < inf``); a slower time scale needs a larger ``power``
    (``zeta_1 = o(zeta_2)``). ``power = 0`` is a constant step.
    """

    scale: float
    power: float = 0.0
    offset: float = 1.0

    def __call__(self, k: int) -> float:
        return self.scale / (1.0 + k / self.offset) ** self.power


def schedule(x, name: str) -> Callable[[int], float]:
    """A float (constant), a :class:`Schedule`, or any callable ``k -> step``."""
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        if not (math.isfinite(x) and x >= 0):
            raise ValueError(f"{name}: expected a step size >= 0, got {x}")
        return Schedule(float(x))
    if callable(x):
        # Called once here so that a wrong callable fails now, naming the argument.
        try:
            first = x(0)
        except Exception as exc:
            raise TypeError(f"{name}: calling it as {name}(0) failed ({exc!r})") from None
        if isinstance(first, bool) or not isinstance(first, (int, float, np.floating, np.integer)) \
                or not (math.isfinite(first) and first >= 0):  # fmt: skip
            raise ValueError(f"{name}: expected {name}(0) to be a step size >= 0, got {first!r}")
        return x
    raise TypeError(f"{name}: expected a float, a Schedule or a callable k -> step, got {x!r}")


def iteration_seed(seed: int, k: int, stream: int = 0) -> int:
    """A 64-bit seed for iteration ``k`` (independent streams, reproducible)."""
    return int(np.random.SeedSequence([seed, k, stream]).generate_state(1, np.uint64)[0])


def nature_kernel(model, v, pi, lam, reward, threads):
    """Nature's worst-case kernel against the value ``v`` of ``pi`` (P's layout): on an
    s-rectangular set nature answers the policy itself (its kernel depends on ``pi``), so the
    episodes are drawn from its answer to ``pi``; on s,a-rectangular sets from the per-pair
    worst case of ``v``."""
    if model.rectangular == "s":
        return model.worst_case(v, lam=lam, reward=reward, threads=threads, policy=pi)[0]
    return model.worst_case(v, lam=lam, reward=reward, threads=threads)


def check_actor(theta: np.ndarray, k: int) -> np.ndarray:
    """``theta`` after the actor step of iteration ``k``, refused when a step size too large
    for the rewards (``zeta_theta=1e308``) overflowed it (the policy would be NaN)."""
    if not np.all(np.isfinite(theta)):
        raise ValueError(
            f"zeta_theta: the actor step of iteration {k} made theta non-finite "
            f"(a step size too large for these rewards)"
        )
    return theta


def default_horizon(gamma: float) -> int:
    """Episodes long enough that the discount has fallen below 1e-3 (at most 10^4 steps)."""
    check_discounted(gamma)
    if gamma <= 0.0:
        return 1
    return int(min(10_000, math.ceil(math.log(1e-3) / math.log(gamma))))


def check_discounted(gamma: float) -> None:
    """Training optimises and reports discounted returns: gamma = 1 has no default horizon
    and no infinite-horizon robust return."""
    if gamma >= 1.0:
        raise ValueError(
            "gamma: training needs gamma < 1 (it optimises and reports discounted returns); "
            "gamma = 1 models are for finite-horizon solves, solve(horizon=T)"
        )


def _nonnegative(x, name: str, optional: bool = False) -> float | None:
    if x is None and optional:
        return None
    value = finite_scalar(x, name)
    if value < 0:
        raise ValueError(f"{name}: expected a number >= 0, got {value}")
    return value


def _flag(x, name: str, optional: bool = False):
    if (x is None and optional) or isinstance(x, (bool, np.bool_)):
        return x
    raise TypeError(f"{name}: expected True or False, got {x!r}")


def _check_callback(x) -> None:
    """A callable that takes ``(k, record)``: checked on its signature, before any iteration
    (``callback=object`` is callable, yet fails at its first call)."""
    if not callable(x):
        raise TypeError(f"callback: expected a callable (k, record) or None, got {x!r}")
    try:
        inspect.signature(x).bind(0, {})
    except TypeError:
        raise TypeError(f"callback: expected a callable of (k, record), got {x!r}") from None
    except ValueError:  # no signature to read (some builtins): it is tried at the first record
        pass


def check_options(model: RCMDP, **options) -> None:
    """The arguments every learning algorithm shares, checked before the first iteration (each
    error names its argument). Options not given (or None where allowed) are skipped."""
    S, A = model.n_states, model.n_actions
    for name, x in options.items():
        if name == "lam0" and np.ndim(x) == 1:  # one multiplier per constraint
            if len(x) != model.n_constraints:
                raise ValueError(
                    f"lam0: expected one multiplier per constraint, shape "
                    f"({model.n_constraints},), got length {len(x)}"
                )
            for value in x:
                _nonnegative(value, name)
        elif name in ("lam0", "lam_kp"):
            _nonnegative(x, name)
        elif name == "lam_max":
            _nonnegative(x, name, optional=True)
        elif name in ("normalize", "constrained", "reward_to_go", "baseline", "robust"):
            _flag(x, name)
        elif name == "progress":
            _flag(x, name, optional=True)
        elif name == "record_every":
            check_count(x, name)
        elif name == "callback" and x is not None:
            _check_callback(x)
        elif name in ("worst_case", "gradient") and not isinstance(x, str):
            raise ValueError(f"{name}: expected a string option, got {x!r}")
        elif name == "label" and not isinstance(x, str):
            raise TypeError(f"label: expected a string, got {type(x).__name__}")
        elif name == "report_on" and x is not None:
            if not isinstance(x, RCMDP):
                raise TypeError(f"report_on: expected an rcmdp.RCMDP, got {type(x).__name__}")
            if (x.n_states, x.n_actions) != (S, A):
                raise ValueError(f"report_on: expected a model with S={S}, A={A}")
            check_discounted(x.gamma)
        elif name == "theta0" and x is not None:
            try:
                theta = np.asarray(x, dtype=np.float64)
            except (TypeError, ValueError):
                raise TypeError(f"theta0: expected an ({S}, {A}) array of numbers") from None
            if theta.shape != (S, A) or not np.all(np.isfinite(theta)):
                raise ValueError(f"theta0: expected finite values of shape ({S}, {A})")
        elif name == "terminal" and x is not None:
            mask = np.asarray(x)
            if mask.dtype != np.bool_ or mask.shape != (S,):
                raise ValueError(f"terminal: expected a boolean mask of shape ({S},)")


def _shaping_scale(model, phi, nxt) -> float:
    """Largest ``|phi(s) - next phi(s')|`` over the nominal kernel's transitions: the per-step
    size of a shaping term (far below ``max|phi|`` for a smooth potential)."""
    if model.is_sparse:
        csr = model.P
        s = np.repeat(np.arange(csr.shape[0]), np.diff(csr.indptr)) // model.n_actions
        nxt_state = csr.indices
    else:
        s, _, nxt_state = np.nonzero(model.P)
    return float(np.abs(phi[s] - nxt * phi[nxt_state]).max()) if s.size else 0.0


@dataclass(frozen=True)
class Units:
    """Step-size units that make the default schedules independent of the reward scale.

    With ``r_max = max|r|``, ``d_max = max|d|`` (per step) and ``D = d_max / (1 - gamma)``: the
    theta step divides the Lagrangian gradient by ``r_max + lam d_max`` (the per-step scale of
    ``r + lam d``), the lam step uses the relative violation ``(g_d - beta) / D`` times
    ``r_max / d_max`` (lam is in units of ``r`` per ``d``), and the default ``lam_max`` is
    ``100 r_max / d_max``. ``Units.raw()`` is the paper's plain step.
    """

    r_max: float = 1.0
    d_max: float = 1.0
    horizon: float = 1.0
    normalized: bool = False

    @classmethod
    def of(cls, model) -> Units:
        flat_r = model.flat_reward("r")[0]
        flat_d = model.flat_reward(("d", 0))[0] if model.has_constraint else None
        r = float(np.abs(flat_r).max()) if flat_r.size else 0.0
        d = float(np.abs(flat_d).max()) if flat_d is not None and flat_d.size else 0.0
        for sh, target in ((model.shaping_r, "r"), (model.shaping_d, "d")):
            if sh is not None:
                extra = _shaping_scale(model, *sh)
                r, d = (r + extra, d) if target == "r" else (r, d + extra)
        r = r if r > 0 else 1.0
        horizon = 1.0 / (1.0 - model.gamma) if model.gamma < 1.0 else 1.0
        return cls(r, d if d > 0 else r, horizon, True)

    @classmethod
    def raw(cls) -> Units:
        return cls()

    def theta_divisor(self, lam: float) -> float:
        return self.r_max + lam * self.d_max if self.normalized else 1.0

    def lam_factor(self) -> float:
        if not self.normalized:
            return 1.0
        return self.r_max / (self.d_max * self.d_max * self.horizon)

    def lam_max(self) -> float:
        return 100.0 * self.r_max / self.d_max if self.normalized else 100.0


#: Accuracy of :meth:`TrainResult.satisfied`'s evaluations, and its default slack.
SATISFIED_TOL = 1e-10


@dataclass
class TrainResult:
    """The outcome of :func:`rcmdp.train`.

    ``policy`` (S, A) are the returned probabilities ``softmax(theta)``: with ``select="best"``
    (RCPG's and RC-AC's default) the best robustly feasible recorded iterate, at
    :attr:`selected_iteration`, else the last one; ``lam`` the last multiplier; ``history``
    maps names to per-record arrays: ``iteration``, ``robust_r`` and
    ``robust_d`` (exact robust returns ``rho_hat(pi, P, r)`` and ``rho_hat(pi, P, d)`` of the
    model the algorithm was asked to solve), ``nominal_r``, ``nominal_d`` (on the nominal
    kernel), ``lam``, ``time`` (cumulative wall time of the algorithm's own steps, records
    excluded) and ``record_time``.
    """

    algorithm: str
    policy: np.ndarray
    theta: np.ndarray
    lam: float
    history: dict[str, np.ndarray]
    hyperparameters: dict = field(default_factory=dict)

    @property
    def selected_iteration(self) -> int | None:
        """The iteration whose recorded iterate ``policy`` is (``select="best"``), or None when
        ``policy`` is the last iterate."""
        it = self.hyperparameters.get("selected_iteration")
        return None if it is None else int(it)

    def __repr__(self) -> str:
        # Training has no convergence certificate: the repr reports where it stopped and the
        # record of the policy it returns (the selected one, whose values and multiplier differ
        # from the last record's).
        h = self.history
        iterations = h.get("iteration", np.array([]))
        shown = len(iterations) - 1
        selected = self.selected_iteration
        at = np.flatnonzero(iterations == selected) if selected is not None else []
        if len(at):
            shown = int(at[0])
        record = {k: (v[shown] if len(v) else None) for k, v in h.items()}
        robust_d = record.get("robust_d")
        if robust_d is not None and np.all(np.isnan(robust_d)):
            robust_d = None  # no constraint
        lam = record.get("lam", self.lam) if selected is not None else self.lam
        return fields_repr(
            "TrainResult", algorithm=self.algorithm, S=self.policy.shape[0],
            A=self.policy.shape[1],
            iterations=int(iterations[-1]) + 1 if len(iterations) else None,
            records=len(iterations), selected=selected, robust_r=record.get("robust_r"),
            robust_d=robust_d, lam=lam, time_s=h["time"][-1] if len(h.get("time", ())) else None,
        )  # fmt: skip

    def plot(self, model=None, axes=None):
        """Learning curves on matplotlib axes: the robust return of ``r`` and, with a
        constraint, of each ``d_k`` over the iterations (the thresholds ``beta`` drawn when
        ``model`` is given), the selected iterate marked. ``axes``: one axis, or two with a
        constraint (default: a new figure). Returns the axes."""
        import matplotlib.pyplot as plt
        from matplotlib.axes import Axes

        if model is not None:
            _check_model(model)
        h = self.history
        it = np.asarray(h.get("iteration", []))
        robust_d = np.asarray(h.get("robust_d", np.full(len(it), np.nan)), dtype=float)
        has_d = robust_d.size > 0 and not np.all(np.isnan(robust_d))
        if axes is None:
            _, axes = plt.subplots(1, 1 + has_d, figsize=(5 + 5 * has_d, 3.5), squeeze=False)
            axes = axes[0]
        axes = np.atleast_1d(np.asarray(axes, dtype=object))
        if axes.ndim != 1 or len(axes) < 1 + has_d or not all(isinstance(a, Axes) for a in axes):
            raise TypeError(
                f"axes: expected {'two matplotlib axes (r and d)' if has_d else 'a matplotlib axis'}"
                f" or None, got {type(axes.tolist()[0] if axes.size == 1 else axes).__name__}"
            )
        axes[0].plot(it, h.get("robust_r", []), label=self.algorithm)
        axes[0].set_ylabel("robust return of r")
        if has_d:
            columns = robust_d.reshape(len(it), -1)
            for k in range(columns.shape[1]):
                name = "d" if columns.shape[1] == 1 else f"d[{k}]"
                axes[1].plot(it, columns[:, k], label=f"{self.algorithm} {name}")
            if model is not None:
                for b in np.atleast_1d(model.beta):
                    axes[1].axhline(float(b), color="k", ls="--", lw=1, label="beta")
            axes[1].set_ylabel("robust return of d")
        for ax in axes[: 1 + has_d]:
            if self.selected_iteration is not None:
                ax.axvline(self.selected_iteration, color="grey", ls=":", lw=1, label="selected")
            ax.set_xlabel("iteration")
            ax.legend(fontsize=7)
        return axes

    def to_pandas(self):
        """The history as a ``pandas.DataFrame``, one row per record (pandas is optional).

        A history entry with one value per constraint (2-D) becomes columns ``name[j]``.
        """
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError(
                "TrainResult.to_pandas needs pandas, which rcmdp does not require: "
                "pip install pandas"
            ) from exc
        columns = {}
        for key, values in self.history.items():
            values = np.asarray(values)
            if values.ndim == 2:
                columns.update({f"{key}[{j}]": values[:, j] for j in range(values.shape[1])})
            else:
                columns[key] = values
        return pd.DataFrame(columns)

    def satisfied(self, model: RCMDP, tol: float | None = None) -> bool:
        """Whether the policy meets every robust constraint, ``rho_hat(pi, d_k) >= beta_k -
        tol``. The default ``tol=None`` is the accuracy of the evaluation made here
        (:data:`SATISFIED_TOL`): a policy whose exact robust values meet the constraints is
        accepted whatever the rounding of the evaluation. EpiRC keeps as feasible only policies
        whose values exceed ``beta`` by its own evaluations' accuracy, so every policy it
        returns as feasible passes this test."""
        _check_model(model)
        if model.n_constraints == 0:
            raise ValueError("model: has no constraint reward d, so no constraint to satisfy")
        tol = SATISFIED_TOL if tol is None else _nonnegative(tol, "tol")
        d = model.robust_return(self.policy, reward="d", tol=SATISFIED_TOL)
        return bool(np.all(d >= model.beta - tol))

    def certify(self, model: RCMDP, tol: float = 1e-6):
        """The policy's certificate on ``model`` (a constrained one): a
        :class:`rcmdp.ConstrainedSolution` with its exact robust values, ``upper`` (an upper
        bound on the best robust return over robustly feasible policies,
        :func:`rcmdp.bounds.upper_bound`) and ``gap = upper - value``; ``converged`` says whether the gap is within ``tol``
        relative (no warning is issued)."""
        _check_model(model)
        if model.n_constraints == 0:
            raise ValueError("model: has no constraint reward d, so nothing to certify")
        tol = _nonnegative(tol, "tol")
        sol = certify(
            model, self.policy, self.algorithm, None, len(self.history.get("iteration", ()))
        )
        return with_upper(sol, upper_bound(model).upper, tol)


def _check_model(model) -> None:
    if not isinstance(model, (RCMDP, ScenarioRCMDP)):
        raise TypeError(
            f"model: expected an rcmdp.RCMDP or rcmdp.ScenarioRCMDP, got {type(model).__name__}"
        )


class Recorder:
    """Exact returns of the current policy every ``every`` iterations, a progress bar (tqdm, on
    terminals and in notebooks: :mod:`rcmdp._progress`), and the user's callback ``callback(k, record) -> bool | None`` (True stops)."""

    KEYS = ("iteration", "robust_r", "robust_d", "nominal_r", "nominal_d", "lam", "time",
            "record_time")  # fmt: skip

    def __init__(self, model, iterations, every, callback, progress, label, objective="robust",
                 constrained=True):  # fmt: skip
        self.model, self.nominal = model, model.with_budget(0.0)
        # The best recorded iterate for the algorithm's own problem: the largest (robust or
        # nominal) return of r among those meeting every (robust or nominal) constraint.
        self.objective, self.constrained = objective, constrained and model.n_constraints > 0
        self.best_theta, self.best_iteration, self._best_value = None, None, -np.inf
        self.iterations, self.every, self.callback = iterations, max(1, int(every)), callback
        # The history keeps a row of at least len(KEYS) + 2 K floats per record: a run whose
        # history no machine holds (iterations=10**15) is refused now, not after days.
        row = len(self.KEYS) + 2 * model.n_constraints
        fits_in_memory(iterations, "iterations", -(-iterations // self.every) * row)
        self.rows: list[dict] = []
        self.label = label
        self.bar = _progress.bar(iterations, label, progress)
        self.elapsed = 0.0
        self._t = time.perf_counter()

    def start(self) -> None:
        self._t = time.perf_counter()

    def _returns(self, pi):
        m, n = self.model, self.nominal
        has_d = m.n_constraints > 0
        tol = 1e-8
        return {
            "robust_r": m.robust_return(pi, reward="r", tol=tol),
            "robust_d": m.robust_return(pi, reward="d", tol=tol) if has_d else np.nan,
            "nominal_r": n.robust_return(pi, reward="r", tol=tol),
            "nominal_d": n.robust_return(pi, reward="d", tol=tol) if has_d else np.nan,
        }

    def __call__(self, k: int, theta: np.ndarray, lam: float) -> bool:
        """Called after iteration ``k``; returns True to stop."""
        self.elapsed += time.perf_counter() - self._t
        stop = False
        last = k + 1 == self.iterations
        if k % self.every == 0 or last:
            t0 = time.perf_counter()
            row = {"iteration": k, **self._returns(softmax(theta)), "lam": lam,
                   "time": self.elapsed}  # fmt: skip
            row["record_time"] = time.perf_counter() - t0
            self.rows.append(row)
            self._keep_best(k, theta, row)
            self.bar.set_postfix_str(self._postfix(row), refresh=False)
            if self.callback is not None:
                stop = bool(self.callback(k, dict(row)))
        self.bar.update(k + 1 - self.bar.n)
        self._t = time.perf_counter()
        return stop

    def _keep_best(self, k, theta, row) -> None:
        prefix = "robust" if self.objective == "robust" else "nominal"
        value = row[f"{prefix}_r"]
        if self.constrained:
            d = np.atleast_1d(row[f"{prefix}_d"])
            beta = np.atleast_1d(self.model.beta)
            if np.any(d < beta):  # strictly: the user checks d >= beta
                return
        if value > self._best_value:
            self._best_value, self.best_theta, self.best_iteration = value, theta.copy(), k

    def _postfix(self, row) -> str:
        text = f"robust r {summarize(row['robust_r'])}"
        if self.model.n_constraints:
            text += f", d {summarize(row['robust_d'])}, lam {summarize(row['lam'])}"
        return text

    def history(self) -> dict[str, np.ndarray]:
        self.bar.close()  # the run is over (also when a callback stopped it early)
        return {key: np.array([row[key] for row in self.rows]) for key in self.KEYS}
