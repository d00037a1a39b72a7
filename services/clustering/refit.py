"""One modality's fitted model, and its refit beside the clustering worker.

A *model* is what a refit produces from the first ``n`` stored percepts: the
embedding (scaling + PCA, :mod:`.embedding`), the data-driven ``min_samples``
and ``eps`` (:mod:`.parameters`) and an :class:`~.incremental.IncrementalDBSCAN`
holding those percepts, into which later percepts are inserted one at a time.

**Outliers do not fit the model.** The embedding is fitted twice: once on every
percept, then again without the percepts that are isolated in that first
embedding — those whose ``min_samples``-th neighbour lies further than
``outlier_factor`` times the median such distance, and further than the
level at which the cluster tree's last merge of two groups of ``min_samples``
percepts happens. One stray percept (an action with every joint swinging, a
cloud of another sensor's scale) otherwise sets a scale or a principal axis
of its own, which moves every other percept and with them the clusters
(measured: one stray action relabeled 75 of 125 earlier situations). The
stray is still embedded and clustered; DBSCAN calls it noise.

**Refits in the background** (:class:`BackgroundRefit`). Above ``full_below``
percepts a refit is due when the store has grown by ``refit_growth``; it is
computed in a thread on the percepts stored at that moment, then catches up by
inserting the percepts stored since, and is swapped in when the store reaches
``swap_at`` (the refit's size plus ``refit_lag`` of the growth interval). The
worker never waits for it unless the refit is slower than that many arrivals.
Because the swap point is fixed by the store size, not by the clock, the
result is the same as a refit computed in place at the swap point: a
restarted service replaying its log reaches the same state.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.distance import pdist, squareform
from sklearn.neighbors import NearestNeighbors

from .embedding import Embedding
from .incremental import IncrementalDBSCAN
from .parameters import choose_eps, cluster_tree, default_min_samples


@dataclass
class FitInfo:
    """Parameters of a refit (for logs, docs and the refit schedule).

    Attributes
    ----------
    n : int
        Percepts the refit was computed on.
    dimension : int
        Embedded dimension.
    eps : float
    min_samples : int
    reason : str
        How eps was chosen (:class:`~.parameters.EpsChoice`).
    score : float
    clusters : int
    outliers : int
        Percepts left out of the embedding's fit.
    """

    n: int = 0
    dimension: int = 0
    eps: float = 0.0
    min_samples: int = 0
    reason: str = ""
    score: float = 0.0
    clusters: int = 0
    outliers: int = 0


@dataclass
class Model:
    """A fitted embedding and DBSCAN of one modality.

    Attributes
    ----------
    embedding : Embedding
    dbscan : IncrementalDBSCAN
        Holds the first ``clustered`` percepts, embedded.
    info : FitInfo
    clustered : int
    """

    embedding: Embedding
    dbscan: IncrementalDBSCAN
    info: FitInfo
    clustered: int

    def insert(self, x: np.ndarray) -> None:
        """Embed the next percepts, shape (k, dim), and insert them in order."""
        if len(x) == 0:
            return
        for p in self.embedding.transform(x):
            self.dbscan.insert(p)
        self.clustered += len(x)


def _embedding(config, x: np.ndarray) -> Embedding:
    return Embedding(kind=config.kind, variance=config.variance, max_components=config.max_components,
                     groups=config.groups, vfh_weight=config.vfh_weight).fit(x)


def isolated(z: np.ndarray, min_samples: int, factor: float) -> np.ndarray:
    """Which embedded percepts are isolated: far from their ``min_samples``-th neighbour.

    A percept is isolated when that distance exceeds ``factor`` times its median over all
    percepts *and* the level of the cluster tree's last merge of two groups of at least
    ``min_samples`` percepts (above it, a percept is noise at any radius the eps rule could
    choose), so that a sparse but real cluster is never taken for outliers.

    Parameters
    ----------
    z : ndarray of shape (n, d)
    min_samples : int
    factor : float

    Returns
    -------
    ndarray of shape (n,), bool
    """
    n = len(z)
    if n <= 2 * min_samples:
        return np.zeros(n, dtype=bool)
    dist, _ = NearestNeighbors(n_neighbors=min_samples).fit(z).kneighbors(z)
    core = dist[:, -1]
    far = core > factor * max(float(np.median(core)), 1e-12)
    if not far.any():
        return far
    tree = cluster_tree(z, min_samples)
    order = np.argsort(tree.weights, kind="stable")
    top = _top_merge_level(n, tree.rows[order], tree.cols[order], tree.weights[order], min_samples)
    return far & (core > top)


def _top_merge_level(n: int, rows: np.ndarray, cols: np.ndarray, weights: np.ndarray, m: int) -> float:
    """The weight of the last sorted tree edge joining two groups of at least ``m`` points."""
    parent = np.arange(n)
    size = np.ones(n, dtype=np.int64)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    top = 0.0
    for a, b, w in zip(rows.tolist(), cols.tolist(), weights.tolist()):
        ra, rb = find(a), find(b)
        if size[ra] >= m and size[rb] >= m:
            top = w
        if size[ra] < size[rb]:
            ra, rb = rb, ra
        parent[rb] = ra
        size[ra] += size[rb]
    return top


def fit_model(config, x: np.ndarray, previous_clusters: int | None) -> Model:
    """Refit one modality on its stored percepts (pure: the same input gives the same model).

    Parameters
    ----------
    config : ModalityConfig
    x : ndarray of shape (n, dim)
        Raw features.
    previous_clusters : int or None
        The number of clusters of the previous fit (the eps rule's hysteresis).
    """
    n = len(x)
    emb = _embedding(config, x)
    z = emb.transform(x)
    m = config.min_samples or default_min_samples(n, emb.dimension)
    outliers = 0
    if config.outlier_factor:
        out = isolated(z, m, config.outlier_factor)
        if out.any():
            outliers = int(out.sum())
            emb = _embedding(config, x[~out])
            z = emb.transform(x)
            m = config.min_samples or default_min_samples(n, emb.dimension)
    dense = n <= config.dense_limit
    # Small stores: one all-pairs matrix serves the tree, the eps rule and DBSCAN.
    d = squareform(pdist(z)) if dense else None
    tree = None
    if config.eps is not None:
        eps, reason, score, clusters = float(config.eps), "configured", 0.0, 0
    else:
        tree = cluster_tree(z, m, dense_limit=config.dense_limit, distances=d)
        choice = choose_eps(z, m, min_silhouette=config.min_silhouette, max_clusters=config.max_clusters,
                            dense_limit=config.dense_limit, distances=d, previous_clusters=previous_clusters,
                            hysteresis_z=config.hysteresis_z, tree=tree)
        eps, reason, score, clusters = choice.eps, choice.reason, choice.score, choice.clusters
    if dense:
        dbscan = IncrementalDBSCAN.fit(z, eps, m, distances=d)
    else:
        dbscan = IncrementalDBSCAN.from_tree(z, eps, m, tree if tree is not None else cluster_tree(z, m, 0))
    info = FitInfo(n, emb.dimension, eps, m, reason, score, clusters, outliers)
    return Model(emb, dbscan, info, n)


class BackgroundRefit:
    """A refit computed in a thread, caught up with the store, handed over at ``swap_at``.

    Parameters
    ----------
    fit : callable
        ``fit(x) -> Model`` for raw features ``x`` of shape (n, dim).
    store : callable
        ``store() -> ndarray`` of shape (n_now, dim): every percept stored so far (grows).
    n : int
        The refit is of the first ``n`` percepts.
    swap_at : int
        Store size at which the worker swaps it in.
    background : bool
        False: nothing runs until :meth:`result`, which then computes it in place
        (the same model).
    """

    def __init__(self, fit: Callable[[np.ndarray], Model], store: Callable[[], np.ndarray], n: int,
                 swap_at: int, background: bool = True):
        self.n, self.swap_at = int(n), int(swap_at)
        self._fit, self._store = fit, store
        self._model: Model | None = None
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._more = threading.Event()
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._run, name="clustering-refit", daemon=True)
            self._thread.start()

    def __getstate__(self) -> dict:
        # A snapshot keeps what the refit is of; the restored engine computes it again.
        return {"n": self.n, "swap_at": self.swap_at}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._fit = self._store = None
        self._model, self._error, self._thread = None, None, None
        self._stop, self._more = threading.Event(), threading.Event()

    @property
    def restored(self) -> bool:
        """Unpickled from a snapshot: no computation attached yet (see :meth:`attach`)."""
        return self._fit is None

    def attach(self, fit, store, background: bool = True) -> None:
        """Give a restored refit its computation again."""
        self.__init__(fit, store, self.n, self.swap_at, background)

    def stored(self) -> None:
        """Tell the thread that more percepts are stored (it catches up with them)."""
        self._more.set()

    def _run(self) -> None:
        try:
            model = self._fit(self._store()[:self.n])
            self._model = model
            while not self._stop.is_set():
                x = self._store()
                if model.clustered < len(x):
                    model.insert(x[model.clustered:len(x)])
                    continue
                self._more.wait(0.5)
                self._more.clear()
        except BaseException as exc:  # handed to the worker in result()
            self._error = exc

    def result(self, upto: int) -> Model:
        """The refit, holding the first ``upto`` stored percepts (blocks until it is ready)."""
        if self._thread is not None:
            self._stop.set()
            self._more.set()
            self._thread.join()
            if self._error is not None:
                raise self._error
            model = self._model
        else:
            model = self._fit(self._store()[:self.n])
        x = self._store()
        model.insert(x[model.clustered:upto])
        return model

    def cancel(self) -> None:
        """Stop the thread; the refit is dropped."""
        self._stop.set()
        self._more.set()
        if self._thread is not None:
            self._thread.join()
