"""One modality's fitted model, and its refit beside the clustering worker.

A *model* is what a refit produces from the first ``n`` stored percepts: the
embedding (scaling + PCA, :mod:`.embedding`), the data-driven ``min_samples``
and ``eps`` (:mod:`.parameters`) and an :class:`~.incremental.IncrementalDBSCAN`
of the model's percepts, into which later percepts are inserted one at a time.

**A bounded model.** The model's percepts are every stored percept up to
``model_size``; beyond, a seeded sample of at most ``model_size`` that gives
every current cluster, and the noise, an equal quota (:func:`model_sample`:
a cluster with fewer percepts than its quota brings them all), so a rare or
new percept is as present in the model as a common one. A percept outside
the model takes the cluster of its nearest core percept within ``eps`` — the
rule DBSCAN applies to every non-core point — or is noise. New percepts enter
the model while it has room; once it is full, only those that no core
percept reaches (a new object, a new action: what the model does not know
yet) enter it, up to twice ``model_size``, so that they can form a cluster
before the next refit. Below ``model_size`` percepts this is DBSCAN over every
percept, exactly; above, the cost of a refit and of a situation, and the
memory of the model, no longer grow with the store: the cluster tree is
always built from all pairs of the model's percepts (:mod:`.parameters`).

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
computed in one child process on the percepts stored at that moment (the
process holds its own copy of each store, sent as percepts are stored:
:class:`StoreMirror`), then catches up by inserting the percepts stored since,
and is swapped in when the store reaches
``swap_at`` (the refit's size plus ``refit_lag`` of the growth interval). The
worker never waits for it unless the refit is slower than that many arrivals.
Because the swap point is fixed by the store size, not by the clock, the
result is the same as a refit computed in place at the swap point: a
restarted service replaying its log reaches the same state.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.distance import pdist, squareform

from .embedding import Embedding
from .incremental import IncrementalDBSCAN
from .parameters import ClusterTree, choose_eps, cluster_tree, default_min_samples, top_merge_level

log = logging.getLogger("groundling.clustering.refit")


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


class Model:
    """A fitted embedding and DBSCAN of one modality, and where every stored percept falls.

    Parameters
    ----------
    embedding : Embedding
    dbscan : IncrementalDBSCAN
        The model's percepts, embedded.
    info : FitInfo
    member : ndarray of shape (n,), int
        Each stored percept's index in ``dbscan``, -1 when it is outside the model.
    anchor : ndarray of shape (n,), int
        For a percept outside the model, its nearest core percept's index in
        ``dbscan`` (within ``eps``), -1 (noise) when none.
    size : int
        ``model_size``: new percepts enter the model while it holds fewer.
    """

    def __init__(self, embedding: Embedding, dbscan: IncrementalDBSCAN, info: FitInfo, member: np.ndarray,
                 anchor: np.ndarray, size: int):
        self.embedding, self.dbscan, self.info, self.size = embedding, dbscan, info, int(size)
        self._member = np.asarray(member, dtype=np.int64)
        self._anchor = np.asarray(anchor, dtype=np.int64)
        self.clustered = len(self._member)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_last", None)  # a cache of labels()
        return state

    def insert(self, x: np.ndarray) -> None:
        """Embed the next percepts, shape (k, dim), and place them in order (module doc)."""
        if len(x) == 0:
            return
        need = self.clustered + len(x)
        if need > len(self._member):
            cap = max(need, 2 * len(self._member), 64)
            for name in ("_member", "_anchor"):
                grown = np.full(cap, -1, dtype=np.int64)
                grown[:self.clustered] = getattr(self, name)[:self.clustered]
                setattr(self, name, grown)
        for p in self.embedding.transform(x):
            i = self.clustered
            near = -1 if self.dbscan.n < self.size else int(self.dbscan.nearest_core(p[None, :])[0])
            if near < 0 and self.dbscan.n < 2 * self.size:
                self._member[i], self._anchor[i] = self.dbscan.insert(p), -1
            else:
                self._member[i], self._anchor[i] = -1, near
            self.clustered += 1

    def labels(self) -> np.ndarray:
        """Cluster label of every stored percept, shape (n,): -1 noise."""
        inner = self.dbscan.labels()
        last = getattr(self, "_last", None)
        # While the model's own labels stay as they were, only the new percepts need placing.
        start = 0
        if last is not None and len(last[0]) <= len(inner) and np.array_equal(inner[:len(last[0])], last[0]):
            start = len(last[1])
        out = np.empty(self.clustered, dtype=np.int64)
        out[:start] = last[1][:start] if start else out[:0]
        member, anchor = self._member[start:self.clustered], self._anchor[start:self.clustered]
        part = np.full(len(member), -1, dtype=np.int64)
        m = member >= 0
        part[m] = inner[member[m]]
        a = anchor >= 0
        part[a] = inner[anchor[a]]
        out[start:] = part
        self._last = (inner, out)
        return out.copy()


def model_sample(ids: np.ndarray, n: int, size: int, seed: int = 0) -> np.ndarray:
    """Which of ``n`` stored percepts make the model: all when ``n <= size``; else at most ``size``,
    with an equal quota for every current ID and for the noise (water-filling: a group smaller
    than its quota brings all of its percepts, the rest is shared among the others).

    Parameters
    ----------
    ids : ndarray of shape (m,), int
        Current IDs of the first ``m <= n`` percepts (-1 noise); later ones count as noise.
    n, size : int
    seed : int

    Returns
    -------
    ndarray of shape (k,), int, sorted
    """
    if n <= size:
        return np.arange(n)
    groups = np.full(n, -1, dtype=np.int64)
    groups[:len(ids)] = ids[:n]
    values, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
    quota = np.zeros(len(values), dtype=np.int64)
    left, open_ = size, np.ones(len(values), dtype=bool)
    while left > 0 and open_.any():
        share = max(1, left // int(open_.sum()))
        for g in np.flatnonzero(open_):
            take = min(share, counts[g] - quota[g], left)
            quota[g] += take
            left -= take
            if quota[g] == counts[g]:
                open_[g] = False
            if left == 0:
                break
    rng = np.random.default_rng([seed, n])
    order = np.argsort(inverse, kind="stable")
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    chosen = [rng.choice(order[s:s + c], q, replace=False) for s, c, q in zip(starts, counts, quota) if q]
    return np.sort(np.concatenate(chosen))


def _embedding(config) -> Embedding:
    return Embedding(kind=config.kind, variance=config.variance, max_components=config.max_components,
                     groups=config.groups, vfh_weight=config.vfh_weight,
                     saturation_grid=config.saturation_grid)


def isolated(z: np.ndarray, min_samples: int, factor: float, distances: np.ndarray | None = None,
             tree: ClusterTree | None = None) -> np.ndarray:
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
    distances : ndarray of shape (n, n), optional
        All pairwise distances of ``z``, when the caller has them.
    tree : ClusterTree, optional
        ``cluster_tree(z, min_samples)``, when the caller has it.

    Returns
    -------
    ndarray of shape (n,), bool
    """
    n = len(z)
    if n <= 2 * min_samples:
        return np.zeros(n, dtype=bool)
    if tree is None:
        tree = cluster_tree(z, min_samples, distances=distances)
    far = tree.core > factor * max(float(np.median(tree.core)), 1e-12)
    if not far.any():
        return far
    return far & (tree.core > top_merge_level(tree, min_samples))


def fit_model(config, x: np.ndarray, previous_clusters: int | None = None,
              ids: np.ndarray | None = None, chunk: int = 8192) -> Model:
    """Refit one modality on its stored percepts (pure: the same input gives the same model).

    Parameters
    ----------
    config : ModalityConfig
    x : ndarray of shape (n, dim)
        Raw features.
    previous_clusters : int or None
        The number of clusters of the previous fit (the eps rule's hysteresis).
    ids : ndarray of shape (m,), optional
        The current IDs, for the model's sample (:func:`model_sample`).
    chunk : int
        Percepts outside the model are embedded and placed this many at a time.
    """
    n = len(x)
    sample = model_sample(np.empty(0, np.int64) if ids is None else ids, n, config.model_size)
    xs = x[sample]
    emb = _embedding(config)
    zs = emb.fit_transform(xs)
    m = config.min_samples or default_min_samples(len(sample), emb.dimension)
    # One all-pairs matrix of the model and one cluster tree on it serve the outlier test, the
    # eps rule and DBSCAN (whose clusters are the tree's components at eps).
    d = squareform(pdist(zs))
    tree = cluster_tree(zs, m, distances=d)
    outliers = 0
    if config.outlier_factor:
        out = isolated(zs, m, config.outlier_factor, distances=d, tree=tree)
        if out.any():
            outliers = int(out.sum())
            emb = _embedding(config).fit(xs[~out])
            zs = emb.transform(xs)
            m = config.min_samples or default_min_samples(len(sample), emb.dimension)
            d = squareform(pdist(zs))
            tree = cluster_tree(zs, m, distances=d)
    if config.eps is not None:
        eps, reason, score, clusters = float(config.eps), "configured", 0.0, 0
    else:
        choice = choose_eps(zs, m, min_silhouette=config.min_silhouette, max_clusters=config.max_clusters,
                            distances=d, previous_clusters=previous_clusters,
                            hysteresis_z=config.hysteresis_z, tree=tree)
        eps, reason, score, clusters = choice.eps, choice.reason, choice.score, choice.clusters
    dbscan = IncrementalDBSCAN.fit(zs, eps, m, distances=d, tree=tree)
    member = np.full(n, -1, dtype=np.int64)
    member[sample] = np.arange(len(sample))
    anchor = np.full(n, -1, dtype=np.int64)
    rest = np.flatnonzero(member < 0)
    for lo in range(0, len(rest), chunk):
        part = rest[lo:lo + chunk]
        anchor[part] = dbscan.nearest_core(emb.transform(x[part]))
    info = FitInfo(n, emb.dimension, eps, m, reason, score, clusters, outliers)
    return Model(emb, dbscan, info, member, anchor, config.model_size)


# One child process computes every refit of this process's engines, one refit at a time: it shares
# no GIL with the clustering worker (a refit's Python loops, run in a thread, held the worker's
# situations back by the switch interval at every hand-over), and it runs at a lower priority, so
# that on a loaded machine the worker's situations take the CPU first. Spawned, not forked.
_POOL: ProcessPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_GENERATION = 0  # pools started so far: a new pool's process holds no mirror (see StoreMirror)
CHILD_NICENESS = 5
# Seconds between the refit process's checks that the process it computes for is still there.
PARENT_POLL = 1.0
_CHILD_BLAS = []


def _exit_with(parent: int) -> None:
    # A killed parent (kill -9) never tells its pool: the child holds both ends of the pool's call
    # queue, so it would wait for work forever. Leave once it is no longer the parent's child.
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(0)


def _child_init(parent: int) -> None:
    threading.Thread(target=_exit_with, args=(parent,), name="refit-parent-watch", daemon=True).start()
    try:
        os.nice(CHILD_NICENESS)
    except OSError:  # not permitted here: the refit still runs, at the parent's priority
        pass
    # As the engine's process: one BLAS thread, so that a refit gives the same model in the child
    # as in place (and does not spin a second thread against the worker).
    from threadpoolctl import ThreadpoolController

    _CHILD_BLAS.append(ThreadpoolController().limit(limits=1))
    from . import refit  # noqa: F401  (what a refit unpickles and runs, imported before the first)


def refit_pool() -> ProcessPoolExecutor:
    """The process refits run in (spawned on first use, one child)."""
    global _POOL, _GENERATION
    with _POOL_LOCK:
        if _POOL is None:
            _GENERATION += 1
            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_child_init, initargs=(os.getpid(),))
        return _POOL


def _ready() -> int:
    return os.getpid()


def start_pool(timeout: float | None = 60.0) -> None:
    """Start the refit process now and wait until it can take a refit (it imports numpy, scipy and
    scikit-learn: seconds on a loaded machine, which the first refit would otherwise wait for).

    Raises
    ------
    concurrent.futures.TimeoutError
        Not ready within ``timeout`` seconds (it goes on starting; refits then wait for it).
    """
    refit_pool().submit(_ready).result(timeout)


def refit_pids() -> list[int]:
    """Process IDs of the refit process (none before the first refit or :func:`start_pool`)."""
    with _POOL_LOCK:
        return [] if _POOL is None else [p.pid for p in getattr(_POOL, "_processes", {}).values()]


def shutdown_pool() -> None:
    """Stop the refit process without waiting for a refit it is computing (its result is dropped;
    a restored engine computes it again)."""
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is None:
        return
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(5)


def pool_generation() -> int:
    """How many refit processes this process has started (a new one holds no mirrors)."""
    with _POOL_LOCK:
        return _GENERATION


# -- the refit process's copy of each store -------------------------------------------------------
#: Rows a store sends the refit process in one message, as they are stored.
MIRROR_BATCH = 512
# In the refit process: store key -> (rows received, grown by doubling; how many).
_MIRRORS: dict[str, list] = {}
# Here: keys of stores gone, whose copies the refit process is told to drop at the next message.
# A garbage-collected store's finalizer only appends to it: one that sent a message itself could
# run inside a submit of the same thread and wait for the executor's lock forever.
_DROPPED: list[str] = []


class MirrorGap(RuntimeError):
    """The refit process was sent rows that do not follow the ones it holds of that store."""


def _mirror_extend(key: str, start: int, rows: np.ndarray) -> int:
    """In the refit process: append ``rows`` (k, dim), stored from index ``start`` on, to the copy of
    store ``key``; returns the rows held."""
    buf, have = _MIRRORS.get(key, (None, 0))
    if start != have:
        raise MirrorGap(f"store {key}: rows from {start} sent, {have} held")
    need = have + len(rows)
    if buf is None or need > len(buf):
        grown = np.empty((max(need, 2 * (0 if buf is None else len(buf)), 64), rows.shape[1]), dtype=rows.dtype)
        if buf is not None:
            grown[:have] = buf[:have]
        buf = grown
    buf[have:need] = rows
    _MIRRORS[key] = [buf, need]
    return need


def _mirror_fit(fit: Callable[[np.ndarray], Model], key: str, start: int, rows: np.ndarray, n: int) -> Model:
    """In the refit process: the last rows of store ``key``, then ``fit`` of its first ``n``."""
    if len(rows):
        _mirror_extend(key, start, rows)
    buf, have = _MIRRORS.get(key, (None, 0))
    if have < n:
        raise MirrorGap(f"store {key}: a refit of {n} rows asked, {have} held")
    return fit(buf[:n])


def _mirror_drop(key: str) -> None:
    _MIRRORS.pop(key, None)


class StoreMirror:
    """The refit process's copy of one append-only store, sent as it grows.

    Sending a refit the whole store at once pickles it in the pool's feeder thread, under the GIL
    the worker needs: the worker stalled for as long as that took, which grew with the store
    (19.5-47.5 ms at 9 000-17 736 shape percepts of 308 floats). Instead the store's new rows go to
    the refit process :data:`MIRROR_BATCH` at a time as they are stored (each message a fraction
    of a millisecond to pickle), and a refit is sent with only the rows not sent yet. Rows already
    stored never change, so the copy is the store. A refit process started anew (the old one lost)
    holds nothing: the next refit sends the store again, in batches. Pickled (an engine snapshot),
    a mirror starts over with a new key, sending everything again.
    """

    def __init__(self):
        import uuid

        self.key = uuid.uuid4().hex
        self.sent = 0
        self._generation = -1
        self.finalized = False  # a finalizer of the store's owner drops the copy (see drop)

    def __getstate__(self) -> dict:
        return {"key": None}  # not empty: an empty state would skip __setstate__

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    def _pool(self) -> ProcessPoolExecutor:
        pool = refit_pool()
        generation = pool_generation()
        if generation != self._generation:  # a new process: it holds none of this store yet
            self._generation, self.sent = generation, 0
        while _DROPPED:
            pool.submit(_mirror_drop, _DROPPED.pop())
        return pool

    def _send_batches(self, pool: ProcessPoolExecutor, store: np.ndarray, upto: int) -> None:
        """Send whole batches of the rows not sent yet, up to row ``upto``."""
        while upto - self.sent >= MIRROR_BATCH:
            end = self.sent + MIRROR_BATCH
            # a view: the rows it shows are never written again, even once the store has grown
            pool.submit(_mirror_extend, self.key, self.sent, store[self.sent:end])
            self.sent = end

    def sync(self, store: np.ndarray) -> None:
        """Send the rows of ``store`` (n, dim) not sent yet, in whole batches of
        :data:`MIRROR_BATCH` (the rest goes with the next refit). A lost refit process is shut
        down here, so that the next refit starts a new one."""
        if len(store) - self.sent < MIRROR_BATCH:
            return
        try:
            self._send_batches(self._pool(), store, len(store))
        except BrokenProcessPool as exc:
            log.warning("refit process lost (%s); the next refit starts a new one", exc)
            shutdown_pool()
        except RuntimeError:  # the pool is shutting down (the process exits): nothing to keep
            pass

    def submit(self, fit: Callable[[np.ndarray], Model], store: np.ndarray, n: int):
        """``fit`` of the first ``n`` rows of ``store`` in the refit process; its Future.

        Raises BrokenProcessPool or RuntimeError when there is no refit process to be had."""
        pool = self._pool()
        self._send_batches(pool, store, n)  # all of them for a store not sent yet (restored; a new process)
        future = pool.submit(_mirror_fit, fit, self.key, self.sent, store[self.sent:n], n)
        self.sent = max(self.sent, n)
        return future

    def reset(self) -> None:
        """Drop the refit process's copy (it is suspect) and start over under a new key: the
        next refit sends the whole store again."""
        self.drop()
        self.__init__()

    def drop(self) -> None:
        """Have the refit process free its copy (the store is gone), with the next message any
        store sends it. Safe in a finalizer: it sends nothing itself."""
        if self.sent:
            _DROPPED.append(self.key)


def _insert(model: Model, x: np.ndarray) -> Model:
    """``model`` with the percepts ``x`` (k, dim) inserted: a returned refit's catch-up, in the
    refit process."""
    model.insert(x)
    return model


class BackgroundRefit:
    """A refit computed in the refit process, caught up with the store, handed over at ``swap_at``.

    Parameters
    ----------
    fit : callable
        ``fit(x) -> Model`` for raw features ``x`` of shape (n, dim); picklable (a
        ``functools.partial`` of :func:`fit_model`): it is sent to the refit process, and a
        snapshot keeps it.
    store : callable
        ``store() -> ndarray`` of shape (n_now, dim): every percept stored so far (grows; rows
        already stored never change, so the first ``n`` are sent as they are).
    n : int
        The refit is of the first ``n`` percepts.
    swap_at : int
        Store size at which the worker swaps it in.
    background : bool
        False: nothing runs until :meth:`result`, which then computes it in place
        (the same model).
    step : int
        Percepts the worker inserts into the returned model per :meth:`stored` call beyond its
        even share of what is left before the swap (each insertion costs what a new percept's
        costs; one percept is stored per run).
    hand_back : int
        A model that comes back more than this many percepts behind the store is sent back to
        the refit process with them, to be inserted there (again until it is within this many).
    mirror : StoreMirror, optional
        The refit process's copy of the store: the refit is sent only the rows it lacks (None:
        the first ``n`` rows go with the refit).
    """

    def __init__(self, fit: Callable[[np.ndarray], Model], store: Callable[[], np.ndarray], n: int,
                 swap_at: int, background: bool = True, step: int = 1, hand_back: int = 32,
                 mirror: StoreMirror | None = None):
        self.n, self.swap_at, self.step, self.hand_back = int(n), int(swap_at), int(step), int(hand_back)
        self._fit, self._store, self._mirror = fit, store, mirror
        self._model: Model | None = None
        self._future = None
        if background:
            try:
                if mirror is not None:
                    self._future = mirror.submit(fit, store(), self.n)
                else:
                    self._future = refit_pool().submit(fit, store()[:self.n])
            except (BrokenProcessPool, RuntimeError) as exc:  # no process to be had: in place
                log.warning("refit of %d percepts in place, no refit process: %s", self.n, exc)

    def __getstate__(self) -> dict:
        # A snapshot keeps what the refit is of (``fit`` is a picklable partial); the restored
        # engine computes it again: the same model.
        return {"n": self.n, "swap_at": self.swap_at, "_fit": self._fit, "step": self.step,
                "hand_back": self.hand_back}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.step, self.hand_back = state.get("step", 1), state.get("hand_back", 32)
        self._store, self._mirror = None, None
        self._model, self._future = None, None

    @property
    def restored(self) -> bool:
        """Unpickled from a snapshot: not attached to a store yet (see :meth:`attach`)."""
        return self._store is None

    def attach(self, store, background: bool = True, mirror: StoreMirror | None = None) -> None:
        """Give a restored refit its store (and the store's mirror) again, and start it."""
        self.__init__(self._fit, store, self.n, self.swap_at, background, self.step, self.hand_back, mirror)

    def _returned(self, block: bool) -> Model | None:
        """The refit process's model once it is back and caught up to within ``hand_back``
        percepts of the store (None while it is computing and not ``block``)."""
        while self._model is None and self._future is not None and (block or self._future.done()):
            try:
                model = self._future.result()
            except BrokenProcessPool as exc:  # the process died (killed, out of memory): in place
                log.warning("refit process lost (%s): refitting %d percepts in place", exc, self.n)
                shutdown_pool()
                self._future = None
                break
            except MirrorGap as exc:  # never seen; if it were, the store is sent whole next time
                log.error("refit of %d percepts in place: %s", self.n, exc)
                if self._mirror is not None:
                    self._mirror.reset()
                self._future = None
                break
            self._future = None
            x = self._store()
            if not block and len(x) - model.clustered > self.hand_back:
                # What was stored while it was fitted goes back to the process, inserted there: the
                # worker would otherwise pay for each of them on top of its own percepts' insertion.
                try:
                    self._future = refit_pool().submit(_insert, model, x[model.clustered:len(x)])
                    continue
                except (BrokenProcessPool, RuntimeError):  # no process now: the worker catches it up
                    pass
            self._model = model
        return self._model

    def stored(self) -> None:
        """After each run: once the refit is back, insert the next stored percepts into it (what
        is left spread over the runs before ``swap_at``, plus ``step``), so that the swap has
        nothing left to insert."""
        model = self._returned(block=False)
        if model is None:
            return
        x = self._store()
        left = len(x) - model.clustered
        if left <= 0:
            return
        runs = max(1, self.swap_at - len(x))  # about one percept stored per run
        # Spread evenly over the runs left: done by the swap, with the least added to any one run.
        k = -(-left // runs) + self.step
        model.insert(x[model.clustered:model.clustered + k])

    def result(self, upto: int) -> Model:
        """The refit, holding the first ``upto`` stored percepts (blocks until it is ready)."""
        model = self._returned(block=True)
        if model is None:
            model = self._model = self._fit(self._store()[:self.n])
        x = self._store()
        model.insert(x[model.clustered:upto])
        return model

    def cancel(self) -> None:
        """Drop the refit (one the process is computing runs to its end, unread)."""
        if self._future is not None:
            self._future.cancel()
            self._future = None
