"""Policy-optimisation benchmarks (issue: policy optimisation), side by side in one run.

Sections (``--only NAME``):

* ``sampling``: episode sampling throughput on a sparse S = 10^4 model (navigation 100 x 100,
  random softmax policy), rcmdp's Rust sampler at 1 and 2 threads against two numpy samplers
  written here: a vectorised one (all episodes advance together, rows by ``searchsorted`` in
  a global cumulative sum: the strongest plain-numpy design we know) and a per-step loop
  (``Generator.choice`` per draw, what a first implementation does).
* ``rcpg``: one RCPG iteration (Algorithm 1) with 256 episodes of 200 steps on S = 10^4, split
  into its parts (robust evaluation, worst-case kernel, sampler build, sampling, gradient and
  updates in numpy); the "Python share" is the time not spent inside Rust calls.
* ``exact``: the Rust part of one iteration of ``rcmdp.train(model, "rcpg")`` with its default
  exact gradients on the same model: ``model.policy_gradient`` of ``r`` and of ``d``, each on
  its own worst case (``worst_case="separate"``), median of 7.

Usage: ``python benches/bench_train.py [--only sampling|rcpg|exact] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import rcmdp
from rcmdp.algorithms.rcpg import discounted_returns, monte_carlo_gradient
from rcmdp.domains import navigation
from rcmdp.policy import softmax
from rcmdp.sampler import Sampler


def best_of(fn, repeat=5):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


class NumpyVectorSampler:
    """All episodes step together; next states by searchsorted in the global cumulative sum."""

    def __init__(self, csr, pi):
        self.indptr, self.indices = csr.indptr, csr.indices
        self.cum = np.cumsum(csr.data)
        self.base = np.concatenate([[0.0], self.cum])[csr.indptr[:-1]]
        self.total = self.cum[csr.indptr[1:] - 1] - self.base
        self.pi_cum = np.cumsum(pi, axis=1)
        self.n_actions = pi.shape[1]

    def episodes(self, p0, horizon, n, rng):
        s = rng.choice(len(p0), size=n, p=p0)
        states = np.empty((n, horizon + 1), dtype=np.int64)
        states[:, 0] = s
        for t in range(horizon):
            u = rng.random(n)
            a = np.minimum((self.pi_cum[s] < u[:, None]).sum(axis=1), self.n_actions - 1)
            row = s * self.n_actions + a
            target = self.base[row] + rng.random(n) * self.total[row]
            k = np.searchsorted(self.cum, target, side="right")
            k = np.minimum(k, self.indptr[row + 1] - 1)
            s = self.indices[k]
            states[:, t + 1] = s
        return states


def numpy_loop_sampler(csr, pi, p0, horizon, n, rng):
    """One ``Generator.choice`` per draw: the first implementation most people write."""
    A = pi.shape[1]
    states = np.empty((n, horizon + 1), dtype=np.int64)
    for i in range(n):
        s = rng.choice(len(p0), p=p0)
        states[i, 0] = s
        for t in range(horizon):
            a = rng.choice(A, p=pi[s])
            row = s * A + a
            lo, hi = csr.indptr[row], csr.indptr[row + 1]
            s = csr.indices[lo + rng.choice(hi - lo, p=csr.data[lo:hi])]
            states[i, t + 1] = s
    return states


def bench_sampling(results):
    model = navigation(n=100, budget=0.0, seed=0)
    rng = np.random.default_rng(0)
    pi = softmax(rng.normal(size=(model.n_states, model.n_actions)))
    sampler = Sampler(model)
    n, horizon = 4096, 500
    row = {"S": model.n_states, "episodes": n, "horizon": horizon}
    for threads in (1, 2):
        t, ep = best_of(lambda th=threads: sampler.episodes(pi, horizon, n, seed=1, threads=th))
        steps = int(ep.lengths.sum())
        row[f"rcmdp_{threads}t_steps_per_s"] = steps / t
    vec = NumpyVectorSampler(model.P, pi)
    t, _ = best_of(lambda: vec.episodes(model.p0, horizon, n, np.random.default_rng(1)), 3)
    row["numpy_vectorised_steps_per_s"] = n * horizon / t
    n_loop, h_loop = 20, 500
    t, _ = best_of(
        lambda: numpy_loop_sampler(model.P, pi, model.p0, h_loop, n_loop, np.random.default_rng(1)),
        3,
    )
    row["numpy_loop_steps_per_s"] = n_loop * h_loop / t
    best = max(row["rcmdp_1t_steps_per_s"], row["rcmdp_2t_steps_per_s"])
    row["ratio_vs_vectorised"] = best / row["numpy_vectorised_steps_per_s"]
    row["ratio_vs_loop"] = best / row["numpy_loop_steps_per_s"]
    row["thread_speedup"] = row["rcmdp_2t_steps_per_s"] / row["rcmdp_1t_steps_per_s"]
    print(
        f"sampling S={model.n_states}: rcmdp 1 thread {row['rcmdp_1t_steps_per_s']:.3g} steps/s, "
        f"2 threads {row['rcmdp_2t_steps_per_s']:.3g} ({row['thread_speedup']:.2f}x); "
        f"numpy vectorised {row['numpy_vectorised_steps_per_s']:.3g} "
        f"({row['ratio_vs_vectorised']:.1f}x slower than rcmdp); numpy loop "
        f"{row['numpy_loop_steps_per_s']:.3g} ({row['ratio_vs_loop']:.0f}x slower)"
    )
    results["sampling"] = row


class Timer:
    def __init__(self):
        self.parts = {}

    def __call__(self, name, fn):
        t0 = time.perf_counter()
        out = fn()
        self.parts[name] = self.parts.get(name, 0.0) + time.perf_counter() - t0
        return out


def rcpg_iteration(model, theta, lam, seed, timer, v_prev, episodes=256, horizon=200):
    """The body of rcmdp.algorithms.rcpg's loop (worst_case="lagrangian", MC gradient), with the
    evaluation warm-started from the previous iteration's value as rcpg does."""
    pi = timer("softmax (numpy)", lambda: softmax(theta))
    v_hat = timer(
        "robust evaluation (Rust)", lambda: model.evaluate(pi, lam=lam, tol=1e-8, start=v_prev)
    )
    kernel = timer("worst-case kernel (Rust)", lambda: model.worst_case(v_hat, lam=lam))
    sampler = timer("sampler build (Rust)", lambda: Sampler(model, kernel))
    batch = timer("episodes (Rust)", lambda: sampler.episodes(pi, horizon, episodes, seed=seed))

    def update():
        g_d = float(discounted_returns(batch.constraint, model.gamma).mean())
        x = batch.rewards + lam * batch.constraint
        grad = monte_carlo_gradient(pi, model.gamma, x, batch)
        return theta + 0.1 * grad, float(np.clip(lam - 0.01 * (g_d - model.beta), 0, 100))

    return (*timer("gradient and updates (numpy)", update), v_hat)


def bench_rcpg(results):
    model = navigation(n=100, budget=0.2, seed=0).replace(beta=-5.0)
    rng = np.random.default_rng(0)
    theta, lam = rng.normal(size=(model.n_states, model.n_actions)), 0.5
    theta, lam, v = rcpg_iteration(model, theta, lam, 0, Timer(), None)  # warm-up, cold start
    timer = Timer()
    n_it = 5
    t0 = time.perf_counter()
    for k in range(n_it):
        theta, lam, v = rcpg_iteration(model, theta, lam, k, timer, v)
    per_iter = (time.perf_counter() - t0) / n_it
    parts = {k: v / n_it for k, v in timer.parts.items()}
    python = sum(v for k, v in parts.items() if "numpy" in k) + per_iter - sum(parts.values())
    t1 = time.perf_counter()
    rcmdp.train(model, "rcpg", iterations=n_it, seed=0, episodes=256, horizon=200,
                record_every=10**9, progress=False)  # fmt: skip
    train_per_iter = (time.perf_counter() - t1) / n_it  # includes the one final record
    row = {"S": model.n_states, "per_iteration_s": per_iter, "python_share_s": python,
           "train_per_iteration_s": train_per_iter, **parts}  # fmt: skip
    print(f"rcpg iteration S={model.n_states}, 256 x 200 steps: {per_iter * 1e3:.1f} ms "
          f"(Python share {python * 1e3:.1f} ms; rcmdp.train: {train_per_iter * 1e3:.1f} ms/it "
          f"including one exact record)")  # fmt: skip
    for k, v in parts.items():
        print(f"   {k:<32}{v * 1e3:8.2f} ms")
    results["rcpg"] = row


def bench_exact(results, repeat=7):
    model = navigation(n=100, budget=0.2, seed=0).replace(beta=-5.0)
    pi = softmax(np.random.default_rng(0).normal(size=(model.n_states, model.n_actions)))
    row = {"S": model.n_states}
    for part in ("r", "d"):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            model.policy_gradient(pi, reward=part, tol=1e-8)  # rcpg's VALUE_TOL
            times.append(time.perf_counter() - t0)
        row[f"policy_gradient_{part}_s"] = float(np.median(times))
        print(f"exact rcpg part {part!r} S={model.n_states}: policy_gradient "
              f"{row[f'policy_gradient_{part}_s'] * 1e3:.1f} ms (median of {repeat})")  # fmt: skip
    results["exact"] = row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["sampling", "rcpg", "exact"])
    ap.add_argument("--json")
    args = ap.parse_args()
    results = {"threads_available": rcmdp.get_num_threads()}
    if args.only in (None, "sampling"):
        bench_sampling(results)
    if args.only in (None, "rcpg"):
        bench_rcpg(results)
    if args.only in (None, "exact"):
        bench_exact(results)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
