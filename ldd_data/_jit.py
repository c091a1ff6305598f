"""The old private name of ``ldd_data.jit`` (kept only while other modules move their imports)."""
from .jit import HAVE_NUMBA, njit

__all__ = ["HAVE_NUMBA", "njit"]
