"""The search over the multiplier(s) of ``r + lam . d``: exact robust solves, every
candidate's deterministic policy evaluated exactly; for one constraint, the parametric walk
to the mixture at the multiplier where the policy switches (the nominal LP optimum)."""

from __future__ import annotations

import numpy as np

from .certify import (
    CERT_TOL,
    as_probabilities,
    betas,
    constraint_keys,
    is_feasible,
    lam_arg,
    robust_values,
)


def tie_point(model, policy: np.ndarray, lam: float):
    """K = 1: where ``policy``, optimal for ``r + lam d``, stops being optimal as the
    multiplier falls (parametric programming on ``lam``): its advantages are linear in the
    multiplier, ``gain_r + lam' (-loss_d)``, so the first pair to tie is the one with the
    largest ``lam_tie = gain_r / loss_d`` at most ``lam``. Returns ``(flat pair, lam_tie)``, or
    None when no pair trades ``d`` for ``r``."""
    s = np.arange(model.n_states)
    key = constraint_keys(model)[0]
    qr = model.q(model.evaluate(policy, reward="r", tol=CERT_TOL), reward="r")
    qd = model.q(model.evaluate(policy, reward=key, tol=CERT_TOL), reward=key)
    gain_r = qr - qr[s, policy][:, None]
    loss_d = qd[s, policy][:, None] - qd
    scale = max(float(np.abs(qr).max()), float(np.abs(qd).max()), 1.0) * 1e-12
    usable = (gain_r > scale) & (loss_d > scale)
    lam_tie = np.where(usable, gain_r / np.where(usable, loss_d, 1.0), -np.inf)
    lam_tie[lam_tie > lam * (1.0 + 1e-6)] = -np.inf
    best = int(np.argmax(lam_tie))
    return (best, float(lam_tie.flat[best])) if np.isfinite(lam_tie.flat[best]) else None


def mixed(model, policy: np.ndarray, s: int, a: int, q: float) -> np.ndarray:
    """``policy`` (S,) as probabilities, with action ``a`` taken with probability ``q`` in
    state ``s``."""
    pi = as_probabilities(model, policy).copy()
    pi[s, policy[s]] = 1.0 - q
    pi[s, a] += q
    return pi


def mixing_weight(model, policy, s: int, a: int, beta: float) -> float:
    """The ``q`` at which the policy mixing ``a`` into state ``s`` meets ``rho(d) = beta``.
    Mixing in one state is a rank-one change of ``I - gamma P_pi``, so ``rho(d)`` is a
    linear-fractional function ``(d0 + b q) / (1 + c q)`` of ``q``: three evaluations fix it."""
    key = constraint_keys(model)[0]
    d0, dh, d1 = (float(model.robust_return(mixed(model, policy, s, a, q), reward=key,
                                            tol=CERT_TOL)) for q in (0.0, 0.5, 1.0))  # fmt: skip
    c = (2.0 * dh - d0 - d1) / (d1 - dh)
    b = d1 * (1.0 + c) - d0
    return float(np.clip((beta - d0) / (b - beta * c), 0.0, 1.0))


def parametric_optimum(model, cands, threads=None, max_steps: int = 64):
    """K = 1, without an LP factorisation: the optimum of Altman's LP mixes, in one state, two
    deterministic policies that are both optimal for ``r + lam* d`` (Altman 1999; Beutler &
    Ross 1985). From the search's best feasible policy (optimal for ``r + lam d``) the walk
    lowers the multiplier to each tie point, switching the tying pair while the switched
    policy stays feasible; at the first switch that breaks the constraint, the two policies
    are mixed in that state to meet it exactly. Returns ``(policy (S, A), [lam])``, or None
    when the walk does not close in ``max_steps``."""
    _, policy, lam = cands.best
    lam = float(lam[0])
    if lam == 0.0:  # the reward-optimal policy is feasible: the constraint does not bind
        return as_probabilities(model, policy), np.zeros(1)
    key, beta = constraint_keys(model)[0], float(betas(model)[0])
    policy = np.asarray(policy, dtype=np.int64)
    for _ in range(max_steps):
        tie = tie_point(model, policy, lam)
        if tie is None:
            return None
        (s, a), lam = divmod(tie[0], model.n_actions), tie[1]
        switched = policy.copy()
        switched[s] = a
        if float(model.robust_return(switched, reward=key, tol=CERT_TOL)) >= beta:
            policy = switched  # still feasible and better in r: walk on
            continue
        return mixed(model, policy, s, a, mixing_weight(model, policy, s, a, beta)), np.array([lam])
    return None


# -- method="lagrangian": multiplier search with exact robust solves ----------------------------


class _Candidates:
    """Every deterministic policy met in the search, evaluated exactly (each function on its
    own worst case); keeps the best feasible one."""

    def __init__(self, model, threads):
        self.model, self.threads = model, threads
        self.beta = betas(model)
        self.seen: dict[bytes, tuple] = {}
        self.policies: list[np.ndarray] = []  # every distinct policy, in the order met
        self.best = None  # (value, policy, lam)
        self.least_violating = None  # (violation, constraints)
        self.bounds: dict[float, float] = {}  # K = 1: lam -> U(lam), the weak-duality bound
        self.upper = (np.inf, None)  # the smallest U(lam) met, and its lam (K,)

    def _record_bound(self, lam: np.ndarray, v: np.ndarray, tol: float) -> float:
        """``U(lam)`` from the solve of ``r + lam . d`` (``v`` to ``tol``): a valid upper bound
        on the constrained optimum (:func:`dual_bound`)."""
        bound = float(self.model.p0 @ v) + tol - float(lam @ self.beta)
        if lam.size == 1:
            self.bounds[float(lam[0])] = bound
        if bound < self.upper[0]:
            self.upper = (bound, lam.copy())
        return bound

    def bound_at(self, lam: float) -> float:
        """K = 1: ``U(lam)`` by one more exact solve (its policy joins the candidates)."""
        lam = np.array([lam])
        self.add(lam)
        return self.bounds[float(lam[0])]

    def add(self, lam: np.ndarray):
        """Solve for ``r + lam . d``; returns the policy's robust constraint values (K,)."""
        m = self.model
        sol = m.solve(lam=lam_arg(m, lam), method="pi", tol=CERT_TOL * 10, threads=self.threads)
        self._record_bound(lam, sol.v, CERT_TOL * 10)
        key = sol.policy.tobytes()
        if key not in self.seen:
            v_r, v_d = robust_values(m, sol.policy, CERT_TOL, self.threads)
            self.seen[key] = (float(m.p0 @ v_r), v_d @ m.p0)
            self.policies.append(sol.policy)
        value, constraints = self.seen[key]
        if is_feasible(constraints, self.beta):
            if self.best is None or value > self.best[0]:
                self.best = (value, sol.policy, lam.copy())
        violation = float(np.max(self.beta - constraints))
        if self.least_violating is None or violation < self.least_violating[0]:
            self.least_violating = (violation, constraints)
        return constraints


def _lam_scale(model) -> float:
    """Multipliers in units of r per d: ``max|r| / max|d|``."""
    flat_r = model.flat_reward("r")[0]
    flat_ds = [model.flat_reward(("d", k))[0] for k in range(model.n_constraints)]
    r = float(np.abs(flat_r).max()) if flat_r.size else 1.0
    d = max((float(np.abs(flat).max()) for flat in flat_ds if flat.size), default=1.0)
    return (r if r > 0 else 1.0) / (d if d > 0 else 1.0)


def _search_one(cands: _Candidates, scale: float, steps: int) -> None:
    """K = 1: the smallest feasible multiplier by doubling then bisection on a log scale (the
    robust constraint value of the optimal policy for ``r + lam d`` grows with ``lam``)."""
    beta = cands.beta[0]
    if cands.add(np.zeros(1))[0] >= beta:
        return
    lo, hi = 0.0, scale
    while cands.add(np.array([hi]))[0] < beta:
        lo, hi = hi, hi * 4.0
        if hi > scale * 1e12:
            return
    for _ in range(steps):
        mid = np.sqrt(lo * hi) if lo > 0 else hi / 4.0
        if cands.add(np.array([mid]))[0] >= beta:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-9 * hi:
            break


def _search_many(cands: _Candidates, scale: float, steps: int) -> None:
    """K > 1: projected subgradient descent on the dual function (its subgradient at ``lam``
    is ``beta - rho(pi_lam, d)``), steps in units of ``scale``, then a bisection on the size of
    the best direction found."""
    K = cands.beta.size
    lam = np.zeros(K)
    span = np.maximum(np.abs(cands.beta), 1.0)
    for t in range(steps):
        g = cands.beta - cands.add(lam)
        if np.all(g <= 0) and t == 0:
            return
        lam = np.maximum(0.0, lam + scale * (g / span) * 2.0 / np.sqrt(t + 1.0))
    direction = cands.best[2] if cands.best is not None and np.any(cands.best[2]) else lam
    if not np.any(direction):
        direction = np.ones(K) * scale
    lo, hi = 0.0, 1.0
    while not is_feasible(cands.add(direction * hi), cands.beta):
        lo, hi = hi, hi * 4.0
        if hi > 1e12:
            return
    for _ in range(steps // 2):
        mid = 0.5 * (lo + hi)
        if is_feasible(cands.add(direction * mid), cands.beta):
            hi = mid
        else:
            lo = mid


def multiplier_search(model, threads=None, steps=60) -> _Candidates:
    cands = _Candidates(model, threads)
    scale = _lam_scale(model)
    if model.n_constraints == 1:
        _search_one(cands, scale, steps)
    else:
        _search_many(cands, scale, steps)
    return cands
