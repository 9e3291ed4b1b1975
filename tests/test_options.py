"""The learners' grouped options (rcmdp.algorithms.options): every model-dependent default is
resolved as documented, in one call, and the resolved options are what the algorithms run on."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from rcmdp.algorithms import options as opt
from rcmdp.algorithms._common import Units
from rcmdp.algorithms.rcac import rcac
from rcmdp.algorithms.rcpg import rcpg
from rcmdp.domains import kitamura_garnet, random_cmdp


@pytest.fixture(scope="module")
def rect():
    return random_cmdp(8, 3, seed=0).with_budget(0.1)


@pytest.fixture(scope="module")
def scenarios():
    return kitamura_garnet(seed=0)


def resolve(model, **kw):
    groups = {cls: {k: v for k, v in kw.items() if k in {f.name for f in dataclasses.fields(cls)}}
              for cls in (opt.Steps, opt.Estimator, opt.Recording)}  # fmt: skip
    return opt.resolve_rcpg(model, *(cls(**groups[cls]) for cls in groups))


def test_scenario_set_with_exact_gradients_takes_the_scenario_defaults(scenarios):
    steps, est, _ = resolve(scenarios)
    assert steps.zeta_theta is opt.SCENARIO_ZETA_THETA
    assert steps.zeta_lam is opt.EXACT_ZETA_LAM
    assert steps.lam_kp == opt.SCENARIO_LAM_KP == 20.0
    assert steps.grow == opt.SCENARIO_GROW == 1.0
    assert est.smooth == opt.SCENARIO_SMOOTH
    assert est.direction == "natural"


def test_scenario_set_on_the_nominal_kernel_takes_the_general_defaults(scenarios):
    # pg / cpg: nature picks no scenario, the mixture kernel is an ordinary MDP
    steps, _, _ = resolve(scenarios, worst_case="nominal", constrained=False)
    assert not opt.picks_scenarios(scenarios, "nominal")
    assert opt.picks_scenarios(scenarios, "separate")
    assert steps.zeta_theta is opt.EXACT_ZETA_THETA
    assert steps.lam_kp == opt.LAM_KP
    assert steps.grow == opt.GROW == 2.0


def test_monte_carlo_takes_the_vanilla_direction_and_the_a2_schedules(rect):
    steps, est, _ = resolve(rect, gradient="mc")
    assert est.direction == "vanilla"
    assert steps.zeta_theta is opt.ZETA_THETA
    assert steps.zeta_lam is opt.ZETA_LAM
    assert steps.lam_kp == opt.LAM_KP
    assert steps.grow == 1.0  # only the exact natural step grows


def test_exact_defaults_on_a_rectangular_model(rect):
    steps, est, _ = resolve(rect)
    assert steps.zeta_theta is opt.EXACT_ZETA_THETA
    assert steps.zeta_lam is opt.EXACT_ZETA_LAM
    assert steps.grow == opt.GROW
    assert resolve(rect, direction="vanilla")[0].grow == 1.0
    assert resolve(rect, grow=3)[0].grow == 3.0
    assert steps.lam_max == Units.of(rect).lam_max()
    assert resolve(rect, normalize=False)[0].lam_max == 100.0
    assert resolve(rect, lam_max=2)[0].lam_max == 2.0


def test_horizon_defaults_from_gamma(rect):
    _, est, _ = resolve(rect)
    assert est.horizon == math.ceil(math.log(1e-3) / math.log(rect.gamma))
    assert resolve(rect, horizon=7)[1].horizon == 7
    assert resolve(random_cmdp(4, 2, gamma=0.0, seed=0))[1].horizon == 1


def test_given_options_are_kept(scenarios):
    steps, est, rec = resolve(scenarios, zeta_theta=0.3, lam_kp=1.5, grow=1.0, smooth=0.0,
                              select="last", label="mine")  # fmt: skip
    assert steps.zeta_theta(0) == steps.zeta_theta(100) == 0.3
    assert (steps.lam_kp, steps.grow, est.smooth) == (1.5, 1.0, 0.0)
    assert (rec.select, rec.label) == ("last", "mine")


def test_the_algorithm_runs_on_the_resolved_options(scenarios):
    res = rcpg(scenarios, iterations=2, seed=0, progress=False)
    steps, est, _ = resolve(scenarios, progress=False)
    hp = res.hyperparameters
    assert hp["zeta_theta"] is steps.zeta_theta and hp["lam_kp"] == steps.lam_kp
    assert (hp["grow"], hp["smooth"], hp["horizon"]) == (steps.grow, est.smooth, est.horizon)


def test_resolution_refuses_as_the_function_does(rect):
    two = random_cmdp(8, 3, n_constraints=2, seed=2).with_budget(0.1)
    for model, kw, match in [
        (rect, dict(smooth=-1.0, horizon=0), "smooth"),  # smooth is checked before horizon
        (rect, dict(grow=0.5, lam_max=-1.0), "lam_max"),
        (two, dict(grow=0.5, worst_case="d"), "worst_case"),  # before grow
        (rect, dict(grow=0.5), "grow"),
    ]:
        with pytest.raises(ValueError, match=match):
            resolve(model, **kw)
        with pytest.raises(ValueError, match=match):
            rcpg(model, iterations=1, seed=0, **kw)


def test_rcpg_keywords_are_the_groups_fields():
    params = inspect.signature(rcpg).parameters
    fields = {cls: {f.name: f.default for f in dataclasses.fields(cls)}
              for cls in (opt.Steps, opt.Estimator, opt.Recording)}  # fmt: skip
    options = set(params) - {"model", "iterations", "seed", "threads"}
    owners = {name: [c for c in fields if name in fields[c]] for name in options}
    assert all(len(v) == 1 for v in owners.values()), owners
    for name, (cls,) in owners.items():  # the groups' defaults are rcpg's
        assert fields[cls][name] == params[name].default, name
    ac = set(inspect.signature(rcac).parameters) - {"model", "iterations", "seed", "threads"}
    ac_fields = {f.name for c in (opt.Steps, opt.CriticEstimator, opt.Recording)
                 for f in dataclasses.fields(c)}  # fmt: skip
    assert ac <= ac_fields


def test_rcac_defaults_depend_on_the_critic(rect):
    groups = (opt.Steps(lam_kp=0.5), opt.CriticEstimator(), opt.Recording(record_every=None))
    steps, est, rec = opt.resolve_rcac(rect, *groups)
    assert steps.zeta_theta is opt.RCAC_EXACT_ZETA_THETA
    assert steps.zeta_lam is opt.RCAC_EXACT_ZETA_LAM
    assert rec.record_every == 1 and steps.lam_kp == 0.5
    assert est.horizon == math.ceil(math.log(1e-3) / math.log(rect.gamma))
    td = (groups[0], opt.CriticEstimator(critic="td"), groups[2])
    steps, _, rec = opt.resolve_rcac(rect, *td)
    assert steps.zeta_theta is opt.RCAC_ZETA_THETA and steps.zeta_lam is opt.RCAC_ZETA_LAM
    assert steps.zeta_w is opt.RCAC_ZETA_W
    assert rec.record_every == opt.RCAC_TD_RECORD_EVERY == 100
    two = random_cmdp(8, 3, n_constraints=2, seed=2).with_budget(0.1)
    with pytest.raises(ValueError, match="TD critic handles one constraint"):
        opt.resolve_rcac(two, *td)


@pytest.mark.parametrize("cls", [opt.Steps, opt.Estimator, opt.CriticEstimator, opt.Recording])
def test_the_groups_are_frozen(cls):
    group = cls()
    name = dataclasses.fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(group, name, 1.0)
    # resolution returns new groups, never changes the given ones
    assert getattr(group, name) == getattr(cls(), name)


def test_resolution_does_not_change_its_arguments(rect):
    given = (opt.Steps(), opt.Estimator(gradient="mc"), opt.Recording())
    resolved = opt.resolve_rcpg(rect, *given)
    assert given[0].zeta_theta is None and given[1].direction == "natural"
    assert resolved[1].direction == "vanilla"
    assert isinstance(resolved[0].lam_max, float) and np.isfinite(resolved[0].lam_max)
