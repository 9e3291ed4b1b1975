"""Independent reference implementations used ONLY by the test-suite.

Nothing here re-implements the library's greedy worst-case rule.  Everything is
computed either with linear programmes solved by HiGHS (scipy.optimize.linprog),
with plain numpy linear algebra, or by brute-force enumeration:

* ``lp_worst_case``          one inner problem  min{p.z : p in simplex, |p - pbar|_1 <= psi}
                             (split-variable L1 formulation, optional support mask).
* ``lp_worst_case_batch``    many independent inner problems solved as ONE block-diagonal
                             LP (the blocks do not interact, so the joint optimum is the
                             optimum of every block).
* ``vertex_worst_case``      brute-force vertex enumeration of the same polytope, written
                             with the exponential description |p - pbar|_1 <= psi  <=>
                             s.(p - pbar) <= psi for all sign vectors s (tiny n only); used
                             to cross-check the LP reference itself.
* ``lp_robust_q``            robust q-values of a whole model, every (s, a) row by LP.
* ``lp_robust_vi``           robust value iteration with the LP-based Bellman operator.
* ``lp_robust_pi``           robust policy iteration with exact one-LP policy evaluation
                             (fast exact v*, returned with its LP Bellman residual).
* ``lp_robust_policy_value`` exact robust value of a (deterministic or randomised) policy
                             as ONE LP: max 1.v s.t. v <= T_pi v, where the inner minimum of
                             T_pi is replaced by its LP dual (so T_pi v >= v is linear).
* ``brute_force_robust_optimum``  componentwise max over all deterministic policies of
                             ``lp_robust_policy_value`` (s,a-rectangular => this is v*).
* ``numpy_nominal_vi`` / ``numpy_policy_value``  plain nominal MDP references.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

HIGHS_OPTIONS = {
    "primal_feasibility_tolerance": 1e-10,
    "dual_feasibility_tolerance": 1e-10,
}


def _linprog(c, **kw):
    res = linprog(c, method="highs", options=HIGHS_OPTIONS, **kw)
    if res.status != 0:
        raise RuntimeError(f"reference LP failed: {res.message}")
    return res


# ---------------------------------------------------------------------------
# The inner problem
# ---------------------------------------------------------------------------


class BlockLP:
    """K independent problems min{p_k.z_k : p_k in simplex, |p_k-pbar_k|_1 <= psi_k,
    p_k = 0 off mask_k} assembled as ONE block-diagonal LP (the blocks share no variable,
    so the joint optimum restricted to a block is that block's optimum).  The constraint
    matrices depend only on (pbar, psi, mask) and are built once; ``solve(z)`` may be called
    with many objectives.

    Split-variable formulation, x = [p (K n), t (K n)]:
        p - t <= pbar,  -p - t <= -pbar,  sum_i t_ki <= psi_k,  sum_i p_ki = 1,
        0 <= p <= (1 on mask, 0 off mask),  t >= 0.
    """

    def __init__(self, pbar, psi, mask=None):
        pbar = np.asarray(pbar, dtype=np.float64)
        K, n = pbar.shape
        psi = np.broadcast_to(np.asarray(psi, dtype=np.float64), (K,))
        if mask is None:
            mask = np.ones((K, n), dtype=bool)
        mask = np.asarray(mask, dtype=bool)
        N = K * n
        eye = sp.identity(N, format="csr")
        blocks = sp.kron(sp.identity(K), np.ones((1, n)), format="csr")
        self.A_ub = sp.vstack(
            [
                sp.hstack([eye, -eye]),
                sp.hstack([-eye, -eye]),
                sp.hstack([sp.csr_matrix((K, N)), blocks]),
            ],
            format="csr",
        )
        self.b_ub = np.concatenate([pbar.ravel(), -pbar.ravel(), psi])
        self.A_eq = sp.hstack([blocks, sp.csr_matrix((K, N))], format="csr")
        self.b_eq = np.ones(K)
        ub_p = np.where(mask.ravel(), 1.0, 0.0)
        self.bounds = np.column_stack([np.zeros(2 * N), np.concatenate([ub_p, np.full(N, np.inf)])])
        self.K, self.n, self.N = K, n, N

    def solve(self, z):
        z = np.asarray(z, dtype=np.float64).reshape(self.K, self.n)
        c = np.concatenate([z.ravel(), np.zeros(self.N)])
        res = _linprog(
            c, A_ub=self.A_ub, b_ub=self.b_ub, A_eq=self.A_eq, b_eq=self.b_eq, bounds=self.bounds
        )
        p = res.x[: self.N].reshape(self.K, self.n)
        return p, np.einsum("kn,kn->k", p, z)


def lp_worst_case_batch(pbar, z, psi, mask=None):
    """Solve K independent inner problems (see ``BlockLP``).

    pbar, z: (K, n); psi: (K,) or scalar; mask: (K, n) bool or None.
    Returns (p (K, n), values (K,)) with values = sum(p * z) from the LP primal.
    """
    pbar = np.asarray(pbar, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    if pbar.ndim == 1:
        p, val = lp_worst_case_batch(
            pbar[None],
            z[None],
            np.atleast_1d(psi),
            None if mask is None else np.asarray(mask)[None],
        )
        return p[0], val[0]
    return BlockLP(pbar, psi, mask).solve(z)


def lp_worst_case(pbar, z, psi, mask=None):
    """One inner problem; returns (p, value)."""
    return lp_worst_case_batch(np.asarray(pbar, float), np.asarray(z, float), psi, mask)


def vertex_worst_case(pbar, z, psi, mask=None):
    """Brute force: enumerate every vertex of
    {p : p_i >= 0, p_i = 0 off mask, sum p = 1, s.(p - pbar) <= psi for all s in {-1,1}^n}
    and return the smallest p.z.  Exponential; use n <= 4."""
    pbar = np.asarray(pbar, float)
    z = np.asarray(z, float)
    n = len(pbar)
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    rows, rhs = [], []
    for i in range(n):
        e = np.zeros(n)
        e[i] = -1.0
        rows.append(e)
        rhs.append(0.0)
        if not mask[i]:
            rows.append(-e)
            rhs.append(0.0)
    for s in itertools.product((-1.0, 1.0), repeat=n):
        s = np.array(s)
        rows.append(s)
        rhs.append(psi + s @ pbar)
    G = np.array(rows)
    h = np.array(rhs)
    best = np.inf
    best_p = None
    ones = np.ones((1, n))
    for act in itertools.combinations(range(len(G)), n - 1):
        M = np.vstack([ones, G[list(act)]])
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        p = np.linalg.solve(M, np.concatenate([[1.0], h[list(act)]]))
        if np.all(G @ p <= h + 1e-10):
            val = p @ z
            if val < best:
                best, best_p = val, p
    return best_p, best


# ---------------------------------------------------------------------------
# Whole-model references (dense arrays)
# ---------------------------------------------------------------------------


def _expand(P, R, psi, mask):
    S, A, _ = P.shape
    R = np.asarray(R, float)
    psi = np.broadcast_to(np.asarray(psi, float), (S, A))
    if mask is None:
        mask = np.ones((S, A, S), bool)
    return R, psi, np.asarray(mask, bool)


class LPBellman:
    """The robust Bellman machinery of one model, every (s, a) row solved by LP.

    P: (S, A, S) dense nominal; R: (S, A) or (S, A, S) reward; psi scalar or (S, A);
    mask: (S, A, S) bool (None = simplex: nature may use any state).
    """

    def __init__(self, P, R, gamma, psi, mask=None):
        P = np.asarray(P, float)
        self.S, self.A, _ = P.shape
        self.P = P
        self.R, self.psi, self.mask = _expand(P, R, psi, mask)
        self.gamma = float(gamma)
        S, A = self.S, self.A
        self.lp = BlockLP(P.reshape(S * A, S), self.psi.ravel(), self.mask.reshape(S * A, S))

    def q(self, v, return_kernel=False):
        S, A = self.S, self.A
        v = np.asarray(v, float)
        if self.R.ndim == 2:
            z = np.broadcast_to(self.gamma * v, (S, A, S))
            offset = self.R
        else:
            z = self.R + self.gamma * v[None, None, :]
            offset = np.zeros((S, A))
        p, vals = self.lp.solve(z)
        q = offset + vals.reshape(S, A)
        if return_kernel:
            return q, p.reshape(S, A, S)
        return q

    def vi(self, tol=1e-11, max_iter=100000, v0=None):
        v = np.zeros(self.S) if v0 is None else np.asarray(v0, float)
        g = self.gamma
        for _ in range(max_iter):
            q = self.q(v)
            v_new = q.max(axis=1)
            delta = np.max(np.abs(v_new - v))
            v = v_new
            if g == 0 or delta * g / (1 - g) <= tol:
                return v, q
        raise RuntimeError("lp robust VI did not converge")

    def evaluate_iter(self, policy, tol=1e-12):
        pi = policy_matrix(policy, self.S, self.A)
        v = np.zeros(self.S)
        g = self.gamma
        while True:
            v_new = np.einsum("sa,sa->s", pi, self.q(v))
            delta = np.max(np.abs(v_new - v))
            v = v_new
            if g == 0 or delta * g / (1 - g) <= tol:
                return v

    def evaluate(self, policy):
        return lp_robust_policy_value(self.P, self.R, self.gamma, self.psi, policy, self.mask)

    def pi(self, max_iter=200):
        """Robust policy iteration with EXACT (one-LP) robust evaluation.  Stops when the
        policy is greedy w.r.t. its own value; returns (v, policy, bellman_residual) where
        bellman_residual = |max_a q(v) - v|_inf (so |v - v*| <= residual / (1 - gamma))."""
        pol = self.q(np.zeros(self.S)).argmax(axis=1)
        for _ in range(max_iter):
            v = self.evaluate(pol)
            q = self.q(v)
            best = q.max(axis=1)
            # keep the current action unless another one is clearly better (avoids cycling
            # between tied actions because of LP round-off)
            cur = q[np.arange(self.S), pol]
            new = np.where(best > cur + 1e-10, q.argmax(axis=1), pol)
            if np.array_equal(new, pol):
                return v, pol, float(np.max(np.abs(best - v)))
            pol = new
        raise RuntimeError("lp robust PI did not converge")


def lp_robust_q(P, R, gamma, psi, v, mask=None, return_kernel=False):
    """Robust q-values q[s,a] = min_{p in ball(s,a)} sum_s' p(s') (R(s,a,s') + gamma v(s'))
    (for (S, A) rewards: R(s,a) + gamma min_p p.v), every row by LP."""
    return LPBellman(P, R, gamma, psi, mask).q(v, return_kernel)


def lp_robust_vi(P, R, gamma, psi, mask=None, tol=1e-11, max_iter=100000):
    """Robust VI with the LP Bellman operator; small models only.  Returns (v, q)."""
    return LPBellman(P, R, gamma, psi, mask).vi(tol, max_iter)


def lp_robust_pi(P, R, gamma, psi, mask=None):
    """Robust PI with exact LP evaluation.  Returns (v*, policy, bellman_residual)."""
    return LPBellman(P, R, gamma, psi, mask).pi()


def policy_matrix(policy, S, A):
    policy = np.asarray(policy)
    if policy.ndim == 1:
        pi = np.zeros((S, A))
        pi[np.arange(S), policy] = 1.0
        return pi
    return np.asarray(policy, float)


def lp_robust_policy_value(P, R, gamma, psi, policy, mask=None):
    """Exact robust value of a policy (deterministic (S,) or randomised (S, A)) by ONE LP.

    v_pi is the largest v with v <= T_pi v, where
      (T_pi v)(s) = sum_a pi(a|s) g_sa(v),
      g_sa(v) = min_{p in ball(s,a)} p.(R_sa + gamma v)   [+ R(s,a) for (S,A) rewards].
    By LP duality of the inner problem (split formulation, multipliers alpha, beta >= 0 for
    +-(p - pbar) <= t, kappa >= 0 for sum t <= psi, mu free for sum p = 1):
      g(c) = max { mu + (beta - alpha).pbar - kappa psi :
                   c_i + alpha_i - beta_i - mu >= 0 (i in mask),  kappa - alpha_i - beta_i >= 0 }.
    So "w_sa <= g_sa(v)" is linear in (v, w, alpha, beta, kappa, mu) and
    max 1.v s.t. v(s) <= sum_a pi(a|s) (w_sa + R(s,a)) is a single LP whose optimum is v_pi.
    """
    P = np.asarray(P, float)
    S, A, _ = P.shape
    R, psi, mask = _expand(P, R, psi, mask)
    pi = policy_matrix(policy, S, A)
    if R.ndim == 2:
        Rsas = np.zeros((S, A, S))
        Rsa = R
    else:
        Rsas = R
        Rsa = np.zeros((S, A))
    # variable layout: v (S) | for each row k=(s,a): alpha (S), beta (S), kappa, mu, w
    blk = 2 * S + 3
    nvar = S + S * A * blk
    rows, cols, vals, b = [], [], [], []
    r_i = 0

    def add(entries, rhs):
        nonlocal r_i
        for j, x in entries:
            rows.append(r_i)
            cols.append(j)
            vals.append(x)
        b.append(rhs)
        r_i += 1

    for s in range(S):
        for a in range(A):
            k = s * A + a
            o = S + k * blk
            al, be, ka, mu, w = o, o + S, o + 2 * S, o + 2 * S + 1, o + 2 * S + 2
            # w - mu - (beta - alpha).pbar + kappa psi <= 0
            ent = [(w, 1.0), (mu, -1.0), (ka, psi[s, a])]
            for i in range(S):
                if P[s, a, i] != 0.0:
                    ent += [(be + i, -P[s, a, i]), (al + i, P[s, a, i])]
            add(ent, 0.0)
            for i in range(S):
                # -(gamma v_i + alpha_i - beta_i - mu) <= Rsas_i  (i in mask)
                if mask[s, a, i]:
                    add([(i, -gamma), (al + i, -1.0), (be + i, 1.0), (mu, 1.0)], Rsas[s, a, i])
                # alpha_i + beta_i - kappa <= 0
                add([(al + i, 1.0), (be + i, 1.0), (ka, -1.0)], 0.0)
    for s in range(S):
        # v_s - sum_a pi(a|s) w_sa <= sum_a pi(a|s) Rsa
        ent = [(s, 1.0)]
        for a in range(A):
            if pi[s, a] != 0.0:
                ent.append((S + (s * A + a) * blk + 2 * S + 2, -pi[s, a]))
        add(ent, float(pi[s] @ Rsa[s]))
    A_ub = sp.csr_matrix((vals, (rows, cols)), shape=(r_i, nvar))
    bounds = [(None, None)] * S
    for _ in range(S * A):
        bounds += [(0, None)] * (2 * S + 1) + [(None, None), (None, None)]
    c = np.zeros(nvar)
    c[:S] = -1.0
    res = _linprog(c, A_ub=A_ub, b_ub=np.array(b), bounds=bounds)
    return res.x[:S]


def lp_robust_policy_value_iter(P, R, gamma, psi, policy, mask=None, tol=1e-12):
    """Robust policy evaluation by iterating T_pi with the LP inner problem (cross-check)."""
    return LPBellman(P, R, gamma, psi, mask).evaluate_iter(policy, tol)


def brute_force_robust_optimum(P, R, gamma, psi, mask=None):
    """v* = componentwise max over all A**S deterministic policies of their exact robust
    values (valid for s,a-rectangular sets).  Returns (v*, list of optimal policies)."""
    S, A, _ = P.shape
    best = None
    values = {}
    for pol in itertools.product(range(A), repeat=S):
        val = lp_robust_policy_value(P, R, gamma, psi, np.array(pol), mask)
        values[pol] = val
        best = val if best is None else np.maximum(best, val)
    return best, values


# ---------------------------------------------------------------------------
# Nominal references
# ---------------------------------------------------------------------------


def _expected_reward(P, R):
    R = np.asarray(R, float)
    if R.ndim == 3:
        return np.einsum("sat,sat->sa", P, R)
    return R


def numpy_policy_value(P, R, gamma, policy):
    """Nominal value of a deterministic or randomised policy by a linear solve."""
    P = np.asarray(P, float)
    S, A, _ = P.shape
    pi = policy_matrix(policy, S, A)
    r_pi = np.einsum("sa,sa->s", pi, _expected_reward(P, R))
    P_pi = np.einsum("sa,sat->st", pi, P)
    return np.linalg.solve(np.eye(S) - gamma * P_pi, r_pi)


def numpy_nominal_vi(P, R, gamma, tol=1e-13, max_iter=1_000_000):
    """Plain nominal value iteration (finished by an exact evaluation of the greedy policy
    once the greedy policy is stable).  Returns (v, policy)."""
    P = np.asarray(P, float)
    Rsa = _expected_reward(P, R)
    S = P.shape[0]
    v = np.zeros(S)
    for _ in range(max_iter):
        q = Rsa + gamma * P @ v
        v_new = q.max(axis=1)
        delta = np.max(np.abs(v_new - v))
        v = v_new
        if gamma == 0 or delta * gamma / (1 - gamma) <= tol:
            break
    q = Rsa + gamma * P @ v
    return v, q.argmax(axis=1)


def simplex_budget_policy_value(R, gamma, policy):
    """Closed form for budget >= 2 in simplex mode with (S, A) rewards: nature sends every
    transition to argmin v, so v = r_pi + gamma * m with m = min(v) = min(r_pi) / (1 - gamma)."""
    R = np.asarray(R, float)
    S, A = R.shape
    pi = policy_matrix(policy, S, A)
    r_pi = np.einsum("sa,sa->s", pi, R)
    return r_pi + gamma * r_pi.min() / (1.0 - gamma)


def simplex_budget_optimum(R, gamma):
    """v* for budget >= 2 in simplex mode with (S, A) rewards."""
    best = np.asarray(R, float).max(axis=1)
    return best + gamma * best.min() / (1.0 - gamma)


def hoeffding_reference(counts, delta):
    """psi[s,a] = min(2, sqrt(2/n log(S A 2^S / delta))), 2 where n = 0, with the log
    expanded as log(S) + log(A) + S log 2 - log(delta) (plain math.log per entry)."""
    import math

    counts = np.asarray(counts)
    S, A, _ = counts.shape
    L = math.log(S) + math.log(A) + S * math.log(2.0) - math.log(delta)
    out = np.empty((S, A))
    for s in range(S):
        for a in range(A):
            n = int(counts[s, a].sum())
            out[s, a] = 2.0 if n == 0 else min(2.0, math.sqrt(2.0 / n * L))
    return out


# ---------------------------------------------------------------------------
# Inner problems of the other ambiguity sets (weighted L1, L-infinity, KL)
# ---------------------------------------------------------------------------


def lp_worst_case_sets(rows, ambiguity):
    """min{p.z : p in simplex, p in the set} for many rows ``(pbar, z, psi, weights, mask)`` as
    ONE block-diagonal HiGHS LP; ``ambiguity`` is "l1", "l1w" or "linf". Variables per row:
    ``p`` then (L1 sets) ``t >= |p - pbar|`` with ``sum w t <= psi``. Returns the K values."""
    c_parts, a_ub, a_eq, b_eq, bounds = [], [], [], [], []
    col = 0
    spans = []
    for pbar, z, psi, w, mask in rows:
        n = len(pbar)
        allowed = np.ones(n, bool) if mask is None else np.asarray(mask)
        p_hi = np.where(allowed, 1.0, 0.0)
        if ambiguity == "linf":
            lo = np.maximum(pbar - psi, 0.0)
            hi = np.minimum(pbar + psi, p_hi)
            bounds += list(zip(lo, hi))
            c_parts.append(np.asarray(z, float))
            a_eq.append((np.arange(n) + col, np.ones(n)))
            b_eq.append(1.0)
            spans.append((col, n))
            col += n
            continue
        w = np.ones(n) if w is None else np.asarray(w)
        bounds += [(0.0, h) for h in p_hi] + [(0.0, None)] * n
        c_parts.append(np.concatenate([z, np.zeros(n)]))
        eye_p, eye_t = np.arange(n) + col, np.arange(n) + col + n
        # p - t <= pbar and -p - t <= -pbar.
        a_ub.append(("pair", eye_p, eye_t, 1.0, pbar))
        a_ub.append(("pair", eye_p, eye_t, -1.0, -pbar))
        a_ub.append(("budget", eye_t, w, psi))
        a_eq.append((eye_p, np.ones(n)))
        b_eq.append(1.0)
        spans.append((col, n))
        col += 2 * n
    c = np.concatenate(c_parts)
    A_eq = sp.lil_array((len(a_eq), col))
    for r, (cols, vals) in enumerate(a_eq):
        A_eq[r, cols] = vals
    kw = {}
    if a_ub:
        rows_i, cols_i, vals_i, rhs = [], [], [], []
        r = 0
        for item in a_ub:
            if item[0] == "pair":
                _, ip, it, sign, pb = item
                for k in range(len(ip)):
                    rows_i += [r, r]
                    cols_i += [ip[k], it[k]]
                    vals_i += [sign, -1.0]
                    rhs.append(pb[k])
                    r += 1
            else:
                _, it, w, psi = item
                rows_i += [r] * len(it)
                cols_i += list(it)
                vals_i += list(w)
                rhs.append(psi)
                r += 1
        kw["A_ub"] = sp.csr_array((vals_i, (rows_i, cols_i)), shape=(r, col))
        kw["b_ub"] = np.array(rhs)
    res = _linprog(c, A_eq=sp.csr_array(A_eq), b_eq=np.array(b_eq), bounds=bounds, **kw)
    return np.array([res.x[s : s + n] @ rows[k][1] for k, (s, n) in enumerate(spans)])


def lp_worst_case_bounds(rows):
    """min{p.z : sum p = 1, lower <= p <= upper} for each row ``(lower, upper, z)``, one HiGHS LP
    per row (explicit interval sets, the interval-MDP convention). Returns the values."""
    values = []
    for lower, upper, z in rows:
        n = len(z)
        res = _linprog(np.asarray(z, float), A_eq=np.ones((1, n)), b_eq=np.array([1.0]),
                       bounds=list(zip(lower, upper)))  # fmt: skip
        values.append(res.x @ z)
    return np.array(values)


def kl_dual_value(pbar, z, psi):
    """min{p.z : KL(p || pbar) <= psi} from its dual ``max_lam -lam psi - lam log E_pbar
    exp(-z/lam)`` maximised over log(lam) on a fine grid, refined by scipy's bounded scalar
    minimiser; the limits lam -> 0 (min z on the support) and, for psi = 0, lam -> inf (the
    nominal value) are lower bounds too."""
    from scipy.optimize import minimize_scalar

    on = pbar > 0
    p, y = pbar[on], z[on]
    zmin = y.min()

    def g(log_lam):
        lam = np.exp(log_lam)
        # log1p/expm1: at large lam the log is tiny and lam times it would lose digits.
        inner = np.sum(p * np.expm1(-np.multiply.outer(1.0 / np.atleast_1d(lam), y - zmin)), 1)
        out = zmin - lam * psi - lam * np.log1p(inner)
        return out if np.ndim(log_lam) else float(out[0])

    grid = np.linspace(-25, 25, 4001)
    vals = g(grid)
    k = int(np.argmax(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = -minimize_scalar(lambda x: -g(x), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-12}).fun  # fmt: skip
    limit = float(pbar @ z) if psi == 0 else zmin
    return max(best, vals.max(), zmin, limit)


def kl_divergence(p, q):
    on = p > 0
    return float(np.sum(p[on] * np.log(p[on] / q[on])))


# ---------------------------------------------------------------------------
# Finite scenario sets (non-rectangular): numpy values, SLSQP and LP bounds
# ---------------------------------------------------------------------------


def scenario_returns(Ps, R, gamma, p0, policy):
    """``p0 . v_k`` on every kernel of ``Ps``, each by its own linear solve: (K,)."""
    return np.array([p0 @ numpy_policy_value(P, R, gamma, policy) for P in Ps])


def _returns_and_direct_gradients(Ps, Rs, gamma, p0, pi):
    """``(F, G)``: ``F[i, k] = p0 . v`` of reward ``Rs[i]`` on kernel ``Ps[k]`` for the direct
    tabular policy ``pi`` (S, A) and ``G[i, k]`` its gradient ``x_k(s) q(s, a)``, ``x_k = p0
    (I - gamma P_k,pi)^{-1}`` (one linear solve per kernel for every reward at once)."""
    S, A = pi.shape
    F, G = np.empty((len(Rs), len(Ps))), np.empty((len(Rs), len(Ps), S, A))
    for k, P in enumerate(Ps):
        R = np.stack([_expected_reward(P, x) for x in Rs])  # (n, S, A)
        M = np.eye(S) - gamma * np.einsum("sa,sat->st", pi, P)
        V = np.linalg.solve(M, np.einsum("sa,nsa->sn", pi, R))  # (S, n)
        x = np.linalg.solve(M.T, p0)
        F[:, k] = p0 @ V
        G[:, k] = x[None, :, None] * (R + gamma * np.einsum("sat,tn->nsa", P, V))
    return F, G


def slsqp_scenario_cmdp(Ps, r, ds, beta, gamma, p0, starts=4, seed=0, max_iter=300):
    """The best robustly feasible policy SLSQP finds for ``max_pi min_k rho_k(pi, r)`` s.t.
    ``min_k rho_k(pi, d_j) >= beta_j``, written as the smooth epigraph programme over the direct
    policy and a level ``t``: ``max t`` s.t. ``rho_k(pi, r) >= t`` and ``rho_k(pi, d_j) >=
    beta_j`` for every scenario ``k``, rows of ``pi`` on the simplex. Local solutions only: the
    best of ``starts`` runs (uniform, then Dirichlet(1) starts). Returns ``(value, pi)``, value
    by :func:`scenario_returns` (None if no run was feasible to 1e-7 relative)."""
    from scipy.optimize import minimize

    S, A = Ps[0].shape[:2]
    rng = np.random.default_rng(seed)
    Rs, beta = [r, *ds], np.asarray(beta, dtype=float)
    n_vars = S * A + 1

    def cons(z):
        F, _ = _returns_and_direct_gradients(Ps, Rs, gamma, p0, z[:-1].reshape(S, A))
        return np.concatenate([F[0] - z[-1], (F[1:] - beta[:, None]).ravel()])

    def cons_jac(z):
        _, G = _returns_and_direct_gradients(Ps, Rs, gamma, p0, z[:-1].reshape(S, A))
        G = G.reshape(len(Rs) * len(Ps), S * A)
        level = np.zeros((G.shape[0], 1))
        level[: len(Ps)] = -1.0
        return np.hstack([G, level])

    rows_sum = np.zeros((S, n_vars))
    for s in range(S):
        rows_sum[s, s * A:(s + 1) * A] = 1.0
    best = (None, None)
    for i in range(starts):
        pi0 = np.full((S, A), 1.0 / A) if i == 0 else rng.dirichlet(np.ones(A), size=S)
        t0 = scenario_returns(Ps, r, gamma, p0, pi0).min()
        res = minimize(
            lambda z: -z[-1], np.concatenate([pi0.ravel(), [t0]]),
            jac=lambda z: np.concatenate([np.zeros(S * A), [-1.0]]), method="SLSQP",
            bounds=[(0.0, 1.0)] * (S * A) + [(None, None)],
            constraints=[dict(type="ineq", fun=cons, jac=cons_jac),
                         dict(type="eq", fun=lambda z: rows_sum @ z - 1.0,
                              jac=lambda z: rows_sum)],
            options=dict(maxiter=max_iter, ftol=1e-10),
        )  # fmt: skip
        pi = np.maximum(res.x[:-1].reshape(S, A), 0.0)
        pi /= pi.sum(axis=1, keepdims=True)
        value = scenario_returns(Ps, r, gamma, p0, pi).min()
        feasible = all(scenario_returns(Ps, d, gamma, p0, pi).min()
                       >= b - 1e-7 * max(1.0, abs(b)) for d, b in zip(ds, beta))  # fmt: skip
        if feasible and (best[0] is None or value > best[0]):
            best = (value, pi)
    return best


def scenario_lp_upper_bound(Ps, r, ds, beta, gamma, p0):
    """``min_k`` of the occupancy-LP optimum of the CMDP on kernel ``k`` alone (Altman 1999):
    every robustly feasible policy is feasible on each kernel and its robust return is at most
    its return there, so no policy beats this bound."""
    bounds = []
    for P in Ps:
        S, A = P.shape[:2]
        E = np.zeros((S, S * A))
        for s in range(S):
            E[s, s * A:(s + 1) * A] = 1.0
        E -= gamma * P.reshape(S * A, S).T
        D = np.array([_expected_reward(P, d).ravel() for d in ds])
        res = _linprog(-_expected_reward(P, r).ravel(), A_ub=-D, b_ub=-np.asarray(beta),
                       A_eq=E, b_eq=p0, bounds=(0, None))  # fmt: skip
        bounds.append(-res.fun)
    return min(bounds)


def numpy_project_simplex(y):
    """Sort-based projection of every row of ``y`` on the simplex in numpy (Held, Wolfe &
    Crowder 1974), each row shifted by its maximum first: the package's code before the core
    took it over, kept as the reference the core must equal bit for bit."""
    n = y.shape[1]
    y = y - y.max(axis=1, keepdims=True)
    u = -np.sort(-y, axis=1)
    css = np.cumsum(u, axis=1) - 1.0
    k = np.arange(1, n + 1)
    cond = u - css / k > 0
    rho = n - 1 - np.argmax(cond[:, ::-1], axis=1)
    tau = css[np.arange(y.shape[0]), rho] / (rho + 1.0)
    return np.maximum(y - tau[:, None], 0.0)


def numpy_polyak_step(pi, direction, x, q, target, alpha_max, halvings=30):
    """The projected step ``project(pi + alpha direction)`` whose gain
    ``sum x(s) (p - pi) . q`` first reaches ``target`` (bisection on ``[0, alpha_max]``) in
    numpy: the package's code before the core took it over."""

    def moved(alpha):
        return numpy_project_simplex(pi + alpha * direction)

    def gain(p):
        return float(np.sum(x[:, None] * (p - pi) * q))

    if gain(moved(alpha_max)) <= target:
        return moved(alpha_max)
    lo, hi = 0.0, alpha_max
    for _ in range(halvings):
        mid = 0.5 * (lo + hi)
        if gain(moved(mid)) < target:
            lo = mid
        else:
            hi = mid
    return moved(hi)


def random_row_with_ties(rng):
    """A random row of 1 to 8 entries: ``pbar`` with zeros (about 30% of the entries), ``z``
    on a coarse grid (ties)."""
    n = int(rng.integers(1, 9))
    pbar = rng.dirichlet(np.ones(n))
    if n > 1:
        pbar[rng.random(n) < 0.3] = 0.0
        if pbar.sum() == 0:
            pbar[int(rng.integers(n))] = 1.0
        pbar /= pbar.sum()
    z = rng.integers(-3, 4, size=n).astype(float) * rng.choice([0.5, 1.0, 3.0])
    return pbar, z
