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
    proc = _run("demo", "--iterations", "60", "--out", str(tmp_path / "demo.png"))
    out = proc.stdout
    for word in ("algorithm", "nominal return", "worst-case return", "worst-case constraint",
                 "satisfied", "PG", "CPG", "RCPG"):  # fmt: skip
        assert word in out
    assert (tmp_path / "demo.png").stat().st_size > 1000
    rows = list(csv.DictReader(open(tmp_path / "demo.csv")))
    assert {r["algorithm"] for r in rows} == {"PG", "CPG", "RCPG", "EpiRC"}
    assert proc.stderr == ""  # no progress output when not a terminal


def test_solve_a_model_file(tmp_path, rng):
    P = rng.dirichlet(np.ones(5), size=(5, 2))
    model = rcmdp.RCMDP(P, rng.random((5, 2)), 0.9, 0.2)
    path = tmp_path / "m.npz"
    model.save(path)
    out = tmp_path / "sol.npz"
    _run("solve", str(path), "--output", str(out))
    sol = np.load(out)
    np.testing.assert_allclose(sol["v"], model.solve(method="pi").v, atol=1e-7)
    _run("solve", str(path), "--budget", "0", "--output", str(out), "--method", "vi")
    np.testing.assert_allclose(np.load(out)["v"], model.with_budget(0.0).solve().v, atol=1e-7)
    printed = _run("solve", str(path), "--support", "nominal").stdout
    assert "robust return" in printed and "policy =" in printed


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
              "satisfaction.csv", "shaping.png", "shaping.csv"):  # fmt: skip
        assert (folder / f).stat().st_size > 0, f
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
