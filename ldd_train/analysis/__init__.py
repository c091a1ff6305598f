"""Comparisons of runs: learning curves, IQM tables with bootstrap intervals (`ldd-train compare`)."""
from .compare import CompareConfig, compare

__all__ = ["CompareConfig", "compare"]
