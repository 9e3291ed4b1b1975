"""The experiments' domains: each true model with its data and Lyapunov-goal settings."""

from __future__ import annotations

from ..domains import constrained_inventory, navigation
from .comparison import Domain


def _inventory() -> Domain:
    truth = constrained_inventory()
    return Domain("inventory", truth, goal=list(range(10, truth.n_states)), n_per_pair=1000)


def _navigation() -> Domain:
    truth = navigation(n=8, slip=0.1, hazard_fraction=0.2, gamma=0.95, seed=0)
    return Domain("navigation", truth, goal=[truth.n_states - 1], n_per_pair=20000, horizon=100)


DOMAINS = {"inventory": _inventory, "navigation": _navigation}
EXPERIMENTS = tuple(DOMAINS)
