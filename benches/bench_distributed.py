"""The sharded solve (rcmdp.distributed, one Ray actor per shard) beside the in-process solve.

    PYTHONPATH=python python benches/bench_distributed.py --states 1000000 --shards 2 4

For each shard count: the in-process robust VI time and the sharded one (same model, same
tolerance; the results are checked bit for bit), the time to open the shards (actors start
and read their files), the time per sweep, each actor's peak resident memory against its
shard's arrays, and the bytes moved per sweep (v put once in the object store, the shards'
parts of T v back). The model: A actions, K next states a row drawn at random (so every shard
reads v all over: the broadcast of v is the only choice), L1 sets of budget 0.3, gamma 0.9.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import rcmdp


def model(S, A, K, seed=0):
    rng = np.random.default_rng(seed)
    cols = np.sort(rng.integers(0, S, size=(S * A, K), dtype=np.int64), axis=1)
    w = rng.integers(1, 8, size=(S * A, K)).astype(np.float64)
    P = sp.csr_array((w.ravel(), cols.ravel(), np.arange(0, S * A * K + 1, K)), shape=(S * A, S))
    P.sum_duplicates()
    P.data /= np.repeat(np.add.reduceat(P.data, P.indptr[:-1]), np.diff(P.indptr))
    r = rng.integers(-4, 5, size=(S, A)) / 4.0
    return rcmdp.RCMDP(P, r, 0.9, 0.3)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--actions", type=int, default=4)
    ap.add_argument("--next", type=int, default=10)
    ap.add_argument("--shards", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--threads", type=int, default=1, help="threads of each actor")
    ap.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray cluster")
    ap.add_argument("--dir", default=None, help="where to write the shards (a temporary folder)")
    args = ap.parse_args()

    import ray

    from rcmdp.distributed import ShardedRCMDP

    t = time.perf_counter()
    m = model(args.states, args.actions, args.next)
    arrays = m.P.data.nbytes + m.P.indices.nbytes + m.P.indptr.nbytes + m.flat_reward()[0].nbytes
    print(f"S={args.states} A={args.actions} K={args.next}: model built in "
          f"{time.perf_counter() - t:.1f} s, arrays {arrays / 2**20:.0f} MiB")  # fmt: skip
    t = time.perf_counter()
    want = m.solve(tol=args.tol)
    t_in = time.perf_counter() - t
    print(f"in-process VI: {t_in:.2f} s, {want.iterations} sweeps, "
          f"{t_in / want.iterations * 1e3:.1f} ms a sweep")  # fmt: skip

    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    root = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="rcmdp-shards-"))
    try:
        for n in args.shards:
            where = root / f"s{n}"
            t = time.perf_counter()
            m.save_shards(where, n)
            t_save = time.perf_counter() - t
            t = time.perf_counter()
            sharded = ShardedRCMDP(where, threads=args.threads)
            t_open = time.perf_counter() - t
            t = time.perf_counter()
            got = sharded.solve(tol=args.tol)
            t_solve = time.perf_counter() - t
            same = (np.array_equal(got.v.view(np.uint64), want.v.view(np.uint64))
                    and got.iterations == want.iterations
                    and np.array_equal(got.policy, want.policy))  # fmt: skip
            per_sweep = sharded.bytes_moved / (got.iterations + 1)
            print(f"{n} shards: save {t_save:.1f} s, open {t_open:.1f} s, VI {t_solve:.2f} s "
                  f"({t_solve / t_in:.2f}x in-process, {t_solve / got.iterations * 1e3:.1f} ms a "
                  f"sweep), bit for bit: {same}; moved {per_sweep / 2**20:.1f} MiB a sweep "
                  f"(v {args.states * 8 / 2**20:.1f} MiB out, T v back)")  # fmt: skip
            for k, info in enumerate(sharded.info()):
                rss, peak = info["rss"]
                print(f"  actor {k}: shard arrays {info['shard_bytes'] / 2**20:.0f} MiB, held "
                      f"(whole-model layout) {info['padded_bytes'] / 2**20:.0f} MiB, resident "
                      f"{rss / 2**20:.0f} MiB, peak {peak / 2**20:.0f} MiB "
                      f"({peak / info['shard_bytes']:.2f}x the shard)")  # fmt: skip
            sharded.close()
            shutil.rmtree(where)
    finally:
        ray.shutdown()
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
