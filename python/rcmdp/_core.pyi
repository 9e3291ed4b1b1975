"""Stubs of the compiled module ``rcmdp._core`` (the PyO3 binding of rcmdp-core)."""

from typing import final

import numpy as np
import numpy.typing as npt

__all__ = [
    "Model",
    "BlockModel",
    "Sampler",
    "worst_case_l1",
    "worst_case",
    "project_simplex",
    "polyak_step",
    "set_num_threads",
    "get_num_threads",
    "__version__",
]

__version__: str

def worst_case_l1(
    pbar: npt.NDArray[np.float64],
    z: npt.NDArray[np.float64],
    budget: float,
    mask: npt.NDArray[np.bool_] | None = None,
) -> tuple[npt.NDArray[np.float64], float]: ...
def worst_case(
    pbar: npt.NDArray[np.float64],
    z: npt.NDArray[np.float64],
    budget: float,
    ambiguity: str,
    weights: npt.NDArray[np.float64] | None = None,
    mask: npt.NDArray[np.bool_] | None = None,
) -> tuple[npt.NDArray[np.float64], float]: ...
def project_simplex(y: npt.NDArray[np.float64], a: int) -> npt.NDArray[np.float64]: ...
def polyak_step(
    pi: npt.NDArray[np.float64],
    direction: npt.NDArray[np.float64],
    x: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    a: int,
    target: float,
    alpha_max: float,
    iterations: int,
) -> npt.NDArray[np.float64]: ...
def set_num_threads(n: int) -> None: ...
def get_num_threads() -> int: ...

@final
class Model:
    def __new__(
        cls,
        n_states: int,
        n_actions: int,
        p: npt.NDArray[np.float64],
        indptr: npt.NDArray[np.uint64] | None,
        indices: npt.NDArray[np.uint32] | None,
        r: npt.NDArray[np.float64],
        r_kind: str,
        d: npt.NDArray[np.float64] | None,
        d_kind: str,
        budget: float | npt.NDArray[np.float64],
        gamma: float,
        support: str,
        shaping_r: tuple[npt.NDArray[np.float64], float] | None = None,
        shaping_d: tuple[npt.NDArray[np.float64], float] | None = None,
        ambiguity: str = "l1",
        weights: npt.NDArray[np.float64] | None = None,
        rectangular: str = "sa",
        bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
    ) -> Model: ...
    def q(
        self, v: npt.NDArray[np.float64], w_r: float, w_d: float, threads: int | None = None
    ) -> npt.NDArray[np.float64]: ...
    def bellman(
        self, v: npt.NDArray[np.float64], w_r: float, w_d: float, threads: int | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]: ...
    def worst_case(
        self,
        v: npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        threads: int | None = None,
        policy: npt.NDArray[np.float64] | None = None,
    ) -> tuple[
        npt.NDArray[np.uint64],
        npt.NDArray[np.uint32],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64] | None,
    ]: ...
    def solve(
        self,
        w_r: float,
        w_d: float,
        tol: float,
        method: str,
        max_iter: int | None = None,
        threads: int | None = None,
    ) -> tuple[
        npt.NDArray[np.float64],
        npt.NDArray[np.uint32],
        npt.NDArray[np.float64],
        int,
        float,
        bool,
        npt.NDArray[np.float64] | None,
    ]: ...
    def evaluate(
        self,
        policy: npt.NDArray[np.uint32] | npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        tol: float,
        max_iter: int | None = None,
        threads: int | None = None,
        start: npt.NDArray[np.float64] | None = None,
    ) -> tuple[npt.NDArray[np.float64], int, float, bool]: ...
    def finite_horizon(
        self,
        w_r: float,
        w_d: float,
        horizon: int,
        terminal: npt.NDArray[np.float64] | None = None,
        threads: int | None = None,
    ) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.uint32], npt.NDArray[np.float64] | None
    ]: ...
    def gradient(
        self,
        pi: npt.NDArray[np.float64],
        p0: npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        nature: tuple[float, float] | None,
        tol: float,
        threads: int | None = None,
    ) -> tuple[
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint32], npt.NDArray[np.float64]],
    ]: ...

@final
class Sampler:
    def __new__(
        cls,
        model: Model,
        kernel: tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint32], npt.NDArray[np.float64]]
        | None = None,
    ) -> Sampler: ...
    def episodes(
        self,
        policy: npt.NDArray[np.float64],
        p0: npt.NDArray[np.float64],
        horizon: int,
        n_episodes: int,
        terminal: npt.NDArray[np.bool_] | None,
        seed: int,
        threads: int | None = None,
    ) -> tuple[
        npt.NDArray[np.uint32],
        npt.NDArray[np.uint32],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.uint32],
    ]: ...
    def steps(
        self,
        states: npt.NDArray[np.uint32],
        actions: npt.NDArray[np.uint32],
        seed: int,
        threads: int | None = None,
    ) -> tuple[npt.NDArray[np.uint32], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...

@final
class BlockModel:
    def __new__(
        cls,
        lo: int,
        hi: int,
        n_states: int,
        n_actions: int,
        p: npt.NDArray[np.float64],
        indptr: npt.NDArray[np.uint64] | None,
        indices: npt.NDArray[np.uint32] | None,
        r: npt.NDArray[np.float64],
        r_kind: str,
        d: npt.NDArray[np.float64] | None,
        d_kind: str,
        budget: float | npt.NDArray[np.float64],
        gamma: float,
        support: str,
        shaping_r: tuple[npt.NDArray[np.float64], float] | None = None,
        shaping_d: tuple[npt.NDArray[np.float64], float] | None = None,
        ambiguity: str = "l1",
        weights: npt.NDArray[np.float64] | None = None,
        rectangular: str = "sa",
        bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
    ) -> BlockModel: ...
    @property
    def lo(self) -> int: ...
    @property
    def hi(self) -> int: ...
    def bellman(
        self, v: npt.NDArray[np.float64], w_r: float, w_d: float, threads: int | None = None
    ) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.uint32], npt.NDArray[np.float64] | None
    ]: ...
    def q(
        self, v: npt.NDArray[np.float64], w_r: float, w_d: float, threads: int | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]: ...
    def evaluation(
        self,
        v: npt.NDArray[np.float64],
        policy: npt.NDArray[np.uint32] | npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        threads: int | None = None,
    ) -> npt.NDArray[np.float64]: ...
    def worst_case(
        self,
        v: npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        threads: int | None = None,
        policy: npt.NDArray[np.float64] | None = None,
    ) -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint32], npt.NDArray[np.float64]]: ...
    def policy_kernel(
        self,
        v: npt.NDArray[np.float64],
        policy: npt.NDArray[np.uint32] | npt.NDArray[np.float64],
        w_r: float,
        w_d: float,
        threads: int | None = None,
    ) -> tuple[
        npt.NDArray[np.uint64],
        npt.NDArray[np.uint32],
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
    ]: ...
