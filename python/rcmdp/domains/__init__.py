"""Benchmark domains: seeded, documented generators of true models, plus data sampling.

Every generator returns the TRUE model as an :class:`rcmdp.RCMDP` (budget 0 unless asked),
but :func:`kitamura_garnet`, whose ambiguity set is part of the benchmark:

* :func:`inventory`, :func:`constrained_inventory`: stock control with Poisson demand (dense).
* :func:`navigation`: an N x N grid with seeded hazards (sparse, scales to 1000 x 1000).
* :func:`riverswim`: Strehl & Littman's chain (and Osband et al.'s variant).
* :func:`machine_replacement`: Delage & Mannor's deteriorating machine with two repair states.
* :func:`random_cmdp`: random constrained MDPs, dense or sparse, K constraints, active and
  feasible thresholds.
* :func:`kitamura_garnet`: Kitamura et al.'s garnet with a finite scenario set of kernels
  (an :class:`rcmdp.ScenarioRCMDP`, non-rectangular).

:func:`sample_counts` draws transition counts from a model and :func:`estimate` builds the
data-driven model (empirical frequencies, Hoeffding budgets).
"""

from .garnet import kitamura_garnet, random_cmdp
from .inventory import constrained_inventory, inventory
from .machine import machine_replacement
from .navigation import navigation
from .riverswim import riverswim
from .sampling import estimate, sample_counts

__all__ = [
    "constrained_inventory",
    "estimate",
    "inventory",
    "kitamura_garnet",
    "machine_replacement",
    "navigation",
    "random_cmdp",
    "riverswim",
    "sample_counts",
]
