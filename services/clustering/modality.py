"""All percepts of one modality, clustered with DBSCAN after every situation.

The paper reclusters everything seen so far each time; so does this class,
up to ``full_below`` percepts. Above that a full run per situation gets
costly (seconds at 100k), so the expensive parts are **cached** and redone
only when the data has grown enough to move them:

* the model (:mod:`.refit`: the embedding, the data-driven
  ``min_samples``/``eps`` and a DBSCAN of the stored percepts) is refitted
  whenever the store has grown by ``refit_growth`` (default 25 %) since the
  last fit — beside the worker, swapped in at a fixed store size
  (:class:`~.refit.BackgroundRefit`);
* between refits each new percept is embedded with the cached embedding and
  inserted into an :class:`~services.clustering.incremental.IncrementalDBSCAN`,
  whose labels equal a full DBSCAN run on the same embedded points with the
  same parameters (core points exactly; border points by the nearest-core rule).

``strategy="full"`` refits every time (the paper's procedure; the benchmark's
baseline). After every update the clusters are matched to the previous IDs
(:func:`~services.clustering.identities.match_ids`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import partial

import numpy as np

from .embedding import HISTOGRAM
from .identities import NOISE, match_ids
from .refit import BackgroundRefit, FitInfo, Model, StoreMirror, fit_model

#: A merge is checked by a fresh refit once the store has grown by this share of ``refit_growth``
#: since the live model's fit (:meth:`ModalityClusterer._merge_to_confirm`).
MERGE_CHECK_GROWTH = 0.2


@dataclass
class ModalityConfig:
    """Settings of one modality's clustering.

    Parameters
    ----------
    kind : {"histogram", "vector", "shape"}
        Scaling (see :mod:`services.clustering.embedding`).
    vfh_weight : float
        Shape kind: weight of the VFH against the table-frame size.
    groups : tuple of int or None
        Vector kind: the physical quantity of each dimension (shared scale).
    saturation_grid : (hues, saturations, greys) or None
        Histogram kind: the layout of a colour histogram with hard saturation bins, whose
        chromatic bins then share mass with their saturation neighbours before the Hellinger map
        (:func:`~services.clustering.embedding.share_saturation`); None: Hellinger alone.
    eps : float or None
        DBSCAN radius in embedded units (Hellinger distance for histograms,
        standard deviations for vectors); None: chosen from the data.
    min_samples : int or None
        None: ``round(ln n)`` clipped to ``[2, 2 dim]``.
    variance, max_components :
        PCA: kept variance fraction and maximum dimension.
    min_silhouette, max_clusters, hysteresis_z :
        The eps rule's settings (:func:`~services.clustering.parameters.choose_eps`).
    strategy : {"incremental", "full"}
    full_below : int
        Below this many percepts every update is a full refit.
    refit_growth : float
        Refit when the store has grown by this fraction since the last fit.
    model_size : int
        Percepts in the model a refit clusters (:mod:`.refit`): every stored
        percept up to this many, a sample with a quota per cluster beyond.
    refit_lag : float
        A refit started at ``n`` percepts is swapped in at
        ``n * (1 + refit_growth * refit_lag)``: the share of the growth
        interval it has to finish in before the worker waits for it.
    background : bool
        Refits above ``full_below`` run in a thread (False: in place at the
        swap point; the same results).
    outlier_factor : float
        Percepts isolated by more than this factor (:func:`~.refit.isolated`)
        are left out of the embedding's fit; 0 keeps every percept in it.
    """

    kind: str = HISTOGRAM
    groups: tuple | None = None
    vfh_weight: float = 0.2
    saturation_grid: tuple | None = None
    eps: float | None = None
    min_samples: int | None = None
    variance: float = 0.95
    max_components: int = 10
    min_silhouette: float = 0.25
    hysteresis_z: float = 0.0
    max_clusters: int = 40
    strategy: str = "incremental"
    full_below: int = 300
    refit_growth: float = 0.25
    model_size: int = 2500
    refit_lag: float = 1.0
    background: bool = True
    outlier_factor: float = 5.0


class ModalityClusterer:
    """Store + DBSCAN + stable IDs for one modality.

    Parameters
    ----------
    config : ModalityConfig
    """

    def __init__(self, config: ModalityConfig | None = None):
        self.config = config or ModalityConfig()
        if self.config.strategy not in ("incremental", "full"):
            raise ValueError(f"unknown strategy {self.config.strategy!r}")
        self.dim: int | None = None
        self._raw = np.empty((0, 0), dtype=np.float32)
        self.n = 0
        self.ids = np.empty(0, dtype=np.int64)  # public ID per percept after the last update
        self.tenure = np.empty(0, dtype=np.int64)  # runs in a row each percept has held its ID
        self.next_id = 0
        self.fit_info = FitInfo()
        self._model: Model | None = None
        self._pending: BackgroundRefit | None = None
        self._mirror: StoreMirror | None = None  # the refit process's copy of the store
        self._force_refit = False
        self._labels = np.empty(0, dtype=np.int64)  # the model's labels at the last update
        self._id_of: dict[int, int] = {}  # public ID of each of those labels

    # -- storage -----------------------------------------------------------------------------
    @property
    def features(self) -> np.ndarray:
        """Stored raw features, shape (n, dim), float32."""
        return self._raw[:self.n]

    def check(self, x: np.ndarray) -> np.ndarray:
        """Validate a batch of features of shape (k, dim); returns it as float32.

        Raises
        ------
        ValueError
            Wrong dimension (once the first percept fixed it), non-finite values.
        """
        x = np.asarray(x, dtype=np.float32)
        if x.ndim != 2:
            raise ValueError(f"expected a (k, d) array, got shape {x.shape}")
        if self.dim is not None and x.shape[1] != self.dim:
            raise ValueError(f"feature length {x.shape[1]}, expected {self.dim}")
        if not np.all(np.isfinite(x)):
            raise ValueError("non-finite feature values")
        return x

    def add(self, x: np.ndarray) -> np.ndarray:
        """Store percepts of shape (k, dim); returns their indices, shape (k,)."""
        x = self.check(x)
        if self.dim is None:
            self.dim = int(x.shape[1])
            self._raw = np.empty((max(64, 2 * len(x)), self.dim), dtype=np.float32)
        need = self.n + len(x)
        if need > len(self._raw):
            grown = np.empty((max(need, 2 * len(self._raw)), self.dim), dtype=np.float32)
            grown[:self.n] = self._raw[:self.n]
            self._raw = grown
        self._raw[self.n:need] = x
        idx = np.arange(self.n, need)
        self.n = need
        return idx

    # -- clustering --------------------------------------------------------------------------
    @property
    def _embedding(self):
        """The live model's embedding (None before the first fit)."""
        return self._model.embedding if self._model is not None else None

    def _fit(self):
        """The refit of the store as it stands now (a picklable callable of the raw features)."""
        return partial(fit_model, self.config, previous_clusters=self.fit_info.clusters or None,
                       ids=self.ids.copy())

    def _in_place(self) -> bool:
        c = self.config
        return (self._force_refit or self._model is None or c.strategy == "full"
                or self.n < c.full_below)

    def _swap(self, model: Model) -> None:
        self._model = model
        self.fit_info = model.info
        self._force_refit = False

    def _store_mirror(self) -> StoreMirror | None:
        """The refit process's copy of the store, kept as percepts are stored (None when refits
        do not run in the background)."""
        if not self.config.background:
            return None
        if getattr(self, "_mirror", None) is None:  # a snapshot from before mirrors has none
            self._mirror = StoreMirror()
        if not self._mirror.finalized:  # new, or unpickled with a snapshot
            weakref.finalize(self, self._mirror.drop)
            self._mirror.finalized = True
        return self._mirror

    def _refit(self, swap_at: int) -> BackgroundRefit:
        return BackgroundRefit(self._fit(), lambda: self.features, self.n, swap_at, self.config.background,
                               mirror=self._store_mirror())

    def _schedule(self) -> None:
        """Start a refit when the store has grown by ``refit_growth`` since the live model's."""
        c = self.config
        mirror = self._store_mirror()
        if self._pending is None and self.n >= self.fit_info.n * (1.0 + c.refit_growth):
            self._pending = self._refit(int(np.ceil(self.n * (1.0 + c.refit_growth * c.refit_lag))))
        elif self._pending is not None:
            if self._pending.restored:
                self._pending.attach(lambda: self.features, c.background, mirror)
            self._pending.stored()
        if mirror is not None:
            mirror.sync(self.features)

    def _merge_to_confirm(self, previous: np.ndarray, ids: np.ndarray) -> bool:
        """Did this update join clusters that a refit of the store as it stands has not seen? Then
        that refit starts now, to be swapped in at the next update.

        The live model's ``eps`` lies in the gap between clusters of the percepts it was fitted
        on; percepts inserted since (by the worker, or by a refit catching up before its swap) can
        fill that gap, so a merge made by insertion may be one a refit of today's store would not
        make: two actions of seed 0's three-object scenes, apart in every refit from 159 to 275
        percepts, were joined at 249 by the refit of 199 caught up to 249. A merge counts when an
        ID held by earlier percepts is gone from them all and they now hold IDs that existed
        before; it is only checked once the store has grown by ``MERGE_CHECK_GROWTH`` of
        ``refit_growth`` since the live model's fit, so a merge a fresh refit makes stands.
        """
        c = self.config
        if self._in_place() or self.n < self.fit_info.n * (1.0 + c.refit_growth * MERGE_CHECK_GROWTH):
            return False
        old = len(previous)
        before = np.unique(previous[previous != NOISE])
        now = ids[:old]
        gone = before[~np.isin(before, now)]
        if len(gone) == 0:
            return False
        heirs = now[np.isin(previous, gone) & (now != NOISE)]
        if len(heirs) == 0 or not np.isin(heirs, before).all():
            return False
        if self._pending is not None:
            self._pending.cancel()
        self._pending = self._refit(self.n + 1)
        return True

    def _extend_ids(self, labels: np.ndarray) -> np.ndarray:
        """IDs when no earlier percept's label changed: what :func:`match_ids` gives then (each
        earlier cluster keeps its ID; a new percept takes its cluster's, a new cluster a fresh
        one, in order of its first percept), without its O(n log n) contingency table."""
        old = len(self.ids)
        ids = np.empty(len(labels), dtype=np.int64)
        ids[:old] = self.ids
        for i in range(old, len(labels)):
            lab = int(labels[i])
            if lab == NOISE:
                ids[i] = NOISE
                continue
            if lab not in self._id_of:
                self._id_of[lab] = self.next_id
                self.next_id += 1
            ids[i] = self._id_of[lab]
        return ids

    def update(self) -> np.ndarray:
        """Cluster everything stored; returns the indices of percepts whose ID changed.

        Only percepts that were stored at the previous update count as changed
        (the new ones are new, not relabeled).

        Returns
        -------
        ndarray of shape (c,), int
        """
        if self.n == 0:
            return np.empty(0, dtype=np.int64)
        if self._in_place():
            if self._pending is not None:
                self._pending.cancel()
                self._pending = None
            self._swap(self._fit()(self.features))
        else:
            self._model.insert(self.features[self._model.clustered:])
            self._schedule()
            if self._pending is not None and self.n >= self._pending.swap_at:
                pending, self._pending = self._pending, None
                self._swap(pending.result(self.n))
        labels = self._model.labels()
        previous = self.ids
        # A snapshot from before tenure was kept restores none: every old percept counts alike.
        tenure = self.tenure if len(self.tenure) == len(previous) else (previous != NOISE).astype(np.int64)
        if len(self._labels) == len(previous) and np.array_equal(labels[:len(previous)], self._labels):
            ids = self._extend_ids(labels)
        else:
            ids, self.next_id = match_ids(previous, labels, self.next_id, tenure)
            # Every percept of a label has the label's ID: a table of label -> ID, O(n).
            clustered = labels != NOISE
            table = np.full(int(labels.max(initial=NOISE)) + 1, NOISE, dtype=np.int64)
            table[labels[clustered]] = ids[clustered]
            known = np.flatnonzero(table != NOISE)
            self._id_of = dict(zip(known.tolist(), table[known].tolist()))
            if self._merge_to_confirm(previous, ids):
                # Held until the refit: the earlier percepts keep their IDs; a new percept keeps
                # the one it was given (a merged cluster's ID is one of the joined clusters').
                ids[:len(previous)] = previous
        self._labels = labels
        held = np.zeros(len(ids), dtype=np.int64)  # runs held so far, for the percepts that keep their ID
        held[:len(previous)] = np.where(ids[:len(previous)] == previous, tenure, 0)
        self.tenure = np.where(ids == NOISE, 0, held + 1)
        self.ids = ids
        return np.flatnonzero(ids[:len(previous)] != previous)
