"""DBSCAN that grows one point at a time, equal to a full run on the same points.

For a fixed embedding, ``eps`` and ``min_samples``, inserting a point can only
*add*: neighbour counts grow, so points can become core but never stop being
core, and core points only ever gain links. The clusters of core points
(connected components of the core-core ``eps`` graph) therefore only merge,
which a union-find keeps exactly (Ester et al. 1998, "Incremental clustering
for mining in a data warehousing environment", insertion case).

Per insertion: one radius query for the new point, one for each point that
became core (usually none or one), all brute force on the stored matrix —
O(n d) with d <= 10 after the PCA, a few milliseconds at 100k points.

A batch fit given the cluster tree of the eps rule (:func:`.parameters.cluster_tree`) takes the
core points' clusters from it instead of running DBSCAN: they are the tree's components at eps.

Border points: a non-core point within ``eps`` of a core point joins the
cluster of its **nearest** core point (scikit-learn gives it to whichever
cluster reaches it first, which depends on the order of the points). The core
points' clusters equal scikit-learn's exactly; a border point within reach of
two clusters may differ from it, by this documented, order-free rule.
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import DBSCAN
from sklearn.neighbors import NearestNeighbors

NOISE = -1


def _tree_components(tree, core: np.ndarray, eps: float) -> np.ndarray:
    """Component of every point in the cluster tree cut at ``eps``, among the ``core`` points:
    the smallest point index of its component, shape (n,).

    The tree is a minimum spanning tree of the mutual reachability distance
    ``max(core_a, core_b, d(a, b))``, which is <= eps exactly when both points are core and
    within eps: its components at eps are those of the core points' eps graph (a spanning
    tree's cut keeps every threshold graph's components), which are DBSCAN's clusters. A
    union-find over the kept edges (a forest: at most n - 1, no cycle), each component rooted
    at its smallest index; scipy's ``connected_components`` costs more in input checks at the
    sizes a refit after every situation has.
    """
    n = len(core)
    keep = (tree.weights <= eps) & core[tree.rows] & core[tree.cols]
    parent = list(range(n))
    for a, b in zip(tree.rows[keep].tolist(), tree.cols[keep].tolist()):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a < b:
            parent[b] = a
        else:
            parent[a] = b
    roots = np.asarray(parent, dtype=np.int64)
    while True:
        nxt = roots[roots]
        if np.array_equal(nxt, roots):
            return roots
        roots = nxt


class IncrementalDBSCAN:
    """DBSCAN labels kept up to date under insertions.

    Parameters
    ----------
    eps : float
        Neighbourhood radius (embedded units).
    min_samples : int
        Points within ``eps`` (the point itself counted) that make a point core.
    capacity : int
        Initial allocation (grows by doubling).
    """

    def __init__(self, eps: float, min_samples: int, dim: int, capacity: int = 1024):
        self.eps = float(eps)
        self.min_samples = int(min_samples)
        self._eps2 = self.eps * self.eps
        self._x = np.empty((capacity, dim), dtype=np.float64)
        self._count = np.empty(capacity, dtype=np.int64)
        # Union-find over core points, in a numpy array rather than scipy's DisjointSet: a new core
        # point in a dense cluster has tens of thousands of core neighbours, whose roots one
        # vectorized pass finds (_roots_of) where DisjointSet takes one Python call per element,
        # and a merge keeps the oldest root, which is the cluster's label (DisjointSet picks the
        # root by subset size, which would relabel clusters).
        self._parent = np.empty(capacity, dtype=np.int64)
        self._near = np.empty(capacity, dtype=np.int64)  # nearest core point (border points)
        self._near_d2 = np.empty(capacity, dtype=np.float64)
        self.n = 0

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def fit(cls, x: np.ndarray, eps: float, min_samples: int,
            distances: np.ndarray | None = None, tree=None) -> "IncrementalDBSCAN":
        """Build from a batch with one scikit-learn DBSCAN run (same result as inserting one by one).

        Parameters
        ----------
        x : ndarray of shape (n, d)
        eps, min_samples :
            As the constructor.
        distances : ndarray of shape (n, n), optional
            All pairwise distances, when the caller has them (small stores):
            DBSCAN then runs on them (``metric="precomputed"``).
        tree : ClusterTree, optional
            :func:`~services.clustering.parameters.cluster_tree` of ``x`` for ``min_samples``,
            with ``distances``: the core points' clusters are then the components of its edges of
            weight <= eps, with no DBSCAN run (module doc).
        """
        x = np.asarray(x, dtype=np.float64)
        n, d = x.shape
        self = cls(eps, min_samples, d, capacity=max(1024, 2 * n))
        self.n = n
        self._x[:n] = x
        self._near[:n] = -1
        self._near_d2[:n] = np.inf
        self._parent[:n] = np.arange(n)
        if n == 0:
            self._count[:0] = 0
            return self
        if distances is not None:
            counts = (distances <= self.eps).sum(axis=1)
            if tree is not None:
                labels = _tree_components(tree, counts >= self.min_samples, self.eps)
            else:
                labels = DBSCAN(eps=self.eps, min_samples=self.min_samples,
                                metric="precomputed").fit(distances).labels_
        else:
            graph = NearestNeighbors(radius=self.eps).fit(x).radius_neighbors_graph(x, mode="distance")
            counts = np.diff(graph.indptr)  # a query point given explicitly is its own neighbour
            labels = DBSCAN(eps=self.eps, min_samples=self.min_samples).fit(x).labels_
        self._count[:n] = counts
        core = counts >= self.min_samples
        # Union-find roots: the first core point of each cluster.
        core_idx = np.flatnonzero(core)
        if len(core_idx):
            lab = labels[core_idx]
            first = np.full(int(lab.max()) + 1, n, dtype=np.int64)
            np.minimum.at(first, lab, core_idx)
            self._parent[core_idx] = first[lab]
        # Border points: nearest core neighbour within eps.
        border = np.flatnonzero(~core)
        if len(border) and core.any():
            core_idx = np.flatnonzero(core)
            if distances is not None:
                d = distances[np.ix_(border, core_idx)]
            else:
                nn_core = NearestNeighbors(n_neighbors=1).fit(x[core_idx])
                d1, j1 = nn_core.kneighbors(x[border])
                d = None
            if d is not None:
                j = np.argmin(d, axis=1)
                dj = d[np.arange(len(border)), j]
            else:
                j, dj = j1[:, 0], d1[:, 0]
            ok = dj <= self.eps
            self._near[border[ok]] = core_idx[j[ok]]
            self._near_d2[border[ok]] = dj[ok] ** 2
        return self

    # -- pickling (the clustering state's snapshot) -------------------------------------------
    _BUFFERS = ("_x", "_count", "_parent", "_near", "_near_d2")

    def __getstate__(self) -> dict:
        # Only the filled part of the buffers; the capacity is restored so that growth (and so
        # everything after a restart) happens exactly as it would have without one.
        state = self.__dict__.copy()
        state.pop("_cores", None)  # a cache
        state["_capacity"] = len(self._count)
        for name in self._BUFFERS:
            state[name] = getattr(self, name)[:self.n]
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        capacity = state.pop("_capacity")
        for name in self._BUFFERS:
            filled = state[name]
            buf = np.empty((capacity,) + filled.shape[1:], dtype=filled.dtype)
            buf[:len(filled)] = filled
            state[name] = buf
        self.__dict__.update(state)

    # -- queries -----------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """Stored points, shape (n, d)."""
        return self._x[:self.n]

    def core_mask(self) -> np.ndarray:
        """Boolean (n,): which points are core."""
        return self._count[:self.n] >= self.min_samples

    def _roots(self) -> np.ndarray:
        parent = self._parent[:self.n]
        # Vectorized path halving until every core point points at its root.
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                return parent
            parent[:] = grand

    def labels(self) -> np.ndarray:
        """Cluster labels, shape (n,): the root point's index for members, -1 for noise.

        The label of a cluster is the index of one of its core points; it
        changes only when the cluster merges with another.
        """
        n = self.n
        out = np.full(n, NOISE, dtype=np.int64)
        if n == 0:
            return out
        core = self.core_mask()
        roots = self._roots()
        out[core] = roots[core]
        near = self._near[:n]
        border = (~core) & (near >= 0)
        out[border] = roots[near[border]]
        return out

    # -- insertion ---------------------------------------------------------------------------
    def _grow(self) -> None:
        cap = 2 * len(self._count)
        for name in ("_count", "_parent", "_near", "_near_d2"):
            arr = getattr(self, name)
            new = np.empty(cap, dtype=arr.dtype)
            new[:self.n] = arr[:self.n]
            setattr(self, name, new)
        x = np.empty((cap, self._x.shape[1]), dtype=np.float64)
        x[:self.n] = self._x[:self.n]
        self._x = x

    def nearest_core(self, z: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """For each point of ``z`` (m, d) the index of its nearest core point within ``eps``, else -1.

        The border rule, applied to points that are not stored (:mod:`.refit`'s percepts
        outside the model). Brute force in chunks: the stored points are a bounded model.
        """
        z = np.asarray(z, dtype=np.float64)
        out = np.full(len(z), -1, dtype=np.int64)
        # Cores change only on insertion: the core points are gathered once per store size.
        cached = getattr(self, "_cores", None)
        if cached is None or cached[0] != self.n:
            core_idx = np.flatnonzero(self.core_mask())
            c = self._x[core_idx]
            cached = self._cores = (self.n, core_idx, c, np.einsum("ij,ij->i", c, c))
        _, core_idx, c, c2 = cached
        if len(core_idx) == 0 or len(z) == 0:
            return out
        for lo in range(0, len(z), chunk):
            q = z[lo:lo + chunk]
            d2 = np.einsum("ij,ij->i", q, q)[:, None] + c2[None, :] - 2.0 * (q @ c.T)
            j = np.argmin(d2, axis=1)
            # The expansion above rounds; the winner's distance is recomputed exactly.
            diff = q - c[j]
            ok = np.einsum("ij,ij->i", diff, diff) <= self._eps2
            out[lo:lo + chunk] = np.where(ok, core_idx[j], -1)
        return out

    def _within(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = self._x[:self.n] - p
        d2 = np.einsum("ij,ij->i", diff, diff)
        idx = np.flatnonzero(d2 <= self._eps2)
        return idx, d2[idx]

    def _roots_of(self, idx: np.ndarray) -> np.ndarray:
        """Union-find roots of the points ``idx`` (vectorized), with their paths compressed."""
        parent = self._parent
        r = parent[idx]
        while True:
            nxt = parent[r]
            if np.array_equal(nxt, r):
                break
            r = nxt
        parent[idx] = r
        return r

    def _find(self, a: int) -> int:
        parent = self._parent
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:
            parent[a], a = root, parent[a]
        return root

    def insert(self, p: np.ndarray) -> int:
        """Insert one point of shape (d,); returns its index."""
        if self.n == len(self._count):
            self._grow()
        p = np.asarray(p, dtype=np.float64)
        i = self.n
        self._x[i] = p
        self.n += 1
        nb, d2 = self._within(p)  # includes i itself
        is_other = nb != i
        others, others_d2 = nb[is_other], d2[is_other]
        self._count[others] += 1
        self._count[i] = len(nb)
        self._parent[i] = i
        self._near[i] = -1
        self._near_d2[i] = np.inf
        new_core = others[self._count[others] == self.min_samples]
        if self._count[i] >= self.min_samples:
            new_core = np.append(new_core, i)
        elif len(others):
            # i is not core: it borders its nearest existing core neighbour, if any.
            core_o = self._count[others] >= self.min_samples
            if core_o.any():
                j = int(np.argmin(np.where(core_o, others_d2, np.inf)))
                self._near[i] = others[j]
                self._near_d2[i] = others_d2[j]
        for c in new_core:
            c = int(c)
            self._near[c] = -1
            self._near_d2[c] = np.inf
            cn, cd2 = self._within(self._x[c])
            is_core = self._count[cn] >= self.min_samples
            # A dense cluster gives tens of thousands of core neighbours: their roots are found
            # together, and only the few distinct ones are joined.
            roots = np.unique(self._roots_of(cn[is_core]))
            if len(roots):
                # The oldest root survives so that labels change as little as possible.
                keep = min(int(roots[0]), self._find(c))
                self._parent[roots] = keep
                self._parent[self._find(c)] = keep
            # Non-core neighbours may now have c as their nearest core.
            nc = ~is_core
            bq, bd2 = cn[nc], cd2[nc]
            closer = bd2 < self._near_d2[bq]
            self._near[bq[closer]] = c
            self._near_d2[bq[closer]] = bd2[closer]
        return i

