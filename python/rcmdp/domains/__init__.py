"""Benchmark domains: seeded, documented generators of true models, plus data sampling."""

from .inventory import inventory
from .navigation import navigation
from .sampling import sample_counts

__all__ = ["inventory", "navigation", "sample_counts"]
