"""What a user meets first: short reprs, transition tables in and out, counts from logs, the
progress bar, ``python -m rcmdp``, and the README's quick start as printed."""

from __future__ import annotations

import csv
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import random_kernel, sparse_like

import rcmdp
import rcmdp.domains
import rcmdp.experiments
from rcmdp import _progress
from rcmdp._repr import fields_repr, summarize
from rcmdp.algorithms import TrainResult

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: A repr is one line a person reads at a glance.
MAX_REPR = 200


# -- reprs -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def big_model():
    rng = np.random.default_rng(3)
    S, A = 300, 5
    P = random_kernel(rng, S, A)
    return rcmdp.RCMDP(P, rng.random((S, A)), 0.9, 0.2, d=-rng.random((S, A)))


def _short(text: str) -> str:
    assert len(text) <= MAX_REPR, text
    assert "\n" not in text and "..." not in text  # numpy's elided arrays
    return text


def test_solution_repr_is_short_and_says_whether_it_converged(big_model):
    sol = big_model.solve(lam=0.5)
    text = _short(repr(sol))
    assert text.startswith("Solution(S=300, A=5, converged=True, residual=")
    assert f"iterations={sol.iterations}" in text
    assert f"{sol.v.min():.4g}" in text and f"{sol.v.max():.4g}" in text  # the value range
    stopped = _short(repr(big_model.solve(method="vi", max_iter=1)))
    assert "converged=False" in stopped
    assert str(sol) == text  # print() shows the same line


def test_other_result_reprs_are_short(big_model):
    fh = _short(repr(big_model.solve(horizon=7)))
    assert fh.startswith("FiniteHorizonSolution(S=300, horizon=7, exact=True")
    pi = np.full((300, 5), 0.2)
    g = big_model.policy_gradient(pi)
    text = _short(repr(g))
    assert f"value={g.value:.4g}" in text and "kernel=(300, 5, 300) float64" in text
    sparse = big_model.replace(P=sp.csr_array(big_model.P.reshape(1500, 300)))
    assert "kernel=sparse (1500, 300) nnz=" in _short(repr(sparse.policy_gradient(pi)))


def test_model_repr_names_the_set_and_its_budget(big_model):
    """Two models that differ only in nature's set or budget print differently (issue: FrozenLake
    at budget 0 and 0.2 printed alike); an array budget is summarised, bounds are named."""
    text = _short(repr(big_model))
    assert "ambiguity='l1', budget=0.2," in text
    assert repr(big_model.with_budget(0.0)) != text and "budget=0," in repr(big_model.with_budget(0.0))
    assert "ambiguity='kl', budget=0.1," in repr(big_model.replace(ambiguity="kl", budget=0.1))
    per_pair = big_model.replace(budget=np.linspace(0.0, 0.3, 1500).reshape(300, 5))
    assert "budget=(300, 5) float64 in [0, 0.3]" in _short(repr(per_pair))
    P = big_model.P
    bounded = big_model.replace(ambiguity="linf", budget=0.0, bounds=(0.5 * P, np.minimum(1.0, 2.0 * P)))
    assert "ambiguity='linf', bounds, " in _short(repr(bounded)) and "budget" not in repr(bounded)


def test_model_constructors_show_their_real_parameters():
    """``help(RCMDP.from_transitions)`` showed only ``**kwargs``: the wrappers list the
    parameters of the functions they call, with the same defaults."""
    import inspect

    from rcmdp.adapters.mdptoolbox import from_mdptoolbox
    from rcmdp.transitions import from_transitions

    def params(f):
        return {k: v.default for k, v in inspect.signature(f).parameters.items()
                if k != "cls" and v.kind is not v.VAR_KEYWORD}  # fmt: skip

    assert params(rcmdp.RCMDP.from_transitions) == params(from_transitions)
    shown = params(rcmdp.RCMDP.from_mdptoolbox)
    assert {"P", "R", "discount", "budget", "d", "beta", "p0", "support"} <= set(shown)
    assert shown["budget"] == inspect.signature(from_mdptoolbox).parameters["budget"].default


def test_an_unknown_training_option_suggests_and_lists_the_valid_ones():
    model = rcmdp.domains.random_cmdp(5, 2, seed=0)
    with pytest.raises(TypeError, match=r"^lam_kpp: not an option of algorithm 'rcpg' \(did you "
                       r"mean 'lam_kp'\?\); its options: baseline, callback, .*zeta_theta$"):
        rcmdp.train(model, "rcpg", iterations=2, seed=0, lam_kpp=1.0)
    with pytest.raises(TypeError, match=r"^colour: not an option of algorithm 'epirc'; its "
                       r"options: .*\binner\b.*\bstep\b"):
        rcmdp.train(model, "epirc", iterations=2, seed=0, colour="red")
    assert "table above" not in rcmdp.train.__doc__ and '"epirc"' in rcmdp.train.__doc__


def test_train_result_repr_shows_the_returned_policys_record():
    model = rcmdp.domains.riverswim(n=6).with_budget(0.1)
    model = model.replace(d=-np.abs(model.r), beta=-1.0)
    res = rcmdp.train(model, "rcpg", iterations=12, seed=0, progress=False, record_every=5)
    text = _short(repr(res))
    h = res.history
    assert text.startswith("TrainResult(algorithm='rcpg', S=6, A=2, iterations=12, records=4,")
    # select="best": the best robustly feasible record, or the last one when none is feasible
    selected = res.selected_iteration
    i = -1 if selected is None else int(np.flatnonzero(h["iteration"] == selected)[0])
    for key in ("robust_r", "robust_d", "lam"):
        assert f"{key}={h[key][i]:.4g}" in text
    last = rcmdp.train(model, "rcpg", iterations=12, seed=0, progress=False, record_every=5,
                       select="last")  # fmt: skip
    assert last.selected_iteration is None and f"lam={last.lam:.4g}" in repr(last)
    unconstrained = rcmdp.train(model.replace(d=None), "pg", iterations=3, seed=0, progress=False)
    assert "robust_d" not in repr(unconstrained)  # NaN: no constraint


def test_train_result_repr_describes_the_selected_policy():
    """With ``select="best"`` the policy is an earlier record's: the repr shows that record
    (its returns and multiplier) and says which, ``selected_iteration`` names it."""
    history = {"iteration": np.array([0, 5, 10]), "robust_r": np.array([1.0, 3.5, 2.0]),
               "robust_d": np.array([-2.0, -1.25, -3.0]), "lam": np.array([0.0, 0.75, 2.0]),
               "time": np.array([0.1, 0.2, 0.3])}  # fmt: skip
    res = TrainResult("rcpg", np.full((2, 2), 0.5), np.zeros((2, 2)), 2.0, history,
                      {"selected_iteration": 5})  # fmt: skip
    assert res.selected_iteration == 5
    text = _short(repr(res))
    assert "iterations=11, records=3, selected=5, robust_r=3.5, robust_d=-1.25, lam=0.75" in text
    last = TrainResult("rcpg", np.full((2, 2), 0.5), np.zeros((2, 2)), 2.0, history)
    assert last.selected_iteration is None
    assert "records=3, robust_r=2, robust_d=-3, lam=2" in repr(last) and "selected" not in repr(last)


def test_train_result_plots_its_learning_curves():
    """``res.plot(model)``: the history's robust returns as lines over the iterations, beta as
    a horizontal line, the selected iterate marked; without a constraint, one axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = {"iteration": np.array([0, 5, 10]), "robust_r": np.array([1.0, 3.5, 2.0]),
               "robust_d": np.array([-2.0, -1.25, -3.0]), "lam": np.zeros(3)}  # fmt: skip
    res = TrainResult("rcpg", np.full((2, 2), 0.5), np.zeros((2, 2)), 0.0, history,
                      {"selected_iteration": 5})  # fmt: skip
    model = rcmdp.domains.random_cmdp(2, 2, seed=0)
    axes = res.plot(model)
    assert len(axes) == 2
    r_line, d_line = axes[0].lines[0], axes[1].lines[0]
    np.testing.assert_array_equal(r_line.get_xdata(), [0, 5, 10])
    np.testing.assert_array_equal(r_line.get_ydata(), history["robust_r"])
    np.testing.assert_array_equal(d_line.get_ydata(), history["robust_d"])
    beta = [ln for ln in axes[1].lines if ln.get_label() == "beta"]
    assert len(beta) == 1 and beta[0].get_ydata()[0] == pytest.approx(float(model.beta))
    assert any(ln.get_label() == "selected" and ln.get_xdata()[0] == 5 for ln in axes[0].lines)
    plain = TrainResult("pg", np.full((2, 2), 0.5), np.zeros((2, 2)), 0.0,
                        {"iteration": np.arange(3), "robust_r": np.ones(3),
                         "robust_d": np.full(3, np.nan)})  # fmt: skip
    assert len(plain.plot()) == 1
    plt.close("all")


def test_learning_curves_take_train_results_and_keep_the_end_readable(tmp_path, monkeypatch):
    """``plots.learning_curves`` accepts a TrainResult or a list of them; the constraint panel's
    y-axis covers beta and the last 90% of training, not a far-off first iterate."""
    import matplotlib.figure

    from rcmdp.experiments import plots

    limits = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda fig, *a, **k: limits.append([ax.get_ylim() for ax in fig.axes]))
    it = np.arange(0, 101, 10)
    d = np.r_[-90.0, np.linspace(-4.2, -3.9, 10)]  # the first iterate far below the rest
    res = TrainResult("rcpg", np.full((2, 2), 0.5), np.zeros((2, 2)), 0.0,
                      {"iteration": it, "robust_r": np.r_[-50.0, np.full(10, -12.0)],
                       "robust_d": d, "lam": np.zeros(11)})  # fmt: skip
    plots.learning_curves([res, res], -3.5, tmp_path / "c.png", "t")
    plots.learning_curves(res, -3.5, tmp_path / "c.png", "t")
    (r_lo, r_hi), (d_lo, d_hi) = limits[-1]
    assert -4.2 > d_lo > -4.5 and -3.5 < d_hi < -3.3  # beta and the tail, not -90
    assert r_lo > -13 and r_hi < -11
    rows = list(csv.DictReader(open(tmp_path / "c.csv")))
    assert len(rows) == 11 and rows[0]["algorithm"] == "rcpg" and float(rows[0]["robust_d"]) == -90
    with pytest.raises(TypeError, match="curves: expected a TrainResult"):
        plots.learning_curves(res.history, -3.5, tmp_path / "c.png", "t")


def test_summaries_of_vectors_and_arrays():
    assert fields_repr("X", lam=0.5, lam2=np.array([0.5, 1.25]), skip=None) == (
        "X(lam=0.5, lam2=[0.5, 1.25])"
    )  # several constraints: a vector multiplier is listed
    assert summarize(np.arange(10.0)) == "(10,) float64 in [0, 9]"
    assert summarize(np.array([np.nan, 1.0, 2.0] * 3)) == "(9,) float64 in [1, 2]"
    assert summarize(np.float64(3.0)) == "3" and summarize(np.int64(7)) == "7"
    assert summarize(True) == "True" and summarize("rcpg") == "'rcpg'"


# -- TrainResult.to_pandas -------------------------------------------------------------------------
def _result(history):
    return TrainResult("rcpg", np.full((2, 2), 0.5), np.zeros((2, 2)), 0.0, history)


def test_to_pandas_is_the_history():
    pd = pytest.importorskip("pandas")
    history = {"iteration": np.arange(4), "robust_r": np.linspace(0, 1, 4),
               "robust_d": np.arange(8.0).reshape(4, 2), "lam": np.ones(4)}  # fmt: skip
    df = _result(history).to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == 4
    assert list(df.columns) == ["iteration", "robust_r", "robust_d[0]", "robust_d[1]", "lam"]
    np.testing.assert_array_equal(df["robust_d[1]"], [1.0, 3.0, 5.0, 7.0])
    np.testing.assert_array_equal(df["iteration"], np.arange(4))


def test_to_pandas_without_pandas_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # makes `import pandas` fail
    with pytest.raises(ImportError, match="pip install pandas"):
        _result({"iteration": np.arange(2)}).to_pandas()


def test_pandas_is_not_required():
    code = ("import sys; import rcmdp, rcmdp.transitions, rcmdp.algorithms; "
            "assert 'pandas' not in sys.modules")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# -- transition tables -------------------------------------------------------------------------
def _models(rng):
    """Dense and sparse models, (S, A) and per-transition rewards, with and without d; sparse
    ones with explicit zeros in the pattern (they belong to the nominal support)."""
    S, A = 7, 3
    P = random_kernel(rng, S, A, density=0.4)
    rows, cols = np.nonzero(P.reshape(S * A, S))
    zero = int(np.flatnonzero(P[0, 0] == 0)[0])  # stored as an explicit zero below
    rows, cols = np.append(rows, 0), np.append(cols, zero)
    Psp = sp.csr_array((P.reshape(S * A, S)[rows, cols], (rows, cols)), shape=(S * A, S))
    assert Psp.nnz == np.count_nonzero(P) + 1
    R3 = rng.uniform(-1, 1, (S, A, S))
    out = []
    for with_d in (False, True):
        d_sa = -rng.random((S, A)) if with_d else None
        out.append(rcmdp.RCMDP(P, rng.random((S, A)), 0.9, 0.1, d=d_sa))
        out.append(rcmdp.RCMDP(P, R3, 0.9, 0.1, d=R3 * 0.5 if with_d else None))
        out.append(rcmdp.RCMDP(Psp, rng.random((S, A)), 0.9, 0.1, d=d_sa, support="nominal"))
        out.append(rcmdp.RCMDP(Psp, sparse_like(Psp, R3), 0.9, 0.1,
                               d=sparse_like(Psp, -R3) if with_d else None))  # fmt: skip
    return out


def _assert_same_model(a, b):
    assert a.is_sparse == b.is_sparse and (a.n_states, a.n_actions) == (b.n_states, b.n_actions)
    if a.is_sparse:
        for attr in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(a.P, attr), getattr(b.P, attr), strict=False)
    else:
        np.testing.assert_array_equal(a.P, b.P, strict=True)
    assert (a._r_kind, a._d_kind if a.d is not None else None) == (
        b._r_kind, b._d_kind if b.d is not None else None)  # fmt: skip
    np.testing.assert_array_equal(a._r, b._r, strict=True)
    assert (a._d is None) == (b._d is None)
    if a._d is not None:
        np.testing.assert_array_equal(a._d, b._d, strict=True)


def test_transitions_round_trip_exactly(rng):
    for model in _models(rng):
        table = model.to_transitions()
        assert table.shape[1] == (6 if model.d is not None else 5)
        back = rcmdp.RCMDP.from_transitions(table, model.gamma, model.budget,
                                            sparse=model.is_sparse, support=model.support)  # fmt: skip
        _assert_same_model(model, back)
        np.testing.assert_array_equal(back.to_transitions(), table)
        np.testing.assert_array_equal(back.solve().v, model.solve().v)


def test_the_table_lists_the_kernel(rng):
    """Checked entry by entry against the model's own arrays (loops, not the same code)."""
    S, A = 5, 2
    P = random_kernel(rng, S, A, density=0.5)
    R3 = rng.uniform(-1, 1, (S, A, S))
    model = rcmdp.RCMDP(P, R3, 0.9, 0.0, d=-rng.random((S, A)))
    rows = [tuple(row) for row in model.to_transitions()]
    expected = [(s, a, t, P[s, a, t], R3[s, a, t], model.d[s, a])
                for s in range(S) for a in range(A) for t in range(S)
                if P[s, a, t] != 0 or R3[s, a, t] != 0]  # fmt: skip
    assert rows == expected


def test_a_dataframe_round_trips_and_renamed_columns_work(rng):
    pytest.importorskip("pandas")
    model = _models(rng)[-1]  # sparse, per-transition r and d
    df = model.to_transitions(as_frame=True)
    assert list(df.columns) == ["s", "a", "s_next", "p", "r", "d"] and df["s"].dtype.kind == "i"
    shuffled = df.sample(frac=1.0, random_state=0)  # row order does not matter
    _assert_same_model(model, rcmdp.RCMDP.from_transitions(shuffled, 0.9, 0.1, sparse=True))
    craam = df.rename(columns={"s": "idstatefrom", "a": "idaction", "s_next": "idstateto",
                               "p": "probability", "r": "reward"})  # fmt: skip
    _assert_same_model(model, rcmdp.RCMDP.from_transitions(craam, 0.9, 0.1, sparse=True))
    mine = df.rename(columns={"s": "from", "d": "cost"})
    back = rcmdp.RCMDP.from_transitions(mine, 0.9, 0.1, sparse=True,
                                        columns={"s": "from", "d": "cost"})  # fmt: skip
    _assert_same_model(model, back)


def test_duplicates_are_summed_and_rewards_keep_their_expectation(rng):
    S, A = 4, 2
    P = random_kernel(rng, S, A)
    R3 = rng.uniform(-1, 1, (S, A, S))
    rows = []
    for s, a, t in np.ndindex(S, A, S):  # each transition split in two rows, rewards differ
        rows += [(s, a, t, 0.25 * P[s, a, t], R3[s, a, t] + 1.0),
                 (s, a, t, 0.75 * P[s, a, t], R3[s, a, t] - 1.0 / 3.0)]  # fmt: skip
    table = np.array(rows)[rng.permutation(len(rows))]
    model = rcmdp.RCMDP.from_transitions(table, 0.9, 0.0, sparse=False)
    np.testing.assert_allclose(model.P, P, rtol=1e-15, atol=1e-16)
    # Expected reward of every transition: sum of p r over its rows (loops, brute force).
    expected = np.zeros((S, A, S))
    for s, a, t, p, r in rows:
        expected[int(s), int(a), int(t)] += p * r
    np.testing.assert_allclose(model.P * model.r, expected, atol=1e-14)


def test_layout_is_sparse_when_smaller():
    nav = rcmdp.domains.navigation(n=6)  # a few successors per pair
    assert rcmdp.RCMDP.from_transitions(nav.to_transitions(), nav.gamma, 0.1).is_sparse
    dense = rcmdp.RCMDP(np.full((6, 2, 6), 1 / 6), np.zeros((6, 2)), 0.9, 0.1)
    assert not rcmdp.RCMDP.from_transitions(dense.to_transitions(), 0.9, 0.1).is_sparse


def test_reward_kind_can_be_forced(rng):
    model = rcmdp.RCMDP(random_kernel(rng, 3, 2), rng.random((3, 2)), 0.9, 0.1)
    table = model.to_transitions()
    forced = rcmdp.RCMDP.from_transitions(table, 0.9, 0.1, reward_kind="transition", sparse=False)
    assert forced._r_kind == "transition"
    np.testing.assert_array_equal(forced.r, np.broadcast_to(model.r[:, :, None], (3, 2, 3)))
    table[1, 4] += 1.0
    with pytest.raises(ValueError, match=r"^r: row 1 differs from another row of \(s=0, a=0\)"):
        rcmdp.RCMDP.from_transitions(table, 0.9, 0.1, reward_kind="sa")


def _good_table():
    #       s  a  s' p    r    d
    return np.array([[0, 0, 0, 0.5, 1.0, -1.0],
                     [0, 0, 1, 0.5, 1.0, -1.0],
                     [0, 1, 1, 1.0, 0.0, 0.0],
                     [1, 0, 0, 1.0, 2.0, -1.0],
                     [1, 1, 1, 0.3, 0.0, 0.0],
                     [1, 1, 0, 0.7, 0.0, 0.0]])  # fmt: skip


BAD_TABLES = [
    # (column, row, new value, message pattern after "column: row i ")
    (0, 2, -1.0, r"is -1, expected state >= 0"),
    (0, 3, 1.5, r"is 1.5, expected an integer state"),
    (1, 4, np.nan, r"is nan, expected an integer action"),
    (2, 5, -2.0, r"is -2, expected state >= 0"),
    (3, 1, -0.5, r"is -0.5, expected a probability in \[0, 1\]"),
    (3, 2, 1.5, r"is 1.5, expected a probability in \[0, 1\]"),
    (3, 4, np.nan, r"is nan, expected a probability"),
    (3, 4, 0.2, r"and the other rows of \(s=1, a=1\) sum to 0.9, expected 1"),
    (2, 5, 7.0, r"is 7, a state that no row of column s leaves \(states with rows: 0\.\.1\)"),
    (4, 0, np.inf, r"is inf, expected a finite number"),
    (5, 3, np.nan, r"is nan, expected a finite number"),
]


@pytest.mark.parametrize("column, row, value, message", BAD_TABLES)
def test_every_bad_table_names_the_column_and_the_row(column, row, value, message):
    table = _good_table()
    rcmdp.RCMDP.from_transitions(table, 0.9, 0.1)  # the good table is fine
    table[row, column] = value
    name = ("s", "a", "s_next", "p", "r", "d")[column]
    with pytest.raises(ValueError, match=rf"^{name}: row {row} {message}"):
        rcmdp.RCMDP.from_transitions(table, 0.9, 0.1)


def test_a_csv_path_is_a_table(tmp_path):
    """``RCMDP.from_transitions("trans.csv", ...)`` failed with "expected 5 columns ... got
    shape ()": a path (str or pathlib) is read by ``rcmdp.transitions.read_csv``."""
    table = _good_table()
    path = tmp_path / "trans.csv"
    np.savetxt(path, table, delimiter=",", header="s,a,s_next,p,r,d", comments="", fmt="%.17g")
    expected = rcmdp.RCMDP.from_transitions(table, 0.9, 0.1)
    for given in (path, str(path)):
        _assert_same_model(expected, rcmdp.RCMDP.from_transitions(given, 0.9, 0.1))
    with pytest.raises(FileNotFoundError):
        rcmdp.RCMDP.from_transitions(tmp_path / "missing.csv", 0.9, 0.1)


def test_the_common_shape_mistakes_say_what_was_meant():
    """A dense (S*A, S) P points at its sparse layout and the reshape; an (S,) reward names
    the shapes a reward takes."""
    P = np.full((3, 2, 3), 1.0 / 3.0)
    with pytest.raises(ValueError, match=r"^P: expected a dense \(S, A, S\) array, got shape "
                       r"\(6, 3\), the \(S\*A, S\) layout of a scipy.sparse matrix; pass "
                       r"P.reshape\(3, 2, 3\) or scipy.sparse.csr_array\(P\)$"):
        rcmdp.RCMDP(P.reshape(6, 3), np.zeros((3, 2)), 0.9, 0.1)
    assert rcmdp.RCMDP(sp.csr_array(P.reshape(6, 3)), np.zeros((3, 2)), 0.9, 0.1).is_sparse
    with pytest.raises(ValueError, match=r"^r: expected shape \(3, 2\) \(per state-action\) "
                       r"or \(3, 2, 3\) \(per transition\), got \(3,\)"):
        rcmdp.RCMDP(P, np.zeros(3), 0.9, 0.1)
    with pytest.raises(ValueError, match=r"^d: expected shape \(3, 2\)"):
        rcmdp.RCMDP(P, np.zeros((3, 2)), 0.9, 0.1, d=np.zeros(3))


def test_bad_tables_out_of_range_missing_pairs_and_shapes():
    table = _good_table()
    with pytest.raises(ValueError, match=r"^a: row 2 is 1, expected action 0\.\.0"):
        rcmdp.RCMDP.from_transitions(table, 0.9, 0.1, n_actions=1)
    with pytest.raises(ValueError, match=r"^s_next: row 1 is 1, expected state 0\.\.0"):
        rcmdp.RCMDP.from_transitions(table[:2], 0.9, 0.1, n_states=1)
    with pytest.raises(ValueError, match=r"^p: no rows for \(s=0, a=1\)"):
        rcmdp.RCMDP.from_transitions(np.delete(table, 2, axis=0), 0.9, 0.1)
    with pytest.raises(ValueError, match=r"^table: expected 5 columns"):
        rcmdp.RCMDP.from_transitions(table[:, :4], 0.9, 0.1)
    with pytest.raises(ValueError, match=r"^table: no rows"):
        rcmdp.RCMDP.from_transitions(table[:0], 0.9, 0.1)


def test_bad_dataframes_name_the_column_row_and_index():
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame(_good_table(), columns=["s", "a", "s_next", "p", "r", "d"])
    with pytest.raises(ValueError, match=r"^table: no column 'p'"):
        rcmdp.RCMDP.from_transitions(df.drop(columns="p"), 0.9, 0.1)
    with pytest.raises(ValueError, match=r"^table: no column 'cost'"):
        rcmdp.RCMDP.from_transitions(df, 0.9, 0.1, columns={"d": "cost"})
    assert rcmdp.RCMDP.from_transitions(df.drop(columns="d"), 0.9, 0.1).d is None
    text = df.astype({"r": object})
    text.loc[3, "r"] = "high"
    with pytest.raises(ValueError, match=r"^r: row 3 is 'high', expected a number"):
        rcmdp.RCMDP.from_transitions(text, 0.9, 0.1)
    labelled = df.set_index(pd.Index([f"t{i}" for i in range(6)]))
    labelled.loc["t4", "p"] = -1.0
    with pytest.raises(ValueError, match=r"^p: row 4 \(index 't4'\) is -1"):
        rcmdp.RCMDP.from_transitions(labelled, 0.9, 0.1)


# -- counts from logged samples ----------------------------------------------------------------
@pytest.mark.parametrize("S, A, n", [(5, 3, 400), (50, 4, 300), (2000, 2, 1000)])
def test_counts_from_samples_match_add_at(S, A, n):
    rng = np.random.default_rng(S)
    s, a, t = rng.integers(0, S, n), rng.integers(0, A, n), rng.integers(0, S, n)
    expected = np.zeros((S, A, S), dtype=np.int64)
    np.add.at(expected, (s, a, t), 1)
    for sparse in (None, False, True):
        counts = rcmdp.counts_from_samples(s, a, t, S, A, sparse=sparse)
        if sp.issparse(counts):
            assert counts.shape == (S * A, S) and counts.nnz == np.count_nonzero(expected)
            counts = counts.toarray().reshape(S, A, S)
        else:
            assert sparse is not True
        np.testing.assert_array_equal(counts, expected, strict=True)
    default = rcmdp.counts_from_samples(s, a, t, S, A)
    if S in (5, 2000):  # nearly every pair and successor seen / a few samples per pair
        assert sp.issparse(default) == (S == 2000)


def test_counts_feed_the_data_driven_model():
    truth = rcmdp.domains.riverswim(n=5)
    rng = np.random.default_rng(0)
    s = rng.integers(0, 5, 5000)
    a = rng.integers(0, 2, 5000)
    flat = truth.P.reshape(10, 5) if not truth.is_sparse else truth.P.toarray()
    t = np.array([rng.choice(5, p=flat[i * 2 + j]) for i, j in zip(s, a)])
    for sparse in (False, True):
        counts = rcmdp.counts_from_samples(s, a, t, 5, 2, sparse=sparse)
        model = rcmdp.RCMDP.from_counts(counts, np.zeros((5, 2)), truth.gamma, delta=0.05)
        P = model.P.toarray().reshape(5, 2, 5) if model.is_sparse else model.P
        assert np.abs(P - flat.reshape(5, 2, 5)).max() < 0.1


def test_counts_from_samples_rejects_bad_logs():
    with pytest.raises(ValueError, match=r"^actions: entry 1 is 2, expected action indices 0\.\.1"):
        rcmdp.counts_from_samples([0, 1], [0, 2], [1, 0], 2, 2)
    with pytest.raises(TypeError, match=r"^states: expected integer states"):
        rcmdp.counts_from_samples([0.5], [0], [0], 2, 2)
    with pytest.raises(ValueError, match=r"^next_states: .* one entry per sample"):
        rcmdp.counts_from_samples([0, 1], [0, 1], [0], 2, 2)


# -- progress ------------------------------------------------------------------------------------
def test_progress_is_silent_off_a_terminal(capsys):
    model = rcmdp.domains.riverswim(n=4)
    rcmdp.train(model, "pg", iterations=5, seed=0)  # default: capsys's stderr is no terminal
    assert capsys.readouterr().err == ""
    rcmdp.experiments.sweep(algorithms=("pg",), seeds=[0], iterations=2, n_models=2)
    assert capsys.readouterr().err == ""
    rcmdp.train(model, "pg", iterations=5, seed=0, progress=True)
    assert "5/5" in capsys.readouterr().err


def test_progress_default_follows_the_terminal(monkeypatch):
    class Terminal:
        def isatty(self):
            return True

    assert not _progress.enabled(None)
    monkeypatch.setattr(sys, "stderr", Terminal())
    assert _progress.enabled(None) and not _progress.enabled(False)
    with pytest.raises(TypeError, match="^progress: "):
        _progress.enabled("yes")


def test_a_subprocess_without_terminal_prints_no_progress():
    code = ("import rcmdp, rcmdp.domains; rcmdp.train(rcmdp.domains.riverswim(n=4), 'pg', iterations=20, "
            "seed=0)")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0 and proc.stderr == "" and proc.stdout == ""


# -- command line ----------------------------------------------------------------------------------
def _cli(*args, module="rcmdp"):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=300)  # fmt: skip


@pytest.mark.parametrize("command", [[], ["demo"], ["solve"], ["train"], ["experiment"]])
def test_python_m_rcmdp_help_is_plain_text(command):
    proc = _cli(*command, "--help")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: rcmdp")
    assert not re.search(r"``|:func:|:mod:|:class:|:meth:", proc.stdout)
    assert proc.stdout == _cli(*command, "--help", module="rcmdp.cli").stdout


def test_solve_reads_a_csv_table(tmp_path, rng):
    P = random_kernel(rng, 6, 2, density=0.5)
    model = rcmdp.RCMDP(P, rng.random((6, 2)), 0.9, 0.2)
    table = model.to_transitions()
    plain, named = tmp_path / "plain.csv", tmp_path / "named.csv"
    np.savetxt(plain, table, delimiter=",")
    np.savetxt(named, table, delimiter=",", header="s,a,s_next,p,r", comments="")
    expected = model.solve(method="pi").v
    for path in (plain, named):
        out = tmp_path / "sol.npz"
        proc = _cli("solve", str(path), "--gamma", "0.9", "--budget", "0.2", "--output", str(out))
        assert proc.returncode == 0, proc.stderr
        np.testing.assert_allclose(np.load(out)["v"], expected, atol=1e-7)
    missing = _cli("solve", str(plain))
    assert missing.returncode == 2 and "--gamma and --budget" in missing.stderr
    table[0, 3] = -0.1
    np.savetxt(plain, table, delimiter=",")
    bad = _cli("solve", str(plain), "--gamma", "0.9", "--budget", "0.2")
    assert bad.returncode == 2 and "p: row 0 is -0.1" in bad.stderr


# -- README ------------------------------------------------------------------------------------------
def _readme_quick_start():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    code, rest = section.split("```python\n", 1)[1].split("```", 1)
    printed = rest.split("```text\n", 1)[1].split("```", 1)[0]
    return code, printed


def test_readme_quick_start_prints_what_the_readme_shows():
    code, printed = _readme_quick_start()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # The certified residual is rounding noise (~1e-13): its digits may differ on another CPU.
    residual = r"residual=([0-9.e+-]+)"
    assert float(re.search(residual, proc.stdout).group(1)) <= 1e-8
    assert re.sub(residual, "residual=?", proc.stdout) == re.sub(residual, "residual=?", printed)


def test_readme_cites_the_paper_not_a_path():
    text = (ROOT / "README.md").read_text()
    assert "arXiv:2108.02701" in text and "shared/paper" not in text


# -- one wheel -------------------------------------------------------------------------------------
def test_the_compiled_module_is_the_stable_abi_build():
    path = rcmdp._core.__file__
    assert path.endswith(".abi3.so") or path.endswith(".pyd"), (
        f"{path}: not the stable-ABI build; a per-version module left by an older build shadows "
        f"the abi3 one (delete python/rcmdp/_core.cpython-*.so and reinstall)"
    )


# -- one constraint, scalars -----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["lp", "lagrangian", "epigraph"])
def test_one_constraint_gives_scalars_and_several_give_arrays(method):
    """A model whose ``d`` is one array has a float ``beta``; its solutions' ``constraints``,
    ``beta`` and ``multipliers`` are floats and ``v_d`` is (S,), printed without brackets;
    with ``d`` a list of K they are (K,) arrays and ``v_d`` is (K, S)."""
    import warnings

    one = rcmdp.domains.random_cmdp(6, 3, seed=0)
    several = one.replace(d=[one.d, one.d], beta=[one.beta, one.beta - 1.0])
    assert not one.several_constraints and several.several_constraints
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rcmdp.GapWarning)
        sol, sols = one.solve_constrained(method), several.solve_constrained(method)
    assert isinstance(sol.constraints, float) and isinstance(sol.beta, float)
    assert sol.beta == one.beta and sol.v_d.shape == (6,)
    assert sol.multipliers is None if method == "epigraph" else isinstance(sol.multipliers, float)
    assert f"beta={one.beta:.4g}," in repr(sol) and "constraints=[" not in repr(sol)
    assert sol.constraints == pytest.approx(one.robust_return(sol.policy, reward="d"), abs=1e-8)
    assert sols.constraints.shape == sols.beta.shape == (2,) and sols.v_d.shape == (2, 6)
    assert "beta=[" in repr(sols)
