"""One model spread over a Ray cluster: :class:`ShardedRCMDP` (``pip install ".[ray]"``).

A shard holds every action's row of a contiguous range of states ``[lo, hi)`` (P's rows over
global state indices, their rewards and budgets); one Ray actor per shard holds it, so that no
machine need hold the whole model. Each sweep puts ``v`` in the object store once; every actor
computes its states' part of the operator (``rcmdp._core.BlockModel``: per row the arithmetic
of the in-process sweep, so a solve assembled from the shards is the in-process solve bit for
bit) and its part of value iteration's certificate, which the driver combines in shard order.

Shards come from a directory written by :meth:`rcmdp.RCMDP.save_shards` (format in
docs/distributed.md) or from a function ``make_shard(lo, hi)`` run on the workers
(:meth:`ShardedRCMDP.from_function`). An actor that dies is restarted by Ray
(``max_restarts``) and rebuilds its shard from its source; its task is retried, so a solve
ends with the same bits. ``solve(checkpoint=path)`` writes ``v`` every ``checkpoint_every``
sweeps (atomically), and ``solve(resume=path)`` continues from it to the uninterrupted
result. Ctrl-C stops a solve between polls of the cluster (every 0.1 s), leaving the actors
usable.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from . import _shards
from ._core import BlockModel
from .results import Solution

#: Value iteration's default cap on sweeps (as the in-process solve's).
DEFAULT_MAX_ITER = 100_000
_POLL = 0.1


def _ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError('rcmdp.distributed needs Ray: pip install ".[ray]"') from None
    return ray


def _rss() -> tuple[int, int]:
    """``(resident, peak resident)`` bytes of this process (0 where /proc is absent)."""
    out = {"VmRSS": 0, "VmHWM": 0}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                key = line.split(":")[0]
                if key in out:
                    out[key] = int(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    return out["VmRSS"], out["VmHWM"]


def user_shard(make_shard, lo: int, hi: int, n_states: int, n_actions: int):
    """``make_shard(lo, hi)``'s dict in the shard file's layout, and its layout
    (``kernel``, ``r_kind``, ``d_kind``, ``budget``, ``weights``, ``bounds``).

    ``make_shard`` returns ``{"P": ..., "r": ..., ...}``: ``P`` a scipy.sparse matrix
    ((hi - lo) * A, S) or a dense array (hi - lo, A, S); ``r`` (and optionally ``d``)
    (hi - lo, A), or per transition: dense (hi - lo, A, S), sparse (nnz,) on P's stored
    entries; optionally ``budget`` (hi - lo, A) (or (hi - lo,) with ``rectangular="s"``),
    ``weights``, ``lower`` and ``upper`` on P's stored entries (or P's dense shape)."""
    got = make_shard(lo, hi)
    if not isinstance(got, dict) or "P" not in got or "r" not in got:
        raise TypeError("make_shard: expected a dict with at least 'P' and 'r'")
    unknown = set(got) - {"P", "r", "d", "budget", "weights", "lower", "upper"}
    if unknown:
        raise TypeError(f"make_shard: unknown key(s) {sorted(unknown)}")
    n, A, S = hi - lo, n_actions, n_states
    P = got["P"]
    out = {"lo": np.int64(lo), "hi": np.int64(hi)}
    if sp.issparse(P):
        P = sp.csr_array(P)
        if P.shape[1] != S:
            raise ValueError(f"make_shard: P has {P.shape[1]} columns, expected S = {S}")
        P.sum_duplicates()
        P.sort_indices()
        out["indptr"] = P.indptr.astype(np.uint64)
        out["indices"] = P.indices.astype(np.uint32)
        out["data"] = P.data.astype(np.float64)
        kernel = "sparse"
    else:
        P = np.asarray(P, dtype=np.float64)
        if P.ndim != 3 or P.shape[2] != S or P.shape[0] != n:
            raise ValueError(f"make_shard: a dense P must be (hi - lo, A, S) = ({n}, {A}, {S}), got {P.shape}")
        out["p"] = P.reshape(-1)
        kernel = "dense"
    layout = {"kernel": kernel, "budget": "array" if "budget" in got else None,
              "weights": "per_transition" if "weights" in got else None,
              "bounds": "lower" in got or "upper" in got}  # fmt: skip
    for name in ("r", "d"):
        layout[name + "_kind"] = None
        if name in got:
            # (hi - lo, A) is one reward a pair; anything else is per transition.
            x = np.asarray(got[name], dtype=np.float64)
            layout[name + "_kind"] = "sa" if x.shape == (n, A) else "transition"
            out[name] = x.reshape(-1)
    if "budget" in got:
        out["budget"] = np.asarray(got["budget"], dtype=np.float64).reshape(-1)
    for name in ("weights", "lower", "upper"):
        if name in got:
            out[name] = np.asarray(got[name], dtype=np.float64).reshape(-1)
    return out, layout


class _ShardActor:
    """One shard on a worker: built (and, after a restart, rebuilt) from its source."""

    def __init__(self, k, lo, hi, source, manifest, glob, threads):
        self.k, self.lo, self.hi, self.threads = k, lo, hi, threads
        self.error, self.model, self.layout = None, None, None
        self.sizes = (0, 0)
        self.rectangular = manifest["rectangular"]
        where = f"shard {k} (states [{lo}, {hi}))"
        try:
            if source[0] == "file":
                arrays = _shards.load_npz(Path(source[1]) / source[2], where)
                if (int(arrays.get("lo", -1)), int(arrays.get("hi", -1))) != (lo, hi):
                    raise ValueError(
                        f"{where}: the file holds states [{arrays.get('lo')}, {arrays.get('hi')}), "
                        "not the manifest's range"
                    )
            else:
                arrays, layout = user_shard(source[1], lo, hi, manifest["n_states"], manifest["n_actions"])
                self.layout = layout
                fields = dict(layout)
                if fields["weights"] is None:
                    fields["weights"] = manifest["weights"]
                if fields["budget"] is None:
                    fields["budget"] = manifest["budget_value"]
                manifest = dict(manifest, **fields)
            shard = _shards.check_shard(k, arrays, manifest, lo, hi)
            args = _shards.block_args(shard, manifest, glob, lo, hi)
            self.model = BlockModel(**args)
            padded = sum(x.nbytes for x in args.values() if isinstance(x, np.ndarray))
            self.sizes = (sum(x.nbytes for x in shard.values()), padded)
        except (ValueError, TypeError, OverflowError) as exc:
            msg = str(exc)
            self.error = msg if msg.startswith(f"shard {k} ") else f"{where}: {msg}"

    def info(self):
        return {"error": self.error, "pid": os.getpid(), "layout": self.layout,
                "shard_bytes": self.sizes[0], "padded_bytes": self.sizes[1], "rss": _rss()}  # fmt: skip

    def _bracket(self, v, tv):
        vb = v[self.lo : self.hi]
        diff = tv - vb
        scale = max(float(np.max(np.abs(vb))), float(np.max(np.abs(tv))))
        return tv, float(np.min(diff)), float(np.max(diff)), scale

    def step(self, v, w_r, w_d):
        """``(T v)`` on the shard's states and its part of the bracket: ``(tv, min(tv - v),
        max(tv - v), max(|v|, |tv|))`` over them."""
        tv, _, _ = self.model.bellman(v, w_r, w_d, self.threads)
        return self._bracket(v, tv)

    def evaluation_step(self, v, policy, w_r, w_d):
        return self._bracket(v, self.model.evaluation(v, policy, w_r, w_d, self.threads))

    def bellman(self, v, w_r, w_d):
        return self.model.bellman(v, w_r, w_d, self.threads)

    def q(self, v, w_r, w_d):
        return self.model.q(v, w_r, w_d, self.threads)

    def worst_case(self, v, w_r, w_d, policy):
        k = self.model.worst_case(v, w_r, w_d, self.threads, policy)
        answered = None
        if self.rectangular == "s" and policy is None:
            answered = self.model.q(v, w_r, w_d, self.threads)[1]
        return k, answered

    def policy_kernel(self, v, policy, w_r, w_d):
        return self.model.policy_kernel(v, policy, w_r, w_d, self.threads)


def _hint_task(make_shard, lo, hi, rows, n_states, n_actions):
    """The rows ``rows`` (global) of a dense shard, with their budgets (None if sparse)."""
    arrays, layout = user_shard(make_shard, lo, hi, n_states, n_actions)
    if layout["kernel"] != "dense":
        return None
    p = arrays["p"].reshape(-1, n_states)
    local = np.asarray(rows) - lo * n_actions
    psi = arrays["budget"][local] if "budget" in arrays else None
    return p[local], psi


def _certificate(gamma, lo, hi, scale):
    """The core's MacQueen bracket (``solve::certificate``) from the combined extremes of
    ``T v - v`` and the scale ``max(|v|, |T v|)``: ``(bound, shift, at_floor)``."""
    k = gamma / (1.0 - gamma)
    floor = 4.0 * np.finfo(np.float64).eps * scale / (1.0 - gamma)
    spread = k * 0.5 * (hi - lo)
    return spread + floor, k * 0.5 * (hi + lo), spread <= floor


def _ranges_of(bounds, n_states):
    """``bounds``: a number of shards, boundaries ``[0, b1, ..., S]`` or ``[(lo, hi), ...]``."""
    if isinstance(bounds, (int, np.integer)) and not isinstance(bounds, bool):
        return _shards.shard_ranges(n_states, n_shards=int(bounds))
    items = list(bounds)
    if items and all(isinstance(b, (int, np.integer)) for b in items):
        if len(items) < 2 or items[0] != 0 or items[-1] != n_states:
            raise ValueError(f"bounds: boundaries must run from 0 to S = {n_states}, got {items}")
        items = list(zip(items[:-1], items[1:]))
    return _shards.shard_ranges(n_states, ranges=items)


class ShardedRCMDP:
    """A model whose shards live in Ray actors, one per shard, on the current Ray cluster
    (``ray.init()`` is called if Ray is not initialised: a local cluster, or the one that
    ``RAY_ADDRESS`` names).

    ``ShardedRCMDP(directory)`` opens the shards that ``RCMDP.save_shards(directory, n)``
    wrote (the directory must be readable by every node: shared storage on a real cluster);
    :meth:`from_function` builds them on the workers. ``actors`` lists the shard actors in
    shard order. ``max_restarts``: how often Ray restarts a dead actor (and retries its task);
    ``actor_options``: further ``ray.remote`` options of the actors (resources, scheduling;
    by default ``scheduling_strategy="SPREAD"``); ``threads``: each actor's thread count
    (results do not depend on it); ``timeout``: seconds any one wait on the cluster may take
    (TimeoutError after it). Every shard is checked before any sweep: ranges that overlap or
    leave states out, a disagreeing number of actions, a state index ``>= S``, rows that are
    not distributions, a missing or corrupt file give a ValueError naming the shard (and row).

    Supported: every ambiguity set, both supports, ``rectangular="sa"`` and ``"s"``, one
    constraint reward ``d`` at most; ``solve`` runs value iteration (``method="vi"``).
    """

    def __init__(self, directory, *, threads=None, max_restarts=4, actor_options=None,
                 timeout=600.0):  # fmt: skip
        manifest, glob = _shards.read_manifest(directory)
        ranges = [(e["lo"], e["hi"]) for e in manifest["shards"]]
        _shards.check_ranges(ranges, manifest["n_states"])
        root = str(Path(directory).resolve())
        sources = [("file", root, e["file"]) for e in manifest["shards"]]
        self._start(manifest, glob, ranges, sources, threads, max_restarts, actor_options,
                    timeout)  # fmt: skip

    @classmethod
    def from_function(
        cls, make_shard, n_states, n_actions, bounds, gamma, *, budget=0.0, support="simplex",
        ambiguity="l1", rectangular="sa", p0=None, beta=0.0, weights=None, shaping_r=None,
        shaping_d=None, threads=None, max_restarts=4, actor_options=None, timeout=600.0,
    ) -> ShardedRCMDP:  # fmt: skip
        """Shards built by ``make_shard(lo, hi)`` on the workers (see :func:`user_shard` for
        what it returns), for the ranges ``bounds`` (a number of shards, boundaries
        ``[0, ..., S]`` or ``[(lo, hi), ...]``); the options as :class:`rcmdp.RCMDP`'s
        (``budget`` a float: each shard may give its own ``"budget"`` array instead;
        ``weights`` (S,) per next state, or per shard on P's entries). With ``ambiguity="kl"``
        the shards holding the eight rows that a dense KL sweep samples are also built once
        in a task, to read those rows."""
        self = cls.__new__(cls)
        S, A = int(n_states), int(n_actions)
        if S < 1 or A < 1:
            raise ValueError("n_states, n_actions: expected at least one state and one action")
        ranges = _ranges_of(bounds, S)
        gamma = float(gamma)
        p0 = np.full(S, 1.0 / S) if p0 is None else np.asarray(p0, dtype=np.float64)
        if p0.shape != (S,) or np.any(p0 < 0) or abs(p0.sum() - 1.0) > 1e-9:
            raise ValueError(f"p0: expected a distribution of shape ({S},)")
        manifest = {
            "n_states": S, "n_actions": A, "gamma": gamma, "support": support,
            "ambiguity": ambiguity, "rectangular": rectangular, "beta": float(beta),
            "budget_value": float(budget),
            "weights": None if weights is None else "per_next_state",
            "shaping_r": None if shaping_r is None else float(shaping_r[1]),
            "shaping_d": None if shaping_d is None else float(shaping_d[1]),
        }  # fmt: skip
        glob = {"p0": p0}
        if weights is not None:
            glob["weights"] = np.ascontiguousarray(weights, dtype=np.float64)
        for name, sh in (("r", shaping_r), ("d", shaping_d)):
            if sh is not None:
                glob["phi_" + name] = np.ascontiguousarray(sh[0], dtype=np.float64)
        ray = _ray()
        if not ray.is_initialized():
            ray.init()
        if ambiguity == "kl":
            rows = _shards.hint_rows(S * A)
            task = ray.remote(_hint_task)
            owners = {}
            for row in rows:
                k = next(i for i, (lo, hi) in enumerate(ranges) if lo * A <= row < hi * A)
                owners.setdefault(k, []).append(int(row))
            refs = {k: task.remote(make_shard, *ranges[k], owners[k], S, A) for k in owners}
            got = {k: ray.get(ref, timeout=timeout) for k, ref in refs.items()}
            if all(g is not None for g in got.values()):
                hint_p = np.zeros((rows.size, S))
                hint_budget = np.full(rows.size, float(budget))
                for k, (p, psi) in got.items():
                    for j, row in enumerate(owners[k]):
                        at = int(np.flatnonzero(rows == row)[0])
                        hint_p[at] = p[j]
                        if psi is not None:
                            hint_budget[at] = psi[j]
                glob.update(hint_rows=rows, hint_p=hint_p, hint_budget=hint_budget)
        sources = [("function", make_shard)] * len(ranges)
        self._start(manifest, glob, ranges, sources, threads, max_restarts, actor_options,
                    timeout)  # fmt: skip
        return self

    def _start(self, manifest, glob, ranges, sources, threads, max_restarts, actor_options,
               timeout):  # fmt: skip
        ray = _ray()
        if not ray.is_initialized():
            ray.init()
        self._ray = ray
        self.n_states, self.n_actions = manifest["n_states"], manifest["n_actions"]
        self.gamma = float(manifest["gamma"])
        self.rectangular = manifest["rectangular"]
        self.ranges = [(int(lo), int(hi)) for lo, hi in ranges]
        self.timeout = float(timeout)
        self.p0 = np.asarray(glob["p0"], dtype=np.float64)
        self.beta = manifest["beta"]
        self._manifest = manifest
        options = {"max_restarts": max_restarts, "max_task_retries": max_restarts,
                   "scheduling_strategy": "SPREAD"}  # fmt: skip
        options.update(actor_options or {})
        actor = ray.remote(_ShardActor).options(**options)
        # Held for the actors' lifetime: a restarted actor reads its arguments again.
        self._glob_ref = ray.put(glob)
        self.actors = [
            actor.remote(k, lo, hi, src, manifest, self._glob_ref, threads)
            for k, ((lo, hi), src) in enumerate(zip(self.ranges, sources))
        ]
        infos = self._wait([a.info.remote() for a in self.actors])
        errors = [i["error"] for i in infos if i["error"] is not None]
        if errors:
            self.close()
            raise ValueError(errors[0])
        layouts = [i["layout"] for i in infos]
        if layouts[0] is not None:
            for k, layout in enumerate(layouts):
                if layout != layouts[0]:
                    self.close()
                    diff = sorted(key for key in layout if layout[key] != layouts[0][key])
                    raise ValueError(
                        f"shard {k} (states [{self.ranges[k][0]}, {self.ranges[k][1]})): "
                        f"its {diff} disagree with shard 0's ({layout} vs {layouts[0]})"
                    )
            self.has_constraint = layouts[0]["d_kind"] is not None
            self.kernel = layouts[0]["kernel"]
        else:
            self.has_constraint = manifest["d_kind"] is not None
            self.kernel = manifest["kernel"]
        self.bytes_moved = 0

    def close(self) -> None:
        """Kills the shard actors (the cluster stays up)."""
        for a in getattr(self, "actors", []):
            self._ray.kill(a, no_restart=True)
        self.actors = []

    def info(self) -> list[dict]:
        """Each actor's ``pid``, ``shard_bytes`` (its shard's arrays), ``padded_bytes`` (the
        arrays it holds, in the whole model's layout) and ``rss`` (resident and peak bytes)."""
        return self._wait([a.info.remote() for a in self.actors])

    # -- the cluster -----------------------------------------------------------------------
    def _wait(self, refs):
        """The values of ``refs`` in order, polling so that Ctrl-C is seen within ``_POLL``."""
        ray = self._ray
        deadline = time.monotonic() + self.timeout
        pending = list(refs)
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"the shard actors did not answer within {self.timeout} s")
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=min(_POLL, left))
        try:
            return ray.get(list(refs), timeout=self.timeout)
        except ray.exceptions.RayActorError as exc:
            raise RuntimeError(f"a shard actor died beyond its restarts: {exc}") from None

    def _call(self, method, *args):
        return self._wait([getattr(a, method).remote(*args) for a in self.actors])

    def _put(self, x):
        self.bytes_moved += x.nbytes
        return self._ray.put(x)

    def _weights(self, lam, reward):
        lam = float(lam)
        if not np.isfinite(lam):
            raise ValueError(f"lam: expected a finite number, got {lam}")
        if reward == "r":
            return 1.0, 0.0
        if reward == "d":
            if not self.has_constraint:
                raise ValueError("reward: 'd' needs a model with a constraint reward d")
            return 0.0, 1.0
        if reward != "lagrangian":
            raise ValueError(f"reward: expected 'lagrangian', 'r' or 'd', got {reward!r}")
        if lam != 0.0 and not self.has_constraint:
            raise ValueError("lam: a nonzero lam needs a model with a constraint reward d")
        return 1.0, lam

    def _value(self, v):
        v = np.ascontiguousarray(v, dtype=np.float64)
        if v.shape != (self.n_states,):
            raise ValueError(f"v: expected shape ({self.n_states},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("v: entries must be finite")
        return v

    def _policy(self, policy):
        S, A = self.n_states, self.n_actions
        pol = np.asarray(policy)
        if pol.ndim == 1:
            if not np.issubdtype(pol.dtype, np.integer):
                raise TypeError(f"policy: a 1-D policy must hold integer actions, got {pol.dtype}")
            if pol.shape != (S,) or np.any((pol < 0) | (pol >= A)):
                raise ValueError(f"policy: expected ({S},) actions in 0..{A - 1}")
            return np.ascontiguousarray(pol, dtype=np.uint32)
        if pol.shape != (S, A):
            raise ValueError(f"policy: expected ({S},) actions or ({S}, {A}) probabilities")
        pi = np.ascontiguousarray(pol, dtype=np.float64)
        if not np.all(np.isfinite(pi)) or np.any(pi < 0) or np.any(np.abs(pi.sum(1) - 1) > 1e-9):
            raise ValueError("policy: each row must be a distribution over actions")
        return pi.reshape(-1)

    def _check_solve(self, tol, max_iter):
        if not (np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol: expected a finite number > 0, got {tol}")
        if self.gamma >= 1.0:
            raise ValueError("gamma: infinite-horizon solves and evaluations need gamma < 1")
        if max_iter is None:
            return DEFAULT_MAX_ITER
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
            raise ValueError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
        return int(max_iter)

    def _iterate(self, method, extra, w, tol, max_iter, checkpoint, every, resume, callback):
        """Certified iteration of the operator ``method`` (the core's value iteration)."""
        S, gamma = self.n_states, self.gamma
        v, start = np.zeros(S), 1
        stamp = {"S": S, "gamma": gamma, "w": list(w), "method": method}
        if resume is not None:
            v, done = _read_checkpoint(resume, stamp)
            start = done + 1
        if start > max_iter:
            raise ValueError(f"resume: the checkpoint is past max_iter = {max_iter}")
        for it in range(start, max_iter + 1):
            ref = self._put(v)  # once per sweep; every actor reads the same object
            parts = self._call(method, ref, *extra, *w)
            tv = np.concatenate([p[0] for p in parts])
            self.bytes_moved += tv.nbytes
            lo = min(p[1] for p in parts)
            hi = max(p[2] for p in parts)
            scale = max(p[3] for p in parts)
            bound, shift, at_floor = _certificate(gamma, lo, hi, scale)
            v = tv
            if bound <= tol or at_floor or it == max_iter:
                return v + shift, it, bound, bound <= tol
            if checkpoint is not None and it % every == 0:
                _write_checkpoint(checkpoint, v, it, stamp)
            if callback is not None:
                callback(it, bound)
        raise AssertionError("unreachable: max_iter >= 1")  # pragma: no cover

    # -- the operators -----------------------------------------------------------------------
    def solve(self, lam=0.0, tol=1e-8, method="vi", max_iter=None, reward="lagrangian", *,
              checkpoint=None, checkpoint_every=10, resume=None, callback=None) -> Solution:  # fmt: skip
        """:meth:`rcmdp.RCMDP.solve` by value iteration over the shards: the same
        :class:`rcmdp.Solution`, bit for bit (values, policy, q, iterations, residual).

        ``checkpoint=path`` writes ``v`` every ``checkpoint_every`` sweeps (atomically);
        ``resume=path`` continues from such a file (same model, reward and lam) to the result
        of an uninterrupted solve. ``callback(iteration, bound)`` runs after each sweep."""
        if method != "vi":
            raise ValueError(f"method: the distributed solve runs value iteration ('vi'), got {method!r}")
        max_iter = self._check_solve(tol, max_iter)
        every = int(checkpoint_every)
        if every < 1:
            raise ValueError(f"checkpoint_every: expected an integer >= 1, got {checkpoint_every}")
        w = self._weights(lam, reward)
        v, it, bound, converged = self._iterate(
            "step", (), w, float(tol), max_iter, checkpoint, every, resume, callback
        )
        q, pi = self._q(v, w)
        S, A = self.n_states, self.n_actions
        if self.rectangular == "s":
            if pi is None:
                pi = np.zeros((S, A))
                pi[np.arange(S), np.argmax(q.reshape(S, A), axis=1)] = 1.0
            policy = pi.reshape(S, A)
        else:
            policy = np.argmax(q.reshape(S, A), axis=1).astype(np.int64)
        return Solution(v=v, policy=policy, q=q.reshape(S, A), iterations=int(it),
                        residual=float(bound), converged=bool(converged))  # fmt: skip

    def _q(self, v, w):
        parts = self._call("q", self._put(v), *w)
        q = np.concatenate([p[0] for p in parts])
        pi = None if parts[0][1] is None else np.concatenate([p[1] for p in parts])
        return q, pi

    def q(self, v, lam=0.0, reward="lagrangian") -> np.ndarray:
        """:meth:`rcmdp.RCMDP.q` over the shards, (S, A)."""
        q, _ = self._q(self._value(v), self._weights(lam, reward))
        return q.reshape(self.n_states, self.n_actions)

    def bellman(self, v, lam=0.0, reward="lagrangian"):
        """:meth:`rcmdp.RCMDP.bellman` over the shards: ``(T v, greedy policy)``, both (S,)."""
        parts = self._call("bellman", self._put(self._value(v)), *self._weights(lam, reward))
        tv = np.concatenate([p[0] for p in parts])
        policy = np.concatenate([p[1] for p in parts]).astype(np.int64)
        return tv, policy

    def worst_case(self, v, lam=0.0, reward="lagrangian", policy=None):
        """:meth:`rcmdp.RCMDP.worst_case` over the shards, each its rows: (S, A, S) for dense
        shards, else an (S*A, S) CSR array; s-rectangular models ``(kernel, policy)``."""
        S, A = self.n_states, self.n_actions
        pi = None
        if policy is not None:
            if self.rectangular != "s":
                raise ValueError("policy: only s-rectangular models answer a policy")
            pi = self._policy(policy)
            if pi.dtype == np.uint32:
                onehot = np.zeros((S, A))
                onehot[np.arange(S), pi] = 1.0
                pi = onehot.reshape(-1)
            pi = self._put(pi)
        parts = self._call("worst_case", self._put(self._value(v)), *self._weights(lam, reward), pi)
        blocks = [sp.csr_array((d, i.astype(np.int64), p.astype(np.int64)),
                               shape=(p.size - 1, S)) for (p, i, d), _ in parts]  # fmt: skip
        kernel = sp.vstack(blocks, format="csr")
        kernel = sp.csr_array(kernel)
        if self.kernel == "dense":
            kernel = kernel.toarray().reshape(S, A, S)
        if self.rectangular != "s":
            return kernel
        answered = policy if policy is not None else np.concatenate([a for _, a in parts])
        if policy is None:
            answered = answered.reshape(S, A)
        return kernel, answered

    def evaluate(self, policy, lam=0.0, reward="lagrangian", tol=1e-10, max_iter=None) -> np.ndarray:
        """Robust value (S,) of ``policy`` ((S,) actions or (S, A) probabilities), certified to
        ``tol`` in the sup norm by value iteration on the robust evaluation operator
        ``T_pi`` over the shards (monotone and shift-equivariant, so the core's MacQueen
        bracket applies). The in-process :meth:`rcmdp.RCMDP.evaluate` reaches the same value
        by policy iteration for nature: the two agree within their tolerances, not bit for
        bit. RuntimeError when ``max_iter`` sweeps do not reach ``tol``."""
        max_iter = self._check_solve(tol, max_iter)
        pol = self._put(self._policy(policy))
        v, it, bound, converged = self._iterate(
            "evaluation_step", (pol,), self._weights(lam, reward), float(tol), max_iter,
            None, 1, None, None,
        )  # fmt: skip
        if not converged:
            raise RuntimeError(f"evaluate: did not reach tol={tol} in {it} sweeps (bound {bound:.3g})")
        return v

    def robust_return(self, policy, lam=0.0, reward="lagrangian", **kwargs) -> float:
        """``p0 @ evaluate(policy, ...)``: the robust return."""
        return float(self.p0 @ self.evaluate(policy, lam=lam, reward=reward, **kwargs))

    def policy_kernel(self, v, policy, lam=0.0, reward="lagrangian"):
        """The policy's worst-case kernel against ``v`` ((S, S) CSR, each shard its rows) and
        ``T_pi v`` (S,): the products of a policy evaluation."""
        S = self.n_states
        pol = self._put(self._policy(policy))
        parts = self._call("policy_kernel", self._put(self._value(v)), pol, *self._weights(lam, reward))
        blocks = [sp.csr_array((d, i.astype(np.int64), p.astype(np.int64)), shape=(p.size - 1, S))
                  for p, i, d, _ in parts]  # fmt: skip
        return sp.csr_array(sp.vstack(blocks, format="csr")), np.concatenate([x[3] for x in parts])


def _write_checkpoint(path, v, iteration, stamp) -> None:
    """``v`` after ``iteration`` sweeps, written to a temporary file then renamed over ``path``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, v=v, iteration=np.int64(iteration), S=np.int64(stamp["S"]),
                 gamma=np.float64(stamp["gamma"]), w=np.array(stamp["w"]),
                 method=np.array(stamp["method"]))  # fmt: skip
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _read_checkpoint(path, stamp):
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            got = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"resume: cannot read checkpoint {path} ({exc})") from None
    want = {"S": stamp["S"], "gamma": stamp["gamma"], "w": stamp["w"], "method": stamp["method"]}
    for key, value in want.items():
        if key not in got or not np.array_equal(got[key], np.asarray(value)):
            raise ValueError(
                f"resume: checkpoint {path} is for another solve ({key} differs: "
                f"{got.get(key)} vs {value})"
            )
    return np.ascontiguousarray(got["v"], dtype=np.float64), int(got["iteration"])
