"""gymnasium adapters: tabular environments to :class:`rcmdp.RCMDP`, and a model as an environment.

* :func:`from_gymnasium` imports the transition table ``env.unwrapped.P[s][a] = [(prob,
  next_state, reward, terminated), ...]`` of gymnasium's toy-text environments
  (``FrozenLake-v1``, ``FrozenLake8x8-v1``, ``Taxi-v4`` (``Taxi-v3`` is refused as deprecated by
  gymnasium 1.4), ``CliffWalking-v1``, ``CliffWalkingSlippery-v1``).
* :class:`RCMDPEnv` runs an :class:`rcmdp.RCMDP` as a ``gymnasium.Env``, on its nominal kernel
  or on nature's worst case against a value vector.
* The model has the env's ``S`` states and one absorbing state, index ``S``:
  :func:`to_env_states` restricts a model's policy or values to the env's states (for rollouts
  in the env), :func:`from_env_policy` pads an env's policy for the model.

Needs the optional dependency ``gymnasium`` (tested with 1.4.0).
"""

from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without gymnasium
    raise ImportError("rcmdp.adapters.gym needs gymnasium (pip install gymnasium)") from exc

from .._validate import finite_scalar
from ..model import RCMDP

#: from_gymnasium builds a sparse model above this many states (absorbing state included).
SPARSE_ABOVE = 256


def _discrete(space, name: str) -> int:
    if not isinstance(space, spaces.Discrete) or int(space.start) != 0:
        raise TypeError(f"env: expected a Discrete {name} space starting at 0, got {space}")
    return int(space.n)


def _table(env):
    """Flat entries ``(row s*A + a, prob, next state, reward, terminated)`` of ``env.P``."""
    u = env.unwrapped
    S = _discrete(u.observation_space, "observation")
    A = _discrete(u.action_space, "action")
    table = getattr(u, "P", None)
    if table is None:
        raise TypeError("env: expected a tabular env with env.unwrapped.P[s][a] = [(p, s', r, t)]")
    try:
        entries = [
            (s * A + a, p, nxt, rew, done)
            for s in range(S)
            for a in range(A)
            for p, nxt, rew, done in table[s][a]
        ]
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ValueError(
            f"env: P[s][a] must list (p, s', r, terminated) for all s, a ({exc})"
        ) from None
    if not entries:
        raise ValueError("env: the table env.unwrapped.P is empty")
    cols = list(zip(*entries))
    row, nxt = (np.asarray(c, dtype=np.int64) for c in (cols[0], cols[2]))
    prob, rew = (np.asarray(c, dtype=np.float64) for c in (cols[1], cols[3]))
    done = np.asarray(cols[4], dtype=bool)
    if np.any((nxt < 0) | (nxt >= S)):
        raise ValueError(f"env: next states must lie in 0..{S - 1}")
    if np.any(prob < 0) or not np.all(np.isfinite(prob)):
        raise ValueError("env: transition probabilities must be finite and >= 0")
    return S, A, row, prob, nxt, rew, done


def _pad(x, S: int, A: int):
    """An (S, A) budget / constraint reward, or an (S,) p0, given over the env's states only, gets
    a zero entry for the absorbing state; anything else is passed on unchanged."""
    if isinstance(x, numbers.Real) and not isinstance(x, bool):
        x = np.full((S, A), float(x))
    elif isinstance(x, (list, tuple)):
        x = np.asarray(x, dtype=np.float64)
    if isinstance(x, np.ndarray) and x.shape in ((S, A), (S,)) and x.dtype.kind == "f":
        return np.concatenate([x, np.zeros((1,) + x.shape[1:], dtype=x.dtype)])
    return x


def from_gymnasium(env, gamma, budget=0.0, *, sparse=None, **kwargs) -> RCMDP:
    """An :class:`rcmdp.RCMDP` from a tabular gymnasium environment's table ``env.unwrapped.P``.

    With ``S = env.observation_space.n`` the model has ``S + 1`` states and ``A =
    env.action_space.n`` actions:

    * **termination**: every transition flagged ``terminated=True`` goes to ONE extra absorbing
      state, index ``S``, which loops on itself under every action with reward 0 and budget 0
      (termination is certain; nature cannot leave it), so its value is 0 as in an episodic
      return. States of the env that are terminal keep their rows of the table (e.g.
      FrozenLake's holes lead to the absorbing state; CliffWalking's goal state, only entered by
      terminated transitions, is unreachable). Time limits (truncation) are not modelled: the
      model is the infinite-horizon discounted MDP. Use ``RCMDPEnv(model,
      terminal=np.arange(S + 1) == S)`` to stop episodes there. Policies and values of the
      model have ``S + 1`` entries: :func:`to_env_states` gives their first ``S`` (the env's
      states) for rollouts in ``env``; :func:`from_env_policy` pads an env's policy.
    * **rewards** are per transition, ``r(s, a, s')`` (a terminating transition keeps its reward,
      e.g. FrozenLake's +1 for reaching the goal or Taxi's +20, as ``r(s, a, S)``): the expected
      ``(S, A)`` reward would give the same nominal values but not the same robust ones. When
      the reward does not depend on ``s'`` for any pair (as in Taxi) the exact ``(S+1, A)`` form is
      used instead (a faster oracle). Duplicate next states are summed; their rewards, and those
      of distinct terminal outcomes merged in the absorbing state, are averaged with the
      probabilities as weights (exact for the nominal model; nature treats them as one outcome).
      Zero-probability entries are dropped.
    * **p0**: ``env.unwrapped.initial_state_distrib`` where it exists, else uniform over the
      env's ``S`` states (documented fallback; pass ``p0`` to override); 0 on the absorbing state.
    * ``sparse``: a sparse ``(S*A, S)`` kernel and reward with its pattern (default: when ``S + 1
      > SPARSE_ABOVE``, e.g. Taxi's 500 states), else dense ``(S, A, S)``.

    ``budget`` (float or ``(S, A)``), ``d`` (``(S, A)``) and ``p0`` (``(S,)``) may be given over the
    env's states only; they get 0 for the absorbing state. Other ``kwargs`` (``beta``,
    ``support``, or arrays over all ``S + 1`` states) go to :class:`rcmdp.RCMDP` unchanged.
    Features outside the table (Taxi's ``fickle_passenger``) are not modelled.
    """
    S, A, row, prob, nxt, rew, done = _table(env)
    n = S + 1
    keep = prob > 0
    loops = S * A + np.arange(A)  # the absorbing state's rows
    row = np.concatenate([row[keep], loops])
    col = np.concatenate([np.where(done, S, nxt)[keep], np.full(A, S)])
    prob = np.concatenate([prob[keep], np.ones(A)])
    rew = np.concatenate([rew[keep], np.zeros(A)])
    keys, inv = np.unique(row * n + col, return_inverse=True)
    p = np.bincount(inv, weights=prob)
    r = np.bincount(inv, weights=prob * rew) / p
    rows, cols = np.divmod(keys, n)
    indptr = np.searchsorted(rows, np.arange(n * A + 1))
    if np.any(np.diff(indptr) == 0):
        k = int(np.flatnonzero(np.diff(indptr) == 0)[0])
        raise ValueError(f"env: P[{k // A}][{k % A}] has no transition of positive probability")
    P = sp.csr_array((p, cols, indptr), shape=(n * A, n))
    lo, hi = np.minimum.reduceat(r, indptr[:-1]), np.maximum.reduceat(r, indptr[:-1])
    if np.array_equal(lo, hi):
        reward = lo.reshape(n, A)
    else:
        reward = sp.csr_array((r, cols, indptr), shape=(n * A, n))
    if not (n > SPARSE_ABOVE if sparse is None else sparse):
        P = P.toarray().reshape(n, A, n)
        if sp.issparse(reward):
            reward = reward.toarray().reshape(n, A, n)
    p0 = kwargs.pop("p0", None)
    if p0 is None:
        p0 = getattr(env.unwrapped, "initial_state_distrib", None)
        p0 = np.full(S, 1.0 / S) if p0 is None else np.asarray(p0, dtype=np.float64)
    if "d" in kwargs:
        kwargs["d"] = _pad(kwargs["d"], S, A)
    return RCMDP(P, reward, gamma, _pad(budget, S, A), p0=_pad(p0, S, A), **kwargs)


def to_env_states(x, model: RCMDP | None = None) -> np.ndarray:
    """A policy ((S+1,) actions or (S+1, A) probabilities), values (S+1,) or any array whose
    first axis runs over a :func:`from_gymnasium` model's states, on the env's ``S`` states:
    the absorbing state ``S`` (the last) dropped. ``model``, when given, checks the length.

    ``env.step(int(to_env_states(sol.policy)[s]))`` then runs the robust policy in the env."""
    arr = np.asarray(x)
    if arr.ndim == 0 or arr.shape[0] < 2:
        raise ValueError(f"x: expected an array over the model's states (S + 1 >= 2), got shape "
                         f"{arr.shape}")  # fmt: skip
    if model is not None and arr.shape[0] != model.n_states:
        raise ValueError(f"x: expected {model.n_states} entries on its first axis (the model's "
                         f"states), got shape {arr.shape}")  # fmt: skip
    return arr[:-1]


def from_env_policy(policy, model: RCMDP) -> np.ndarray:
    """An env's policy, ``(S,)`` actions or ``(S, A)`` probabilities over the env's states, as a
    policy of the :func:`from_gymnasium` model ``model`` (``S + 1`` states): the absorbing state
    gets action 0, or uniform probabilities (every action loops there with reward 0)."""
    pol = np.asarray(policy)
    S, A = model.n_states - 1, model.n_actions
    if pol.shape == (S,) and np.issubdtype(pol.dtype, np.integer):
        return np.concatenate([pol, np.zeros(1, dtype=pol.dtype)])
    if pol.shape == (S, A):
        return np.vstack([np.asarray(pol, dtype=np.float64), np.full((1, A), 1.0 / A)])
    raise ValueError(f"policy: expected the env's {S} integer actions or ({S}, {A}) "
                     f"probabilities, got shape {pol.shape} dtype {pol.dtype}")  # fmt: skip


def _on_entries(x, rows, cols, S: int):
    """A reward of the model (None, (S, A), (S, A, S) or CSR (S*A, S)) at the entries
    ``(rows, cols)`` of a kernel in the (S*A, S) layout; 0 outside a sparse reward's pattern."""
    if x is None:
        return np.zeros(rows.size)
    if sp.issparse(x):
        return np.asarray(sp.csr_array(x)[rows, cols], dtype=np.float64).ravel()
    x = np.asarray(x)
    return x.reshape(-1)[rows] if x.ndim == 2 else x.reshape(-1, S)[rows, cols]


class RCMDPEnv(gymnasium.Env):
    """An :class:`rcmdp.RCMDP` as a gymnasium environment (Discrete observations and actions).

    Parameters
    ----------
    model : RCMDP
    lam : float
        Lagrange multiplier: nature's worst case is for ``r + lam * d``, and
        ``info["lagrangian"]`` is ``r + lam * d`` of the step.
    worst_case_v : (S,) float array, optional
        If given, next states are drawn from ``model.worst_case(worst_case_v, lam)`` (for an
        s-rectangular model its kernel, nature's answer to the randomised policy optimal at
        ``worst_case_v``; nature's
        kernel against this value, e.g. ``model.solve(lam).v``), else from the nominal ``P``.
    horizon : int >= 1, optional
        ``truncated`` is True at step ``horizon`` of an episode.
    seed : int, optional
        Seeds ``np_random`` (as ``reset(seed=seed)`` would); later ``reset(seed=None)`` calls
        keep the generator.
    terminal : (S,) bool array, optional
        ``terminated`` is True when the next state is in this mask (e.g. the absorbing state of
        :func:`from_gymnasium`).

    ``reset(seed=, options=)`` draws ``s0`` from ``model.p0``, or starts in
    ``options["state"]``. ``step(a)`` draws ``s'`` from row ``s*A + a`` of the kernel, kept as
    CSR ``self.kernel`` (``(S*A, S)``), with ``self.np_random`` (inverse CDF of one uniform), so
    every draw comes from gymnasium's seeded generator: same seed and actions, same episode. It
    returns ``(s', r(s, a, s'), terminated, truncated, info)`` with ``info = {"constraint":
    d(s, a, s'), "lagrangian": r + lam * d}`` (``d = 0`` without a constraint reward). Rewards
    are per transition or per pair as in the model; a transition outside a sparse reward's
    pattern (a state nature added in the worst case) earns 0, the model's convention.
    Stepping after the end of an episode continues from the last state.
    """

    metadata = {"render_modes": []}

    def __init__(self, model, lam=0.0, worst_case_v=None, horizon=None, seed=None, terminal=None):
        S, A = model.n_states, model.n_actions
        self.model, self.lam = model, finite_scalar(lam, "lam")
        self.observation_space = spaces.Discrete(S)
        self.action_space = spaces.Discrete(A)
        if horizon is not None and (
            isinstance(horizon, bool) or not isinstance(horizon, numbers.Integral) or horizon < 1
        ):
            raise ValueError(f"horizon: expected an integer >= 1 or None, got {horizon!r}")
        self.horizon = horizon
        if terminal is not None:
            terminal = np.asarray(terminal)
            if terminal.dtype != np.bool_ or terminal.shape != (S,):
                raise ValueError(f"terminal: expected a boolean mask of shape ({S},)")
        self.terminal = terminal
        kernel = model.P if worst_case_v is None else model.worst_case(worst_case_v, self.lam)
        if worst_case_v is not None and model.rectangular == "s":
            kernel = kernel[0]  # (kernel, policy): nature's answer to the policy greedy at v
        self.kernel = sp.csr_array(kernel if sp.issparse(kernel) else kernel.reshape(S * A, S))
        self.kernel.sum_duplicates()
        rows = np.repeat(np.arange(S * A), np.diff(self.kernel.indptr))
        cols = self.kernel.indices
        self._r = _on_entries(model.r, rows, cols, S)
        self._d = _on_entries(model.d, rows, cols, S)
        self._state, self._t = None, 0
        if seed is not None:
            super().reset(seed=seed)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        start = None if options is None else options.get("state")
        if start is None:
            self._state = int(self.np_random.choice(self.model.n_states, p=self.model.p0))
        elif self.observation_space.contains(start):
            self._state = int(start)
        else:
            raise ValueError(f"options: 'state' must lie in {self.observation_space}, got {start}")
        self._t = 0
        return self._state, {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("step: call reset() first")
        if not self.action_space.contains(action):
            raise ValueError(f"action: expected an element of {self.action_space}, got {action!r}")
        k = self._state * self.model.n_actions + int(action)
        lo, hi = self.kernel.indptr[k], self.kernel.indptr[k + 1]
        cum = np.cumsum(self.kernel.data[lo:hi])
        j = int(np.searchsorted(cum, self.np_random.random() * cum[-1], side="right"))
        if j == hi - lo:  # u * total rounded up to total: the last entry of positive mass
            j = int(np.searchsorted(cum, cum[-1], side="left"))
        e = lo + j
        self._state, self._t = int(self.kernel.indices[e]), self._t + 1
        r, d = float(self._r[e]), float(self._d[e])
        terminated = bool(self.terminal is not None and self.terminal[self._state])
        truncated = bool(self.horizon is not None and self._t >= self.horizon)
        info = {"constraint": d, "lagrangian": r + self.lam * d}
        return self._state, r, terminated, truncated, info
