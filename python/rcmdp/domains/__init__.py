"""Benchmark domains: seeded, documented generators of true models, plus data sampling."""

from .inventory import inventory
from .sampling import sample_counts

__all__ = ["inventory", "sample_counts"]
