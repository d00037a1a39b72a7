"""Choosing DBSCAN's ``min_samples`` and ``eps`` from the data.

No hand tuning: a new robot, a new object set or a new feature scale gets its
parameters from the percepts themselves.

``min_samples`` — ``round(ln n)``, clipped to ``[2, 2 * dim]``. ``2 * dim`` is
the usual recommendation for DBSCAN (Sander et al. 1998; Schubert et al. 2017,
"DBSCAN revisited"); an online learner starts with a handful of percepts,
where that many would leave everything noise, so the requirement grows with
the logarithm of what has been seen (2 at 7 percepts, 5 at 125, 9 at 10k).

``eps`` — the **best separated cut of the cluster tree**. DBSCAN at radius
``eps`` with ``min_samples = m`` is, for its core points, the cut at ``eps`` of
the minimum spanning tree (MST) of the *mutual reachability* distance
``max(core_m(a), core_m(b), d(a, b))`` (Campello et al. 2013, the tree behind
HDBSCAN). Walking the MST edges upwards (Kruskal order), an edge that joins two
components which both already hold ``>= m`` points is a *cluster merge*; just
below each merge lies a candidate ``eps`` (the geometric middle between the
merge level and the highest level below it), i.e. one candidate per number of
clusters. *Below* means below every edge of the merge's weight: mutual
reachability weights tie often (all edges from a point to the neighbours inside
its core distance weigh that distance), DBSCAN at ``eps`` keeps every edge up to
``eps``, and a cut between two tied edges is no cut DBSCAN can make. Each of the last ``max_clusters`` candidates is scored by the
**silhouette coefficient** (Rousseeuw 1987) of its core points' clusters,
times the share of percepts that are core (so that a cut leaving most
percepts as noise does not win by keeping only the tightest ones); the best
scoring candidate is ``eps``. Edges that attach small groups (outliers) are
never candidates, so a far outlier cannot pull ``eps`` up.

Hysteresis (off by default, ``hysteresis_z`` = 0): when the best cut has
fewer clusters than the previous fit, the previous number is kept unless the
coarser cut is *significantly* better — its score higher by more than
``hysteresis_z`` standard errors of the paired per-percept difference (each
percept's silhouette, 0 for noise, under both cuts). Off because every
hysteresis measured cost accuracy on the simulator's frames (docs/clustering.md):
a fixed margin of 0.05, and the significance rule applied both ways, held a
coarse cut chosen on the first 20 percepts for the rest of the run (cups and
boxes in one cluster; after 75 situations, shape and action ARI 0.24 and 0.19
in one ordering); applied against merges only it kept a sixth colour cluster
(ARI 0.855). Without it, relabels are more frequent (243 against 188 earlier
situations per 125-situation run).

* If no candidate scores above ``min_silhouette`` (default 0.25, the level
  below which Kaufman & Rousseeuw 1990 call a partition "no substantial
  structure") the percepts form one structure: ``eps`` just above the
  largest merge, one cluster.
* If there is no merge at all (too few percepts for two groups of ``m``),
  ``eps`` is put below the shortest link: every percept is noise until the
  data show a scale.

The tree is always exact: it is built from all pairwise distances of the
percepts it is given, which the caller bounds (:mod:`.refit` fits a model of at
most ``model_size`` percepts). An approximate tree over the
k-nearest-neighbour graph, once used for large stores, is not an option:
between well separated clusters that graph has no edge at all, so exactly the
long links the cuts are made of are missing, and the rule fell back to "one
structure" at the scale of a cluster's inside (measured: five separated
classes, ARI 1.0 up to 2,500 percepts and 0.0-0.6 beyond, where the graph took
over).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import pdist, squareform

# DBSCAN needs eps > 0; "below every link" for identical points.
_MIN_EPS = 1e-12


def default_min_samples(n: int, dim: int) -> int:
    """``round(ln n)`` clipped to ``[2, max(2, 2 * dim)]``.

    Parameters
    ----------
    n : int
        Number of stored percepts of the modality.
    dim : int
        Dimension of the embedded space.
    """
    value = int(round(np.log(max(n, 1))))
    return int(np.clip(value, 2, max(2, 2 * dim)))


@dataclass(frozen=True)
class EpsChoice:
    """The outcome of :func:`choose_eps`.

    Attributes
    ----------
    eps : float
        The chosen radius (embedded units).
    score : float
        The score of the chosen cut (weighted silhouette); 0 when no merge exists.
    reason : str
        ``"silhouette"``, ``"one-structure"``, ``"no-structure"`` (or
        ``"configured"`` when eps was given).
    """

    eps: float
    score: float
    reason: str
    clusters: int = 0


@dataclass(frozen=True)
class ClusterTree:
    """The minimum spanning tree of the mutual reachability distance, and the core distances.

    Attributes
    ----------
    rows, cols : ndarray of shape (n - 1,), int
        Endpoints of the edges.
    weights : ndarray of shape (n - 1,)
        Mutual reachability distance of each edge (embedded units).
    core : ndarray of shape (n,)
        Distance of each point to its ``min_samples``-th neighbour, itself counted: a point is
        core for DBSCAN at radius ``eps`` iff ``core <= eps``.
    """

    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    core: np.ndarray


def cluster_tree(x: np.ndarray, min_samples: int, distances: np.ndarray | None = None) -> ClusterTree:
    """The mutual reachability MST of ``x`` (module doc), from all pairwise distances.

    Parameters
    ----------
    x : ndarray of shape (n, d)
    min_samples : int
    distances : ndarray of shape (n, n), optional
        All pairwise distances, when the caller has them already.
    """
    n = len(x)
    k = min(min_samples, n)
    d = distances if distances is not None else squareform(pdist(x))
    core = np.partition(d, k - 1, axis=1)[:, k - 1]
    mr = np.maximum(core[:, None], core[None, :])
    np.maximum(mr, d, out=mr)
    rows, cols, weights = _prim(mr)
    return ClusterTree(rows, cols, weights, core)


def silhouette(d: np.ndarray, labels: np.ndarray) -> float:
    """Mean silhouette coefficient (Rousseeuw 1987) from a distance matrix: the mean of
    :func:`silhouette_values`."""
    return float(silhouette_values(d, labels).mean())


def silhouette_values(d: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Silhouette coefficient of every point (Rousseeuw 1987) from a distance matrix.

    The same value as ``sklearn.metrics.silhouette_score(d, labels,
    metric="precomputed")`` (a point alone in its cluster scores 0), without
    its input validation, which costs more than the arithmetic here: the eps
    rule scores up to ``max_clusters`` cuts per modality after every
    situation (measured: 6 ms per call in scikit-learn against 0.3 ms).

    Parameters
    ----------
    d : ndarray of shape (n, n)
    labels : ndarray of shape (n,), at least two distinct values

    Returns
    -------
    s : ndarray of shape (n,), in [-1, 1]
    """
    _, inv = np.unique(labels, return_inverse=True)
    return _silhouette_of(d, inv, int(inv.max()) + 1)


def _silhouette_of(d: np.ndarray, inv: np.ndarray, k: int) -> np.ndarray:
    """:func:`silhouette_values` for labels already numbered ``0 .. k - 1`` (``inv``)."""
    onehot = np.zeros((len(inv), k))
    onehot[np.arange(len(inv)), inv] = 1.0
    sums = d @ onehot
    counts = onehot.sum(axis=0)
    own = counts[inv]
    a = sums[np.arange(len(inv)), inv] / np.maximum(own - 1, 1)
    mean_other = sums / counts
    mean_other[np.arange(len(inv)), inv] = np.inf
    b = mean_other.min(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (b - a) / np.maximum(a, b)
    return np.where((own > 1) & np.isfinite(s), s, 0.0)


def _prim(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MST of a dense symmetric weight matrix by Prim's algorithm, O(n^2) in numpy.

    scipy's ``minimum_spanning_tree`` sorts all n^2 entries of a dense input
    (measured 0.85 s at n = 1000 against 15 ms here). Edges come in the order Prim adds them,
    from point 0, ties to the lowest index (the eps rule's tie groups keep that order).

    The loop is the whole cost below a few hundred points (a full refit after every
    situation), so it makes four numpy calls per point into preallocated arrays: ``best`` is
    each point's distance to the tree for the choice (inf once in it), ``guard`` the same for
    the update (-inf once in it, so no weight undercuts it).
    """
    n = len(w)
    rows, cols, weights = np.empty(n - 1, np.int64), np.empty(n - 1, np.int64), np.empty(n - 1)
    best = w[0].astype(np.float64, copy=True)
    best[0] = np.inf
    guard = best.copy()
    guard[0] = -np.inf
    parent = np.zeros(n, dtype=np.int64)
    closer = np.empty(n, dtype=bool)
    for i in range(n - 1):
        j = int(best.argmin())
        rows[i], cols[i], weights[i] = parent[j], j, best[j]
        best[j] = np.inf
        guard[j] = -np.inf
        wj = w[j]
        np.less(wj, guard, out=closer)
        np.copyto(best, wj, where=closer)
        np.copyto(guard, wj, where=closer)
        np.copyto(parent, j, where=closer)
    return rows, cols, weights


def _roots(parent: np.ndarray) -> np.ndarray:
    """Root of every element of a union-find forest (vectorized pointer jumping)."""
    r = parent.copy()
    while True:
        nxt = r[r]
        if np.array_equal(nxt, r):
            return r
        r = nxt


def _merges(n: int, rows: np.ndarray, cols: np.ndarray, order: np.ndarray,
            min_size: int) -> tuple[list[int], list[tuple[int, int, int]]]:
    """Walk the MST edges in ``order``: the positions of the cluster merges (an edge joining two
    groups of at least ``min_size`` points) and every union ``(position, root, absorbed root)``.

    A union-find on Python lists (one walk per refit, n - 1 edges: scipy's ``DisjointSet`` costs
    several times more per call). The root of a union is the larger group's, on equal sizes the
    lower index: the roots label the cuts' clusters (:func:`_kruskal_merges`).
    """
    parent = list(range(n))
    size = [1] * n
    merge_pos = []
    steps = []
    a_list, b_list = rows[order].tolist(), cols[order].tolist()
    for pos in range(len(a_list)):
        ra = a_list[pos]
        while parent[ra] != ra:
            parent[ra] = parent[parent[ra]]
            ra = parent[ra]
        rb = b_list[pos]
        while parent[rb] != rb:
            parent[rb] = parent[parent[rb]]
            rb = parent[rb]
        if ra == rb:
            continue
        sa, sb = size[ra], size[rb]
        if sa >= min_size and sb >= min_size and pos > 0:
            merge_pos.append(pos)
        if sa < sb or (sa == sb and rb < ra):
            ra, rb = rb, ra
        parent[rb] = ra
        size[ra] = sa + sb
        steps.append((pos, ra, rb))
    return merge_pos, steps


def top_merge_level(tree: ClusterTree, min_size: int) -> float:
    """The level of the tree's last cluster merge (two groups of at least ``min_size`` points);
    0 when there is none. Above it a point is noise at every radius the eps rule can choose."""
    order = np.argsort(tree.weights, kind="stable")
    merge_pos, _ = _merges(len(tree.core), tree.rows, tree.cols, order, min_size)
    return float(tree.weights[order][merge_pos[-1]]) if merge_pos else 0.0


def _kruskal_merges(n: int, rows: np.ndarray, cols: np.ndarray, order: np.ndarray, levels: np.ndarray,
                    min_size: int, keep_last: int) -> list[tuple[int, np.ndarray]]:
    """The cuts just below each of the last ``keep_last`` cluster merges: ``(cut, component root
    of every point)``, ``cut`` the position of the first edge at the merge's level (``levels``:
    the edge weights in ``order``), the roots those of the edges below that level.

    Mutual reachability weights tie often (every edge from a point to a neighbour inside its core
    distance weighs that core distance), and DBSCAN at ``eps`` keeps every edge of weight up to
    ``eps``: a merge edge tied with the edge before it cannot be cut off by any ``eps`` above
    that edge. So a cut is taken below the whole tie group of its merge, not between the merge
    and the edge before it in the sort; a merge with no lower level has no cut, and merges in one
    tie group share theirs.
    """
    merge_pos, steps = _merges(n, rows, cols, order, min_size)
    first = np.searchsorted(levels, levels[merge_pos[-keep_last:]], side="left") if merge_pos else []
    wanted = sorted({int(c) for c in first if c > 0})
    if not wanted:
        return []
    # Replay the unions, taking a snapshot of the roots before the first edge of each cut's level.
    parent = np.arange(n)
    out = []
    pending = iter(wanted)
    cut = next(pending)
    for pos, ra, rb in steps:
        while cut is not None and pos >= cut:
            out.append((cut, _roots(parent)))
            cut = next(pending, None)
        parent[rb] = ra
    while cut is not None:
        out.append((cut, _roots(parent)))
        cut = next(pending, None)
    return out


def choose_eps(x: np.ndarray, min_samples: int, min_silhouette: float = 0.25, max_clusters: int = 40,
               distances: np.ndarray | None = None, silhouette_sample: int = 600, previous_clusters: int | None = None,
               hysteresis_z: float = 0.0, tree: ClusterTree | None = None) -> EpsChoice:
    """DBSCAN radius at the best separated cut of the cluster tree (module doc).

    Parameters
    ----------
    x : ndarray of shape (n, d)
        Embedded percepts.
    min_samples : int
    min_silhouette : float
        Score a cut must beat to count as structure.
    max_clusters : int
        Candidates are the cuts into at most this many clusters (plus one).
    distances : ndarray of shape (n, n), optional
        All pairwise distances of ``x``, when the caller has them.
    silhouette_sample : int
        Beyond this many core points the silhouette is computed on a seeded
        random sample of them (the same random order for every cut, so that
        the cuts are compared on the same percepts).
    previous_clusters : int or None
        The number of clusters of the previous fit (hysteresis).
    hysteresis_z : float
        Standard errors by which the best cut must beat the previous number
        of clusters' cut to replace it; 0 turns the hysteresis off.
    tree : ClusterTree, optional
        ``cluster_tree(x, min_samples)``, when the caller has it.

    Returns
    -------
    EpsChoice
        ``score`` is the winning score (the weighted silhouette).
    """
    n = len(x)
    if n < 2:
        return EpsChoice(_MIN_EPS, 0.0, "no-structure")
    if distances is None:
        distances = squareform(pdist(x))
    if tree is None:
        tree = cluster_tree(x, min_samples, distances=distances)
    rows, cols, w, core = tree.rows, tree.cols, tree.weights, tree.core
    order = np.argsort(w, kind="stable")
    levels = w[order]
    snapshots = _kruskal_merges(n, rows, cols, order, levels, min_samples, max_clusters)
    if not snapshots:
        return EpsChoice(max(float(levels[0]) * 0.5, _MIN_EPS), 0.0, "no-structure")
    # One seeded order for every cut: a sampled cut scores the first core points in it.
    rank = np.empty(n, dtype=np.int64)
    rank[np.random.default_rng(0).permutation(n)] = np.arange(n)
    best_score, best_eps, best_k = -np.inf, None, 0
    scored = []
    for pos, roots in snapshots:
        lo, hi = float(levels[pos - 1]), float(levels[pos])
        # Geometric mean between the two merge levels; identical percepts (two all-white colour
        # histograms) give a level of 0, where it would be 0 and DBSCAN refuses eps <= 0.
        eps = float(np.sqrt(lo * hi)) if lo > 0 else max(hi * 0.5, _MIN_EPS)
        is_core = core <= eps
        idx = np.flatnonzero(is_core)
        if len(idx) > silhouette_sample:
            idx = idx[np.sort(np.argsort(rank[idx], kind="stable")[:silhouette_sample])]
        # One numbering of the cut's clusters serves the count and the silhouette.
        _, inv = np.unique(roots[idx], return_inverse=True)
        k = int(inv.max()) + 1 if len(inv) else 0
        if k < 2:
            continue
        sil = _silhouette_of(distances if len(idx) == n else distances[np.ix_(idx, idx)], inv, k)
        score = float(sil.mean()) * float(is_core.mean())
        values = None
        if hysteresis_z > 0:
            # Per percept: its silhouette, 0 as noise, NaN when a sampled cut did not score it.
            values = np.where(is_core, np.nan, 0.0)
            values[idx] = sil
        scored.append((score, eps, k, values))
        if score > best_score:
            best_score, best_eps, best_k = score, eps, k
    if previous_clusters is not None and best_eps is not None and best_k < previous_clusters:
        # Hysteresis against merges only: keep the previous (larger) number of clusters unless the
        # coarser best cut is significantly better. A split is always taken (the ID rule gives the
        # old ID to the larger part); resisting splits too locked early coarse cuts in.
        same = [c for c in scored if c[2] == previous_clusters]
        if same:
            keep = max(same, key=lambda c: c[0])
            margin = 0.0
            if hysteresis_z > 0:
                diff = next(c[3] for c in scored if c[1] == best_eps) - keep[3]
                diff = diff[np.isfinite(diff)]
                if len(diff) > 1:
                    margin = hysteresis_z * float(diff.std(ddof=1)) / np.sqrt(len(diff))
            if best_score - keep[0] <= margin and keep[0] > min_silhouette:
                best_score, best_eps, best_k = keep[0], keep[1], keep[2]
    if best_eps is None or best_score <= min_silhouette:
        top = float(levels[snapshots[-1][0]])
        return EpsChoice(max(top * 1.01, _MIN_EPS), max(best_score, 0.0), "one-structure")
    return EpsChoice(best_eps, best_score, "silhouette", best_k)
