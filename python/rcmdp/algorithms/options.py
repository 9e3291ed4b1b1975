"""The learners' options, grouped, and their defaults resolved in one place.

:func:`~rcmdp.algorithms.rcpg.rcpg` and :func:`~rcmdp.algorithms.rcac.rcac` keep their
keywords; each gathers them into three frozen dataclasses, :class:`Steps` (the primal-dual
update), an estimator (:class:`Estimator` for RCPG's gradient, :class:`CriticEstimator` for
RC-AC's walkers and critic) and :class:`Recording` (records, the returned iterate, callbacks),
and resolves them in one call: :func:`resolve_rcpg` or :func:`resolve_rcac`. That call fills
every default that depends on the model (a scenario set or not), on the gradient (exact or
Monte-Carlo), on the direction or on the critic (a field left None takes it), and checks every
option before the first iteration, each error naming its argument; the algorithm then reads
the resolved fields only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .._validate import check_count, choice, finite_nonnegative, fits_in_memory
from ..scenario import ScenarioRCMDP
from ._common import Schedule, Units, check_options, default_horizon, schedule

# --- RCPG (Algorithm 1) ---------------------------------------------------------------------

#: The values nature can minimise for RCPG's episodes / gradients (``worst_case``).
NATURES = ("lagrangian", "r", "d", "separate", "nominal")
#: Default step sizes (assumption A2: both Robbins-Monro, zeta_1 = o(zeta_2)).
ZETA_THETA = Schedule(1.0, 0.6, 100.0)
ZETA_LAM = Schedule(0.1, 0.9, 100.0)
#: Default theta step with exact gradients: constant (no noise to average out), in reward units.
EXACT_ZETA_THETA = Schedule(1.0)
#: Default multiplier step with exact gradients (in reward units). Measured with the natural
#: direction: from ``Schedule(1, 0.6, 100)`` the multiplier of the 8x8 navigation grid's hazard
#: constraint (``benches/bench_algorithms.py``) grew too slowly and the policy settled where it
#: violates the constraint by 1.6%; scales 3 to 5 meet it, 2 does not; the single-kernel
#: garnet (gamma 0.995) ends 0.33%, 0.27% and 0.46% from its LP at 3, 4 and 5.
EXACT_ZETA_LAM = Schedule(4.0, 0.6, 100.0)
#: Defaults on a scenario set (:class:`~rcmdp.ScenarioRCMDP`, exact gradients), measured on
#: ``kitamura_garnet`` seeds 0-3 (``benches/bench_rcpg_step.py --scenario``): the soft-minimum
#: temperature over the scenarios (:class:`~rcmdp.algorithms.rcpg._SoftMin`, relative to the
#: function's scale ``max|x| / (1 - gamma)``), a smaller theta step and a stiffer damping of
#: the multiplier. The general defaults ended 0.75-2.20% below the optimum there (rcpg), these
#: 0.08-0.37%.
SCENARIO_SMOOTH = 1e-3
SCENARIO_ZETA_THETA = Schedule(0.1)
SCENARIO_LAM_KP = 20.0
#: Growth of the exact natural step while no multiplier acts
#: (:func:`~rcmdp.algorithms.rcpg._boost`): linear convergence with growing steps is a property
#: of rectangular sets (Li, Zhao & Lan 2022), and on a scenario set the growing step overshot
#: (``rpg`` with the soft minimum on the garnet, seeds 0 and 1: 0.66% and 0.59% below the
#: SLSQP optimum with ``grow=2``, 0.17% and 0.46% with the constant step).
GROW = 2.0
SCENARIO_GROW = 1.0
#: Default damping of the multiplier elsewhere.
LAM_KP = 0.5

# --- RC-AC (Algorithm 2) --------------------------------------------------------------------

#: Default step sizes of the TD critic: critics, actor, multiplier (fastest to slowest).
RCAC_ZETA_W = Schedule(0.5, 0.55, 1000.0)
RCAC_ZETA_THETA = Schedule(0.5, 0.75, 1000.0)
RCAC_ZETA_LAM = Schedule(0.01, 0.95, 1000.0)
#: Default steps of the exact critic (constant actor step, as RCPG's exact default).
RCAC_EXACT_ZETA_THETA = Schedule(5.0)
RCAC_EXACT_ZETA_LAM = Schedule(1.0, 0.6, 100.0)
#: Records of the TD critic by default (its iterations are cheap); the exact critic records all.
RCAC_TD_RECORD_EVERY = 100


@dataclass(frozen=True)
class Steps:
    """The primal-dual update: where ``theta`` (the softmax logits) and ``lam`` (the
    multipliers) start and how far each iteration moves them.

    ``zeta_theta`` (the actor, fast time scale), ``zeta_lam`` (the multiplier, slow) and
    ``zeta_w`` (RC-AC's critics, fastest): a float, a :class:`Schedule` or a callable
    ``k -> step``; ``theta0`` (S, A) and ``lam0`` (a number or one per constraint) the start;
    ``lam_max`` the bound of the projection; ``lam_kp`` the proportional damping of the
    multiplier in theta's step; ``grow`` RCPG's step growth while no multiplier acts;
    ``normalize`` measures the steps in the model's reward units (:class:`Units`);
    ``constrained=False`` fixes ``lam = 0``. None: the model-dependent default (RC-AC's
    ``lam_kp`` and ``zeta_w`` have none: its keywords' defaults are 0.5 and
    :data:`RCAC_ZETA_W`).
    """

    zeta_theta: Any = None
    zeta_lam: Any = None
    zeta_w: Any = RCAC_ZETA_W
    theta0: Any = None
    lam0: Any = 0.0
    lam_max: float | None = None
    lam_kp: float | None = None
    grow: float | None = None
    normalize: bool = True
    constrained: bool = True

    def units(self, model) -> Units:
        """The units of the steps on ``model`` (:meth:`Units.raw` without ``normalize``)."""
        return Units.of(model) if self.normalize else Units.raw()


@dataclass(frozen=True)
class Estimator:
    """How RCPG forms the gradient of its Lagrangian: ``gradient`` (``"exact"`` from the core,
    or ``"mc"`` from ``episodes`` episodes of ``horizon`` steps, stopping early in ``terminal``
    states, with ``reward_to_go`` and the exact ``baseline``), the ``direction`` of the step
    (``"natural"`` or ``"vanilla"``), the value nature minimises (``worst_case``, one of
    :data:`NATURES`) and ``smooth``, the soft minimum's temperature on a scenario set. None:
    the model-dependent default."""

    gradient: str = "exact"
    direction: str = "natural"
    worst_case: str = "separate"
    episodes: int = 64
    horizon: int | None = None
    reward_to_go: bool = True
    baseline: bool = True
    smooth: float | None = None
    terminal: Any = None


@dataclass(frozen=True)
class CriticEstimator:
    """How RC-AC estimates its advantages: the ``critic`` (``"exact"`` robust q-values or
    ``"td"``), ``walkers`` parallel trajectories of at most ``horizon`` steps (stopping early
    in ``terminal`` states), from the worst-case kernel (``robust``) recomputed every
    ``kernel_every`` iterations, or from the nominal one. None: the model-dependent default."""

    critic: str = "exact"
    walkers: int = 64
    horizon: int | None = None
    robust: bool = True
    kernel_every: int = 1
    terminal: Any = None


@dataclass(frozen=True)
class Recording:
    """What a run records and returns: the exact returns every ``record_every`` iterations
    (on ``report_on``, default the model trained on), ``callback(k, record)`` at every record
    (True stops), the ``progress`` bar, the result's ``label``, and which iterate is returned
    (``select``: the best recorded feasible one, or the last). None: the default."""

    record_every: int | None = 1
    select: str = "best"
    callback: Any = None
    progress: bool | None = None
    report_on: Any = None
    label: str = "rcpg"


def picks_scenarios(model, worst_case: str) -> bool:
    """Whether nature picks among several scenarios (pg and cpg run on the mixture kernel, and
    one scenario is an ordinary MDP)."""
    return (isinstance(model, ScenarioRCMDP) and model.n_scenarios > 1
            and worst_case != "nominal")  # fmt: skip


def initial_lam(lam0, n_constraints: int) -> np.ndarray:
    """The (K,) multipliers ``lam0`` (a number or one per constraint) starts from."""
    lam = np.broadcast_to(np.asarray(lam0, dtype=np.float64), (n_constraints,)).copy()
    if not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise ValueError(f"lam0: expected finite multipliers >= 0, got {lam0!r}")
    return lam


def _growth(grow, gradient, direction):
    grow = finite_nonnegative(grow, "grow")
    if grow < 1.0:
        raise ValueError(f"grow: expected a factor >= 1 (1: a constant step), got {grow!r}")
    # On a nominal MDP the exact natural step improves monotonically at any size (Agarwal et
    # al. 2021); on a robust one _boost checks the rise. Noisy or plain steps keep their size.
    return grow if gradient == "exact" and direction == "natural" else 1.0


def resolve_rcpg(model, steps: Steps, estimator: Estimator,
                 recording: Recording) -> tuple[Steps, Estimator, Recording]:  # fmt: skip
    """RCPG's options on ``model``, every default filled and every option checked.

    On a scenario set where nature picks among the scenarios (:func:`picks_scenarios`) with
    exact gradients: ``zeta_theta = SCENARIO_ZETA_THETA`` and ``lam_kp = SCENARIO_LAM_KP``;
    there ``grow = SCENARIO_GROW`` (any gradient). Elsewhere ``lam_kp = LAM_KP``,
    ``grow = GROW``, and ``zeta_theta``, ``zeta_lam`` are ``EXACT_ZETA_THETA``,
    ``EXACT_ZETA_LAM`` with exact gradients, the A2 schedules ``ZETA_THETA``, ``ZETA_LAM``
    with Monte-Carlo ones (which also take the vanilla direction: the natural one needs the
    occupancies of exact gradients). ``grow`` resolves to 1 unless the step is exact and
    natural; ``smooth = SCENARIO_SMOOTH`` (used on scenario sets only); ``horizon`` until
    ``gamma^T < 1e-3``; ``lam_max`` the units' (:meth:`Units.lam_max`). Steps come back as
    schedules, numbers as floats.
    """
    s, e, r = steps, estimator, recording
    episodes = check_count(e.episodes, "episodes")
    model.check_discounted()
    scenario = picks_scenarios(model, e.worst_case)
    lam_kp = s.lam_kp
    if lam_kp is None:
        lam_kp = SCENARIO_LAM_KP if scenario and e.gradient == "exact" else LAM_KP
    smooth = SCENARIO_SMOOTH if e.smooth is None else e.smooth
    grow = s.grow
    if grow is None:
        grow = SCENARIO_GROW if scenario else GROW
    smooth = finite_nonnegative(smooth, "smooth")
    horizon = default_horizon(model.gamma) if e.horizon is None \
        else check_count(e.horizon, "horizon")  # fmt: skip
    check_options(model, lam0=s.lam0, lam_max=s.lam_max, lam_kp=lam_kp, normalize=s.normalize,
                  constrained=s.constrained, reward_to_go=e.reward_to_go, baseline=e.baseline,
                  theta0=s.theta0, terminal=e.terminal, record_every=r.record_every,
                  callback=r.callback, progress=r.progress, report_on=r.report_on,
                  label=r.label, worst_case=e.worst_case, gradient=e.gradient)  # fmt: skip
    choice(e.worst_case, "worst_case", NATURES)
    choice(e.gradient, "gradient", ("mc", "exact"))
    choice(e.direction, "direction", ("natural", "vanilla"))
    choice(r.select, "select", ("best", "last"))
    if s.constrained and model.n_constraints == 0:
        raise ValueError("constrained: the model has no constraint reward d (use 'pg' / 'rpg')")
    if e.gradient == "mc" and isinstance(model, ScenarioRCMDP):
        raise ValueError(
            "gradient: 'mc' samples episodes from the worst-case kernel of a value, which a "
            "scenario set does not have (its worst case depends on the policy); use 'exact'"
        )
    direction = e.direction
    if e.gradient == "mc" and direction == "natural":
        direction = "vanilla"  # the preconditioner needs the occupancies of exact gradients
    zeta_theta, zeta_lam = s.zeta_theta, s.zeta_lam
    if zeta_theta is None:
        zeta_theta = EXACT_ZETA_THETA if e.gradient == "exact" else ZETA_THETA
        zeta_theta = SCENARIO_ZETA_THETA if scenario and e.gradient == "exact" else zeta_theta
    if zeta_lam is None:
        zeta_lam = EXACT_ZETA_LAM if e.gradient == "exact" else ZETA_LAM
    zeta_theta, zeta_lam = schedule(zeta_theta, "zeta_theta"), schedule(zeta_lam, "zeta_lam")
    lam_kp = finite_nonnegative(lam_kp, "lam_kp")
    units = s.units(model)
    lam_max = units.lam_max() if s.lam_max is None else finite_nonnegative(s.lam_max, "lam_max")
    K = model.n_constraints
    if s.constrained:
        initial_lam(s.lam0, K)  # refused now, before the first iteration
    if K > 1 and e.worst_case in ("lagrangian", "d"):
        raise ValueError(
            f"worst_case: {e.worst_case!r} is one shared kernel; with {K} constraints use "
            f"'separate' (each constraint on its own worst case), 'r' or 'nominal'"
        )
    grow = _growth(grow, e.gradient, direction)
    return (
        replace(s, zeta_theta=zeta_theta, zeta_lam=zeta_lam, lam_max=lam_max, lam_kp=lam_kp,
                grow=grow),
        replace(e, direction=direction, episodes=episodes, horizon=horizon, smooth=smooth),
        r,
    )  # fmt: skip


def resolve_rcac(model, steps: Steps, estimator: CriticEstimator,
                 recording: Recording) -> tuple[Steps, CriticEstimator, Recording]:  # fmt: skip
    """RC-AC's options on ``model``, every default filled and every option checked.

    With the exact critic: ``zeta_theta = RCAC_EXACT_ZETA_THETA``, ``zeta_lam =
    RCAC_EXACT_ZETA_LAM``, a record every iteration (``zeta_w`` is not used, nor checked).
    With the TD critic (one constraint at most): ``RCAC_ZETA_THETA``, ``RCAC_ZETA_LAM``, a
    record every ``RCAC_TD_RECORD_EVERY`` iterations (``lam_kp`` is not used, nor checked).
    ``horizon`` until ``gamma^T < 1e-3``; ``lam_max`` the units' (:meth:`Units.lam_max`).
    """
    s, e, r = steps, estimator, recording
    walkers = check_count(e.walkers, "walkers")
    kernel_every = check_count(e.kernel_every, "kernel_every")
    choice(r.select, "select", ("best", "last"))
    choice(e.critic, "critic", ("exact", "td"))
    horizon = default_horizon(model.gamma) if e.horizon is None \
        else check_count(e.horizon, "horizon")  # fmt: skip
    check_options(model, lam0=s.lam0, lam_max=s.lam_max, normalize=s.normalize,
                  constrained=s.constrained, robust=e.robust, theta0=s.theta0,
                  terminal=e.terminal,
                  record_every=1 if r.record_every is None else r.record_every,
                  callback=r.callback, progress=r.progress, report_on=r.report_on,
                  label=r.label)  # fmt: skip
    if s.constrained and model.n_constraints == 0:
        raise ValueError("constrained: the model has no constraint reward d")
    # Each walker (one group per part r, d_1..d_K) draws its next state from a row of S
    # cumulative probabilities: beyond memory, refuse by name before the first allocation.
    fits_in_memory(walkers, "walkers", (1 + model.n_constraints) * walkers * model.n_states)
    e = replace(e, walkers=walkers, kernel_every=kernel_every, horizon=horizon)
    if e.critic == "exact":
        zeta_theta = schedule(RCAC_EXACT_ZETA_THETA if s.zeta_theta is None else s.zeta_theta,
                              "zeta_theta")  # fmt: skip
        zeta_lam = schedule(RCAC_EXACT_ZETA_LAM if s.zeta_lam is None else s.zeta_lam,
                            "zeta_lam")  # fmt: skip
        lam_kp = finite_nonnegative(s.lam_kp, "lam_kp")
        units = s.units(model)
        lam_max = units.lam_max() if s.lam_max is None \
            else finite_nonnegative(s.lam_max, "lam_max")  # fmt: skip
        return (replace(s, zeta_theta=zeta_theta, zeta_lam=zeta_lam, lam_kp=lam_kp,
                        lam_max=lam_max),
                e, replace(r, record_every=r.record_every or 1))  # fmt: skip
    zeta_theta = RCAC_ZETA_THETA if s.zeta_theta is None else s.zeta_theta
    zeta_lam = RCAC_ZETA_LAM if s.zeta_lam is None else s.zeta_lam
    record_every = RCAC_TD_RECORD_EVERY if r.record_every is None else r.record_every
    model.check_discounted()
    if model.n_constraints > 1:
        raise ValueError("critic: the TD critic handles one constraint; use critic='exact'")
    zeta_w, zeta_theta = schedule(s.zeta_w, "zeta_w"), schedule(zeta_theta, "zeta_theta")
    zeta_lam = schedule(zeta_lam, "zeta_lam")
    units = s.units(model)
    lam_max = units.lam_max() if s.lam_max is None else float(s.lam_max)
    return (replace(s, zeta_w=zeta_w, zeta_theta=zeta_theta, zeta_lam=zeta_lam,
                    lam_max=lam_max),
            e, replace(r, record_every=record_every))  # fmt: skip
