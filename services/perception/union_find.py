"""A compiled union-find (disjoint sets over ``0 .. n - 1``), as the kernels' components use it.

``parent`` is an int64 array, ``np.arange(n)`` to start; a set's root is its smallest member (the
larger root joins the smaller), so components numbered by their first member in a later pass
come in the order of that member, as scipy's and ndimage's labels do.
"""
from __future__ import annotations

from services.perception.compiled import kernel


@kernel
def root(parent, i):
    """The root of ``i``'s set (halving the path on the way)."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@kernel
def join(parent, a, b):
    """Join the sets of ``a`` and ``b``."""
    ra, rb = root(parent, a), root(parent, b)
    if ra < rb:
        parent[rb] = ra
    elif rb < ra:
        parent[ra] = rb
