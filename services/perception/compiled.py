"""How the perception core's kernels are compiled (numba): one set of options for all of them.

``cache=True`` keeps the compiled code in numba's cache (the source tree's ``__pycache__``, else
the user's cache or ``NUMBA_CACHE_DIR``: :mod:`services.perception.warmup`); ``nogil=True`` lets
other threads (Zenoh's) run while a kernel does; ``error_model="numpy"`` makes a division by zero
an inf or NaN, as in the numpy expressions the kernels replaced, not an exception.
"""
from __future__ import annotations

import numba

kernel = numba.njit(cache=True, nogil=True, error_model="numpy")
"""Decorator of every compiled kernel of the perception core."""
