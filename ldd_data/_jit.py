"""Optional Numba compilation for the few inner loops that numpy cannot vectorise well.

``njit`` compiles with Numba (cached beside the source) when it is installed, and otherwise returns
the function unchanged, so every kernel also runs, slowly, as plain Python.
"""
from __future__ import annotations

import importlib.util

HAVE_NUMBA = importlib.util.find_spec("numba") is not None


def njit(fn):
    if not HAVE_NUMBA:
        return fn
    import numba
    return numba.njit(cache=True, nogil=True)(fn)
