"""The fast-robust-mdps family of domains, dense with rewards r(s, a, s') against the same model
given sparse: sweeps and solves side by side, in one process.

    python benches/bench_peer_domains.py [--rounds 30] [--solves 3] [--only taxi,forest]
                                         [--sets l1,l1-s,linf,kl,kl_penalty,l1w,l2]
    python benches/bench_peer_domains.py --crossover [--sets l1,linf,kl]

Ho, Petrik and Wiesemann's benchmarks (wolframwi/fast-robust-mdps) give each instance as its
list of transitions ``(s, a, s', p, r)``: a dense ``(S*A, S)`` P with a reward per transition,
0 off the listed ones. Each domain here is built through our own adapters (gymnasium's
FrozenLake, FrozenLake8x8, CliffWalking and Taxi by :func:`rcmdp.adapters.gym.from_gymnasium`;
pymdptoolbox's forest by :func:`rcmdp.adapters.mdptoolbox.from_mdptoolbox`) or our domains
(RiverSwim, inventory, machine replacement), and brought into that format: P dense
``(S, A, S)``, ``r(s, a, s')`` the model's reward on P's nonzeros and 0 elsewhere. Its sparse
twin is the same model as CSR (P's nonzeros, r on them). Every set at budget 0.1 (the
penalised KL nature: temperature 0.1; ``l1-s``: s-rectangular L1, ``kappa = 0.1``), simplex
support, gamma 0.95; ``l1w`` with per-next-state weights from {0.5, 1, 2}. Each round sweeps
every model once against a fixed random ``v`` (medians over the rounds; dense and sparse in
alternating order), beside the same dense input on today's dense path (the pattern switched
off: the sweep before this change); solves are ``solve(method="pi")``, medians of ``--solves``
runs.
"""

import argparse
import time
import warnings

import gymnasium
import mdptoolbox.example
import numpy as np
import scipy.sparse as sp

import rcmdp
from rcmdp import _convert
from rcmdp.adapters.gym import from_gymnasium
from rcmdp.adapters.mdptoolbox import from_mdptoolbox
from rcmdp.domains import inventory, machine_replacement, riverswim

GAMMA, BUDGET = 0.95, 0.1
SETS = ("l1", "l1-s", "linf", "kl", "kl_penalty", "l1w", "l2")


def domains():
    """``name -> (P (S, A, S), r (S, A) or (S, A, S))`` of every domain, dense."""
    out = {}
    for name, env in (
        ("frozenlake", "FrozenLake-v1"),
        ("frozenlake8x8", "FrozenLake8x8-v1"),
        ("cliffwalking", "CliffWalking-v1"),
        ("taxi", "Taxi-v4"),
    ):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = from_gymnasium(gymnasium.make(env), GAMMA, sparse=False)
        out[name] = (m.P, m.r)
    P, R = mdptoolbox.example.forest(S=1000)
    m = from_mdptoolbox(P, R, GAMMA)
    out["forest"] = (m.P, m.r)
    for name, m in (
        ("riverswim", riverswim(n=200, gamma=GAMMA)),
        ("inventory", inventory(gamma=GAMMA)),
        ("machine", machine_replacement(n=200, gamma=GAMMA)),
    ):
        out[name] = (np.asarray(m.P), m.r)
    return out


def their_format(P, r):
    """``(dense P, dense r(s, a, s'), sparse P, sparse r)``: r on P's nonzeros, 0 elsewhere."""
    S, A, _ = P.shape
    r3 = r[..., None] if r.ndim == 2 else r
    dense_r = np.where(P > 0, r3, 0.0)
    flat = P.reshape(S * A, S)
    rows, cols = np.nonzero(flat)
    indptr = np.concatenate(([0], np.cumsum(np.bincount(rows, minlength=S * A))))
    Ps = sp.csr_array((flat[rows, cols], cols, indptr), shape=flat.shape)
    rs = sp.csr_array((dense_r.reshape(S * A, S)[rows, cols], cols.copy(), indptr.copy()),
                      shape=flat.shape)  # fmt: skip
    return np.ascontiguousarray(P), dense_r, Ps, rs


def model(P, r, ambiguity, weights):
    """The model of one set, or None where the layout refuses it (L2 on a sparse P in simplex
    support)."""
    kw = {}
    if ambiguity == "l1-s":
        kw["rectangular"] = "s"
        ambiguity = "l1"
    if ambiguity == "l1w":
        kw["weights"] = weights
    try:
        return rcmdp.RCMDP(P, r, GAMMA, BUDGET, ambiguity=ambiguity, **kw)
    except ValueError:
        return None


def median_ms(m, n):
    """The median time of ``m.solve(method="pi")`` over ``n`` runs."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        m.solve(method="pi")
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def crossover(sets, rounds):
    """Where the sparse pattern starts to pay: random dense models with ``k`` next states a
    row (r(s, a, s') on them), swept on the dense path and as their pattern (the thresholds of
    :func:`rcmdp._convert.dense_pattern` forced either way), side by side."""
    print("| S | A | k | share | set | reward | dense path | pattern | dense / pattern |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    A = 4
    for S in (16, 32, 64, 128, 500, 2000):
        for k in sorted({1, 3, max(S // 32, 1), max(S // 16, 1), S // 8, S // 4, S // 2}):
            rng = np.random.default_rng(S + k)
            P = np.zeros((S, A, S))
            for row in P.reshape(S * A, S):
                cols = rng.choice(S, k, replace=False)
                row[cols] = rng.random(k) + 0.1
            P /= P.sum(axis=2, keepdims=True)
            r3 = np.where(P > 0, rng.normal(size=P.shape), 0.0)
            v = rng.random(S)
            for amb in sets:
                for label, r in (("r(s,a,s')", r3), ("r(s,a)", rng.normal(size=(S, A)))):
                    built = {}
                    saved = (_convert.PATTERN_MIN_STATES, _convert.PATTERN_SHARE,
                             _convert.PATTERN_SHARE_TRANSITION)  # fmt: skip
                    for path, (least, share) in (("dense", (10**9, 0.0)), ("pattern", (0, 1.0))):
                        _convert.PATTERN_MIN_STATES = least
                        _convert.PATTERN_SHARE = _convert.PATTERN_SHARE_TRANSITION = share
                        built[path] = model(P, r, amb, np.ones(S))
                    (_convert.PATTERN_MIN_STATES, _convert.PATTERN_SHARE,
                     _convert.PATTERN_SHARE_TRANSITION) = saved  # fmt: skip
                    times = {path: [] for path in built}
                    for m in built.values():
                        m.bellman(v)
                    for _ in range(rounds):
                        for path, m in built.items():
                            t0 = time.perf_counter()
                            m.bellman(v)
                            times[path].append(time.perf_counter() - t0)
                    td, tp = (1e3 * float(np.median(times[p])) for p in ("dense", "pattern"))
                    print(f"| {S} | {A} | {k} | {k / S:.3f} | {amb} | {label} | {td:.3f} | "
                          f"{tp:.3f} | {td / tp:.2f}x |", flush=True)  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--solves", type=int, default=3)
    parser.add_argument("--only", default=None, help="comma-separated domains")
    parser.add_argument("--sets", default=",".join(SETS))
    parser.add_argument("--crossover", action="store_true", help="the density threshold")
    args = parser.parse_args()
    sets = args.sets.split(",")
    if args.crossover:
        crossover(sets, args.rounds)
        return
    chosen = None if args.only is None else set(args.only.split(","))
    print(f"# gamma {GAMMA}, budget {BUDGET}, simplex support; median ms; ratio = dense / sparse")
    print("| domain | S | A | entries a row | set | layout swept | sweep, dense path (before) | "
          "sweep dense | sweep sparse | ratio | solve dense | solve sparse | ratio |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, (P, r) in domains().items():
        if chosen is not None and name not in chosen:
            continue
        P, dense_r, Ps, rs = their_format(np.asarray(P, dtype=np.float64), np.asarray(r))
        S, A, _ = P.shape
        per_row = Ps.nnz / (S * A)
        weights = np.random.default_rng(5).choice([0.5, 1.0, 2.0], size=S)
        v = np.random.default_rng(2).random(S)
        pairs = {}
        for amb in sets:
            # Today's dense path of the same input (the pattern switched off), for the record.
            least, _convert.PATTERN_MIN_STATES = _convert.PATTERN_MIN_STATES, 10**9
            before = model(P, dense_r, amb, weights)
            _convert.PATTERN_MIN_STATES = least
            pairs[amb] = (model(P, dense_r, amb, weights), model(Ps, rs, amb, weights), before)
        times = {amb: ([], [], []) for amb in sets}
        for pair in pairs.values():
            for m in pair:
                if m is not None:
                    m.bellman(v)
        for k in range(args.rounds):
            for amb, pair in pairs.items():
                # Dense first in even rounds, sparse first in odd ones.
                both = list(zip(pair, times[amb]))
                for m, out in both[:2][:: 1 - 2 * (k % 2)] + both[2:]:
                    if m is not None:
                        t0 = time.perf_counter()
                        m.bellman(v)
                        out.append(time.perf_counter() - t0)
        for amb, (dense, sparse, _) in pairs.items():
            td = 1e3 * float(np.median(times[amb][0]))
            tb = 1e3 * float(np.median(times[amb][2]))
            sd = median_ms(dense, args.solves)
            layout = "sparse pattern" if "pattern" in repr(dense) else "dense"
            if sparse is None:
                cells = f"{td:.3f} | refused | - | {sd:.1f} | refused | - |"
            else:
                ts = 1e3 * float(np.median(times[amb][1]))
                ss = median_ms(sparse, args.solves)
                cells = (
                    f"{td:.3f} | {ts:.3f} | {td / ts:.2f}x | {sd:.1f} | {ss:.1f} | {sd / ss:.2f}x |"
                )
            print(f"| {name} | {S} | {A} | {per_row:.2f} | {amb} | {layout} | {tb:.3f} | {cells}",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
