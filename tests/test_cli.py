"""Every CLI command, run as a subprocess (the installed console script's module), and the
experiments' pipeline in quick mode."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

import rcmdp
from rcmdp.experiments import EXPERIMENTS


def _run(*args, cwd=None, check=True):
    proc = subprocess.run([sys.executable, "-m", "rcmdp.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)  # fmt: skip
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.mark.parametrize("command", [[], ["demo"], ["solve"], ["train"], ["experiment"]])
def test_help_everywhere(command):
    proc = _run(*command, "--help")
    assert "usage: rcmdp" in proc.stdout


def test_demo_prints_the_table_and_writes_a_figure(tmp_path):
    proc = _run("demo", "--out", str(tmp_path / "demo.png"))  # the defaults: the README's demo
    out = proc.stdout
    for word in ("algorithm", "nominal return", "worst-case return", "worst-case constraint",
                 "satisfied", "PG", "CPG", "RCPG", "Safe navigation"):  # fmt: skip
        assert word in out
    satisfied = {line.split()[0]: line.split()[-2] for line in out.splitlines()
                 if line.split() and line.split()[0] in ("PG", "CPG", "RCPG", "EpiRC")}  # fmt: skip
    # the story the demo tells: the nominal constrained policy breaks the worst-case constraint
    assert satisfied == {"PG": "no", "CPG": "no", "RCPG": "yes", "EpiRC": "yes"}
    assert "PG, CPG break the worst-case constraint" in out and "RCPG, EpiRC keep it." in out
    assert (tmp_path / "demo.png").stat().st_size > 1000
    rows = list(csv.DictReader(open(tmp_path / "demo.csv")))
    assert {r["algorithm"] for r in rows} == {"PG", "CPG", "RCPG", "EpiRC"}
    assert proc.stderr == ""  # no progress output when not a terminal


def test_demo_on_the_inventory(tmp_path):
    out = _run("demo", "--domain", "inventory", "--iterations", "60", "--samples", "200",
               "--out", str(tmp_path / "demo.png")).stdout  # fmt: skip
    assert "Constrained inventory" in out and "200 samples per (s, a)" in out
    bad = _run("demo", "--domain", "moon", check=False)
    assert bad.returncode == 2 and "--domain" in bad.stderr and "navigation" in bad.stderr


def test_solve_a_model_file(tmp_path, rng):
    P = rng.dirichlet(np.ones(5), size=(5, 2))
    model = rcmdp.RCMDP(P, rng.random((5, 2)), 0.9, 0.2)
    path = tmp_path / "m.npz"
    model.save(path)
    out = tmp_path / "sol.npz"
    _run("solve", str(path), "--output", str(out))
    sol = np.load(out)
    np.testing.assert_allclose(sol["v"], model.solve(method="pi").v, atol=1e-7)
    # the default is Python's (value iteration), and nature's kernel comes with the values
    assert "vi in" in _run("solve", str(path)).stdout
    np.testing.assert_allclose(sol["kernel"], model.worst_case(sol["v"]), atol=1e-12)
    _run("solve", str(path), "--budget", "0", "--output", str(out), "--method", "vi")
    np.testing.assert_allclose(np.load(out)["v"], model.with_budget(0.0).solve().v, atol=1e-7)
    printed = _run("solve", str(path), "--support", "nominal").stdout
    assert "robust return" in printed and "policy =" in printed


def test_solve_over_a_horizon_and_under_a_constraint(tmp_path, rng):
    """``--horizon T`` is ``solve(horizon=T)``; ``--beta`` is ``solve_constrained()`` with the
    model's ``d`` (the same value and upper bound), and a model without ``d`` is refused."""
    from rcmdp.domains import random_cmdp

    model = random_cmdp(6, 3, budget=0.1, seed=2)
    path = tmp_path / "m.npz"
    model.save(path)
    out = tmp_path / "h.npz"
    _run("solve", str(path), "--horizon", "4", "--output", str(out))
    expected = model.solve(horizon=4)
    np.testing.assert_array_equal(np.load(out)["v"], expected.v)
    np.testing.assert_array_equal(np.load(out)["policy"], expected.policy)
    beta = float(model.beta)
    _run("solve", str(path), "--beta", repr(beta), "--output", str(out))
    with pytest.warns(rcmdp.GapWarning):  # under ambiguity the bound stays loose
        sol = model.solve_constrained()
    got = np.load(out)
    assert float(got["value"]) == pytest.approx(sol.value, abs=1e-9)
    assert float(got["upper"]) == pytest.approx(sol.upper, abs=1e-9)
    assert "feasible True; upper bound" in _run("solve", str(path), "--beta", repr(beta)).stdout
    plain = tmp_path / "plain.npz"
    rcmdp.RCMDP(model.P, model.r, 0.9, 0.1).save(plain)
    bad = _run("solve", str(plain), "--beta", "0", check=False)
    assert bad.returncode != 0 and "--beta needs a constraint reward" in bad.stderr


def test_solve_rejects_a_bad_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a model")
    proc = _run("solve", str(bad), check=False)
    assert proc.returncode != 0
    assert "bad.npz" in proc.stderr


def test_train_command(tmp_path):
    out = tmp_path / "res.npz"
    proc = _run("train", "--domain", "navigation", "--size", "4", "--algorithm", "cpg",
                "--iterations", "5", "--beta", "-1", "--output", str(out))  # fmt: skip
    assert "robust return of r" in proc.stdout
    res = np.load(out)
    assert res["policy"].shape == (16, 4)
    assert res["history_robust_r"].shape == (5,)
    bad = _run("train", "--algorithm", "ppo", check=False)
    assert bad.returncode != 0 and "algorithm" in bad.stderr


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_quick_writes_every_file(tmp_path, name):
    _run("experiment", name, "--quick", "--seeds", "2", "--out", str(tmp_path))
    folder = tmp_path / name
    for f in ("results.csv", "summary.csv", "summary.md", "learning_curves.png",
              "learning_curves.csv", "lambda.png", "lambda.csv", "satisfaction.png",
              "satisfaction.csv", "shaping.png", "shaping.csv", "sets.csv",
              "sets.md"):  # fmt: skip
        assert (folder / f).stat().st_size > 0, f
    _check_set_rows(list(csv.DictReader(open(folder / "sets.csv"))), seeds=2)
    rows = list(csv.DictReader(open(folder / "results.csv")))
    assert len(rows) == 2 * 9  # seeds x algorithms
    for r in rows:
        # The verdicts agree with the numbers they summarise.
        assert (float(r["robust_d"]) >= float(r["beta"]) - 1e-9) == (
            r["robust_satisfied"] == "True"
        )
        assert 0.0 <= float(r["plausible_satisfied"]) <= 1.0
        # Worst case is a lower bound on the estimate's nominal return.
        assert float(r["robust_r"]) <= float(r["nominal_r"]) + 1e-7


def _check_set_rows(rows, seeds):
    """The rows of one data set and threshold agree with what they claim."""
    assert len(rows) == 2 * 3 * seeds
    for key in {(r["seed"], r["threshold"]) for r in rows}:
        by = {r["method"]: r for r in rows if (r["seed"], r["threshold"]) == key}
        assert set(by) == {"hoeffding", "bayes", "nominal"}
        assert len({r["beta"] for r in by.values()}) == 1  # one threshold per data set
        assert float(by["nominal"]["mean_budget"]) == 0.0
        assert 0.0 < float(by["bayes"]["mean_budget"]) < float(by["hoeffding"]["mean_budget"])
        if key[1] == "loose":  # active on the Hoeffding estimate: every set certifies a policy
            assert all(r["solved"] == "True" for r in by.values())
        if by["hoeffding"]["solved"] == "True":
            # Same kernel, larger set: the Hoeffding policy is feasible for the nominal
            # estimate, so its promised (worst-case) return cannot beat the nominal optimum.
            nominal = float(by["nominal"]["robust_r"])
            assert float(by["hoeffding"]["robust_r"]) <= nominal + 1e-3 * abs(nominal)
        for r in by.values():
            assert (float(r["true_d"]) >= float(r["beta"]) - 1e-9) == (r["true_satisfied"] == "True")
            if r["solved"] == "True":  # a certified policy meets beta on its own estimate
                assert float(r["robust_d"]) >= float(r["beta"]) - 1e-6 * abs(float(r["beta"]))


def test_experiment_parts_runs_only_the_set_comparison(tmp_path):
    _run("experiment", "navigation", "--quick", "--seeds", "1", "--parts", "sets",
         "--out", str(tmp_path))  # fmt: skip
    folder = tmp_path / "navigation"
    assert sorted(f.name for f in folder.iterdir()) == ["sets.csv", "sets.md"]
    _check_set_rows(list(csv.DictReader(open(folder / "sets.csv"))), seeds=1)
    assert "| bayes |" in (folder / "sets.md").read_text()
    bad = _run("experiment", "navigation", "--parts", "everything", check=False)
    assert bad.returncode != 0 and "parts" in bad.stderr


def test_experiment_run_rejects_unknown_parts(tmp_path):
    from rcmdp.experiments import run

    with pytest.raises(ValueError, match="^parts"):
        run("navigation", out=tmp_path, parts=["comparison", "plots"])
    with pytest.raises(ValueError, match="^parts"):
        run("navigation", out=tmp_path, parts=[])


def test_solve_a_log_of_samples(tmp_path, rng):
    """``rcmdp solve log.csv --delta 0.05 --gamma 0.9``: the paper's data-driven model of the
    log (empirical kernel, Hoeffding budgets, mean observed rewards), checked against counts and
    means computed here with numpy; bad logs are refused naming what is wrong."""
    S, A, n = 4, 2, 3000
    P = rng.dirichlet(np.ones(S), size=(S, A))
    s = rng.integers(S, size=n)
    a = rng.integers(A, size=n)
    s_next = np.array([rng.choice(S, p=P[i, j]) for i, j in zip(s, a)])
    r = rng.normal(size=n) + s
    path = tmp_path / "log.csv"
    np.savetxt(path, np.c_[s, a, s_next, r], delimiter=",", header="s,a,s_next,r", comments="")
    out = tmp_path / "sol.npz"
    _run("solve", str(path), "--delta", "0.05", "--gamma", "0.9", "--output", str(out))
    counts = np.zeros((S, A, S))
    np.add.at(counts, (s, a, s_next), 1)
    mean_r = np.zeros((S, A))
    np.add.at(mean_r, (s, a), r)
    mean_r /= counts.sum(axis=2)
    model = rcmdp.RCMDP.from_counts(counts, mean_r, 0.9, 0.05)
    np.testing.assert_allclose(np.load(out)["v"], model.solve().v, atol=1e-7)
    np.savetxt(path, np.c_[s, a, s_next], delimiter=",")
    bad = _run("solve", str(path), "--delta", "0.05", "--gamma", "0.9", check=False)
    assert bad.returncode != 0 and "4 or 5 columns (s, a, s_next, r[, d])" in bad.stderr
    both = _run("solve", str(path), "--delta", "0.05", "--gamma", "0.9", "--budget", "0.1",
                check=False)  # fmt: skip
    assert both.returncode != 0 and "--budget and --delta exclude each other" in both.stderr
    np.savetxt(path, np.c_[s, a + 0.5, s_next, r], delimiter=",")
    frac = _run("solve", str(path), "--delta", "0.05", "--gamma", "0.9", check=False)
    assert frac.returncode != 0 and "column a, sample 0: expected an index >= 0" in frac.stderr
