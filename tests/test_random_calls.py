"""Random calls of the whole public API (docs/RELIABILITY.md, "Random-call contract").

For every public callable (``rcmdp.__all__``, the methods of ``RCMDP``, ``rcmdp.sampler.Sampler``,
the public functions of ``rcmdp.lyapunov`` and ``rcmdp.train`` with each algorithm name),
hypothesis (derandomised) builds calls whose arguments are each either omitted, valid, or odd
(0, 1, negative, NaN, inf, huge, empty, wrong dtype, wrong shape, wrong type). The outcome must
be a result, or a ``ValueError`` / ``TypeError`` whose message starts with the name of an
argument; never another exception, a crash or a hang. The calls run in a child process
(tests/random_calls_worker.py), so an abort fails the test with the call that caused it.

Registering a new public callable is a few lines: an entry in ``REGISTRY`` (which callable,
which arguments are required) and, for a parameter name never seen before, a strategy in
``KINDS``. ``test_every_public_callable_is_registered`` fails until both exist.

``RCMDP_RANDOM_CALLS`` sets the number of calls per callable (default 12, a few seconds in all;
the issue's 3,000-call campaign is ``RCMDP_RANDOM_CALLS=80``).
"""

from __future__ import annotations

import importlib
import inspect
import os
import pickle
import re
import select
import shutil
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from random_calls_worker import never_stop, stop_at_once

import rcmdp
import rcmdp.algorithms as algorithms
from rcmdp.algorithms._common import Schedule
from rcmdp.sampler import Sampler

# The modules (the package re-exports the functions under the same names).
rcpg = importlib.import_module("rcmdp.algorithms.rcpg")
rcac = importlib.import_module("rcmdp.algorithms.rcac")
CALLS = int(os.environ.get("RCMDP_RANDOM_CALLS", "12"))
CALL_TIMEOUT_S = 30.0
WORKER = os.path.join(os.path.dirname(__file__), "random_calls_worker.py")
NAN, INF = float("nan"), float("inf")

# ---------------------------------------------------------------------------------------------
# The context of one call: a small random model (dense or sparse, with or without d, gamma
# including 0 and 1), from which the valid values of the other arguments are drawn.
# ---------------------------------------------------------------------------------------------


@dataclass
class Ctx:
    model: rcmdp.RCMDP
    rng: np.random.Generator
    tmp: str

    @property
    def S(self):
        return self.model.n_states

    @property
    def A(self):
        return self.model.n_actions

    @property
    def kernels(self):
        """Two kernels for a scenario set: the model's and its mixture with the uniform one."""
        P = self.model.P
        dense = P.toarray().reshape(self.S, self.A, self.S) if sp.issparse(P) else P
        return [P, 0.5 * dense + 0.5 / self.S]

    @property
    def scenario(self):
        m = self.model
        return rcmdp.ScenarioRCMDP(self.kernels, m.r, m.gamma, d=m.d, beta=m.beta, p0=m.p0)


def _kernel(rng, S, A, sparse):
    P = rng.dirichlet(np.ones(S), size=(S, A))
    if sparse:
        P = np.where(rng.random((S, A, S)) < 0.5, P, 0.0)
        P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, (S, A))] += 0.1
        P /= P.sum(axis=2, keepdims=True)
        return sp.csr_array(P.reshape(S * A, S))
    return P


@st.composite
def contexts(draw, tmp):
    S, A = draw(st.integers(1, 3)), draw(st.integers(1, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    sparse = draw(st.booleans())
    gamma = draw(st.sampled_from([0.0, 0.5, 0.9, 0.9, float(np.nextafter(1.0, 0.0)), 1.0]))
    budget = draw(st.sampled_from(["zero", "scalar", "array", "two"]))
    psi = {"zero": 0.0, "scalar": 0.3, "two": 2.0, "array": rng.uniform(0, 2.5, (S, A))}[budget]
    with_d = draw(st.sampled_from([True, True, False]))
    model = rcmdp.RCMDP(
        _kernel(rng, S, A, sparse), rng.uniform(-1, 1, (S, A)), gamma, psi,
        d=rng.uniform(-1, 1, (S, A)) if with_d else None, beta=-1.0,
        p0=rng.dirichlet(np.ones(S)), support=draw(st.sampled_from(["simplex", "nominal"])),
    )  # fmt: skip
    return Ctx(model, rng, tmp)


# ---------------------------------------------------------------------------------------------
# Odd values: every parameter is also tried with these (and with its kind's own odd values).
# ---------------------------------------------------------------------------------------------

GENERIC_ODD = [
    None, True, False, 0, 1, -1, 0.5, -0.0, -1e-300, NAN, INF, -INF, 1e308, 10**15, 2**64,
    -(2**63), "x", "", b"r", [], [[]], (), {"a": 1}, 1 + 1j, np.float32(0.5), np.int8(1),
    np.array([]), np.array(0.5), np.zeros((2, 2, 2)), np.full(3, NAN), object,
]  # fmt: skip


def _odd_arrays(shape):
    """Boundary arrays for a float64 argument of ``shape``: wrong shape, empty, wrong dtype,
    NaN / inf / negative / huge entries, 0-d, a sparse matrix."""
    base = np.full(shape, 0.5)
    bigger = tuple(n + 1 for n in shape) or (1,)
    with_entry = []
    for value in (NAN, INF, -INF, -1.0, -1e-300, 1e308, 0.0):
        x = base.copy()
        x.flat[0] = value
        with_entry.append(x)
    return [
        np.full(bigger, 0.5), np.zeros((0,) * max(1, len(shape))), base.astype(np.float32),
        base.astype(np.int64), base.astype(bool), base.astype(object), base.astype(complex),
        base.astype(">f8"), base[..., None], np.array(0.5), sp.csr_array(np.ones((2, 2))),
        *with_entry,
    ]  # fmt: skip


def odd(*specific):
    """A strategy over the generic odd values and ``specific`` ones (callables of ctx)."""
    return lambda ctx: st.sampled_from(GENERIC_ODD + [f(ctx) if callable(f) else f
                                                      for f in specific])  # fmt: skip


def arrays_odd(shape_of):
    return lambda ctx: st.sampled_from(GENERIC_ODD + _odd_arrays(shape_of(ctx)))


# ---------------------------------------------------------------------------------------------
# Kinds: a parameter name -> (valid strategy, odd strategy), each built from the call's ctx.
# ---------------------------------------------------------------------------------------------


def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _vector(ctx, lo=-5.0, hi=5.0):
    return st.lists(_floats(lo, hi), min_size=ctx.S, max_size=ctx.S).map(np.array)


def _distribution(ctx, n):
    return st.integers(0, 2**32 - 1).map(
        lambda seed: np.random.default_rng(seed).dirichlet(np.ones(n))
    )


def _policy(ctx):
    det = st.lists(st.integers(0, ctx.A - 1), min_size=ctx.S, max_size=ctx.S).map(np.array)
    rand = st.integers(0, 2**32 - 1).map(
        lambda seed: np.random.default_rng(seed).dirichlet(np.ones(ctx.A), size=ctx.S)
    )
    return st.one_of(det, rand)


def _randomized_policy(ctx):
    return st.integers(0, 2**32 - 1).map(
        lambda seed: np.random.default_rng(seed).dirichlet(np.ones(ctx.A), size=ctx.S)
    )


def _counts(ctx):
    dense = st.integers(0, 2**32 - 1).map(
        lambda seed: np.random.default_rng(seed).integers(0, 50, (ctx.S, ctx.A, ctx.S))
    )
    return st.one_of(dense, dense.map(lambda c: sp.csr_array(c.reshape(-1, ctx.S).astype(float))))


def _mask(ctx):
    return st.lists(st.booleans(), min_size=ctx.S, max_size=ctx.S).map(np.array)


def _goal(ctx):
    some = st.lists(st.integers(0, ctx.S - 1), min_size=1, max_size=ctx.S).map(np.array)
    return st.one_of(some, _mask(ctx).filter(lambda m: m.any()))


def _int_array(ctx, hi):
    return st.lists(st.integers(0, hi - 1), min_size=0, max_size=4).map(
        lambda xs: np.array(xs, dtype=np.int64)
    )


def _table(ctx):
    """The context model's transition table: a numpy array, a DataFrame or a dict of columns."""
    array = ctx.model.to_transitions()
    frame = ctx.model.to_transitions(as_frame=True)
    return st.sampled_from([array, frame, {name: frame[name].to_numpy() for name in frame}])


def _odd_table(ctx):
    """Tables with one bad column, row or shape (each must be refused naming the column)."""
    table = ctx.model.to_transitions()
    out = [table[:, :4], table[:0], table[:, 0], np.hstack([table, table[:, :2]])]
    for col, value in ((0, -1.0), (1, 0.5), (2, float(ctx.S + 5)), (3, NAN), (3, 1.5), (4, INF)):
        bad = table.copy()
        bad[0, col] = value
        out.append(bad)
    out.append(np.vstack([table, table[:1]]))  # a duplicated row: its pair sums to more than 1
    out.append({"s": table[:, 0], "a": table[:, 1], "p": table[:, 3], "r": table[:, 4]})
    out.append({name: table[:, j].astype(object) for j, name in enumerate("s a s_next p r".split())}
               | {"r": np.array(["x"] * len(table), dtype=object)})
    return st.sampled_from(GENERIC_ODD + out)


def _schedule():
    return st.one_of(_floats(0.0, 2.0), st.builds(Schedule, _floats(0.0, 2.0), _floats(0.0, 1.0),
                                                  _floats(1.0, 100.0)))  # fmt: skip


SHAPE_SA = lambda ctx: (ctx.S, ctx.A)  # noqa: E731
SHAPE_S = lambda ctx: (ctx.S,)  # noqa: E731
SHAPE_SAS = lambda ctx: (ctx.S, ctx.A, ctx.S)  # noqa: E731


@dataclass
class Kind:
    valid: object  # ctx -> strategy
    odd: object = None  # ctx -> strategy (default: the generic odd values)

    def strategy(self, ctx):
        odd_values = (self.odd or odd())(ctx)
        return st.one_of(self.valid(ctx), odd_values)


def _const(*values):
    return lambda ctx: st.sampled_from(values)


def _other_model(ctx):
    """An odd value for an argument that takes a model: not a model, or a mismatched one."""
    other = rcmdp.RCMDP(np.ones((ctx.S + 1, 1, ctx.S + 1)) / (ctx.S + 1), np.zeros((ctx.S + 1, 1)),
                        0.9, 0.1)  # fmt: skip
    return st.sampled_from(GENERIC_ODD + [other, ctx.model.P])


KINDS: dict[str, Kind] = {
    # models and their parts
    "model": Kind(lambda ctx: st.just(ctx.model), _other_model),
    "P": Kind(lambda ctx: st.just(ctx.model.P), arrays_odd(SHAPE_SAS)),
    "r": Kind(lambda ctx: st.just(ctx.model.r), arrays_odd(SHAPE_SA)),
    "d": Kind(
        lambda ctx: st.sampled_from([None, np.zeros((ctx.S, ctx.A)),
                                     [np.zeros((ctx.S, ctx.A)), -np.ones((ctx.S, ctx.A))],
                                     np.zeros((2, ctx.S, ctx.A))]),
        lambda ctx: st.sampled_from(GENERIC_ODD + _odd_arrays((ctx.S, ctx.A))
                                    + [[np.zeros((ctx.S, ctx.A)), "x"], np.zeros((0, ctx.S, ctx.A)),
                                       np.zeros((2, ctx.S + 1, ctx.A))]),
    ),  # fmt: skip
    "R": Kind(lambda ctx: st.just(np.ones((ctx.S, ctx.A))), arrays_odd(SHAPE_SA)),
    "Ps": Kind(
        lambda ctx: st.sampled_from([ctx.kernels, ctx.kernels[:1], tuple(ctx.kernels)]),
        lambda ctx: st.sampled_from(GENERIC_ODD + _odd_arrays((ctx.S, ctx.A, ctx.S)) + [
            [ctx.model.P, np.ones((ctx.S + 1, ctx.A, ctx.S + 1)) / (ctx.S + 1)],
            [ctx.model.P, np.full((ctx.S, ctx.A, ctx.S), 0.7)], [ctx.model.P, "x"], [None],
            np.stack([np.full((ctx.S, ctx.A, ctx.S), 1.0 / ctx.S)] * 2)[:0]]),
    ),  # fmt: skip
    "gamma": Kind(_const(0.0, 0.5, 0.9, 1.0), odd(1.0 + 1e-9, -1e-300, 2)),
    "discount": Kind(_const(0.0, 0.5, 0.9), odd(1.0 + 1e-9, 1.0)),
    "budget": Kind(
        lambda ctx: st.one_of(
            _floats(0.0, 3.0), st.just(np.full((ctx.S, ctx.A), 0.2)), st.just(np.full(ctx.S, 0.2))
        ),
        arrays_odd(SHAPE_SA),
    ),  # fmt: skip
    "beta": Kind(
        lambda ctx: st.one_of(_floats(-10.0, 10.0), st.just(np.array([-1.0, -2.0]))),
        odd(np.array([0.0, NAN]), np.zeros((2, 2)), np.zeros(3)),
    ),  # fmt: skip
    "p0": Kind(lambda ctx: _distribution(ctx, ctx.S), arrays_odd(SHAPE_S)),
    "support": Kind(_const("simplex", "nominal"), odd("Simplex", np.array(["simplex"]))),
    "shaping_r": Kind(lambda ctx: st.one_of(st.none(), _vector(ctx).map(lambda v: (v, 1.0)))),
    "shaping_d": Kind(lambda ctx: st.one_of(st.none(), _vector(ctx).map(lambda v: (v, 0.9)))),
    "counts": Kind(_counts, arrays_odd(SHAPE_SAS)),
    "delta": Kind(lambda ctx: _floats(1e-6, 0.999), odd(1.0)),
    "changes": Kind(
        lambda ctx: st.fixed_dictionaries(
            {},
            optional={
                "budget": _floats(0.0, 1.0),
                "beta": _floats(-1.0, 1.0),
                "gamma": _floats(0.0, 0.99),
                "ambiguity": st.sampled_from(["l1", "linf", "kl"]),
            },
        )
    ),
    # operator and solver arguments
    "v": Kind(_vector, arrays_odd(SHAPE_S)),
    "start": Kind(_vector, arrays_odd(SHAPE_S)),
    "terminal_value": Kind(lambda ctx: st.one_of(st.none(), _vector(ctx)), arrays_odd(SHAPE_S)),
    "V": Kind(_vector, arrays_odd(SHAPE_S)),
    "lam": Kind(lambda ctx: st.sampled_from([0.0, 0.5, -0.5])),
    "reward": Kind(_const("lagrangian", "r", "d"), odd("R", "cost")),
    "nature": Kind(_const("same", "nominal", "lagrangian", "r", "d"), odd("worst")),
    "method": Kind(_const("vi", "pi"), odd("VI", np.array(["vi"]))),
    "tol": Kind(lambda ctx: _floats(1e-9, 1e-2), odd(1e-320, 5e-324)),
    "max_iter": Kind(lambda ctx: st.one_of(st.none(), st.integers(1, 200)), odd(2**63, 3.0)),
    "threads": Kind(_const(None, 1, 2), odd(1025, 2**64, 2.0)),
    "n": Kind(_const(1, 2), odd(1025, 2**64, 2.0)),
    "policy": Kind(
        _policy,
        lambda ctx: st.sampled_from(
            GENERIC_ODD
            + _odd_arrays((ctx.S, ctx.A))
            + [
                np.full(ctx.S, ctx.A),
                np.full(ctx.S, -1),
                np.zeros(ctx.S),
                np.zeros(ctx.S, np.uint64) + 2**63,
            ]
        ),
    ),  # fmt: skip
    "horizon": Kind(_const(0, 1, 3), odd(10**12, 2**62, 2**64, 2.0)),
    "terminal": Kind(lambda ctx: st.one_of(st.none(), _mask(ctx)), arrays_odd(SHAPE_S)),
    "path": Kind(
        lambda ctx: st.just(os.path.join(ctx.tmp, "model.npz")),
        odd("/", "/nonexistent/dir/m.npz", os.devnull),
    ),  # fmt: skip
    # shards (a directory is created: the odd ones are files or inside files, never "/")
    "directory": Kind(
        lambda ctx: st.just(os.path.join(ctx.tmp, "shards")),
        odd(os.devnull, os.path.join(os.devnull, "shards")),
    ),  # fmt: skip
    "n_shards": Kind(lambda ctx: st.sampled_from([None, 1, ctx.S]), odd(lambda ctx: ctx.S + 1)),
    "ranges": Kind(
        lambda ctx: st.sampled_from([None, [(0, ctx.S)], [(0, 1), (1, ctx.S)] if ctx.S > 1 else [(0, 1)]]),
        odd([(0, 1, 2)], [(1, 0)], [(0, 0.5)], lambda ctx: [(0, ctx.S + 1)], lambda ctx: [(1, ctx.S)]),
    ),  # fmt: skip
    # oracle
    "pbar": Kind(lambda ctx: _distribution(ctx, 3), arrays_odd(lambda ctx: (3,))),
    "z": Kind(
        lambda ctx: st.lists(_floats(-5, 5), min_size=3, max_size=3).map(np.array),
        arrays_odd(lambda ctx: (3,)),
    ),  # fmt: skip
    # lyapunov
    "form": Kind(_const("potential", "paper"), odd("Paper")),
    "goal": Kind(
        _goal,
        lambda ctx: st.sampled_from(
            GENERIC_ODD
            + [
                np.array([ctx.S]),
                np.array([-ctx.S - 1]),
                np.zeros(ctx.S, bool),
                np.ones((ctx.S, 2), bool),
                np.array([0.5]),
            ]
        ),
    ),  # fmt: skip
    "robust": Kind(_const(True, False)),
    "strict": Kind(_const(True, False)),
    "exclude": Kind(
        lambda ctx: st.one_of(st.none(), _mask(ctx)),
        lambda ctx: st.sampled_from(
            GENERIC_ODD + [np.array([ctx.S]), np.array([0.5]), np.ones(ctx.S + 1, bool)]
        ),
    ),  # fmt: skip
    # sampler
    "kernel": Kind(lambda ctx: st.sampled_from([None, ctx.model.P]), arrays_odd(SHAPE_SAS)),
    "n_episodes": Kind(_const(0, 1, 3), odd(10**12, 2**62, 2**64)),
    "seed": Kind(lambda ctx: st.integers(0, 2**63 - 1), odd(2**64, -1, 1.5)),
    "states": Kind(
        lambda ctx: _int_array(ctx, ctx.S),
        lambda ctx: st.sampled_from(
            GENERIC_ODD + [np.array([ctx.S]), np.array([0.0]), np.array(0), np.array([2**40])]
        ),
    ),
    "actions": Kind(
        lambda ctx: _int_array(ctx, ctx.A),
        lambda ctx: st.sampled_from(
            GENERIC_ODD + [np.array([ctx.A]), np.array([0.0]), np.array([-1])]
        ),
    ),
    # training
    "algorithm": Kind(_const(*algorithms.ALGORITHMS), odd("PG", "sgd", ["pg"])),
    "iterations": Kind(_const(1, 2), odd(1.5, 2**64 + 0.5)),
    "shaping": Kind(
        lambda ctx: st.one_of(st.none(), _vector(ctx), _vector(ctx).map(lambda v: (v, "paper"))),
        lambda ctx: st.sampled_from(GENERIC_ODD + [(np.zeros(ctx.S),), (np.zeros(ctx.S), "x")]),
    ),  # fmt: skip
    "episodes": Kind(_const(1, 3), odd(10**12, 2**62)),
    "walkers": Kind(_const(1, 3), odd(10**12, 2**62)),
    "zeta_theta": Kind(lambda ctx: _schedule()),
    "zeta_lam": Kind(lambda ctx: _schedule()),
    "zeta_w": Kind(lambda ctx: _schedule()),
    "lam0": Kind(_const(0.0, 1.0)),
    "lam_max": Kind(_const(None, 0.0, 10.0)),
    "lam_kp": Kind(_const(0.0, 0.5)),
    "grow": Kind(_const(1.0, 2.0), odd(0.99)),
    "smooth": Kind(_const(0.0, 1e-3), odd(-1e-3)),
    "normalize": Kind(_const(True, False)),
    "constrained": Kind(_const(True, False)),
    "worst_case": Kind(_const(*rcpg.NATURES), odd("worst")),
    "gradient": Kind(_const("mc", "exact"), odd("MC")),
    "reward_to_go": Kind(_const(True, False)),
    "baseline": Kind(_const(True, False)),
    "kernel_every": Kind(_const(1, 2), odd(10**12)),
    "theta0": Kind(
        lambda ctx: st.one_of(st.none(), st.just(np.zeros((ctx.S, ctx.A)))), arrays_odd(SHAPE_SA)
    ),  # fmt: skip
    "record_every": Kind(_const(1, 2), odd(10**15)),
    "callback": Kind(_const(None, stop_at_once, never_stop)),
    "progress": Kind(_const(None, False)),
    "report_on": Kind(lambda ctx: st.sampled_from([None, ctx.model]), _other_model),
    "label": Kind(_const("run", "")),
    "lyapunov": Kind(_vector, arrays_odd(SHAPE_S)),
    # ambiguity sets (RCMDP(ambiguity=, weights=, rectangular=, bounds=), worst_case)
    "ambiguity": Kind(_const("l1", "l1w", "linf", "kl", "kl_penalty", "l2", "burg"),
                      odd("L1", "l3", np.array(["l1"]))),
    "weights": Kind(
        lambda ctx: st.sampled_from([None, np.ones(ctx.S), np.full(ctx.S, 2.5)]),
        arrays_odd(SHAPE_S),
    ),  # fmt: skip
    "rectangular": Kind(_const("sa", "s"), odd("S", "SA", np.array(["sa"]))),
    "bounds": Kind(
        lambda ctx: st.sampled_from([None, (np.zeros(SHAPE_SAS(ctx)), np.ones(SHAPE_SAS(ctx)))]),
        lambda ctx: st.sampled_from(GENERIC_ODD + [
            (np.zeros(SHAPE_SAS(ctx)),), (np.zeros(SHAPE_SAS(ctx)), np.full(SHAPE_SAS(ctx), NAN)),
            (np.ones(SHAPE_SAS(ctx)), np.zeros(SHAPE_SAS(ctx))), (np.zeros(3), np.ones(3)),
            *[(x, np.ones(SHAPE_SAS(ctx))) for x in _odd_arrays(SHAPE_SAS(ctx))]]),
    ),  # fmt: skip
    # constrained solves (RCMDP.solve_constrained; epigraph options)
    "inner": Kind(_const(1, 3), odd(1.5)),
    # transition tables and samples (rcmdp.transitions)
    "table": Kind(_table, _odd_table),
    "n_states": Kind(lambda ctx: st.sampled_from([None, ctx.S, ctx.S + 1]), odd(1.5)),
    "n_actions": Kind(lambda ctx: st.sampled_from([None, ctx.A]), odd(1.5)),
    "sparse": Kind(_const(None, True, False), odd(np.bool_(True), "yes")),
    "columns": Kind(
        _const(None, {"s": "s"}, {"p": "p", "r": "r"}),
        odd({"x": "s"}, {"s": "missing"}, {"d": "d"}, ["s"]),
    ),  # fmt: skip
    "reward_kind": Kind(_const("auto", "sa", "transition"), odd("SA", "per-transition")),
    "as_frame": Kind(_const(False, True), odd()),
    "next_states": Kind(lambda ctx: _int_array(ctx, ctx.S), lambda ctx: st.sampled_from(
        GENERIC_ODD + [np.array([ctx.S]), np.array([0.0]), np.array([-1])])),  # fmt: skip
    "S": Kind(lambda ctx: st.just(ctx.S), odd(1.5, 2.0)),
    "A": Kind(lambda ctx: st.just(ctx.A), odd(1.5, 2.0)),
    # Bayesian budgets
    "prior": Kind(lambda ctx: _floats(1e-3, 10.0), odd(1e-320)),
    "samples": Kind(_const(1, 10, 200), odd(1.5, 2.0)),
    # training options (rcpg, rcac, epirc)
    "direction": Kind(_const("natural", "vanilla"), odd("Natural", "adam")),
    "select": Kind(_const("best", "last"), odd("first", "Best")),
    "critic": Kind(_const("exact", "td"), odd("TD", "mc")),
    "step": Kind(_const("auto", "bundle", "gradient", "pmd"), odd("Auto", "sgd")),
    "eta": Kind(_const(0.5, 1.0, 3.0), odd(1e-320)),
    "relax": Kind(_const(0.5, 1.0, 1.5)),
    "warm_start": Kind(
        lambda ctx: st.one_of(st.sampled_from([None, "lagrangian"]), _policy(ctx)),
        lambda ctx: st.sampled_from(GENERIC_ODD + _odd_arrays((ctx.S, ctx.A))
                                    + ["Lagrangian", np.full(ctx.S, ctx.A)]),
    ),  # fmt: skip
    # result types (plain dataclasses: any field is accepted)
    "field": Kind(lambda ctx: st.sampled_from([np.zeros(ctx.S), 0.0, 1, True])),
}

# ---------------------------------------------------------------------------------------------
# The registry: one entry per public callable.
# ---------------------------------------------------------------------------------------------


@dataclass
class Spec:
    """How to call one public callable.

    ``target`` is the worker's name for it (``"RCMDP#solve"``: instance method, receiver
    first); ``receiver`` the kind of its receiver, ``required`` its required parameters in
    order, ``optional`` its keyword parameters (default: the signature's), ``kinds`` overrides
    of ``KINDS`` for this callable, ``names`` extra argument names its messages may start with
    (those of the model it builds, say), ``also`` further exception types that are its
    documented outcome (``OSError`` for files).
    """

    target: str
    required: tuple = ()
    optional: tuple | None = None
    receiver: str | None = None
    kinds: dict = field(default_factory=dict)
    names: tuple = ()
    also: tuple = ()
    keyword: tuple = ()  # required keyword-only parameters
    refuses: bool = False  # documented to refuse every call (TypeError naming the method)


MODEL_NAMES = tuple(inspect.signature(rcmdp.RCMDP).parameters)


RECEIVERS = {"RCMDP": "model", "ScenarioRCMDP": "scenario", "Sampler": "sampler"}


def _method(cls_name, name, required=(), **kw):
    return Spec(f"{cls_name}#{name}", required, receiver=RECEIVERS[cls_name], **kw)


def _refused(name):
    """A ScenarioRCMDP method that is dynamic programming: every call raises TypeError."""
    return _method("ScenarioRCMDP", name, refuses=True, names=(name,))


def _dataclass(name, cls):
    fields = tuple(inspect.signature(cls).parameters)
    return Spec(name, fields, optional=(), kinds={f: KINDS["field"] for f in fields})


def _result_method(name, tols):
    """A ``TrainResult`` method taking ``(model, tol=...)``, called on a uniform result."""
    return Spec(f"TrainResult.{name}", ("result", "model"), optional=("tol",),
                kinds={"result": Kind(lambda ctx: st.just(_train_result(ctx))),
                       "tol": Kind(tols)})  # fmt: skip


def _train(alg):
    fn = {"rcac": rcac.rcac, "lrcpg": algorithms.lrcpg, "epirc": algorithms.epirc}.get(alg, rcpg.rcpg)
    params = [p for p in inspect.signature(fn).parameters.values()
              if p.kind == p.KEYWORD_ONLY and p.name not in ("iterations", "seed")]  # fmt: skip
    if alg == "lrcpg":  # its other keywords go to rcpg
        params += [p for p in inspect.signature(rcpg.rcpg).parameters.values()
                   if p.kind == p.KEYWORD_ONLY and p.name not in ("iterations", "seed")]  # fmt: skip
    optional = tuple(dict.fromkeys(["shaping"] + [p.name for p in params]))
    names = tuple(inspect.signature(fn).parameters) + tuple(inspect.signature(rcpg.rcpg).parameters)
    # lrcpg takes exactly one of lyapunov and goal: lyapunov is always passed (valid or odd) and
    # goal never, so that valid calls are not refused for drawing both or neither (goal's own
    # checks are the explicit cases goal_out_of_range and goal_float below).
    keyword = ("iterations", "seed") + (("lyapunov",) if alg == "lrcpg" else ())
    skip = keyword + (("goal",) if alg == "lrcpg" else ())
    optional = tuple(p for p in optional if p not in skip)
    return Spec(f"train[{alg}]", ("model", "algorithm"), optional, keyword=keyword,
                kinds={"algorithm": Kind(_const(alg), odd("PG"))}, names=names)  # fmt: skip


def _samples(hi):
    """Logged indices of three samples (equal lengths, so that valid calls succeed)."""
    return lambda ctx: st.lists(st.integers(0, hi(ctx) - 1), min_size=3, max_size=3).map(
        lambda xs: np.array(xs, dtype=np.int64)
    )


#: Where a transition table's error may point: its columns (``transitions.COLUMNS``).
TABLE_NAMES = ("table", "s", "a", "s_next", "p", "r", "d", "columns")
#: solve_constrained runs EpiRC: a few steps keep the calls short (the default runs to tol).
SOLVE_STEPS = Kind(_const(1, 2, 5), odd(1.5))

REGISTRY: dict[str, Spec] = {
    "RCMDP": Spec(
        "RCMDP", ("P", "r", "gamma", "budget"), names=("shaping_r", "shaping_d"),
    ),  # fmt: skip
    "RCMDP.from_counts": Spec(
        "RCMDP.from_counts", ("counts", "r", "gamma", "delta"), names=MODEL_NAMES,
        kinds={"method": Kind(_const("hoeffding", "bayes"), odd("Bayes", "vi"))},
    ),  # fmt: skip
    "RCMDP.from_transitions": Spec(
        "RCMDP.from_transitions", ("table", "gamma", "budget"),
        optional=("n_states", "n_actions", "beta", "p0", "support", "sparse", "columns",
                  "reward_kind"),
        names=MODEL_NAMES + TABLE_NAMES,
    ),  # fmt: skip
    "RCMDP.to_transitions": _method("RCMDP", "to_transitions"),
    "RCMDP.solve_constrained": _method(
        "RCMDP", "solve_constrained", optional=("method", "tol", "threads", "inner"),
        keyword=("iterations",), names=("beta", "d"),
        # "lp" and "lagrangian" take no iterations=: their calls here are refused naming it
        # (their results: SOLVE_CONSTRAINED_CASES)
        kinds={"method": Kind(_const("epigraph", "epigraph", "lp", "lagrangian"),
                              odd("Epigraph", "LP", np.array(["lp"]))),
               "iterations": SOLVE_STEPS},
    ),  # fmt: skip
    "RCMDP.from_mdptoolbox": Spec(
        "RCMDP.from_mdptoolbox", ("P", "R", "discount"), optional=("budget",), names=MODEL_NAMES
    ),  # fmt: skip
    "RCMDP.load": Spec(
        "RCMDP.load",
        ("path",),
        also=(OSError,),
        kinds={"path": Kind(lambda ctx: st.just(_saved(ctx)), KINDS["path"].odd)},
    ),
    "RCMDP.save": _method("RCMDP", "save", ("path",), also=(OSError,)),
    "RCMDP.save_shards": _method("RCMDP", "save_shards", ("directory",), names=("d",),
                                 also=(OSError,)),  # fmt: skip
    "RCMDP.replace": _method("RCMDP", "replace", optional=(), names=MODEL_NAMES + ("replace",)),
    "RCMDP.with_budget": _method("RCMDP", "with_budget", ("budget",)),
    "RCMDP.budget_array": _method("RCMDP", "budget_array"),
    "RCMDP.weights_array": _method("RCMDP", "weights_array"),
    "RCMDP.bounds_arrays": _method("RCMDP", "bounds_arrays"),
    "RCMDP.flat_reward": _method("RCMDP", "flat_reward"),
    "RCMDP.check_reward": _method("RCMDP", "check_reward", ("reward",)),
    "RCMDP.core_policy": _method("RCMDP", "core_policy", ("policy",)),
    "RCMDP.check_discounted": _method("RCMDP", "check_discounted", names=("gamma",)),
    "RCMDP.q": _method("RCMDP", "q", ("v",)),
    "RCMDP.bellman": _method("RCMDP", "bellman", ("v",)),
    "RCMDP.worst_case": _method("RCMDP", "worst_case", ("v",)),
    "RCMDP.solve": _method("RCMDP", "solve", kinds={"terminal": KINDS["terminal_value"]}),
    "RCMDP.policy_gradient": _method(
        "RCMDP",
        "policy_gradient",
        ("policy",),
        kinds={"policy": Kind(_randomized_policy, KINDS["policy"].odd)},
    ),  # fmt: skip
    "RCMDP.evaluate": _method(
        "RCMDP", "evaluate", ("policy",), also=(RuntimeError,)
    ),  # documented: max_iter reached  # fmt: skip
    "RCMDP.robust_return": _method(
        "RCMDP",
        "robust_return",
        ("policy",),
        optional=("lam", "reward", "tol", "max_iter", "threads"),
        also=(RuntimeError,),
    ),  # fmt: skip
    "ScenarioRCMDP": Spec("ScenarioRCMDP", ("Ps", "r", "gamma")),
    "ScenarioRCMDP.with_budget": _method(
        "ScenarioRCMDP", "with_budget", ("budget",),
        kinds={"budget": Kind(_const(0.0, 0, np.float64(0.0)), arrays_odd(SHAPE_SA))},
    ),  # fmt: skip
    "ScenarioRCMDP.evaluate": _method("ScenarioRCMDP", "evaluate", ("policy",),
                                      also=(RuntimeError,)),  # fmt: skip
    "ScenarioRCMDP.robust_return": _method(
        "ScenarioRCMDP", "robust_return", ("policy",),
        optional=("lam", "reward", "tol", "max_iter", "threads"), also=(RuntimeError,),
    ),  # fmt: skip
    "ScenarioRCMDP.worst_scenario": _method("ScenarioRCMDP", "worst_scenario", ("policy",),
                                            also=(RuntimeError,)),  # fmt: skip
    "ScenarioRCMDP.policy_gradient": _method(
        "ScenarioRCMDP", "policy_gradient", ("policy",),
        kinds={"policy": Kind(_randomized_policy, KINDS["policy"].odd)}, also=(RuntimeError,),
    ),  # fmt: skip
    "ScenarioRCMDP.solve_constrained": _method(
        "ScenarioRCMDP", "solve_constrained", optional=("method", "tol", "threads", "inner"),
        keyword=("iterations",), names=("beta", "d"),
        kinds={"method": Kind(_const("epigraph"), odd("Epigraph", "LP", "lp", "lagrangian")),
               "iterations": SOLVE_STEPS},
    ),  # fmt: skip
    "ScenarioRCMDP.flat_reward": _method("ScenarioRCMDP", "flat_reward"),
    "ScenarioRCMDP.check_reward": _method("ScenarioRCMDP", "check_reward", ("reward",)),
    "ScenarioRCMDP.core_policy": _method("ScenarioRCMDP", "core_policy", ("policy",)),
    "ScenarioRCMDP.check_discounted": _method("ScenarioRCMDP", "check_discounted",
                                              names=("gamma",)),  # fmt: skip
    **{f"ScenarioRCMDP.{name}": _refused(name) for name in ("solve", "q", "bellman", "worst_case")},
    "Solution": _dataclass("Solution", rcmdp.Solution),
    "FiniteHorizonSolution": _dataclass("FiniteHorizonSolution", rcmdp.FiniteHorizonSolution),
    "PolicyGradient": _dataclass("PolicyGradient", rcmdp.PolicyGradient),
    "TrainResult": _dataclass("TrainResult", rcmdp.TrainResult),
    "TrainResult.to_pandas": Spec(
        "TrainResult.to_pandas", ("result",), kinds={"result": Kind(lambda ctx: st.just(
            _train_result(ctx)))},
    ),  # fmt: skip
    "ConstrainedSolution": _dataclass("ConstrainedSolution", rcmdp.ConstrainedSolution),
    "InfeasibleError": _dataclass("InfeasibleError", rcmdp.InfeasibleError),
    "TrainResult.satisfied": _result_method("satisfied", _const(None, 0.0, 0.1)),
    "TrainResult.certify": _result_method("certify", _const(0.0, 1e-6, 0.1)),
    "TrainResult.plot": Spec("TrainResult.plot", ("result",), optional=("model", "axes"),
                             kinds={"result": Kind(lambda ctx: st.just(_train_result(ctx))),
                                    "axes": Kind(_const(None, "x", 3, [None]))}),  # fmt: skip
    "GapWarning": _dataclass("GapWarning", rcmdp.GapWarning),
    "hoeffding_budget": Spec("hoeffding_budget", ("counts", "delta")),
    "bayesian_budget": Spec("bayesian_budget", ("counts", "delta")),
    "counts_from_samples": Spec(
        "counts_from_samples", ("states", "actions", "next_states", "S", "A"),
        kinds={"states": Kind(_samples(lambda ctx: ctx.S), KINDS["states"].odd),
               "actions": Kind(_samples(lambda ctx: ctx.A), KINDS["actions"].odd),
               "next_states": Kind(_samples(lambda ctx: ctx.S), KINDS["next_states"].odd)},
    ),  # fmt: skip
    "worst_case": Spec(
        "worst_case",
        ("pbar", "z", "budget"),
        kinds={
            "support": Kind(
                _const(None, np.ones(3, bool)),
                odd(np.ones(2, bool), [True] * 3, np.array([True, True, False])),
            ),
            "weights": Kind(_const(None, np.ones(3), np.array([0.5, 1.0, 2.0])),
                            arrays_odd(lambda ctx: (3,))),
        },
    ),  # fmt: skip
    "worst_case_l1": Spec(
        "worst_case_l1",
        ("pbar", "z", "budget"),
        kinds={
            "support": Kind(
                _const(None, np.ones(3, bool)),
                odd(np.ones(2, bool), [True] * 3, np.array([True, True, False])),
            )
        },
    ),
    "set_num_threads": Spec("set_num_threads", ("n",), names=("threads",)),
    "get_num_threads": Spec("get_num_threads"),
    "lyapunov.shape": Spec("lyapunov.shape", ("model", "V")),
    "lyapunov.stability_constraint": Spec("lyapunov.stability_constraint", ("model", "V")),
    "lyapunov.goal_lyapunov": Spec(
        "lyapunov.goal_lyapunov",
        ("model", "goal"),
        kinds={"gamma": Kind(_const(0.0, 0.5, 0.99), odd(1.0, 1.0 + 1e-9))},
    ),  # fmt: skip
    "lyapunov.descent_check": Spec(
        "lyapunov.descent_check", ("model", "V", "policy"), kinds={"tol": Kind(_const(0.0, 1e-9))}
    ),  # fmt: skip
    "lyapunov.DescentReport": _dataclass("lyapunov.DescentReport", rcmdp.lyapunov.DescentReport),
    "Sampler": Spec("Sampler", ("model",), optional=("kernel",)),
    "Sampler.episodes": _method(
        "Sampler",
        "episodes",
        ("policy", "horizon", "n_episodes", "seed"),
    ),  # fmt: skip
    "Sampler.step": _method("Sampler", "step", ("states", "actions", "seed")),
    "Sampler.transitions": _method("Sampler", "transitions", ("states", "actions", "seed")),
    **{f"train[{alg}]": _train(alg) for alg in algorithms.ALGORITHMS},
}


def _saved(ctx):
    path = os.path.join(ctx.tmp, "saved.npz")
    ctx.model.save(path)
    return path


def _train_result(ctx):
    S, A = ctx.S, ctx.A
    pi = np.full((S, A), 1.0 / A)
    return rcmdp.TrainResult("pg", pi, np.zeros((S, A)), 0.0, {}, {})


# ---------------------------------------------------------------------------------------------
# Which public callables exist: a new one without a registry entry fails the suite.
# ---------------------------------------------------------------------------------------------


def _public_methods(cls, prefix):
    out = []
    for name, attr in vars(cls).items():
        if name.startswith("_") or isinstance(attr, property):
            continue
        if inspect.isfunction(attr) or isinstance(attr, (classmethod, staticmethod)):
            out.append(f"{prefix}.{name}")
    return out


def public_callables() -> list[str]:
    names = []
    for name in rcmdp.__all__:
        obj = getattr(rcmdp, name)
        if inspect.ismodule(obj):
            for sub, attr in vars(obj).items():
                if sub.startswith("_") or getattr(attr, "__module__", None) != obj.__name__:
                    continue
                if inspect.isfunction(attr):
                    names.append(f"{name}.{sub}")
                elif inspect.isclass(attr):
                    names += [f"{name}.{sub}", *_public_methods(attr, f"{name}.{sub}")]
        elif inspect.isclass(obj):
            names += [name, *_public_methods(obj, name)]
        elif name == "train":
            names += [f"train[{alg}]" for alg in algorithms.ALGORITHMS]
        elif callable(obj):
            names.append(name)
    return names + ["Sampler", *_public_methods(Sampler, "Sampler")]


def _parameters(name, spec):
    """The parameters the random calls exercise, and the names an error may start with."""
    if name.startswith("train["):
        params = list(spec.required) + list(spec.keyword) + list(spec.optional)
        return params, set(params) | set(spec.names)
    fn = _resolve(spec.target)
    sig = inspect.signature(fn)
    plain = [p.name for p in sig.parameters.values()
             if p.name != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]  # fmt: skip
    optional = [p for p in plain if p not in spec.required] if spec.optional is None \
        else list(spec.optional)  # fmt: skip
    params = list(spec.required) + list(spec.keyword) + optional
    return params, set(params) | set(plain) | set(spec.names)


def _resolve(target):
    if "#" in target:
        cls, method = target.split("#")
        return getattr(Sampler if cls == "Sampler" else getattr(rcmdp, cls), method)
    if target in ("TrainResult.satisfied", "TrainResult.certify"):
        return getattr(rcmdp.TrainResult, target.split(".")[1])
    head, *rest = target.split(".")
    obj = Sampler if head == "Sampler" else getattr(rcmdp, head)
    for part in rest:
        obj = getattr(obj, part)
    return obj


def test_every_public_callable_is_registered():
    missing = sorted(set(public_callables()) - set(REGISTRY))
    assert not missing, (
        f"public callables without a random-call strategy (add to REGISTRY): {missing}"
    )
    stale = sorted(set(REGISTRY) - set(public_callables()))
    assert not stale, f"REGISTRY entries for names that are no longer public: {stale}"


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_every_parameter_has_a_kind(name):
    spec = REGISTRY[name]
    params, _ = _parameters(name, spec)
    missing = [p for p in params if p not in spec.kinds and p not in KINDS and p != "result"]
    assert not missing, f"{name}: parameters without a strategy (add to KINDS): {missing}"


# ---------------------------------------------------------------------------------------------
# The child process
# ---------------------------------------------------------------------------------------------


class Worker:
    """The child process that runs the calls; restarted after a crash."""

    def __init__(self):
        self.proc = None
        # Odd paths ("x", b"r") are relative: the child writes them here, not in the checkout.
        self.cwd = tempfile.mkdtemp(prefix="rcmdp-random-calls-")

    def start(self):
        env = dict(os.environ, RAYON_NUM_THREADS="1", RUST_BACKTRACE="0")
        os.makedirs(self.cwd, exist_ok=True)  # stop() removes it; a hang restarts the child
        self.proc = subprocess.Popen(
            [sys.executable, WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, env=env, cwd=self.cwd,
        )  # fmt: skip

    def call(self, target, args, kwargs):
        """``("ok", type)``, ``("raised", type, msg)``, ``("crashed", rc, stderr)`` or
        ``("hung", seconds)``."""
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        payload = pickle.dumps((target, args, kwargs))
        try:
            self.proc.stdin.write(struct.pack("<Q", len(payload)) + payload)
            self.proc.stdin.flush()
            head = self._read(8)
            (size,) = struct.unpack("<Q", head)
            return pickle.loads(self._read(size))
        except TimeoutError:
            self.stop()
            return ("hung", CALL_TIMEOUT_S)
        except (EOFError, BrokenPipeError):
            try:  # it closed its output: it is exiting (a child that lingers is killed)
                rc = self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                rc = self.proc.wait(timeout=10)
            err = self.proc.stderr.read().decode(errors="replace")[-2000:]
            self.proc = None
            return ("crashed", rc, err)

    def _read(self, n):
        out = b""
        while len(out) < n:
            ready, _, _ = select.select([self.proc.stdout], [], [], CALL_TIMEOUT_S)
            if not ready:
                raise TimeoutError
            chunk = os.read(self.proc.stdout.fileno(), n - len(out))
            if not chunk:
                raise EOFError
            out += chunk
        return out

    def stop(self):
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(timeout=10)
            self.proc.stdin.close()
            self.proc.stdout.close()
            self.proc.stderr.close()
            self.proc = None
        shutil.rmtree(self.cwd, ignore_errors=True)


@pytest.fixture(scope="module")
def worker():
    w = Worker()
    yield w
    w.stop()


# ---------------------------------------------------------------------------------------------
# The random-call test
# ---------------------------------------------------------------------------------------------


def _receiver(spec, ctx, draw):
    if spec.receiver == "model":
        return ctx.model
    if spec.receiver == "scenario":
        return ctx.scenario
    if spec.receiver == "sampler":  # the worker builds Sampler(model)
        return ctx.model
    return None


def _draw_call(draw, name, spec, ctx):
    """Arguments for one call: all valid, one odd (the others valid or omitted), or several
    odd. Single odd arguments test each check on its own; valid calls must mostly succeed."""
    params, _ = _parameters(name, spec)
    plan = draw(st.sampled_from(["valid", "valid", "one odd", "one odd", "several odd"]))
    target = draw(st.sampled_from(params)) if params and plan == "one odd" else None
    args, kwargs = [], {}
    for p in params:
        kind = spec.kinds.get(p) or KINDS.get(p)
        required = p in spec.required or p in spec.keyword
        if p == "result":
            mode = "valid"
        elif plan == "several odd":
            mode = draw(st.sampled_from(["valid", "odd"] if required else ["omit", "valid", "odd"]))
        elif p == target:
            mode = "odd"
        else:
            mode = draw(st.sampled_from(["valid"] if required else ["omit", "valid"]))
        if mode == "omit":
            continue
        value = draw(kind.valid(ctx) if mode == "valid" else (kind.odd or odd())(ctx))
        if p in spec.required:
            args.append(value)
        else:
            kwargs[p] = value
    if spec.target == "RCMDP#replace":
        kwargs = draw(KINDS["changes"].valid(ctx))
    receiver = _receiver(spec, ctx, draw)
    if receiver is not None:
        args.insert(0, receiver)
    return args, kwargs


OUTCOMES: dict[str, dict[str, int]] = {}


def _first_name(message):
    m = re.match(r"\s*([A-Za-z_][A-Za-z0-9_]*)", message)
    return m.group(1) if m else None


#: The library's own ValueError subclasses: held to the same contract (the message starts with
#: an argument's name; InfeasibleError's with "beta").
ERROR_BASES = {"InfeasibleError": "ValueError"}


def _check(name, spec, allowed, call, outcome, paths=()):
    counts = OUTCOMES.setdefault(name, {"ok": 0, "error": 0})
    status = outcome[0]
    if status == "crashed":
        pytest.fail(f"{name}: the process died (exit {outcome[1]}) on {call!r}\n{outcome[2]}")
    if status == "hung":
        pytest.fail(f"{name}: no answer within {outcome[1]} s on {call!r}")
    if status == "ok":
        counts["ok"] += 1
        return
    exc, msg = outcome[1], outcome[2]
    also = {cls.__name__ for c in spec.also for cls in (c, *c.__subclasses__())}
    if exc in also:
        counts["error"] += 1
        return
    exc = ERROR_BASES.get(exc, exc)
    assert exc in ("ValueError", "TypeError"), f"{name}: {exc}: {msg}\n  call: {call!r}"
    if any(isinstance(a, str) and a and msg.startswith(a) for a in paths):
        counts["error"] += 1  # io names the file itself: "<path>: not an rcmdp model file"
        return
    first = _first_name(msg)
    allowed_here = allowed | {"gamma"} if spec.receiver or "model" in allowed else allowed
    assert first in allowed_here, (
        f"{name}: {exc} message does not start with an argument name "
        f"({sorted(allowed_here)}): {msg!r}\n  call: {call!r}"
    )
    counts["error"] += 1


def _describe(args, kwargs):
    def short(x):
        if isinstance(x, (rcmdp.RCMDP, rcmdp.ScenarioRCMDP)):
            return repr(x)
        if isinstance(x, np.ndarray):
            return f"array({x.tolist() if x.size <= 8 else x.shape}, dtype={x.dtype})"
        if isinstance(x, Sampler):
            return f"Sampler({x.model!r})"
        text = repr(x)
        return text if len(text) < 80 else text[:77] + "..."

    return ", ".join([*map(short, args), *(f"{k}={short(v)}" for k, v in kwargs.items())])


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_random_calls(name, worker, tmp_path):
    spec = REGISTRY[name]
    _, allowed = _parameters(name, spec)

    @settings(max_examples=CALLS, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(data=st.data())
    def run(data):
        ctx = data.draw(contexts(str(tmp_path)), label="model")
        args, kwargs = _draw_call(data.draw, name, spec, ctx)
        call = f"{spec.target}({_describe(args, kwargs)})"
        outcome = worker.call(spec.target, tuple(args), kwargs)
        _check(name, spec, allowed, call, outcome, [*args, *kwargs.values()])

    OUTCOMES.pop(name, None)
    run()
    counts = OUTCOMES.get(name, {"ok": 0, "error": 0})
    # Both outcomes must occur: a contract test that only ever sees errors tests nothing.
    if spec.refuses:  # documented to refuse: no call may return a result
        assert counts["ok"] == 0, f"{name}: a refused method returned a result ({counts})"
        return
    assert counts["ok"] > 0, f"{name}: no call returned a result ({counts})"


def test_gamma_one_train_is_refused_by_name(worker):
    """The defect the issue reports: a gamma = 1 model (valid for finite-horizon solves) given
    to train without a horizon raised ZeroDivisionError from default_horizon."""
    P = np.full((2, 1, 2), 0.5)
    model = rcmdp.RCMDP(P, np.zeros((2, 1)), 1.0, 0.1, d=np.zeros((2, 1)))
    for alg in algorithms.ALGORITHMS:
        extra = {"lyapunov": np.array([1.0, 0.0])} if alg == "lrcpg" else {}
        outcome = worker.call("train[x]", (model, alg), dict(iterations=1, seed=0, **extra))
        assert outcome[:2] == ("raised", "ValueError"), (alg, outcome)
        assert _first_name(outcome[2]) == "gamma", (alg, outcome)


def test_worker_reports_a_crash(worker):
    """The harness itself: an abort in the child is reported as a crash (not a lost run), and
    the next call runs in a fresh child."""
    outcome = worker.call("abort", (), {})
    assert outcome[0] == "crashed" and outcome[1] != 0, outcome
    assert worker.call("get_num_threads", (), {})[0] == "ok"


# ---------------------------------------------------------------------------------------------
# The bad-input rows these random calls found (docs/RELIABILITY.md), one parametrised test per
# row, each case run in the child process (two of them aborted the process before the fix).
# ---------------------------------------------------------------------------------------------


def _cmdp(gamma=0.9, S=2, A=2):
    P = np.full((S, A, S), 1.0 / S)
    return rcmdp.RCMDP(P, np.eye(S, A), gamma, 0.1, d=-np.eye(S, A), beta=-5.0)


M, PI = _cmdp(), np.full((2, 2), 0.5)
TE, VE = "TypeError", "ValueError"


def _expect_in_child(worker, target, args, kwargs, exc, name):
    outcome = worker.call(target, tuple(args), kwargs)
    assert outcome[0] == "raised", outcome
    assert outcome[1] == exc, outcome
    assert _first_name(outcome[2]) == name, outcome


def _train_case(alg, exc, name, model=None, **kw):
    extra = {"lyapunov": np.array([1.0, 0.0])} if alg == "lrcpg" and "goal" not in kw else {}
    kwargs = dict(iterations=1, seed=0, **extra)
    kwargs.update(kw)
    return (f"train[{alg}]", (model or M, alg), kwargs, exc, name)


TRAINING_CASES = {
    **{
        f"gamma_one_{alg}": _train_case(alg, VE, "gamma", _cmdp(1.0))
        for alg in algorithms.ALGORITHMS
    },
    "seed_negative": _train_case("cpg", VE, "seed", seed=-1),
    "seed_float": _train_case("rcpg", TE, "seed", seed=1.5),
    "iterations_huge": _train_case("cpg", VE, "iterations", iterations=2**64),
    "episodes_zero": _train_case("rcpg", VE, "episodes", episodes=0),
    "horizon_float": _train_case("rcac", VE, "horizon", horizon=2.0),
    "record_every_str": _train_case("pg", VE, "record_every", record_every="a"),
    "lam0_nan": _train_case("cpg", VE, "lam0", lam0=NAN),
    "lam0_negative_rcac": _train_case("rcac", VE, "lam0", lam0=-1.0),  # was ZeroDivisionError
    "lam0_str": _train_case("rcpg", TE, "lam0", lam0="x"),
    "lam_max_negative": _train_case("rcpg", VE, "lam_max", lam_max=-1.0),
    "lam_kp_inf": _train_case("rcpg", VE, "lam_kp", lam_kp=INF),
    "grow_below_one": _train_case("cpg", VE, "grow", grow=0.5),
    "grow_str": _train_case("rcpg", TE, "grow", grow="2"),
    "normalize_str": _train_case("cpg", TE, "normalize", normalize="no"),
    "robust_array": _train_case("rcac", TE, "robust", robust=np.array([True])),
    "callback_int": _train_case("pg", TE, "callback", callback=3),
    "zeta_theta_negative": _train_case("rcpg", VE, "zeta_theta", zeta_theta=-0.1),
    "zeta_lam_class": _train_case("rcpg", TE, "zeta_lam", zeta_lam=object),
    "theta0_nan": _train_case("rcac", VE, "theta0", theta0=np.full((2, 2), NAN)),
    "theta0_str": _train_case("rcpg", TE, "theta0", theta0="ab"),
    "terminal_float": _train_case("rcac", VE, "terminal", terminal=np.zeros(2)),
    "report_on_int": _train_case("cpg", TE, "report_on", report_on=3),
    "report_on_other_shape": _train_case("cpg", VE, "report_on", report_on=_cmdp(S=3)),
    "worst_case_array": _train_case("rcpg", VE, "worst_case", worst_case=np.array(["r"])),
    "fixed_option": _train_case("pg", TE, "constrained", constrained=True),
    "unknown_option": _train_case("rcac", TE, "direction", direction="vanilla"),
    "direction_unknown": _train_case("rcpg", VE, "direction", direction="adam"),
    "select_unknown": _train_case("rcac", VE, "select", select="first"),
    "critic_unknown": _train_case("rcac", VE, "critic", critic="mc"),
    "epirc_inner_zero": _train_case("epirc", VE, "inner", inner=0),
    "epirc_step_unknown": _train_case("epirc", VE, "step", step="sgd"),
    "epirc_eta_nan": _train_case("epirc", VE, "eta", eta=NAN),
    "epirc_warm_start_str": _train_case("epirc", VE, "warm_start", warm_start="x"),
    "epirc_without_d": _train_case(
        "epirc", VE, "model", rcmdp.RCMDP(np.full((2, 2, 2), 0.5), np.eye(2), 0.9, 0.1)
    ),  # fmt: skip
    "shaping_one_tuple": _train_case("cpg", TE, "shaping", shaping=(np.zeros(2),)),
    "shaping_scalar": _train_case("rcpg", VE, "shaping", shaping=True),
    "lyapunov_shape": _train_case("lrcpg", VE, "lyapunov", lyapunov=np.zeros(3)),
    "goal_out_of_range": _train_case("lrcpg", VE, "goal", goal=[5]),
    "goal_float": _train_case("lrcpg", TE, "goal", goal=[0.5]),
}

LYAPUNOV_SAMPLER_FILE_CASES = {
    "shape_model_none": ("lyapunov.shape", (None, np.zeros(2)), {}, TE, "model"),
    "goal_lyapunov_2d_mask": ("lyapunov.goal_lyapunov", (M, np.ones((2, 2), bool)), {}, VE, "goal"),
    "goal_lyapunov_robust_array": (
        "lyapunov.goal_lyapunov",
        (M, [0]),
        {"robust": np.array([])},
        TE,
        "robust",
    ),  # fmt: skip
    "descent_exclude_out_of_range": (
        "lyapunov.descent_check",
        (M, [0.0, 1.0], [0, 1]),
        {"exclude": [5]},
        VE,
        "exclude",
    ),  # fmt: skip
    "descent_tol_nan": ("lyapunov.descent_check", (M, [0.0, 1.0], [0, 1]), {"tol": NAN}, VE, "tol"),
    "sampler_model_none": ("Sampler", (None,), {}, TE, "model"),
    "sampler_kernel_str": ("Sampler", (M, "x"), {}, TE, "kernel"),
    "episodes_too_many": ("Sampler#episodes", (M, PI, 1, 10**12, 0), {}, VE, "n_episodes"),
    "episodes_horizon_2_64": ("Sampler#episodes", (M, PI, 2**64, 1, 0), {}, VE, "horizon"),
    "solve_horizon_too_long": ("RCMDP#solve", (M,), {"horizon": 10**12}, VE, "horizon"),
    "solve_horizon_2_64": ("RCMDP#solve", (M,), {"horizon": 2**64}, VE, "horizon"),
    "save_path_none": ("RCMDP#save", (M, None), {}, TE, "path"),
    "load_path_none": ("RCMDP.load", (None,), {}, TE, "path"),
    "satisfied_model_none": ("TrainResult.satisfied", (None, None), {}, TE, "model"),
    "certify_model_none": ("TrainResult.certify", (None, None), {}, TE, "model"),
    "certify_without_d": (
        "TrainResult.certify",
        (None, rcmdp.RCMDP(np.full((2, 2, 2), 0.5), np.eye(2), 0.9, 0.1)),
        {},
        VE,
        "model",
    ),  # fmt: skip
    "certify_tol_negative": ("TrainResult.certify", (None, M.with_budget(0.0)), {"tol": -1.0}, VE,
                             "tol"),  # fmt: skip
    "satisfied_without_d": (
        "TrainResult.satisfied",
        (None, rcmdp.RCMDP(np.full((2, 2, 2), 0.5), np.eye(2), 0.9, 0.1)),
        {},
        VE,
        "model",
    ),  # fmt: skip
}


@pytest.mark.parametrize("case", sorted(TRAINING_CASES))
def test_bad_training_arguments(case, worker):
    _expect_in_child(worker, *TRAINING_CASES[case])


@pytest.mark.parametrize("case", sorted(LYAPUNOV_SAMPLER_FILE_CASES))
def test_bad_lyapunov_sampler_and_file_arguments(case, worker):
    target, args, kwargs, exc, name = LYAPUNOV_SAMPLER_FILE_CASES[case]
    if target in ("TrainResult.satisfied", "TrainResult.certify"):
        args = (rcmdp.TrainResult("cpg", PI, np.zeros((2, 2)), 0.0, {}, {}), *args[1:])
    _expect_in_child(worker, target, args, kwargs, exc, name)


# The other methods of solve_constrained (its random calls run "epigraph" only, with few steps):
# a result, the refusal of a positive budget for "lp", an unknown option named.
SOLVE_CONSTRAINED_CASES = {
    "lp_nominal": ("RCMDP#solve_constrained", (M.with_budget(0.0), "lp"), {}, "ok", None),
    "lp_positive_budget": ("RCMDP#solve_constrained", (M, "lp"), {}, VE, "method"),
    "lagrangian": ("RCMDP#solve_constrained", (M, "lagrangian"), {}, "ok", None),
    "lagrangian_two_constraints": (
        "RCMDP#solve_constrained",
        (rcmdp.RCMDP(M.P, M.r, 0.9, 0.1, d=[-np.eye(2), np.zeros((2, 2))], beta=[-5.0, -1.0]),
         "lagrangian"),
        {},
        "ok",
        None,
    ),  # fmt: skip
    "lp_infeasible": ("RCMDP#solve_constrained", (M.replace(budget=0.0, beta=5.0), "lp"), {},
                      "InfeasibleError", "beta"),  # fmt: skip
    "method_unknown": ("RCMDP#solve_constrained", (M, "simplex"), {}, VE, "method"),
    "without_d": ("RCMDP#solve_constrained", (rcmdp.RCMDP(M.P, M.r, 0.9, 0.1),), {}, VE, "d"),
}


@pytest.mark.parametrize("case", sorted(SOLVE_CONSTRAINED_CASES))
def test_solve_constrained_methods(case, worker):
    target, args, kwargs, outcome, name = SOLVE_CONSTRAINED_CASES[case]
    if outcome == "ok":
        assert worker.call(target, args, kwargs) == ("ok", "ConstrainedSolution")
    else:
        _expect_in_child(worker, target, args, kwargs, outcome, name)


# Defects these random calls found (they were strict xfails until fixed; docs/RELIABILITY.md,
# fixed defect 12): each exact call, with its outcome now.
SIZE_AND_OPTION_CASES = {
    # the exact critic (rcac's default) allocated the walkers unchecked: MemoryError
    "rcac_walkers_too_many": _train_case("rcac", VE, "walkers", walkers=10**15),
    "rcac_td_walkers_too_many": _train_case("rcac", VE, "walkers", walkers=10**15, critic="td"),
    # "lp" refused every option with a message naming solve_constrained, not the option
    "solve_constrained_lp_iterations": (
        "RCMDP#solve_constrained", (M.with_budget(0.0), "lp"), {"iterations": 1}, TE, "iterations"
    ),  # fmt: skip
    # "lagrangian" passed options on: Python's own "solve_lagrangian() got an unexpected ..."
    "solve_constrained_lagrangian_iterations": (
        "RCMDP#solve_constrained", (M, "lagrangian"), {"iterations": 1}, TE, "iterations"
    ),  # fmt: skip
    "solve_constrained_lagrangian_steps_zero": (
        "RCMDP#solve_constrained", (M, "lagrangian"), {"steps": 0}, VE, "steps"
    ),  # fmt: skip
    "solve_constrained_epigraph_unknown": (
        "RCMDP#solve_constrained", (M,), {"iterations": 1, "foo": 1}, TE, "foo"
    ),  # fmt: skip
    # sizes used before any bound: MemoryError (10**15) or numpy's ValueError / OverflowError
    "bayesian_budget_samples_huge": (
        "bayesian_budget", (np.ones((2, 1, 2)), 0.1), {"samples": 10**15}, VE, "samples"
    ),  # fmt: skip
    "bayesian_budget_samples_2_64": (
        "bayesian_budget", (np.ones((2, 1, 2)), 0.1), {"samples": 2**64}, VE, "samples"
    ),  # fmt: skip
    "counts_from_samples_S_huge": ("counts_from_samples", ([0], [0], [0], 10**15, 1), {}, VE, "S"),
    "counts_from_samples_S_2_64": ("counts_from_samples", ([0], [0], [0], 2**64, 1), {}, VE, "S"),
    "counts_from_samples_A_huge": ("counts_from_samples", ([0], [0], [0], 1, 10**15), {}, VE, "A"),
    "counts_from_samples_dense_S_huge": (
        "counts_from_samples", ([0], [0], [0], 10**8, 1), {"sparse": False}, VE, "S"
    ),  # fmt: skip
    "from_transitions_n_states_huge": (
        "RCMDP.from_transitions", (M.to_transitions(), 0.9, 0.1), {"n_states": 10**15}, VE,
        "n_states",
    ),  # fmt: skip
    "from_transitions_n_states_2_64": (
        "RCMDP.from_transitions", (M.to_transitions(), 0.9, 0.1), {"n_states": 2**64}, VE,
        "n_states",
    ),  # fmt: skip
    "from_transitions_n_actions_huge": (
        "RCMDP.from_transitions", (M.to_transitions(), 0.9, 0.1), {"n_actions": 10**15}, VE,
        "n_actions",
    ),  # fmt: skip
    # as_frame was used as a truth value unchecked: numpy's "The truth value of an empty array"
    "to_transitions_as_frame_empty_array": (
        "RCMDP#to_transitions", (M,), {"as_frame": np.array([])}, TE, "as_frame"
    ),  # fmt: skip
    "to_transitions_as_frame_int": ("RCMDP#to_transitions", (M,), {"as_frame": 1}, TE, "as_frame"),
    # string options checked by `not in (...)`: an array without one truth value gave numpy's
    # "The truth value of an empty array is ambiguous" (a ValueError not naming the option).
    # Like every string option (method, reward, support), a non-string is a ValueError.
    "from_transitions_reward_kind_empty_array": (
        "RCMDP.from_transitions", (M.to_transitions(), 0.9, 0.1), {"reward_kind": np.array([])},
        VE, "reward_kind",
    ),  # fmt: skip
    "epirc_step_empty_array": _train_case("epirc", VE, "step", step=np.array([])),
    "rcpg_direction_empty_array": _train_case("rcpg", VE, "direction", direction=np.array([])),
    "rcpg_select_array": _train_case("rcpg", VE, "select", select=np.zeros((2, 2, 2))),
    "rcpg_gradient_array": _train_case("rcpg", VE, "gradient", gradient=np.array(["mc", "mc"])),
    "rcac_select_empty_array": _train_case("rcac", VE, "select", select=np.array([])),
    "rcac_critic_empty_array": _train_case("rcac", VE, "critic", critic=np.array([])),
    # EpiRC's tol / eta / relax / record_every: a float32 was refused, relax and record_every
    # were not checked (NaN accepted; "x" gave int()'s "invalid literal")
    "epirc_eta_str": _train_case("epirc", TE, "eta", eta="x"),
    "epirc_tol_zero": _train_case("epirc", VE, "tol", tol=np.float32(0.0)),
    "epirc_relax_nan": _train_case("epirc", VE, "relax", relax=NAN),
    "epirc_record_every_str": _train_case("epirc", VE, "record_every", record_every="x"),
    "epirc_callback_int": _train_case("epirc", TE, "callback", callback=3),
}

# Found by the boundary sweep (every parameter of every registered callable at each odd value
# of its kind, the others valid; docs/RELIABILITY.md, fixed defect 14).
SWEEP_CASES = {
    "solve_lam_overflow": ("RCMDP#solve", (M,), {"lam": 1e308}, VE, "lam"),
    "evaluate_lam_overflow": ("RCMDP#evaluate", (M, PI), {"lam": 1e308}, VE, "lam"),
    "robust_return_lam_overflow": ("RCMDP#robust_return", (M, PI), {"lam": 1e308}, VE, "lam"),
    "solve_values_overflow": (
        "RCMDP#solve", (rcmdp.RCMDP(M.P, np.full((2, 2), 1e307), 0.99, 0.1),), {}, VE, "gamma"
    ),  # fmt: skip
    "solve_horizon_values_overflow": (
        "RCMDP#solve", (rcmdp.RCMDP(M.P, np.full((2, 2), 1e307), 1.0, 0.1),), {"horizon": 100},
        VE, "gamma",
    ),  # fmt: skip
    "episodes_horizon_2_62_no_episode": (
        "Sampler#episodes", (M, PI, 2**62, 0, 0), {}, VE, "horizon"
    ),  # fmt: skip
    "bayesian_budget_empty_counts": ("bayesian_budget", (np.zeros((0, 0, 0)), 0.5), {}, VE, "counts"),
    "bayesian_budget_seed_negative": (
        "bayesian_budget", (np.ones((2, 1, 2)), 0.5), {"seed": -1}, VE, "seed"
    ),  # fmt: skip
    "counts_from_samples_S_none": ("counts_from_samples", ([0], [0], [0], None, 2), {}, TE, "S"),
    "counts_from_samples_A_none": ("counts_from_samples", ([0], [0], [0], 2, None), {}, TE, "A"),
    "iterations_history_beyond_memory": _train_case("pg", VE, "iterations", iterations=10**15),
    "rcac_iterations_history_beyond_memory": _train_case(
        "rcac", VE, "iterations", iterations=10**15
    ),  # fmt: skip
    "iterations_recorded_rarely": _train_case(
        "pg", "ok", None, iterations=3, record_every=10**15
    ),  # fmt: skip
    "lyapunov_overflows_once_shaped": _train_case(
        "lrcpg", VE, "lyapunov", lyapunov=np.array([1e308, 0.5])
    ),  # fmt: skip
    "shaping_unknown_form": _train_case("cpg", VE, "shaping", shaping=(np.zeros(2), "x")),
    # the natural step moves a logit by at most about zeta_theta an iteration (advantages over
    # max|r|): theta stays finite for two iterations and overflows in the third
    "zeta_theta_overflow": _train_case("cpg", VE, "zeta_theta", zeta_theta=1e308, iterations=4),
    "lam0_empty": _train_case("cpg", VE, "lam0", lam0=[]),
    "lam_max_2_64": _train_case("rcpg", "ok", None, lam_max=2**64),
    "lam_kp_2_64": _train_case("rcpg", "ok", None, lam_kp=2**64),
    "callback_class": _train_case("cpg", TE, "callback", callback=object),
    "epirc_callback_class": _train_case("epirc", TE, "callback", callback=object),
    "epirc_warm_start_flag": _train_case("epirc", VE, "warm_start", warm_start=True),
    "epirc_warm_start_zeros": _train_case("epirc", VE, "warm_start", warm_start=np.zeros((2, 2))),
    "epirc_warm_start_float_actions": _train_case(
        "epirc", TE, "warm_start", warm_start=np.full(2, 0.5)
    ),  # fmt: skip
}


@pytest.mark.parametrize("case", sorted(SWEEP_CASES))
def test_boundary_sweep_cases(case, worker):
    target, args, kwargs, exc, name = SWEEP_CASES[case]
    if exc == "ok":  # a huge but finite option is a valid one
        assert worker.call(target, args, kwargs) == ("ok", "TrainResult")
    else:
        _expect_in_child(worker, target, args, kwargs, exc, name)


@pytest.mark.parametrize("case", sorted(SIZE_AND_OPTION_CASES))
def test_bad_sizes_and_options(case, worker):
    _expect_in_child(worker, *SIZE_AND_OPTION_CASES[case])


def test_epirc_takes_numpy_scalars(worker):
    """EpiRC's tol / eta / relax given numpy floats (float32, 0-d arrays) train like floats."""
    kwargs = dict(iterations=2, seed=0, tol=np.float32(1e-3), eta=np.array(0.5),
                  relax=np.float32(1.5))  # fmt: skip
    assert worker.call("train[epirc]", (M, "epirc"), kwargs) == ("ok", "TrainResult")
    res = rcmdp.train(M, "epirc", **kwargs)
    ref = rcmdp.train(M, "epirc", iterations=2, seed=0, tol=1e-3, eta=0.5, relax=1.5)
    assert np.array_equal(res.policy, ref.policy)


def test_simplex_projection_of_huge_rows():
    """Found by the 80-call campaign: EpiRC near gamma = 1 (steps of 1e16) projected the row
    (y, y), y = -8.7e15, to (1, 1), and its next evaluation refused the policy. Against the
    closed form for two actions, p_0 = clip((1 + y_0 - y_1) / 2, 0, 1), at every scale."""
    epirc_module = importlib.import_module("rcmdp.algorithms.epirc")
    rng = np.random.default_rng(3)
    for shift in (0.0, -8.73594562e15, 2.0**60, -1e300):
        offsets = np.round(rng.uniform(-3, 3, (50, 2)))  # exact at every shift's ulp below 2**60
        if abs(shift) > 2.0**60:
            offsets[:] = 0.0  # beyond: only equal entries stay exact
        y = shift + offsets
        p = epirc_module.project_simplex(y)
        p0 = np.clip((1.0 + (y[:, 0] - y[:, 1])) / 2.0, 0.0, 1.0)
        assert np.allclose(p.sum(axis=1), 1.0, atol=1e-12), shift
        assert np.allclose(p[:, 0], p0, atol=1e-12), shift


def test_epigraph_near_gamma_one_returns(worker):
    """The campaign's failing call: a model with gamma = nextafter(1, 0) and one EpiRC step
    raised "policy: row 0 sums to 2.0" (from the projection above); now a result or the
    documented InfeasibleError."""
    rng = np.random.default_rng(2)
    P = rng.dirichlet(np.ones(3), size=(3, 2))
    rng.uniform(0, 2.5, (3, 2))  # the draw of the model the search found
    model = rcmdp.RCMDP(P, rng.uniform(-1, 1, (3, 2)), float(np.nextafter(1.0, 0.0)), 2.0,
                        d=rng.uniform(-1, 1, (3, 2)), beta=-1.0, p0=rng.dirichlet(np.ones(3)))
    outcome = worker.call("RCMDP#solve_constrained", (model,), {"iterations": 1})
    assert outcome == ("ok", "ConstrainedSolution") or outcome[1] == "InfeasibleError", outcome


def test_sizes_that_fit_are_accepted():
    """The memory check refuses only what cannot exist: counts of 10**6 states (a dense
    array would take 16 TB) are sparse, with the one sample where it belongs; a table with
    n_states above its largest index is refused for its missing rows, not for its size."""
    with pytest.raises(ValueError, match="^p: no rows"):
        rcmdp.RCMDP.from_transitions(M.to_transitions(), 0.9, 0.1, n_states=10**5)
    counts = rcmdp.counts_from_samples([0], [0], [1], 10**6, 2)
    assert counts.shape == (2 * 10**6, 10**6) and counts.sum() == 1 and counts[0, 1] == 1


def test_validation_boundaries():
    """Edges of the shared checks in _validate.py (written against the mutants cosmic-ray left
    alive): the largest thread count is accepted and the next refused, max_iter far above 126
    is accepted, a p0 summing to 2 is refused (not taken modulo 1), gamma 1 builds."""
    model = _cmdp()
    from rcmdp._validate import MAX_THREADS, threads_value

    # 1024 itself through the validator only: a real pool of 1024 threads is not worth a test
    assert model.solve(threads=1).converged and threads_value(MAX_THREADS) == 1024
    with pytest.raises(ValueError, match="^threads"):
        model.solve(threads=1025)
    assert model.solve(max_iter=1).iterations == 1  # the smallest cap is a valid one
    assert model.solve(max_iter=1000, tol=1e-12).converged
    assert model.solve(max_iter=2**63 - 1).converged
    with pytest.raises(ValueError, match="^max_iter"):
        model.solve(max_iter=2**63)
    for p0 in (np.array([1.0, 1.0]), np.array([2.0, 0.0])):
        with pytest.raises(ValueError, match="^p0"):
            rcmdp.RCMDP(model.P, model.r, 0.9, 0.1, p0=p0)
    assert _cmdp(gamma=1.0).gamma == 1.0 and _cmdp(gamma=0.0).solve().converged
    with pytest.raises(ValueError, match="^gamma"):
        _cmdp(gamma=1.0 + 1e-12)


def test_memory_check_edges(monkeypatch):
    """``fits_in_memory`` (written against the mutants cosmic-ray left alive): the bytes are
    items times itemsize and exactly the machine's memory still fits; the memory is the
    kernel's MemTotal (/proc/meminfo, an independent reading), or 2**63 - 1 where the OS does
    not say."""
    import rcmdp._validate as validate

    page = os.sysconf("SC_PAGE_SIZE")
    if os.path.exists("/proc/meminfo"):
        with open("/proc/meminfo") as f:
            total_kb = next(int(line.split()[1]) for line in f if line.startswith("MemTotal:"))
        assert abs(validate.memory_bytes() - total_kb * 1024) < page
    monkeypatch.setattr(validate, "memory_bytes", lambda: 1000)
    validate.fits_in_memory(125, "n", 125)  # 1000 bytes: fits
    validate.fits_in_memory(1000, "n", 1000, itemsize=1)
    with pytest.raises(ValueError, match=r"^n: 126 needs .* memory \(1e\+03 bytes\)"):
        validate.fits_in_memory(126, "n", 126)  # float64 by default: 1008 bytes
    for n_items, itemsize in ((1001, 1), (63, 16)):
        with pytest.raises(ValueError, match=r"^n: \d+ needs .* memory \(1e\+03 bytes\)"):
            validate.fits_in_memory(n_items, "n", n_items, itemsize=itemsize)
    monkeypatch.undo()

    for error in (ValueError, OSError):  # an unknown name; a failing query

        def unknown(name, error=error):
            raise error(f"sysconf({name}) unavailable")

        monkeypatch.setattr(os, "sysconf", unknown)
        assert validate.memory_bytes() == 2**63 - 1
    monkeypatch.delattr(os, "sysconf")  # no sysconf at all (Windows)
    assert validate.memory_bytes() == 2**63 - 1


def test_non_finite_entry_named_is_the_first():
    """The message points at the first non-finite entry (row-major), with its value."""
    P = np.full((2, 2, 2), 0.5)
    r = np.zeros((2, 2))
    r[0, 1], r[1, 0] = INF, NAN
    with pytest.raises(ValueError, match=r"^r: entry \(0, 1\) is not finite \(inf\)"):
        rcmdp.RCMDP(P, r, 0.9, 0.1)
