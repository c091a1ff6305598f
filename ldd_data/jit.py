"""Optional Numba compilation for the few inner loops that numpy cannot vectorise well.

The one place that decides whether Numba is there: ``HAVE_NUMBA``. ``njit`` compiles with Numba
(cached beside the source, without the GIL) when it is installed, and otherwise returns the
function unchanged, so every kernel also runs, slowly, as plain Python. Public: ``ldd_train``
compiles its text kernels with it too.
"""
from __future__ import annotations

import importlib.util

HAVE_NUMBA = importlib.util.find_spec("numba") is not None

__all__ = ["HAVE_NUMBA", "njit"]


def njit(fn):
    """``fn`` compiled by Numba (``cache=True, nogil=True``), or ``fn`` itself without Numba."""
    if not HAVE_NUMBA:
        return fn
    import numba  # only here: importing Numba costs ~0.3 s, paid by the first kernel compiled
    return numba.njit(cache=True, nogil=True)(fn)
