"""End-to-end benchmarks of rcmdp against numpy, pymdptoolbox and mdpsolver, side by side.

    pip install ".[bench]"          # pymdptoolbox 4.0b3, mdpsolver 0.10.2
    python benches/bench_python.py  # all sections; --only sweep,sets,srect,grid,sparse,threads,calls
                                    # (not in the default set: scale, scale10m)

Every comparison runs in this one process, back to back, so that ratios are meaningful on a
noisy shared machine; each timing is the median of several repeats (one for long solves).
Accuracy is checked, not assumed: every solver's value is compared with a certified reference
(``||v - v*||_inf``), and a peer that misses 1e-6 is reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
import scipy.sparse as sp

import rcmdp
from rcmdp.domains import navigation

ACCURACY = 1e-6


def timed(f, repeat=1):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def random_sparse(S, A, nnz, seed):
    """Rows of up to `nnz` random next states (a repeated draw merges into one entry) with
    random probabilities; vectorised, so that 10^6 states take seconds."""
    rng = np.random.default_rng(seed)
    rows = S * A
    cols = rng.integers(0, S, size=(rows, nnz), dtype=np.int32)
    cols.sort(axis=1)
    data = rng.random((rows, nnz))
    data /= data.sum(axis=1, keepdims=True)
    # int32 indices, as scipy itself stores them below 2^31 entries: int64 ones would be
    # narrowed to a uint32 copy when the model is built (4 bytes per stored entry).
    index = np.int32 if rows * nnz < 2**31 else np.int64
    indptr = np.arange(0, rows * nnz + 1, nnz, dtype=index)
    P = sp.csr_array((data.ravel(), cols.ravel(), indptr), shape=(rows, S))
    P.sum_duplicates()
    r = rng.random((S, A))
    return P, r


# -- 1. one sweep: robust (budget 0.1) vs numpy's nominal sweep ------------------------------
SWEEP_ROWS = {
    "uniform": lambda rng, S, A: rng.random((S, A, S)),
    # Concentrated rows: most of a row's mass on a few entries, many entries near zero.
    "dirichlet(0.02)": lambda rng, S, A: rng.dirichlet(np.full(S, 0.02), size=(S, A)),
}


def _sweep_block(f, repeat=10):
    """Median of `repeat` calls, then a pause: OpenBLAS's workers spin for about 0.1 s after a
    call and would take the 2 cores from whatever is timed next."""
    f()
    t, _ = timed(f, repeat)
    time.sleep(0.3)
    return t


def _bench_sweep_rows(rows, P, R, v, gamma, rounds, results):
    S, A = R.shape
    model = rcmdp.RCMDP(P, R, gamma, 0.1)
    nominal = model.with_budget(0.0)
    P2, Rf = P.reshape(S * A, S), R.reshape(-1)

    def numpy_sweep():
        return (Rf + gamma * (P2 @ v)).reshape(S, A).max(axis=1)

    calls = {"numpy": numpy_sweep, "robust": lambda: model.bellman(v),
             "nominal": lambda: nominal.bellman(v)}  # fmt: skip
    # Rounds of one block each, so that the host's slow spells fall on all three.
    t = {k: [] for k in calls}
    for _ in range(rounds):
        for k, f in calls.items():
            t[k].append(_sweep_block(f))
    ratios = [r / n for r, n in zip(t["robust"], t["numpy"])]
    med = {k: statistics.median(x) for k, x in t.items()}
    results[f"sweep_{rows}"] = dict(
        S=S, A=A, numpy_nominal_s=med["numpy"], rcmdp_robust_s=med["robust"],
        rcmdp_nominal_s=med["nominal"], ratio_robust_to_numpy=med["robust"] / med["numpy"],
        ratio_rounds=[min(ratios), max(ratios)])  # fmt: skip
    print(f"[sweep] dense S={S} A={A}, {rows} rows: numpy nominal {med['numpy'] * 1e3:.2f} ms, "
          f"rcmdp robust(0.1) {med['robust'] * 1e3:.2f} ms (ratio {med['robust'] / med['numpy']:.2f}, "
          f"rounds {min(ratios):.2f}-{max(ratios):.2f}), "
          f"rcmdp nominal {med['nominal'] * 1e3:.2f} ms")  # fmt: skip


def bench_sweep(results, rounds=6):
    S, A, gamma = 2000, 8, 0.95
    rng = np.random.default_rng(1)
    R = rng.random((S, A))
    v = rng.random(S)
    for rows, draw in SWEEP_ROWS.items():
        P = draw(rng, S, A)
        P /= P.sum(axis=2, keepdims=True)
        _bench_sweep_rows(rows, P, R, v, gamma, rounds, results)


# -- 1b. one sweep per ambiguity set, side by side with the L1 sweep --------------------------
SETS = [("l1", None), ("l1w", "per-state"), ("linf", None), ("kl", None)]


def _set_models(P, R, gamma, budget, S, support):
    w = np.random.default_rng(5).choice([0.5, 1.0, 2.0], size=S)
    for amb, kind in SETS:
        yield amb, rcmdp.RCMDP(P, R, gamma, budget, support=support, ambiguity=amb,
                               weights=w if kind else None)  # fmt: skip


def _bench_sets_on(label, P, R, gamma, budget, S, support, repeat, results):
    v = np.random.default_rng(2).random(S)
    nominal = rcmdp.RCMDP(P, R, gamma, 0.0, support=support)
    nominal.bellman(v)
    t_nom, _ = timed(lambda: nominal.bellman(v), repeat)
    row = {"nominal_s": t_nom}
    for amb, model in _set_models(P, R, gamma, budget, S, support):
        model.bellman(v)  # warm up
        row[f"{amb}_s"], _ = timed(lambda m=model: m.bellman(v), repeat)
    base = row["l1_s"]
    results[f"sets_{label}"] = row
    cells = ", ".join(f"{a} {row[f'{a}_s'] * 1e3:.1f} ms ({row[f'{a}_s'] / base:.2f}x L1)" for a, _ in SETS)
    print(f"[sets] {label}: nominal {t_nom * 1e3:.1f} ms; {cells}")


def bench_sets(results):
    """Sweep cost of every set against the L1 sweep, dense S = 2000 and sparse 10^5 states."""
    S, A, gamma = 2000, 8, 0.95
    rng = np.random.default_rng(1)
    P = rng.random((S, A, S))
    P /= P.sum(axis=2, keepdims=True)
    R = rng.random((S, A))
    _bench_sets_on("dense_S2000", P, R, gamma, 0.1, S, "simplex", 10, results)
    del P
    S, A, nnz = 100_000, 4, 10
    P, R = random_sparse(S, A, nnz, seed=0)
    # Weighted L1 on a sparse P lives on its pattern: support="nominal" for every set here.
    _bench_sets_on("sparse_1e5", P, R, gamma, 0.1, S, "nominal", 10, results)


def _bench_srect_on(label, P, R, gamma, psi, S, A, support, repeat, results):
    """One s,a-rectangular sweep against s-rectangular sweeps of every norm, back to back, at
    kappa = psi (the same number) and kappa = A psi (the s,a set of budget psi is inside it)."""
    v = np.random.default_rng(2).random(S)
    w = np.random.default_rng(5).choice([0.5, 1.0, 2.0], size=S)
    row = {}
    for amb in ("l1", "l1w", "linf"):
        weights = w if amb == "l1w" else None
        sa = rcmdp.RCMDP(P, R, gamma, psi, support=support, ambiguity=amb, weights=weights)
        sa.bellman(v)
        row[f"{amb}_sa_s"], _ = timed(lambda m=sa: m.bellman(v), repeat)
        for tag, kappa in (("kappa_psi", psi), ("kappa_A_psi", A * psi)):
            m = rcmdp.RCMDP(P, R, gamma, kappa, support=support, ambiguity=amb, weights=weights,
                            rectangular="s")  # fmt: skip
            m.bellman(v)
            row[f"{amb}_s_{tag}_s"], _ = timed(lambda m=m: m.bellman(v), repeat)
    results[f"srect_{label}"] = row
    for amb in ("l1", "l1w", "linf"):
        base = row[f"{amb}_sa_s"]
        cells = ", ".join(
            f"s-rect {tag} {row[f'{amb}_s_{tag}_s'] * 1e3:.1f} ms "
            f"({row[f'{amb}_s_{tag}_s'] / base:.2f}x)"
            for tag in ("kappa_psi", "kappa_A_psi")
        )
        print(f"[srect] {label} {amb}: s,a {base * 1e3:.1f} ms; {cells}")


def bench_srect(results):
    """Sweep cost of s-rectangular sets against the s,a-rectangular sweep of the same norm,
    dense S = 2000 and sparse 10^5 states (the layouts of ``bench_sets``)."""
    S, A, gamma = 2000, 8, 0.95
    rng = np.random.default_rng(1)
    P = rng.random((S, A, S))
    P /= P.sum(axis=2, keepdims=True)
    R = rng.random((S, A))
    _bench_srect_on("dense_S2000", P, R, gamma, 0.1, S, A, "simplex", 5, results)
    del P
    S, A, nnz = 100_000, 4, 10
    P, R = random_sparse(S, A, nnz, seed=0)
    _bench_srect_on("sparse_1e5", P, R, gamma, 0.1, S, A, "nominal", 5, results)


# -- 2. end to end on a slow-mixing grid ------------------------------------------------------
def _mdptoolbox_inputs(model):
    S, A = model.n_states, model.n_actions
    P = model.P
    return [sp.csr_matrix(P[np.arange(S) * A + a]) for a in range(A)], np.asarray(model.r)


def _mdpsolver_inputs(model):
    S, A = model.n_states, model.n_actions
    ip, ix, dt = model.P.indptr, model.P.indices, model.P.data
    probs = [[dt[ip[s * A + a] : ip[s * A + a + 1]].tolist() for a in range(A)] for s in range(S)]
    cols = [[ix[ip[s * A + a] : ip[s * A + a + 1]].tolist() for a in range(A)] for s in range(S)]
    return probs, cols, np.asarray(model.r).tolist()


def bench_grid(results, n, peers=True):
    robust = navigation(n=n, gamma=0.99, budget=0.1)
    nominal = robust.with_budget(0.0)
    robust_ns = rcmdp.RCMDP(robust.P, robust.r, 0.99, 0.1, support="nominal")
    S = nominal.n_states
    out = dict(states=S, actions=4, gamma=0.99, nnz=int(nominal.P.nnz))
    ref_nom = nominal.solve(method="pi", tol=1e-10)
    ref_rob = robust.solve(method="pi", tol=1e-10)
    ref_ns = robust_ns.solve(method="pi", tol=1e-10)
    assert ref_nom.converged and ref_rob.converged and ref_ns.converged

    def err(v, ref):
        return float(np.max(np.abs(np.asarray(v) - ref.v)))

    rows = []

    def record(name, seconds, v, ref, note=""):
        e = err(v, ref)
        rows.append(dict(solver=name, seconds=seconds, error=e, ok=e <= ACCURACY, note=note))
        print(f"[grid] {name:<40} {seconds:8.2f} s   err {e:.1e} {note}", flush=True)

    for label, model, ref in (
        ("nominal", nominal, ref_nom),
        ("robust(0.1)", robust, ref_rob),
        ("robust(0.1, nominal support)", robust_ns, ref_ns),
    ):
        for method in ("vi", "pi"):
            t, sol = timed(lambda m=method, model=model: model.solve(method=m, tol=ACCURACY))
            record(f"rcmdp {label} {method}", t, sol.v, ref, f"({sol.iterations} it)")
    out["rows"] = rows
    results["grid"] = out
    if peers:
        bench_grid_peers(out, nominal, ref_nom, err, record)


def bench_grid_peers(out, nominal, ref_nom, err, record):
    import mdpsolver
    import mdptoolbox.mdp as mdp

    # pymdptoolbox's input check turns each sparse matrix into a dense S x S temporary (75 GiB
    # here); we skip that check, which does not change its solvers.
    mdp._util.check = lambda P, R: None
    # Its ValueIteration also precomputes an iteration bound with a loop over states that costs
    # O(S^2) (over 10 minutes here before the first iteration); we skip it and pass max_iter.
    mdp.ValueIteration._boundIter = lambda self, epsilon: None
    P_tb, R_tb = _mdptoolbox_inputs(nominal)
    # pymdptoolbox VI stops on the span of successive differences; epsilon is chosen small
    # enough that its value reaches 1e-6 of v* on this problem (checked below).
    for eps in (1e-4, 1e-6):

        def run_vi(eps=eps):
            vi = mdp.ValueIteration(P_tb, R_tb, 0.99, epsilon=eps, max_iter=100_000)
            vi.run()
            return vi

        t, vi = timed(run_vi)
        record(f"pymdptoolbox ValueIteration eps={eps:g}", t, vi.V, ref_nom, f"({vi.iter} it)")
        if err(vi.V, ref_nom) <= ACCURACY:
            break

    def run_pim():
        pim = mdp.PolicyIterationModified(P_tb, R_tb, 0.99, epsilon=1e-6, max_iter=100_000)
        pim.run()
        return pim

    try:
        t, pim = timed(run_pim)
        record("pymdptoolbox PolicyIterationModified", t, pim.V, ref_nom, f"({pim.iter} it)")
    except MemoryError as exc:  # it builds a dense S x S policy matrix
        out["rows"].append(dict(solver="pymdptoolbox PolicyIterationModified", seconds=None,
                         error=None, ok=False, note=f"fails: {exc}"))  # fmt: skip
        print(f"[grid] pymdptoolbox PolicyIterationModified fails: {exc}", flush=True)

    t_conv, (probs, cols, rew) = timed(lambda: _mdpsolver_inputs(nominal))
    for tol in (1e-4, 1e-6, 1e-8):

        def run_mdpsolver(tol=tol):
            m = mdpsolver.model()
            m.mdp(discount=0.99, rewards=rew, tranMatProbs=probs, tranMatColumns=cols)
            m.solve(algorithm="mpi", tolerance=tol, parallel=True)
            return m

        t, m = timed(run_mdpsolver)
        record(f"mdpsolver mpi tol={tol:g} (+ list conversion)", t + t_conv,
               m.getValueVector(), ref_nom, f"(conversion {t_conv:.2f} s)")  # fmt: skip
        if err(m.getValueVector(), ref_nom) <= ACCURACY:
            break


# -- 3. large random sparse: time and peak memory, in a fresh process ------------------------
class PeakRSS:
    """Samples this process's resident set every millisecond while active: ru_maxrss alone is a
    high-water mark that the model's construction already set higher than the solve needs."""

    def __enter__(self):
        import threading

        self.before = self.peak = self._rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    @staticmethod
    def _rss():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def _poll(self):
        while not self._stop.wait(0.001):
            self.peak = max(self.peak, self._rss())


def bench_sparse_child(S, A, nnz, method):
    P, r = random_sparse(S, A, nnz, seed=3)
    model = rcmdp.RCMDP(P, r, 0.99, 0.1)
    model_bytes = P.data.nbytes + P.indices.nbytes + P.indptr.nbytes + r.nbytes
    with PeakRSS() as mem:
        if method == "evaluate":
            policy = np.zeros(S, dtype=np.int64)
            t, v = timed(lambda: model.evaluate(policy, tol=1e-6))
            iterations, residual = None, None
        else:
            t, sol = timed(lambda: model.solve(method=method, tol=1e-6))
            v, iterations, residual = sol.v, sol.iterations, sol.residual
    print(json.dumps(dict(seconds=t, iterations=iterations, residual=residual,
                          v_head=v[:100].tolist(), model_bytes=model_bytes,
                          rss_before=mem.before, rss_peak=mem.peak)))  # fmt: skip


def bench_sparse(results, S=100_000, A=4, nnz=10, methods=("pi", "vi"), key="sparse"):
    """Each solve in a fresh process, so that one's freed memory cannot hide the other's."""
    out = dict(S=S, A=A, nnz_per_row=nnz)
    for method in methods:
        cmd = [sys.executable, __file__, "--child-sparse", f"{S},{A},{nnz},{method}"]
        res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
        res["extra_over_model"] = (res["rss_peak"] - res["rss_before"]) / res["model_bytes"]
        out[method] = res
        print(f"[sparse] S={S} A={A} nnz/row={nnz} robust(0.1) {method}: {res['seconds']:.2f} s "
              f"({res['iterations']} it); model arrays {res['model_bytes'] / 2**20:.0f} MiB, extra "
              f"peak RSS during the solve {(res['rss_peak'] - res['rss_before']) / 2**20:.0f} MiB "
              f"({res['extra_over_model']:.2f}x)")  # fmt: skip
    gap = np.abs(np.array(out["pi"]["v_head"]) - np.array(out["vi"]["v_head"])).max()
    print(f"[sparse] |v_pi - v_vi| on the first 100 states: {gap:.1e}")
    results[key] = out


def bench_scale10m_child(S=10_000_000, A=4, nnz=10):
    """Issue 12, goal 3: robust VI on 10^7 states; what building the model and solving add to
    the resident set, over the arrays the user passes."""
    t0 = time.perf_counter()
    P, r = random_sparse(S, A, nnz, seed=5)
    t_gen = time.perf_counter() - t0
    arrays = P.data.nbytes + P.indices.nbytes + P.indptr.nbytes + r.nbytes
    rss0 = PeakRSS._rss()
    with PeakRSS() as build_mem:
        t_build, model = timed(lambda: rcmdp.RCMDP(P, r, 0.99, 0.1))
    rss1 = PeakRSS._rss()
    with PeakRSS() as mem:
        t_solve, sol = timed(lambda: model.solve(method="vi", tol=1e-6))
    print(json.dumps(dict(S=S, A=A, nnz=int(P.nnz), generate_s=t_gen, build_s=t_build,
                          arrays_bytes=arrays, build_added_bytes=rss1 - rss0,
                          build_peak_added_bytes=build_mem.peak - rss0, solve_s=t_solve,
                          iterations=sol.iterations, residual=sol.residual,
                          converged=bool(sol.converged), solve_peak_added_bytes=mem.peak - rss1,
                          peak_over_arrays=(arrays + mem.peak - rss0) / arrays)))  # fmt: skip


def bench_scale10m(results):
    """One fresh process (about 5 GB of arrays, more while they are generated)."""
    cmd = [sys.executable, __file__, "--child-scale10m"]
    res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    gib = 2**30
    print(f"[scale10m] S={res['S']} A={res['A']} nnz={res['nnz']}: arrays "
          f"{res['arrays_bytes'] / gib:.2f} GiB (generated in {res['generate_s']:.1f} s); "
          f"RCMDP(...) {res['build_s']:.2f} s, adds {res['build_added_bytes'] / gib:.3f} GiB "
          f"({res['build_added_bytes'] / res['arrays_bytes']:.1%} of the arrays); robust VI "
          f"{res['solve_s']:.1f} s, {res['iterations']} sweeps "
          f"({res['solve_s'] / res['iterations']:.2f} s each), residual {res['residual']:.1e}; "
          f"peak {res['peak_over_arrays']:.2f}x the arrays")  # fmt: skip
    results["scale10m"] = res


# -- 4. threads: 1 vs 2 -------------------------------------------------------------------------
def bench_threads(results):
    P, r = random_sparse(100_000, 4, 10, seed=4)
    model = rcmdp.RCMDP(P, r, 0.99, 0.1)
    v = np.random.default_rng(0).random(model.n_states)
    out = {}
    for name, f in (
        ("robust sweep", lambda th: model.bellman(v, threads=th)),
        ("robust vi solve", lambda th: model.solve(method="vi", tol=1e-6, threads=th)),
        ("robust pi solve", lambda th: model.solve(method="pi", tol=1e-6, threads=th)),
    ):
        repeat = 15 if name == "robust sweep" else 11
        f(1), f(2)
        # 1 and 2 threads alternate, and each pair gives one ratio: the machine's speed drifts
        # (a lone busy core may run faster, other tenants come and go), which separate blocks
        # of 1-thread and 2-thread runs turn into a wrong speed-up.
        pairs = [(timed(lambda f=f: f(1)), timed(lambda f=f: f(2))) for _ in range(repeat)]
        (_, a), (_, b) = pairs[-1]
        t1 = statistics.median(p[0][0] for p in pairs)
        t2 = statistics.median(p[1][0] for p in pairs)
        ratios = sorted(p[0][0] / p[1][0] for p in pairs)
        speedup = statistics.median(ratios)
        same = np.array_equal(a[0], b[0]) if isinstance(a, tuple) else np.array_equal(a.v, b.v)
        out[name] = dict(t1=t1, t2=t2, speedup=speedup, ratios=ratios, identical=bool(same))
        print(f"[threads] {name:<16} 1 thread {t1:.3f} s, 2 threads {t2:.3f} s: speed-up "
              f"{speedup:.2f} (median of {repeat} alternating pairs, range {ratios[0]:.2f}-"
              f"{ratios[-1]:.2f}), identical results: {same}")  # fmt: skip
    results["threads"] = out


# -- 5. per-call overhead of the binding (tiny inputs: conversion, GIL, error mapping) ---------
def bench_calls(results, calls=2000, repeat=7):
    """Median time of one call on a 4-state model: what the binding itself costs per call (the
    stable-ABI build's concern; heavy calls amortise it)."""
    rng = np.random.default_rng(5)
    P = rng.dirichlet(np.ones(4), size=(4, 2))
    model = rcmdp.RCMDP(P, rng.random((4, 2)), 0.9, 0.1)
    v, pbar, z = rng.random(4), rng.dirichlet(np.ones(4)), rng.random(4)
    out = {}
    for name, f in (
        ("bellman", lambda: model.bellman(v)),
        ("evaluate", lambda: model.evaluate(np.zeros(4, dtype=np.int64))),
        ("worst_case_l1", lambda: rcmdp.worst_case_l1(pbar, z, 0.1)),
    ):
        f()
        t, _ = timed(lambda f=f: [f() for _ in range(calls)], repeat)
        out[name] = t / calls
        print(f"[calls] {name:<14} {t / calls * 1e6:.2f} us per call (median of {repeat} x {calls})")
    results["calls"] = out


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", default="sweep,sets,srect,grid,sparse,threads,calls")
    parser.add_argument("--grid-n", type=int, default=316, help="grid side (316: ~1e5 states)")
    parser.add_argument("--no-peers", action="store_true", help="grid: rcmdp's solvers only")
    parser.add_argument("--json", default="benches/out/bench_python.json")
    parser.add_argument("--child-sparse", help=argparse.SUPPRESS)
    parser.add_argument("--child-scale10m", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_sparse:
        S, A, nnz, method = args.child_sparse.split(",")
        return bench_sparse_child(int(S), int(A), int(nnz), method)
    if args.child_scale10m:
        return bench_scale10m_child()
    print(f"rcmdp {rcmdp.__version__}, numpy {np.__version__}, {os.cpu_count()} cores, "
          f"rcmdp threads {rcmdp.get_num_threads()}")  # fmt: skip
    results = {}
    sections = args.only.split(",")
    if "sweep" in sections:
        bench_sweep(results)
    if "sets" in sections:
        bench_sets(results)
    if "srect" in sections:
        bench_srect(results)
    if "grid" in sections:
        bench_grid(results, args.grid_n, peers=not args.no_peers)
    if "sparse" in sections:
        bench_sparse(results)
    if "threads" in sections:
        bench_threads(results)
    if "calls" in sections:
        bench_calls(results)
    if "scale" in sections:  # not in the default set: 10^6 states, ~1.5 GB at peak
        bench_sparse(results, S=1_000_000, methods=("pi", "vi", "evaluate"), key="scale")
    if "scale10m" in sections:  # not in the default set: 10^7 states, ~5 GB of arrays
        bench_scale10m(results)
    os.makedirs(os.path.dirname(args.json), exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
