"""The robust constrained MDP: model construction, robust solves and evaluation.

Conventions (see the user guide, docs/data.md):

* ``P`` is the nominal kernel ``pbar``: a dense ``(S, A, S)`` array, or a scipy.sparse matrix of
  shape ``(S*A, S)`` whose row ``s*A + a`` is ``pbar[s, a]``. Sparse input is canonicalised once
  (CSR, sorted indices, duplicates summed) on a copy: the caller's matrix is never modified.
* ``r`` and ``d`` are rewards, ``(S, A)`` or ``(S, A, S)`` (with sparse ``P``: ``(S, A)`` or a sparse
  matrix with ``P``'s pattern). ``d = -cost`` as in the paper: the constraint is
  ``rho(pi, d) >= beta``.
* ``budget`` is the L1 radius ``psi`` of the s,a-rectangular set
  ``{p in simplex : ||p - pbar[s, a]||_1 <= psi[s, a]}``; with ``rectangular="s"`` it is the
  budget ``kappa[s]`` that the actions of ``s`` share: ``sum_a ||p_a - pbar[s, a]|| <= kappa[s]``.
* ``support="simplex"``: the paper's set, nature may move mass to any state.
  ``support="nominal"``: only to states in the nominal support (nonzero entries of dense ``P``;
  stored entries, even explicit zeros, of sparse ``P``), the convention of CRAAM.

The model keeps references to the validated float64 arrays (no copy when they are already
contiguous float64): do not modify them afterwards.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from . import _seams
from ._archive import model_arrays, read_arguments, write
from ._convert import (
    AMBIGUITIES,
    RECTANGULARITIES,
    budget_arg,
    dense_pattern,
    kernel_arrays,
    model_bounds,
    model_weights,
    on_pattern,
    reward_arrays,
    shaping_arg,
)
from ._core import Model as CoreModel
from ._mdptoolbox import mdptoolbox_arrays
from ._repr import summarize
from ._shards import check_directory, shard_ranges, write_model
from ._tables import kernel_from_transitions, to_transitions
from ._validate import (
    check_finite,
    choice,
    distribution,
    finite_scalar,
    float_array,
    gamma_value,
    max_iter_value,
    real_scalar,
    threads_value,
    tol_value,
)
from .ambiguity import bayes_budgets, hoeffding_budget, posterior_mean_kernel
from .results import FiniteHorizonSolution, PolicyGradient, Solution

SUPPORTS = ("simplex", "nominal")
METHODS = ("vi", "pi")
REWARDS = ("lagrangian", "r", "d")
#: The core's default cap on nature's policy-iteration steps in :meth:`RCMDP.evaluate`.
EVALUATE_MAX_ITER = 10_000


def _constraints(d, n_states: int, n_actions: int, csr):
    """``([(flat, kind), ...], vector)``: the K constraint rewards in the kernel's layout, and
    whether they were given as several (a list, or a stacked ``(K, S, A)`` / ``(K, S, A, S)``
    array), in which case ``beta``, ``lam`` and constraint values are (K,) arrays."""
    if d is None:
        return [], False
    if isinstance(d, (list, tuple)):
        if len(d) == 0:
            raise ValueError("d: expected at least one constraint reward (K >= 1), got none")
        return [reward_arrays(x, f"d[{k}]", n_states, n_actions, csr) for k, x in enumerate(d)], True
    if isinstance(d, np.ndarray) and d.ndim in (3, 4) and d.shape != (n_states, n_actions, n_states):
        arr = float_array(d, "d")
        if arr.shape[0] == 0:
            raise ValueError("d: expected at least one constraint reward (K >= 1), got none")
        if arr.shape[1:] not in ((n_states, n_actions), (n_states, n_actions, n_states)):
            raise ValueError(
                f"d: expected (S, A), (S, A, S), (K, S, A) or (K, S, A, S) with S = {n_states}, "
                f"A = {n_actions}, got {arr.shape}"
            )
        return [reward_arrays(x, f"d[{k}]", n_states, n_actions, csr) for k, x in enumerate(arr)], True
    return [reward_arrays(d, "d", n_states, n_actions, csr)], False


def _beta(beta, n_constraints: int, vector: bool):
    """A float (one constraint as one array, or none), else a (K,) array."""
    if not vector:
        if np.ndim(beta) != 0:
            raise ValueError(
                f"beta: expected a float for a model with {n_constraints} constraint(s) given "
                f"as one array, got shape {np.shape(beta)} (pass d as a list for several)"
            )
        return finite_scalar(beta, "beta")
    if np.ndim(beta) == 0:
        return np.full(n_constraints, finite_scalar(beta, "beta"))
    vec = float_array(beta, "beta", ndim=(1,))
    if vec.shape != (n_constraints,):
        raise ValueError(
            f"beta: expected one threshold per constraint, shape ({n_constraints},), got "
            f"{vec.shape}"
        )
    check_finite(vec, "beta")
    return vec.copy()


def _rebuild(args: dict) -> RCMDP:
    return RCMDP(**args)


class RCMDP:
    """A robust constrained MDP with s,a-rectangular L1 ambiguity sets (Russel et al., section 2).

    Parameters
    ----------
    P : (S, A, S) float64 array, or scipy.sparse (S*A, S)
        Nominal transition probabilities ``pbar``; each row a distribution (within 1e-9).
    r : (S, A) or (S, A, S) float64 array (sparse P: (S, A) or sparse with P's pattern)
        Rewards.
    gamma : float in [0, 1]
        Discount factor; ``gamma = 1`` only with a finite horizon (``solve(horizon=T)``).
    budget : float or (S, A) float64 array; with ``rectangular="s"``, float or (S,)
        Radius ``psi`` of every ambiguity ball (or each state's shared budget ``kappa``).
    d : like ``r``, optional
        Constraint rewards, ``d = -cost``; the constraint is ``rho(pi, d) >= beta``.
    beta : float
        Constraint threshold (used by the learning algorithms).
    p0 : (S,) float64, optional
        Initial distribution; uniform by default.
    support : "simplex" or "nominal"
        Where nature may move mass (see module docstring).
    ambiguity : "l1", "l1w", "linf", "kl", "kl_penalty", "l2" or "burg"
        The set around each row: ``||p - pbar||_1 <= budget`` (default), ``sum_j weights_j
        |p_j - pbar_j| <= budget``, ``max_j |p_j - pbar_j| <= budget``, or ``KL(p || pbar) <=
        budget`` (KL keeps ``pbar``'s support whatever ``support`` says). ``"kl_penalty"``: a
        penalised KL nature (the KL setting of Kitamura et al., ICLR 2025), ``budget`` the
        temperature ``tau >= 0``: nature minimises ``p . v + tau KL(p || pbar)``, its kernel is
        the Gibbs tilt ``p ~ pbar exp(-v / tau)``, and a row's robust value is the penalised
        minimum ``r + gamma (-tau log sum_j pbar_j exp(-v_j / tau))`` (as in the paper; not
        ``r + gamma p . v``), so ``evaluate``, ``robust_return`` and the gradients include the
        penalty. ``tau = 0`` is the plain minimum over ``pbar``'s support; large ``tau`` tends to
        the nominal MDP, and ``with_budget(0)`` gives the nominal MDP itself (as for ``bounds``).
        The tilt keeps ``pbar``'s support whatever ``support`` says; ``rectangular="s"`` is
        refused. ``"l2"``: ``||p - pbar||_2 <= budget`` (exact, by the projection path
        ``proj_simplex(pbar - t z)``); a sparse P needs ``support="nominal"``. ``"burg"``: the
        Burg entropy ``sum_j pbar_j log(pbar_j / p_j) <= budget`` (``KL(pbar || p)``; keeps
        ``pbar``'s support whatever ``support`` says).
    weights : with ``ambiguity="l1w"``, (S,) (per next state), (S, A, S) (dense P) or a sparse
        matrix with P's pattern; finite and > 0. A sparse P in simplex support needs ``(S,)``
        weights (the states off its pattern are weighed too).
    bounds : (lower, upper), optional; only with ``ambiguity="linf"``
        Explicit interval sets (the interval-MDP convention): nature picks each row ``p`` in
        the simplex with ``lower <= p <= upper``. Each bound is (S, A, S) for a dense P; for a
        sparse P a sparse matrix with P's pattern or the (nnz,) values on P's stored entries,
        and ``support="nominal"`` (transitions off the pattern stay 0). Finite, with ``0 <=
        lower <= P <= upper <= 1``. The bounds alone define the set: ``budget`` must be 0 and
        is not read (the model is robust all the same); ``rectangular="s"`` is refused.
    rectangular : "sa" or "s"
        ``"sa"``: s,a-rectangular sets (one budget per pair). ``"s"``: s-rectangular sets, one
        budget per state shared by its actions, ``sum_a ||p_a - pbar[s, a]|| <= kappa[s]``
        (``ambiguity`` "l1", "l1w" or "linf", exact after Ho, Petrik & Wiesemann 2021; "kl":
        ``sum_a KL(p_a || pbar[s, a]) <= kappa[s]`` and "l2": ``sum_a ||p_a - pbar[s, a]||_2 <=
        kappa[s]``, by the level search of Ho, Petrik & Wiesemann 2022, to rounding). Their
        optimal policies are randomised: ``solve`` returns (S, A) probabilities,
        ``solve(horizon=T)`` (T, S, A) stage policies, ``worst_case`` the kernel together with
        the policy it answers; ``train`` and ``solve_constrained`` take them (nature answers
        the current policy).
    shaping_r, shaping_d : (phi, next), optional
        Potential shaping of ``r`` (or ``d``): every transition earns
        ``phi[s] - next * phi[s']`` on top (paper, eq. "shape_reward", with ``next = 1``;
        ``next = gamma`` is the optimal-policy-preserving potential form of Ng et al. 1999).
        ``phi`` is (S,) float64. Sweeps keep their single shared sort. Built by
        :func:`rcmdp.lyapunov.shape` and :func:`rcmdp.lyapunov.stability_constraint`.
    """

    def __init__(
        self, P, r, gamma, budget, d=None, beta=0.0, p0=None, support="simplex",
        shaping_r=None, shaping_d=None, ambiguity="l1", weights=None, rectangular="sa",
        bounds=None,
    ):  # fmt: skip
        self.support = choice(support, "support", SUPPORTS)
        self.ambiguity = choice(ambiguity, "ambiguity", AMBIGUITIES)
        self.rectangular = choice(rectangular, "rectangular", RECTANGULARITIES)
        if self.rectangular == "s" and self.ambiguity in ("kl_penalty", "burg"):
            raise ValueError(
                "rectangular: s-rectangular sets (rectangular='s') are implemented for ambiguity "
                f"'l1', 'l1w', 'linf', 'kl' and 'l2', not {self.ambiguity!r}"
            )
        self.gamma = gamma_value(gamma)
        n_states, n_actions, data, indptr, indices, csr = kernel_arrays(P)
        self.n_states, self.n_actions = n_states, n_actions
        self._csr = csr
        self._p_flat = data
        r_flat, r_kind = reward_arrays(r, "r", n_states, n_actions, csr)
        self._ds, self._d_vector = _constraints(d, n_states, n_actions, csr)
        self.n_constraints = len(self._ds)
        d_flat, d_kind = self._ds[0] if self._ds else (None, "sa")
        self._r, self._r_kind, self._d, self._d_kind = r_flat, r_kind, d_flat, d_kind
        # float, or flat (S*A,) ("sa") or (S,) ("s")
        self._budget = budget_arg(budget, n_states, n_actions, self.rectangular)
        self.beta = _beta(beta, self.n_constraints, self._d_vector)
        self.p0 = (
            np.full(n_states, 1.0 / n_states) if p0 is None else distribution(p0, "p0", n_states)
        )
        self.shaping_r = shaping_arg(shaping_r, "shaping_r", n_states)
        self.shaping_d = shaping_arg(shaping_d, "shaping_d", n_states)
        if self.shaping_d is not None and d_flat is None:
            raise ValueError("shaping_d: needs a model with a constraint reward d (zeros are fine)")
        if self.shaping_d is not None and self.n_constraints > 1:
            raise ValueError("shaping_d: shapes a single constraint; this model has several")
        self._set_weights = model_weights(
            weights, self.ambiguity, n_states, n_actions, csr, self.support
        )
        self.weights = weights
        self._bounds = model_bounds(
            bounds, self.ambiguity, self.rectangular, self._budget, data, n_states, n_actions, csr
        )
        self.bounds = bounds
        self._core_arrays(data, indptr, indices, r_flat, r_kind)
        self._model = self._make_core(d_flat, d_kind)
        self._cores = {0: self._model}  # one core model per constraint, built when first used
        self._lagrangian_core = (None, None)  # (lam bytes, core) of the last vector lam

    def _core_arrays(self, data, indptr, indices, r_flat, r_kind) -> None:
        """The arrays the core models borrow: this model's own, or, for a dense P sparse
        enough, those on the sparse pattern of its nonzeros (:func:`dense_pattern`), which the
        core sweeps at the cost of its stored entries: the same model as that sparse P."""
        S, A = self.n_states, self.n_actions
        pattern = None
        w = self._set_weights
        if self._csr is None:
            transition = [flat for flat, kind in [(r_flat, r_kind), *self._ds] if kind == "transition"]
            pattern = dense_pattern(
                data, S, A, transition, self.support, self.ambiguity, w, self._bounds
            )
        self._pattern = pattern
        self._core_support, self._core_weights, self._core_bounds = (
            self.support, self._set_weights, self._bounds
        )
        simplex_w = w is not None and self.support == "simplex" and w.size == S
        if pattern is None:
            self._core_args = (S, A, data, indptr, indices, r_flat, r_kind)
            if simplex_w and self._csr is not None:
                # The stored entries' weights, then one per next state (off each pattern).
                self._core_weights = np.concatenate([w[self._csr.indices], w])
            return
        p_data, p_indptr, p_indices, pos = pattern
        self._core_args = (S, A, p_data, p_indptr, p_indices, on_pattern(r_flat, r_kind, pattern), r_kind)
        if w is not None:
            on = w[p_indices] if w.size == S else w[pos]
            self._core_weights = np.concatenate([on, w]) if simplex_w else np.ascontiguousarray(on)
        if self._bounds is not None:
            self._core_bounds = tuple(on_pattern(b, "transition", pattern) for b in self._bounds)
            # No state off the pattern has room (upper = 0 there): the pattern is the support.
            self._core_support = "nominal"

    def _make_core(self, d_flat, d_kind):
        """A core model over this model's arrays with the constraint reward ``d_flat``."""
        return CoreModel(
            *self._core_args, on_pattern(d_flat, d_kind, self._pattern), d_kind, self._budget,
            self.gamma, self._core_support, self.shaping_r, self.shaping_d, self.ambiguity,
            self._core_weights, self.rectangular, self._core_bounds,
        )  # fmt: skip

    # -- construction helpers -------------------------------------------------------------
    @classmethod
    def from_counts(
        cls, counts, r, gamma, delta, d=None, beta=0.0, p0=None, support="simplex",
        method="hoeffding", prior=1.0, samples=2000, seed=0,
    ):  # fmt: skip
        """The paper's data-driven model: empirical frequencies and Hoeffding budgets.

        ``counts`` is ``(S, A, S)`` (dense) or ``(S*A, S)`` (sparse). Pairs never visited get a
        self-loop as nominal row and budget 2 (anything goes in the simplex support).
        ``method="bayes"``: posterior-mean kernel and :func:`rcmdp.bayesian_budget` budgets
        (``prior``, ``samples``, ``seed`` are passed to it); far smaller at equal ``delta``.
        """
        if choice(method, "method", ("hoeffding", "bayes")) == "bayes":
            means, budget = bayes_budgets(counts, delta, prior, samples, seed, None)
            P = posterior_mean_kernel(means, *budget.shape, sp.issparse(counts))
            return cls(P, r, gamma, budget, d=d, beta=beta, p0=p0, support=support)
        budget = hoeffding_budget(counts, delta)
        n_states, n_actions = budget.shape
        if sp.issparse(counts):
            c = sp.csr_array(counts, dtype=np.float64)
            n = np.asarray(c.sum(axis=1)).ravel()
            unseen = np.flatnonzero(n == 0)
            loops = sp.csr_array(
                (np.ones(unseen.size), (unseen, unseen // n_actions)), shape=c.shape
            )
            scale = sp.diags_array(1.0 / np.where(n > 0, n, 1.0))
            P = sp.csr_array(scale @ c + loops)
        else:
            c = np.asarray(counts, dtype=np.float64)
            n = c.sum(axis=2, keepdims=True)
            P = np.divide(c, n, out=np.zeros_like(c), where=n > 0)
            s_idx, a_idx = np.nonzero(n[..., 0] == 0)
            P[s_idx, a_idx, s_idx] = 1.0
        return cls(P, r, gamma, budget, d=d, beta=beta, p0=p0, support=support)

    @classmethod
    def from_mdptoolbox(cls, P, R, discount, budget=0.0, *, d=None, beta=0.0, p0=None,
                        support="simplex", **options) -> RCMDP:  # fmt: skip
        """A model from pymdptoolbox / mdptoolbox-hiive arrays: ``P`` (A, S, S) or A (S, S)
        matrices (dense or scipy.sparse), ``R`` (S, A), (S,), (A, S, S) or A (S, S) matrices,
        ``discount`` the model's ``gamma``; ``budget``, ``d``, ``beta``, ``p0``, ``support`` and
        any other ``options`` (``ambiguity``, ...) as for :class:`RCMDP`
        (:func:`rcmdp.adapters.mdptoolbox.from_mdptoolbox`)."""
        kernel, r = mdptoolbox_arrays(P, R)
        return cls(kernel, r, discount, budget, d=d, beta=beta, p0=p0, support=support,
                   **options)  # fmt: skip

    @classmethod
    def from_transitions(cls, table, gamma, budget, *, n_states=None, n_actions=None, beta=0.0,
                         p0=None, support="simplex", sparse=None, columns=None,
                         reward_kind="auto") -> RCMDP:  # fmt: skip
        """A model from a table of rows ``(s, a, s_next, p, r[, d])`` (numpy or pandas):
        duplicates summed, sparse when smaller. ``n_states`` / ``n_actions`` default to the
        largest index + 1; ``sparse`` (None: whichever takes less memory) picks the kernel's
        layout; ``columns`` names a DataFrame's columns; ``reward_kind`` says whether ``r``
        depends on ``s_next`` (:func:`rcmdp.transitions.from_transitions`)."""
        P, r, d = kernel_from_transitions(
            table, n_states=n_states, n_actions=n_actions, sparse=sparse, columns=columns,
            reward_kind=reward_kind,
        )  # fmt: skip
        return cls(P, r, gamma, budget, d=d, beta=beta, p0=p0, support=support)

    def to_transitions(self, as_frame: bool = False):
        """The table of rows ``(s, a, s_next, p, r[, d])`` (see :mod:`rcmdp.transitions`)."""
        return to_transitions(self, as_frame=as_frame)

    def save(self, path) -> None:
        """Write the model to an ``.npz`` file (format: :mod:`rcmdp.io`); exact round trip."""
        write(path, model_arrays(self))

    def save_shards(self, directory, n_shards=None, *, ranges=None) -> None:
        """Write the model as shards for :class:`rcmdp.distributed.ShardedRCMDP`: one file per
        contiguous range of states (every action's row of P over global state indices, and
        the rows' rewards, budgets, weights or bounds) and a manifest (gamma, the set's
        options, p0, beta, S, A, the ranges); format in docs/distributed.md.

        ``n_shards`` even ranges, or ``ranges``: ``[(lo, hi), ...]`` in state order, tiling
        ``[0, S)`` (uneven sizes allowed). Files are written atomically, the manifest last.
        Models given several constraints are refused (one ``d`` at most)."""
        check_directory(directory)
        if self.n_constraints > 1:
            raise ValueError("d: shards hold one constraint reward; this model has several")
        ranges = shard_ranges(self.n_states, n_shards, ranges)
        arrays = dict(
            kernel="dense" if self._csr is None else "sparse", p=self._p_flat,
            indptr=self._core_args[3], indices=self._core_args[4], r=self._r,
            r_kind=self._r_kind, d=self._d, d_kind=self._d_kind, budget=self._budget,
            rectangular=self.rectangular, weights=self._set_weights, bounds=self._bounds,
        )  # fmt: skip
        fields = dict(
            n_states=self.n_states, n_actions=self.n_actions, gamma=self.gamma,
            support=self.support, ambiguity=self.ambiguity,
            beta=float(np.ravel(self.beta)[0]) if np.ndim(self.beta) else float(self.beta),
            p0=self.p0,
            shaping_r=self.shaping_r, shaping_d=self.shaping_d,
        )  # fmt: skip
        write_model(directory, ranges, arrays, fields)

    @classmethod
    def load(cls, path) -> RCMDP:
        """Read a model written by :meth:`save` (format: :mod:`rcmdp.io`)."""
        path, args, kwargs = read_arguments(path)
        try:
            return cls(*args, **kwargs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: invalid model data ({exc})") from None

    def _constructor_args(self) -> dict:
        return dict(
            P=self.P, r=self.r, gamma=self.gamma, budget=self.budget, d=self.d, beta=self.beta,
            p0=self.p0, support=self.support, shaping_r=self.shaping_r, shaping_d=self.shaping_d,
            ambiguity=self.ambiguity, weights=self.weights, rectangular=self.rectangular,
            bounds=self.bounds,
        )  # fmt: skip

    def replace(self, **changes) -> RCMDP:
        """A copy with some constructor arguments changed (arrays are shared, not copied)."""
        args = self._constructor_args()
        unknown = set(changes) - set(args)
        if unknown:
            raise TypeError(f"replace: unknown argument(s) {sorted(unknown)}")
        args.update(changes)
        return RCMDP(**args)

    def __reduce__(self):
        # Pickled as its constructor arguments (numpy / scipy arrays), so that models cross
        # process boundaries (multiprocessing, Ray's object store); rebuilt and revalidated.
        return (_rebuild, (self._constructor_args(),))

    def with_budget(self, budget) -> RCMDP:
        """The same model with another budget (0 gives the nominal MDP). A model with explicit
        ``bounds`` has no budget: ``with_budget(0)`` drops the bounds (the nominal MDP), any
        other budget raises ValueError. With ``ambiguity="kl_penalty"`` the budget is a
        temperature and ``tau = 0`` the plain minimum: ``with_budget(0)`` drops the set (the
        nominal MDP, ``ambiguity="l1"``); ``replace(budget=0)`` keeps it."""
        if self.bounds is not None:
            if np.any(np.asarray(budget) != 0):
                raise ValueError(
                    "budget: this model's set is given by explicit bounds, not a budget; "
                    "only with_budget(0), the nominal MDP, is defined"
                )
            return self.replace(budget=budget, bounds=None)
        if self.ambiguity == "kl_penalty" and np.all(np.asarray(budget) == 0):
            # A temperature of 0 is the plain minimum, not the nominal MDP: drop the set
            # (replace(budget=0) keeps it).
            return self.replace(budget=budget, ambiguity="l1")
        return self.replace(budget=budget)

    # -- views ------------------------------------------------------------------------------
    @property
    def is_sparse(self) -> bool:
        return self._csr is not None

    @property
    def P(self):
        """The nominal kernel: (S, A, S) array or (S*A, S) CSR array (canonical)."""
        if self._csr is not None:
            return self._csr
        return self._p_flat.reshape(self.n_states, self.n_actions, self.n_states)

    def _reward_view(self, flat, kind):
        if flat is None:
            return None
        if kind == "sa":
            return flat.reshape(self.n_states, self.n_actions)
        if self._csr is None:
            return flat.reshape(self.n_states, self.n_actions, self.n_states)
        return sp.csr_array((flat, self._csr.indices, self._csr.indptr), shape=self._csr.shape)

    @property
    def r(self):
        return self._reward_view(self._r, self._r_kind)

    @property
    def d(self):
        """The constraint reward(s): like ``r``, or a list of K of them (several constraints)."""
        if self._d_vector:
            return [self._reward_view(flat, kind) for flat, kind in self._ds]
        return self._reward_view(self._d, self._d_kind)

    @property
    def has_constraint(self) -> bool:
        return self.n_constraints > 0

    @property
    def core_model(self):
        """The compiled core's model (``rcmdp._core.Model``) behind this one, for the sampler."""
        return self._model

    def flat_reward(self, reward="r") -> tuple[np.ndarray, str]:
        """``(values, kind)``: the reward ``"r"``, ``"d"`` or ``("d", k)`` as the model holds
        it, in the kernel's layout. ``kind="sa"``: one value per pair, row ``s*A + a``,
        (S*A,); ``"transition"``: one per kernel entry, (S*A*S,) dense or, sparse, on ``P``'s
        stored entries in ``P.data``'s order. A read-only view: do not modify it."""
        if reward != "r" and not (reward == "d" or isinstance(reward, tuple)):
            raise ValueError(f"reward: expected 'r', 'd' or ('d', k), got {reward!r}")
        name, k = self.check_reward(reward)
        return (self._r, self._r_kind) if name == "r" else self._ds[k]

    def weights_array(self) -> np.ndarray | None:
        """The weighted-L1 set's weights as validated, flat in ``P``'s layout ((S,) when given
        per next state); None for other sets. A read-only view."""
        return self._set_weights

    def bounds_arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The explicit bounds ``(lower, upper)`` of ``ambiguity="linf"`` as validated, flat
        in ``P``'s layout; None without. Read-only views."""
        return self._bounds

    @property
    def several_constraints(self) -> bool:
        """Whether ``d`` was given as several constraints (a list or a stacked array): then
        ``beta``, multipliers and constraint values are (K,) arrays; else floats."""
        return self._d_vector

    def budget_array(self) -> np.ndarray:
        """The budget as an (S, A) array (an (S,) array for ``rectangular="s"``)."""
        shape = (self.n_states,) if self.rectangular == "s" else (self.n_states, self.n_actions)
        if isinstance(self._budget, float):
            return np.full(shape, self._budget)
        return self._budget.reshape(shape)

    @property
    def budget(self):
        """The budget as given: a float, or an (S, A) array ((S,) for ``rectangular="s"``; a
        view, do not modify)."""
        if isinstance(self._budget, float):
            return self._budget
        return self.budget_array()

    def __repr__(self) -> str:
        # The set and its budget say what nature may do: two models that differ only there
        # (FrozenLake at budget 0 and at 0.2) must not print alike.
        kind = f"sparse, nnz={self._p_flat.size}" if self.is_sparse else "dense"
        if self._pattern is not None:
            kind = f"dense, swept as its sparse pattern, nnz={self._pattern[0].size}"
        nature = "bounds" if self.bounds is not None else f"budget={summarize(np.asarray(self.budget))}"
        return (
            f"RCMDP(S={self.n_states}, A={self.n_actions}, gamma={self.gamma}, {kind}, "
            f"ambiguity={self.ambiguity!r}, {nature}, support={self.support!r}, "
            f"constraints={self.n_constraints}"
            + (", rectangular='s')" if self.rectangular == "s" else ")")
        )

    # -- the interface of the solvers and learners above the model ----------------------------
    def check_reward(self, reward) -> tuple[str, int | None]:
        """``"lagrangian" | "r" | "d" | ("d", k)`` as ``(name, k)``; ``k`` is None unless "d".
        Raises ValueError naming ``reward`` for anything else (or "d" with several)."""
        if isinstance(reward, tuple):
            if len(reward) != 2 or reward[0] != "d":
                raise ValueError(f"reward: expected ('d', k), got {reward!r}")
            k = reward[1]
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
                raise TypeError(f"reward: the constraint index k must be an integer, got {k!r}")
            if not 0 <= k < self.n_constraints:
                raise ValueError(
                    f"reward: constraint index {k} out of range for a model with "
                    f"{self.n_constraints} constraint(s)"
                )
            return "d", int(k)
        choice(reward, "reward", REWARDS)
        if reward != "d":
            return reward, None
        if self.n_constraints == 0:
            raise ValueError("reward: 'd' needs a model with a constraint reward d")
        if self.n_constraints > 1:
            raise ValueError(
                f"reward: 'd' is ambiguous with {self.n_constraints} constraints; pass ('d', k)"
            )
        return "d", 0

    def _lam(self, lam):
        """A float (one constraint given as one array) or a (K,) array (several constraints)."""
        if not self._d_vector:
            lam = real_scalar(lam, "lam")
            if not np.isfinite(lam):
                raise ValueError(f"lam: expected a finite number, got {lam}")
            if lam != 0.0 and self._d is None:
                raise ValueError("lam: a nonzero lam needs a model with a constraint reward d")
            return lam
        K = self.n_constraints
        if np.ndim(lam) == 0:
            lam = real_scalar(lam, "lam")
            if lam != 0.0 and K != 1:
                raise ValueError(f"lam: expected one multiplier per constraint, shape ({K},)")
            return np.full(K, lam)
        vec = float_array(lam, "lam", shape=(K,))
        check_finite(vec, "lam")
        return vec

    def _core_for(self, k: int):
        """The core model whose constraint reward is ``d_k``."""
        if k not in self._cores:
            self._cores[k] = self._make_core(*self._ds[k])
        return self._cores[k]

    def _core_for_lam(self, lam: np.ndarray):
        """``(core, w_d)`` for ``r + sum_k lam_k d_k``: one constraint's core when a single
        ``lam_k`` is nonzero, else a core over the combined reward (cached for the last lam)."""
        nonzero = np.flatnonzero(lam)
        if nonzero.size == 0:
            return self._model, 0.0
        if nonzero.size == 1:
            return self._core_for(int(nonzero[0])), float(lam[nonzero[0]])
        key = lam.tobytes()
        if self._lagrangian_core[0] != key:
            flat, kind = self._combined_d(lam)
            self._lagrangian_core = (key, self._make_core(flat, kind))
        return self._lagrangian_core[1], 1.0

    def _check_value_scale(self, name, k, lam, steps) -> None:
        """Refuse rewards whose values overflow float64 (the core would stop at an infinite
        value and name its own internal vector): ``r + lam . d`` itself (a huge ``lam``), or
        ``steps`` of it (``1 / (1 - gamma)`` for discounted values, ``T`` for a horizon)."""
        if "_reward_max" not in self.__dict__:
            self._reward_max = [float(np.max(np.abs(self._r), initial=0.0))] + [
                float(np.max(np.abs(flat), initial=0.0)) for flat, _ in self._ds
            ]  # fmt: skip
        big = self._reward_max
        if name == "r":
            scale = big[0]
        elif name == "d":
            scale = big[1 + k]
        else:
            with np.errstate(over="ignore"):
                scale = big[0] + float(np.sum(np.abs(np.atleast_1d(lam)) * big[1:]))
            if not np.isfinite(scale):
                raise ValueError(f"lam: r + lam . d overflows float64 (lam = {lam})")
        if not np.isfinite(scale * steps):
            if name == "lagrangian" and np.isfinite(big[0] * steps):
                raise ValueError(f"lam: r + lam . d over {steps:.3g} steps overflows float64 "
                                 f"(lam = {lam})")  # fmt: skip
            raise ValueError(
                f"gamma: rewards up to {scale:.3g} summed over {steps:.3g} steps "
                f"(gamma = {self.gamma}) give values beyond float64"
            )

    def _combined_d(self, lam):
        """``sum_k lam_k d_k`` in one layout ('sa' if every d_k is, else per transition)."""
        if all(kind == "sa" for _, kind in self._ds):
            return sum(w * flat for w, (flat, _) in zip(lam, self._ds)), "sa"
        S, A = self.n_states, self.n_actions
        if self._csr is None:
            repeats = np.full(S * A, S)
        else:
            repeats = np.diff(self._csr.indptr)
        total = 0.0
        for w, (flat, kind) in zip(lam, self._ds):
            total = total + w * (np.repeat(flat, repeats) if kind == "sa" else flat)
        return np.ascontiguousarray(total, dtype=np.float64), "transition"

    def _target(self, lam, reward="lagrangian", steps=1.0):
        """``(core model, w_r, w_d)``: the reward ``w_r r + w_d d`` of one core model, whose
        values (sums of ``steps`` rewards) are checked to fit in float64."""
        name, k = self.check_reward(reward)
        lam = self._lam(lam)
        self._check_value_scale(name, k, lam, steps)
        if name == "r":
            return self._model, 1.0, 0.0
        if name == "d":
            return self._core_for(k), 0.0, 1.0
        if not self._d_vector:
            return self._model, 1.0, lam
        core, w_d = self._core_for_lam(lam)
        return core, 1.0, w_d

    def _nature_weights(self, core, lam, nature):
        """Nature's weights for ``nature`` on ``core`` (the reward's own core model)."""
        c, w_r, w_d = self._target(lam, nature)
        if c is not core and w_d != 0.0:
            raise ValueError(
                "nature: with several constraints, nature's value must use the gradient's own "
                "constraint reward (or 'r', 'same', 'nominal')"
            )
        return w_r, w_d

    def _value(self, v) -> np.ndarray:
        v = float_array(v, "v", shape=(self.n_states,))
        check_finite(v, "v")
        return v

    def _one_state_short(self, policy) -> str:
        # gymnasium models carry one absorbing state more than the env: say so where it bites.
        if policy.shape[0] != self.n_states - 1:
            return ""
        return (
            f" (one state short: a model from rcmdp.adapters.gym.from_gymnasium has the env's "
            f"states and an absorbing state, index {self.n_states - 1}; "
            f"rcmdp.adapters.gym.from_env_policy(policy, model) pads an env's policy)"
        )

    def core_policy(self, policy):
        """``policy`` validated in the core's form: uint32 actions (S,), or flat float64
        probabilities (S*A,), row ``s*A + a``; ValueError / TypeError naming ``policy``."""
        pol = np.asarray(policy)
        if pol.ndim == 1:
            if not np.issubdtype(pol.dtype, np.integer):
                raise TypeError(
                    f"policy: a 1-D policy must hold integer actions, got dtype {pol.dtype}"
                )
            if pol.shape != (self.n_states,):
                raise ValueError(
                    f"policy: expected shape ({self.n_states},), got {pol.shape}"
                    f"{self._one_state_short(pol)}"
                )
            bad = np.flatnonzero((pol < 0) | (pol >= self.n_actions))
            if bad.size:
                raise ValueError(
                    f"policy: state {bad[0]} has action {pol[bad[0]]}, expected 0..{self.n_actions - 1}"
                )
            return np.ascontiguousarray(pol, dtype=np.uint32)
        if pol.ndim == 2:
            pi = float_array(pol, "policy", ndim=(2,))  # a TypeError names a wrong dtype first
            if pi.shape != (self.n_states, self.n_actions):
                raise ValueError(
                    f"policy: expected shape ({self.n_states}, {self.n_actions}), got {pi.shape}"
                    f"{self._one_state_short(pi)}"
                )
            check_finite(pi, "policy")
            if np.any(pi < 0):
                raise ValueError("policy: probabilities must be >= 0")
            sums = pi.sum(axis=1)
            bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
            if bad.size:
                raise ValueError(
                    f"policy: row {bad[0]} sums to {sums[bad[0]]}, expected a distribution"
                )
            return pi.reshape(-1)
        raise ValueError(
            f"policy: expected actions of shape ({self.n_states},) or probabilities of shape "
            f"({self.n_states}, {self.n_actions}), got shape {pol.shape}"
        )

    # -- the operators -------------------------------------------------------------------------
    def q(self, v, lam=0.0, reward="lagrangian", threads=None) -> np.ndarray:
        """Robust q-values of ``v``, (S, A): ``r'(s,a) + min_{p in P_sa} p . (r'_sa + gamma v)``.

        ``r' = r + lam * d`` (paper, eq. "rcmdp_bellman_optimality"), or ``r`` / ``d`` alone.
        s-rectangular models: the q-values under nature's answer to the optimal randomised
        policy of ``v`` (see :meth:`worst_case`), so that ``sum_a pi[s, a] q[s, a] = (T v)(s)``.
        """
        core, w_r, w_d = self._target(lam, reward)
        q = core.q(self._value(v), w_r, w_d, threads_value(threads))
        return q.reshape(self.n_states, self.n_actions)

    def bellman(self, v, lam=0.0, reward="lagrangian", threads=None):
        """One robust Bellman optimality sweep: ``(T v, greedy policy)``, both (S,).

        ``(T v)(s) = max_a q(s, a)`` with :meth:`q`'s robust q-values (paper, eq.
        "rcmdp_bellman_optimality"); the policy is the first maximiser. s-rectangular models:
        ``T v`` is the s-rectangular update (randomised policies) and the policy the most likely
        action of its optimal randomised policy (``worst_case(v)`` returns that policy).
        """
        core, w_r, w_d = self._target(lam, reward)
        tv, policy = core.bellman(self._value(v), w_r, w_d, threads_value(threads))
        return tv, policy.astype(np.int64)

    def worst_case(self, v, lam=0.0, reward="lagrangian", threads=None, policy=None):
        """The worst-case kernel against ``v`` for ``r + lam * d``, in P's layout.

        Dense models give an (S, A, S) array; sparse ones an (S*A, S) CSR array whose pattern is
        P's plus, in simplex support, the state that receives mass.

        s-rectangular models (``rectangular="s"``), whose nature answers a policy rather than
        each action, return ``(kernel, policy)``: nature's answer to ``policy`` ((S, A)
        probabilities or (S,) actions), by default to the optimal randomised policy of ``v``,
        which is returned (S, A). Rows the policy does not play keep ``pbar``.
        """
        core, w_r, w_d = self._target(lam, reward)
        pi = None
        if policy is not None:
            if self.rectangular != "s":
                raise ValueError(
                    "policy: only s-rectangular models (rectangular='s') answer a policy; the "
                    "s,a-rectangular worst case does not depend on it"
                )
            pi = self._policy_probabilities(policy)
        indptr, indices, data, answered = core.worst_case(
            self._value(v), w_r, w_d, threads_value(threads), pi
        )
        kernel = self._kernel_from_csr(indptr, indices, data)
        if answered is None:
            return kernel
        return kernel, answered.reshape(self.n_states, self.n_actions)

    def _policy_probabilities(self, policy) -> np.ndarray:
        """A validated policy as flat (S*A,) probabilities (actions become one-hot rows)."""
        pol = self.core_policy(policy)
        if pol.dtype == np.uint32:
            onehot = np.zeros((self.n_states, self.n_actions))
            onehot[np.arange(self.n_states), pol] = 1.0
            return onehot.reshape(-1)
        return np.ascontiguousarray(pol)

    def solve(
        self, lam=0.0, tol=1e-8, method="vi", max_iter=None, threads=None, horizon=None,
        terminal=None, reward="lagrangian",
    ) -> Solution | FiniteHorizonSolution:  # fmt: skip
        """Robust optimal value and policy for ``r' = r + lam * d`` (``reward``: that
        ``"lagrangian"``, or ``"r"``, ``"d"``, ``("d", k)`` alone, as for :meth:`q`).

        ``method="vi"``: synchronous (Jacobi) value iteration, stopped by the MacQueen bounds
        (valid for the robust operator, which is monotone and shift-equivariant), so that
        ``||v - v*||_inf <= tol``. ``method="pi"``: partial policy iteration (Ho, Petrik &
        Wiesemann 2021) with exact robust evaluation by policy iteration for nature and linear
        solves (faer LU for S <= 2048, GMRES above, preconditioned by an upwind symmetric
        Gauss-Seidel sweep when a plain probe converges slowly), under the same certificate.
        ``max_iter`` caps sweeps (VI) or improvements (PI); when it is hit, ``converged`` is
        False and ``residual`` says how far the certificate got. Ctrl-C stops between sweeps.

        s-rectangular models (``rectangular="s"``): ``policy`` is the optimal randomised policy,
        (S, A) probabilities, and ``q[s, a]`` the q-values under nature's answer to it
        (``sum_a policy[s, a] q[s, a] = v[s]`` at the fixed point).

        ``horizon=T`` solves the ``T``-stage problem instead, by robust backward induction from
        the terminal value ``terminal`` (S,) (zeros by default); ``gamma`` may then be 1.
        Returns a :class:`FiniteHorizonSolution` (``tol``, ``method`` and ``max_iter`` unused);
        s-rectangular models: its ``policy`` is (T, S, A), each stage's optimal randomised
        policy.
        """
        if horizon is not None:
            return self._solve_horizon(lam, horizon, terminal, threads, reward)
        if terminal is not None:
            raise ValueError("terminal: only meaningful with a finite horizon")
        self.check_discounted()
        choice(method, "method", METHODS)
        core, w_r, w_d = self._target(lam, reward, steps=self._discounted_steps())
        v, policy, q, iterations, residual, converged, randomized = core.solve(
            w_r, w_d, tol_value(tol), method, max_iter_value(max_iter), threads_value(threads)
        )
        if self.rectangular == "s":
            # Budget 0 is the nominal MDP: its greedy policy, as one-hot probabilities.
            pi = randomized
            if pi is None:
                pi = self._policy_probabilities(policy.astype(np.int64))
            policy = pi.reshape(self.n_states, self.n_actions)
        else:
            policy = policy.astype(np.int64)
        return Solution(
            v=v,
            policy=policy,
            q=q.reshape(self.n_states, self.n_actions),
            iterations=int(iterations),
            residual=float(residual),
            converged=bool(converged),
        )

    def solve_constrained(self, method="auto", *, tol=1e-6, threads=None, **options):
        """The robust constrained problem ``max rho_hat(pi, r)`` s.t. ``rho_hat(pi, d_k) >=
        beta_k``, every function on its own worst case: a :class:`rcmdp.ConstrainedSolution`.

        ``method="auto"`` (default): ``"lp"`` where it is exact (budget 0 without explicit
        bounds), else ``"epigraph"``. ``"lp"``: the nominal CMDP (budget 0 only), the optimum
        of Altman's occupancy LP (a parametric walk on the multiplier for one constraint,
        policy-space column generation for several, HiGHS as the fallback), with the LP duals
        as multipliers. ``"lagrangian"``: a search over the multiplier(s) with exact robust
        solves of ``r + lam . d``; the best robustly feasible deterministic policy found (on
        s-rectangular sets, the best of the solves' optimal randomised policies).
        ``"epigraph"``: the epigraph form of Kitamura et al. (EpiRC) with exact gradients and
        trust-region steps, warm-started from the multiplier search, to the relative level
        tolerance ``tol`` (:mod:`rcmdp.algorithms.epirc`).

        The result's ``value`` and ``constraints`` are exact robust evaluations of its policy;
        ``upper`` bounds the best robust return over robustly feasible policies and ``gap =
        upper - value`` how far the answer may be from it (:func:`rcmdp.bounds.upper_bound`;
        tight at budget 0, where it is the LP's dual bound; under ambiguity a weak-duality
        bound, which can be loose); when ``gap > tol * max(1, |value|)``, ``converged`` is
        False and a :class:`rcmdp.GapWarning` is issued. An infeasible problem raises
        :class:`rcmdp.InfeasibleError` (a ValueError) with the largest constraint values found.
        Further keyword ``options``: ``steps`` for ``"lagrangian"``, EpiRC's for ``"epigraph"``
        (``iterations``, ``inner``, ``step``, ...), none for ``"lp"``; any other raises a
        TypeError naming it.
        """
        return _seams.solve_constrained(self, method, tol=tol, threads=threads, **options)

    def _discounted_steps(self) -> float:
        """``1 / (1 - gamma)``: how many rewards a discounted value sums, at most."""
        return 1.0 / (1.0 - self.gamma)

    def check_discounted(self) -> None:
        """ValueError naming ``gamma`` unless ``gamma < 1`` (infinite-horizon work)."""
        if self.gamma >= 1.0:
            raise ValueError(
                "gamma: gamma = 1 needs a finite horizon (solve(horizon=T)); infinite-horizon "
                "solves, evaluations and gradients need gamma < 1"
            )

    def _solve_horizon(self, lam, horizon, terminal, threads, reward) -> FiniteHorizonSolution:
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 0:
            raise ValueError(f"horizon: expected an integer >= 0, got {horizon!r}")
        if horizon >= 2**63:
            raise ValueError(f"horizon: expected an integer < 2**63, got {horizon}")
        core, w_r, w_d = self._target(lam, reward, steps=float(horizon))
        if terminal is not None:
            terminal = float_array(terminal, "terminal", shape=(self.n_states,))
            check_finite(terminal, "terminal")
        v, policy, randomized = core.finite_horizon(
            w_r, w_d, int(horizon), terminal, threads_value(threads)
        )
        t, n, a_n = int(horizon), self.n_states, self.n_actions
        if self.rectangular == "s":
            if randomized is None:  # budget 0: the nominal MDP's greedy actions, one-hot
                randomized = np.zeros((t * n, a_n))
                randomized[np.arange(t * n), policy] = 1.0
            stages = randomized.reshape(t, n, a_n)
        else:
            stages = policy.reshape(t, n).astype(np.int64)
        return FiniteHorizonSolution(v=v.reshape(t + 1, n), policy=stages, horizon=t)

    def policy_gradient(
        self, policy, lam=0.0, reward="lagrangian", nature="same", tol=1e-10, threads=None
    ) -> PolicyGradient:
        """Exact gradient of ``rho(pi_theta, K, reward)`` for the softmax policy ``policy``
        (its (S, A) probabilities; the gradient is with respect to the logits ``theta``).

        ``nature`` picks the kernel ``K``: ``"same"`` (nature's worst case for ``reward``
        itself: by Danskin's theorem the gradient of the robust return
        ``robust_return(policy, lam, reward)``), ``"lagrangian"``, ``"r"`` or ``"d"`` (the worst
        case against that value, the paper's choice of trajectory set in Proposition 1; the
        gradient then holds ``K`` fixed: it is what the Monte-Carlo estimator of Theorem
        "lagrange_gradient_rule" estimates from episodes drawn from ``K``), or ``"nominal"``.
        Policy-gradient theorem: ``grad[s, a] = x(s) pi(a|s) (q(s, a) - v(s))``, ``x`` the
        discounted occupancy; the linear solves are faer LU (S <= 2048) or GMRES, to ``tol``.
        """
        self.check_discounted()
        if not isinstance(nature, tuple):
            choice(nature, "nature", ("same", "nominal") + REWARDS)
        pi = self.core_policy(policy)
        if pi.dtype == np.uint32:
            raise TypeError("policy: a softmax gradient needs (S, A) probabilities")
        core, w_r, w_d = self._target(lam, reward, steps=self._discounted_steps())
        if nature == "same":
            nat = (w_r, w_d)
        elif nature == "nominal":
            nat = None
        else:
            nat = self._nature_weights(core, lam, nature)
        grad, v, q, occ, (indptr, indices, data) = core.gradient(
            pi, self.p0, w_r, w_d, nat, tol_value(tol), threads_value(threads)
        )
        return PolicyGradient(
            grad=grad.reshape(self.n_states, self.n_actions),
            v=v,
            q=q.reshape(self.n_states, self.n_actions),
            occupancy=occ,
            value=float(self.p0 @ v),
            make_kernel=lambda: self._kernel_from_csr(indptr, indices, data),
        )

    def _kernel_from_csr(self, indptr, indices, data):
        shape = (self.n_states * self.n_actions, self.n_states)
        csr = sp.csr_array((data, indices.astype(np.int64), indptr.astype(np.int64)), shape=shape)
        if self._csr is None:
            return csr.toarray().reshape(self.n_states, self.n_actions, self.n_states)
        return csr

    def evaluate(
        self, policy, lam=0.0, reward="lagrangian", tol=1e-10, max_iter=None, threads=None,
        start=None,
    ) -> np.ndarray:  # fmt: skip
        """Robust value (S,) of a policy: deterministic (S,) actions or randomized (S, A).

        Nature picks its worst case for the chosen reward alone: ``"lagrangian"`` is
        ``r + lam * d`` (paper, Proposition 2; ``r + lam . d`` with several constraints),
        ``"r"`` and ``"d"`` the reward and constraint values, ``("d", k)`` the ``k``-th
        constraint. A model given several constraints (``d`` a list or stacked array) returns
        ``(K, S)`` for ``reward="d"``: each constraint on its own worst case. Certified to
        ``tol`` in the sup norm; where ``tol`` lies below what float64 can certify (about
        ``4 eps max|v| / (1 - gamma)``) a RuntimeWarning gives the reached bound, and hitting
        ``max_iter`` raises RuntimeError. ``start`` (S,) warm-starts nature's policy iteration
        (e.g. from the previous value of a slowly changing policy): same certificate.
        """
        self.check_discounted()
        pol = self.core_policy(policy)
        if self._d_vector and reward == "d":
            self._lam(lam)
            if start is not None:
                start = float_array(start, "start", shape=(self.n_constraints, self.n_states))
            return np.stack([
                self._evaluate(pol, 0.0, ("d", k), tol, max_iter, threads,
                               None if start is None else start[k])
                for k in range(self.n_constraints)
            ])  # fmt: skip
        return self._evaluate(pol, lam, reward, tol, max_iter, threads, start)

    def _evaluate(self, pol, lam, reward, tol, max_iter, threads, start) -> np.ndarray:
        core, w_r, w_d = self._target(lam, reward, steps=self._discounted_steps())
        if start is not None:
            start = float_array(start, "start", shape=(self.n_states,))
            check_finite(start, "start")
        v, _iterations, residual, converged = core.evaluate(
            pol, w_r, w_d, tol_value(tol), max_iter_value(max_iter), threads_value(threads), start
        )
        if not converged:
            cap = max_iter if max_iter is not None else EVALUATE_MAX_ITER
            if _iterations >= cap:
                raise RuntimeError(
                    f"evaluate: did not reach tol={tol} within max_iter={cap} "
                    f"(certified residual {residual:.3g})"
                )
            warnings.warn(
                f"evaluate: tol={tol} lies below float64 resolution for this model; the value is "
                f"certified to {residual:.3g} only",
                RuntimeWarning,
                stacklevel=3,
            )
        return v

    def robust_return(self, policy, lam=0.0, reward="lagrangian", **kwargs):
        """``p0 @ evaluate(policy, ...)``: the robust return ``rho_hat(pi, P, reward)``; a (K,)
        array for ``reward="d"`` on a model given several constraints."""
        v = self.evaluate(policy, lam=lam, reward=reward, **kwargs)
        return v @ self.p0 if v.ndim == 2 else float(self.p0 @ v)
