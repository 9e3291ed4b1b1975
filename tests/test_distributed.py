"""rcmdp.distributed: a model sharded over Ray actors against the in-process model, bit for bit.

The reference is the in-process :class:`rcmdp.RCMDP` (its own tests check it against LPs,
brute force and closed forms); a sharded solve assembles each sweep from blocks of rows, so
values, policies, q-values, certificates and kernels must equal it to the last bit, for 1 to 4
shards of uneven sizes, dense and sparse rows, every set, both supports, s,a- and
s-rectangular. Faults (an actor killed mid-solve, the driver killed and resumed, Ctrl-C) and
every bad input are here too. One local cluster of 2 CPUs serves the module; every wait on
it has a timeout.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import rcmdp

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install '.[ray]')")
from rcmdp.distributed import ShardedRCMDP  # noqa: E402

WAIT_S = 120.0


@pytest.fixture(scope="module", autouse=True)
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    # make_shard functions of this module travel by value (workers cannot import tests/).
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def bits(x):
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64)).view(np.uint64)


def same_bits(a, b, what=""):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    diff = np.flatnonzero(bits(a).ravel() != bits(b).ravel())
    assert diff.size == 0, f"{what}: {diff.size} entries differ, first {diff[0]}: {a.ravel()[diff[0]]!r} vs {b.ravel()[diff[0]]!r}"


def random_kernel(rng, S, A, sparse, per_row):
    """Rows with ties and zeros: small integer weights, normalised."""
    if not sparse:
        w = rng.integers(0, 4, size=(S, A, S)).astype(float)
        w[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, size=(S, A))] += 1.0
        return w / w.sum(axis=2, keepdims=True)
    indptr, indices, data = [0], [], []
    for _ in range(S * A):
        cols = np.unique(rng.integers(0, S, size=rng.integers(1, per_row + 1)))
        w = rng.integers(1, 5, size=cols.size).astype(float)
        indices.extend(cols)
        data.extend(w / w.sum())
        indptr.append(len(indices))
    return sp.csr_array((np.array(data), np.array(indices), np.array(indptr)), shape=(S * A, S))


def make_model(S, A, seed, sparse, ambiguity="l1", support="simplex", rectangular="sa",
               budget_array=False, with_d=False, per_row=4, gamma=0.5):  # fmt: skip
    rng = np.random.default_rng(seed)
    P = random_kernel(rng, S, A, sparse, per_row)
    r = rng.integers(-3, 4, size=(S, A)) / 2.0
    kw = dict(support=support, ambiguity=ambiguity, rectangular=rectangular)
    if with_d:
        kw["d"] = -rng.integers(0, 3, size=(S, A)).astype(float)
    shape = (S,) if rectangular == "s" else (S, A)
    budget = 0.4
    if budget_array:
        budget = rng.choice([0.0, 0.1, 0.5, 2.5], size=shape)
    if ambiguity == "l1w":
        if sparse:
            kw["weights"] = sp.csr_array((rng.uniform(0.5, 2.0, P.nnz), P.indices, P.indptr), shape=P.shape)
        else:
            kw["weights"] = rng.uniform(0.5, 2.0, S)
    if ambiguity == "linf" and rectangular == "sa" and budget_array:
        # explicit interval bounds instead of a budget
        pv = P.data if sparse else P
        lower, upper = 0.5 * pv, np.minimum(1.0, 1.5 * pv + 0.05)
        if sparse:
            kw["bounds"] = (lower, upper)
        else:
            kw["bounds"] = (lower, upper)
        budget = 0.0
    return rcmdp.RCMDP(P, r, gamma, budget, **kw)


CONFIGS = [
    # (kernel, ambiguity, support, rectangular, budget array, d, ranges as fractions of S)
    ("sparse", "l1", "simplex", "sa", False, False, None),
    ("sparse", "l1", "nominal", "sa", True, True, [0.3]),
    ("dense", "l1", "simplex", "sa", True, False, [0.1, 0.55]),
    ("dense", "l1", "nominal", "s", True, False, [0.2, 0.3, 0.9]),
    ("sparse", "l1", "simplex", "s", False, True, [0.5, 0.6]),
    ("sparse", "l1w", "nominal", "sa", True, False, [0.7]),
    ("dense", "l1w", "simplex", "s", False, False, [0.4]),
    ("sparse", "linf", "nominal", "sa", False, False, [0.25, 0.5, 0.75]),
    ("dense", "linf", "simplex", "sa", True, False, [0.45]),
    ("sparse", "linf", "nominal", "sa", True, False, [0.33, 0.34]),
    ("dense", "linf", "simplex", "s", True, False, [0.6, 0.8]),
    ("sparse", "kl", "simplex", "sa", True, False, [0.2, 0.5]),
    ("dense", "kl", "simplex", "sa", True, False, [0.05, 0.5, 0.95]),
    ("sparse", "kl_penalty", "nominal", "sa", False, False, [0.6]),
    ("dense", "l2", "simplex", "sa", True, False, [0.5]),
    ("sparse", "l2", "nominal", "sa", False, True, [0.1, 0.9]),
]


def ranges_of(S, fractions):
    if fractions is None:
        return [(0, S)]
    cuts = sorted({min(S - 1, max(1, int(f * S))) for f in fractions})
    edges = [0, *cuts, S]
    return list(zip(edges[:-1], edges[1:]))


def check_against_in_process(model, sharded, seed, lam=0.0):
    S, A = model.n_states, model.n_actions
    rng = np.random.default_rng(seed)
    want = model.solve(lam=lam, tol=1e-8)
    got = sharded.solve(lam=lam, tol=1e-8)
    same_bits(got.v, want.v, "v")
    same_bits(got.q, want.q, "q")
    same_bits(got.policy, want.policy, "policy")
    assert (got.iterations, got.converged) == (want.iterations, want.converged)
    same_bits(got.residual, want.residual, "residual")
    v = np.round(rng.normal(size=S) * 3, 1)  # ties
    tv, pol = sharded.bellman(v, lam=lam)
    tv0, pol0 = model.bellman(v, lam=lam)
    same_bits(tv, tv0, "T v")
    assert np.array_equal(pol, pol0)
    same_bits(sharded.q(v, lam=lam), model.q(v, lam=lam), "q(v)")
    k, k0 = sharded.worst_case(v, lam=lam), model.worst_case(v, lam=lam)
    if model.rectangular == "s":
        (k, pi), (k0, pi0) = k, k0
        same_bits(pi, pi0, "answered policy")
        given = rng.dirichlet(np.ones(A), size=S)
        kg, _ = sharded.worst_case(v, lam=lam, policy=given)
        kg0, _ = model.worst_case(v, lam=lam, policy=given)
        assert_same_kernel(kg, kg0)
    assert_same_kernel(k, k0)
    policy = rng.dirichlet(np.ones(A), size=S)
    ev = sharded.evaluate(policy, lam=lam, tol=1e-9)
    # ev is the robust value: r_pi + gamma K_pi(ev) ev = ev, K_pi(ev) nature's answer to the
    # policy at ev as the in-process model gives it (within the certified 1e-9, once through)
    reward = model.r + (lam * model.d if lam else 0.0)
    if model.rectangular == "s":
        K = model.worst_case(ev, lam=lam, policy=policy)[0]
    else:
        K = model.worst_case(ev, lam=lam)
    K = (K.toarray() if sp.issparse(K) else K).reshape(S, A, S)
    fixed = (policy * reward).sum(1) + model.gamma * np.einsum("sa,sat,t->s", policy, K, ev)
    if model.ambiguity != "kl_penalty":  # its value adds the penalty to p . v
        assert np.max(np.abs(fixed - ev)) <= 1e-8
    ev0 = model.evaluate(policy, lam=lam, tol=1e-9)
    assert np.max(np.abs(ev - ev0)) <= 2e-9
    assert abs(sharded.robust_return(policy, lam=lam, tol=1e-9)
               - model.robust_return(policy, lam=lam, tol=1e-9)) <= 2e-9  # fmt: skip


def assert_same_kernel(k, k0):
    if sp.issparse(k0):
        k, k0 = sp.csr_array(k), sp.csr_array(k0)
        assert np.array_equal(k.indptr, k0.indptr)
        assert np.array_equal(k.indices, k0.indices)
        same_bits(k.data, k0.data, "kernel")
    else:
        same_bits(k, k0, "kernel")


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: "-".join(str(x) for x in c[:6]))
def test_sharded_model_is_the_in_process_model_bit_for_bit(config, tmp_path):
    kernel, ambiguity, support, rect, barray, with_d, fractions = config
    S, A = (37, 3) if kernel == "dense" else (120, 3)
    seed = zlib.crc32(repr(config).encode())
    model = make_model(S, A, seed, kernel == "sparse", ambiguity, support, rect, barray, with_d)
    ranges = ranges_of(S, fractions)
    model.save_shards(tmp_path / "m", ranges=ranges)
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        assert len(sharded.actors) == len(ranges)
        check_against_in_process(model, sharded, seed, lam=0.5 if with_d else 0.0)
    finally:
        sharded.close()


def test_ten_states_in_four_shards(tmp_path):
    model = make_model(10, 2, 3, True, "l1", "simplex", "sa", True)
    model.save_shards(tmp_path / "m", ranges=[(0, 1), (1, 4), (4, 5), (5, 10)])
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        check_against_in_process(model, sharded, 3)
    finally:
        sharded.close()


def test_a_hundred_thousand_states(tmp_path):
    S, A, k = 100_000, 2, 4
    rng = np.random.default_rng(7)
    cols = np.sort(rng.integers(0, S, size=(S * A, k)), axis=1)
    w = rng.integers(1, 5, size=(S * A, k)).astype(float)
    P = sp.csr_array((w.ravel(), cols.ravel(), np.arange(0, S * A * k + 1, k)), shape=(S * A, S))
    P.sum_duplicates()
    P = sp.csr_array(P.multiply(1.0 / P.sum(axis=1)[:, None]))
    model = rcmdp.RCMDP(P, rng.integers(-2, 3, size=(S, A)) / 2.0, 0.9, 0.3)
    model.save_shards(tmp_path / "m", ranges=[(0, 30_001), (30_001, S)])
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        want, got = model.solve(tol=1e-6), sharded.solve(tol=1e-6)
        same_bits(got.v, want.v, "v")
        same_bits(got.q, want.q, "q")
        assert np.array_equal(got.policy, want.policy)
        assert (got.iterations, got.residual) == (want.iterations, want.residual)
        assert_same_kernel(sharded.worst_case(want.v), model.worst_case(want.v))
    finally:
        sharded.close()


# -- shards built by a function on the workers ---------------------------------------------------


def grid_shard(lo, hi, S=60, A=3, dense=False, with_budget=False):
    """Rows of states [lo, hi) of a chain-like model, each state's rows from its own seed."""
    rows_p, rows_r, budgets = [], [], []
    for s in range(lo, hi):
        g = np.random.default_rng(1000 + s)
        for a in range(A):
            p = np.zeros(S)
            for off in (-1, 0, 1, 2 + a):
                p[(s + off) % S] += g.integers(1, 4)
            rows_p.append(p / p.sum())
        rows_r.append(g.integers(-2, 3, size=A) / 2.0)
        budgets.append(g.choice([0.0, 0.2, 0.9], size=A))
    P = np.array(rows_p)
    out = {"P": P.reshape(hi - lo, A, S) if dense else sp.csr_array(P), "r": np.array(rows_r)}
    if with_budget:
        out["budget"] = np.array(budgets)
    return out


@pytest.mark.parametrize("dense,ambiguity,rect", [(False, "l1", "sa"), (True, "kl", "sa"), (False, "linf", "s")])
def test_shards_built_on_the_workers(dense, ambiguity, rect):
    S, A = 60, 3
    whole = grid_shard(0, S, dense=dense, with_budget=rect == "sa")
    budget = whole["budget"] if rect == "sa" else 0.3
    support = "nominal" if ambiguity == "linf" else "simplex"
    model = rcmdp.RCMDP(whole["P"], whole["r"], 0.9, budget, support=support,
                        ambiguity=ambiguity, rectangular=rect)  # fmt: skip

    def make(lo, hi):
        return grid_shard(lo, hi, dense=dense, with_budget=rect == "sa")

    sharded = ShardedRCMDP.from_function(
        make, S, A, [0, 7, 31, S], 0.9, budget=0.3, support=support, ambiguity=ambiguity,
        rectangular=rect, timeout=WAIT_S,
    )  # fmt: skip
    try:
        check_against_in_process(model, sharded, 5)
    finally:
        sharded.close()


# -- faults ---------------------------------------------------------------------------------------


def slow_model():
    return make_model(200, 3, 11, True, "l1", "simplex", "sa", True, gamma=0.8)


def test_an_actor_killed_mid_solve_is_restarted_and_the_solve_keeps_its_bits(tmp_path):
    model = slow_model()
    model.save_shards(tmp_path / "m", ranges=[(0, 80), (80, 200)])
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        before = sharded.info()[1]["pid"]
        killed = []

        def kill(it, bound):
            if it == 3:
                ray.kill(sharded.actors[1], no_restart=False)
                killed.append(it)

        got = sharded.solve(tol=1e-9, callback=kill)
        assert killed == [3]
        assert sharded.info()[1]["pid"] != before  # a new process rebuilt the shard
        want = model.solve(tol=1e-9)
        same_bits(got.v, want.v, "v")
        same_bits(got.q, want.q, "q")
        assert (got.iterations, got.residual) == (want.iterations, want.residual)
    finally:
        sharded.close()


def test_checkpoint_every_k_sweeps_and_resume_give_the_uninterrupted_result(tmp_path):
    model = slow_model()
    model.save_shards(tmp_path / "m", 3)
    path = tmp_path / "v.ckpt"
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        seen = []
        with pytest.raises(KeyboardInterrupt):
            # An interruption after sweep 13: the last checkpoint holds sweep 10.
            def stop(it, bound):
                seen.append(it)
                if it == 13:
                    raise KeyboardInterrupt

            sharded.solve(tol=1e-9, checkpoint=path, checkpoint_every=5, callback=stop)
        with np.load(path) as z:
            assert int(z["iteration"]) == 10
        assert not path.with_name(path.name + ".tmp").exists()
        got = sharded.solve(tol=1e-9, resume=path)
        want = model.solve(tol=1e-9)
        same_bits(got.v, want.v, "v")
        assert (got.iterations, got.residual) == (want.iterations, want.residual)
        with pytest.raises(ValueError, match="resume: the checkpoint is past max_iter"):
            sharded.solve(tol=1e-9, resume=path, max_iter=5)
        with pytest.raises(ValueError, match="resume"):
            sharded.solve(tol=1e-9, resume=tmp_path / "nothing.ckpt")
    finally:
        sharded.close()


CHILD = """
import signal, sys, time
import numpy as np
import ray
from rcmdp.distributed import ShardedRCMDP
signal.signal(signal.SIGINT, signal.default_int_handler)
ray.init(address=sys.argv[1], log_to_driver=False)
signal.signal(signal.SIGINT, signal.default_int_handler)
sharded = ShardedRCMDP(sys.argv[2], timeout=120)
out = sys.argv[3]
mode = sys.argv[4]

def progress(it, bound):
    if it == 2:
        open(out + ".ready", "w").write("1")
    if mode == "kill" and it == 23:
        import os
        os.kill(os.getpid(), signal.SIGKILL)

try:
    if mode == "kill":
        sharded.solve(tol=1e-9, checkpoint=out + ".ckpt", checkpoint_every=5, callback=progress)
    else:
        sharded.solve(tol=1e-300, max_iter=10**7, callback=progress)
except KeyboardInterrupt:
    open(out + ".interrupted", "w").write(repr(time.time()))
    tv, _ = sharded.bellman(np.zeros(sharded.n_states))
    open(out + ".usable", "w").write(repr(float(tv.sum())))
"""


def run_child(cluster, directory, out, mode):
    script = out.with_suffix(".py")
    script.write_text(textwrap.dedent(CHILD))
    return subprocess.Popen(
        [sys.executable, str(script), cluster, str(directory), str(out), mode],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip


def wait_for(path, proc, timeout=WAIT_S):
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"child exited early: {proc.stderr.read().decode()[-2000:]}")
        assert time.monotonic() < deadline, f"no {path.name} within {timeout} s"
        time.sleep(0.05)


def test_a_killed_driver_resumes_from_its_checkpoint(cluster, tmp_path):
    model = slow_model()
    model.save_shards(tmp_path / "m", ranges=[(0, 50), (50, 120), (120, 200)])
    out = tmp_path / "child"
    proc = run_child(cluster, tmp_path / "m", out, "kill")
    try:
        assert proc.wait(timeout=WAIT_S) == -signal.SIGKILL
    finally:
        proc.kill()
    ckpt = Path(str(out) + ".ckpt")
    with np.load(ckpt) as z:
        assert int(z["iteration"]) == 20
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        got = sharded.solve(tol=1e-9, resume=ckpt)
    finally:
        sharded.close()
    want = model.solve(tol=1e-9)
    same_bits(got.v, want.v, "v")
    same_bits(got.q, want.q, "q")
    assert (got.iterations, got.residual) == (want.iterations, want.residual)


def test_ctrl_c_stops_a_solve_within_a_second_and_the_cluster_stays_usable(cluster, tmp_path):
    # gamma near 1: the solve runs for minutes unless interrupted
    model = make_model(3000, 2, 5, True, "l1", "simplex", "sa", False, gamma=0.999999)
    model.save_shards(tmp_path / "m", 2)
    out = tmp_path / "child"
    proc = run_child(cluster, tmp_path / "m", out, "interrupt")
    try:
        wait_for(Path(str(out) + ".ready"), proc)
        sent = time.time()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=WAIT_S) == 0, proc.stderr.read().decode()[-2000:]
    finally:
        proc.kill()
    stopped = float(Path(str(out) + ".interrupted").read_text())
    assert stopped - sent < 1.0
    assert Path(str(out) + ".usable").exists()
    # and this driver's cluster still works
    sharded = ShardedRCMDP(tmp_path / "m", timeout=WAIT_S)
    try:
        same_bits(sharded.bellman(np.ones(3000))[0], model.bellman(np.ones(3000))[0], "T v")
    finally:
        sharded.close()


# -- bad input --------------------------------------------------------------------------------


@pytest.fixture
def shards(tmp_path):
    model = make_model(30, 2, 9, True, "l1", "simplex", "sa", False)
    model.save_shards(tmp_path / "m", ranges=[(0, 10), (10, 20), (20, 30)])
    return tmp_path / "m"


def edit_manifest(directory, change):
    path = directory / "manifest.json"
    m = json.loads(path.read_text())
    change(m)
    path.write_text(json.dumps(m))


def edit_shard(directory, k, change):
    path = directory / f"shard-{k:04d}.npz"
    with np.load(path) as z:
        arrays = {name: z[name].copy() for name in z.files}
    change(arrays)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_overlapping_ranges(shards):
    edit_manifest(shards, lambda m: m["shards"][1].update(lo=8))
    with pytest.raises(ValueError, match=r"shard 1: range \[8, 20\) overlaps shard 0"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_states_in_no_shard(shards):
    edit_manifest(shards, lambda m: m["shards"][2].update(lo=22))
    with pytest.raises(ValueError, match=r"shard 2: range \[22, 30\) leaves states \[20, 22\)"):
        ShardedRCMDP(shards, timeout=WAIT_S)
    edit_manifest(shards, lambda m: m["shards"].pop())
    with pytest.raises(ValueError, match=r"states \[20, 30\) are in no shard"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_a_shard_with_another_number_of_actions(shards):
    def three_actions(a):
        n = 10
        a["indptr"] = np.arange(3 * n + 1, dtype=np.uint64)
        a["indices"] = np.zeros(3 * n, dtype=np.uint32)
        a["data"] = np.ones(3 * n)
        a["r"] = np.zeros(3 * n)

    edit_shard(shards, 1, three_actions)
    with pytest.raises(ValueError, match=r"shard 1 \(states \[10, 20\)\): P has 3 actions a state, the manifest says A = 2"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_a_state_index_past_s(shards):
    edit_shard(shards, 2, lambda a: a["indices"].__setitem__(-1, 30))
    with pytest.raises(ValueError, match=r"shard 2 \(states \[20, 30\)\): row \(s=29, a=1\) references state 30 >= S = 30"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_rows_that_are_not_distributions(shards):
    def scale(a):
        lo, hi = int(a["indptr"][6]), int(a["indptr"][7])  # row (s=13, a=0)
        a["data"][lo:hi] *= 1.5

    edit_shard(shards, 1, scale)
    with pytest.raises(ValueError, match=r"shard 1 \(states \[10, 20\)\): P: row \(s=13, a=0\): probabilities sum to"):
        ShardedRCMDP(shards, timeout=WAIT_S)
    edit_shard(shards, 1, lambda a: a["data"].__setitem__(0, -0.5))
    with pytest.raises(ValueError, match=r"shard 1 .*row \(s=10, a=0\): entry 0 is negative"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_a_missing_or_corrupt_shard_file(shards):
    data = (shards / "shard-0001.npz").read_bytes()
    (shards / "shard-0001.npz").unlink()
    with pytest.raises(ValueError, match=r"shard 1 \(states \[10, 20\)\): file .*shard-0001.npz is missing"):
        ShardedRCMDP(shards, timeout=WAIT_S)
    (shards / "shard-0001.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"shard 1 \(states \[10, 20\)\): file .*shard-0001.npz is corrupt"):
        ShardedRCMDP(shards, timeout=WAIT_S)
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    (shards / "shard-0001.npz").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"shard 1 .*corrupt"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_a_missing_or_foreign_manifest(tmp_path, shards):
    with pytest.raises(ValueError, match="manifest.json"):
        ShardedRCMDP(tmp_path, timeout=WAIT_S)
    edit_manifest(shards, lambda m: m.update(format="other"))
    with pytest.raises(ValueError, match="manifest"):
        ShardedRCMDP(shards, timeout=WAIT_S)


def test_save_shards_checks_its_ranges(tmp_path):
    model = make_model(12, 2, 1, True)
    with pytest.raises(ValueError, match="n_shards"):
        model.save_shards(tmp_path, 13)
    with pytest.raises(TypeError, match="n_shards or ranges"):
        model.save_shards(tmp_path)
    with pytest.raises(ValueError, match=r"ranges: shard 1: range \[5, 12\) overlaps shard 0"):
        model.save_shards(tmp_path, ranges=[(0, 6), (5, 12)])
    with pytest.raises(TypeError, match="ranges"):
        model.save_shards(tmp_path, ranges=[(0, 6, 1)])
    with pytest.raises(TypeError, match="directory"):
        model.save_shards(None, 2)


def test_functions_whose_shards_disagree():
    def make(lo, hi):
        out = grid_shard(lo, hi)
        if lo > 0:
            out["d"] = np.zeros_like(out["r"])
        return out

    with pytest.raises(ValueError, match=r"shard 1 \(states \[30, 60\)\): its \['d_kind'\] disagree"):
        ShardedRCMDP.from_function(make, 60, 3, 2, 0.9, budget=0.3, timeout=WAIT_S)
    with pytest.raises(ValueError, match=r"ranges: shard 1: range \[20, 60\) overlaps shard 0"):
        ShardedRCMDP.from_function(grid_shard, 60, 3, [(0, 30), (20, 60)], 0.9, timeout=WAIT_S)

    def bad_row(lo, hi):
        out = grid_shard(lo, hi)
        if lo > 0:
            out["P"] = out["P"] * 2.0
        return out

    with pytest.raises(ValueError, match=r"shard 1 \(states \[30, 60\)\): P: row \(s=30, a=0\)"):
        ShardedRCMDP.from_function(bad_row, 60, 3, 2, 0.9, budget=0.3, timeout=WAIT_S)
