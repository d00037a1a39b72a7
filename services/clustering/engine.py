"""Situations in, percept IDs out: the clustering stage's pure core.

Each situation brings zero or more objects (a VFH ``shape`` of 308 bins, a
``color`` histogram of K bins and, optionally, the ``extent`` — the object's size
in the table's frame, ``[long, short, height]`` metres — each) and at most one
action (30 values). The shape modality is **VFH + table-frame size** when the
objects carry their extent (311 values per percept; see
:mod:`services.clustering.embedding`), the VFH alone when they do not; the
first object stored decides, as the first colour fixes K. The
engine stores them in three modalities — ``shape``, ``color``, ``action`` —
reclusters each modality (:class:`~services.clustering.modality.ModalityClusterer`)
and answers with

* ``percepts``: the situation's percepts, e.g. ``["shape:3", "color:1",
  "action:4"]`` — per object its shape then its colour, in object order, then
  the action; a noise percept is left out, and a percept already in the list
  is not repeated (two red objects give one ``color:1``);
* ``relabeled``: for every *earlier* situation whose list changed in this run,
  its new list;
* ``revision``: the number of clustering runs so far.

A situation is taken once: a repeat is refused (:class:`RepeatedSituation`)
and changes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import ThreadpoolController

from .embedding import COLOR_GRID, HISTOGRAM, SHAPE as SHAPE_KIND, VECTOR
from .modality import ModalityClusterer, ModalityConfig
from .validation import ACTION_LENGTH, SHAPE_LENGTH, validate_situation

SHAPE, COLOR, ACTION = "shape", "color", "action"
MODALITIES = (SHAPE, COLOR, ACTION)
# The action vector is the 6 x 5 matrix row-major: dimension i measures quantity i % 5.
ACTION_GROUPS = tuple(i % 5 for i in range(ACTION_LENGTH))
# Clusterer attributes a snapshot leaves out: the settings come from the command line, the raw
# features from the situations log (see :mod:`.state`).
_REBUILT = ("config", "_raw")


# The linear algebra here is small (up to the model's 2,500 x 2,500): BLAS threads only add
# hand-off cost, and on a shared machine they spin against other processes (measured: eigh of
# 125 x 125 33 ms with 2 threads under load, 8.6 ms with 1). The limit is set for the whole
# process, once, when the first engine is made: a refit runs in its own thread (.refit), and a
# limit scoped to one thread's calls would be lifted under the other's feet.
_BLAS = ThreadpoolController()
_BLAS_LIMIT = []


def _one_blas_thread() -> None:
    if not _BLAS_LIMIT:
        _BLAS_LIMIT.append(_BLAS.limit(limits=1))


class RepeatedSituation(ValueError):
    """The situation was already clustered."""


@dataclass
class ClusterResult:
    """What one clustering run publishes (the PerceptClusters fields)."""

    situation: str
    revision: int
    percepts: list[str]
    relabeled: dict[str, list[str]]
    objects: list[dict] = field(default_factory=list)  # per object, in the order given: {"index", "percepts"}
    action: str | None = None
    relabeled_objects: dict[str, list[dict]] = field(default_factory=dict)


@dataclass
class SituationRecord:
    """Where a situation's percepts sit in the modality stores."""

    name: str
    shape: list[int] = field(default_factory=list)
    color: list[int] = field(default_factory=list)
    action: int | None = None


def default_configs(**overrides) -> dict[str, ModalityConfig]:
    """Per-modality defaults: histograms for shape/colour, a standardized vector for action.

    ``overrides`` maps a modality name to a dict of :class:`ModalityConfig`
    fields, or a field name to a value for all modalities.
    """
    per = {k: v for k, v in overrides.items() if k in MODALITIES}
    common = {k: v for k, v in overrides.items() if k not in MODALITIES}
    kinds = {SHAPE: SHAPE_KIND, COLOR: HISTOGRAM, ACTION: VECTOR}
    base = {SHAPE: {}, COLOR: {"saturation_grid": COLOR_GRID}, ACTION: {"groups": ACTION_GROUPS}}
    return {m: ModalityConfig(kind=kinds[m], **{**base[m], **common, **per.get(m, {})}) for m in MODALITIES}


class ClusteringEngine:
    """The percept stores of all modalities and the situations they came from.

    Parameters
    ----------
    configs : dict of str -> ModalityConfig, optional
        Settings per modality (:func:`default_configs`).
    """

    def __init__(self, configs: dict[str, ModalityConfig] | None = None):
        _one_blas_thread()
        configs = configs or default_configs()
        self.modalities = {m: ModalityClusterer(configs[m]) for m in MODALITIES}
        self.situations: list[SituationRecord] = []
        self._index: dict[str, int] = {}
        # Per modality: the situation each stored percept belongs to.
        self._owner = {m: [] for m in MODALITIES}
        self.revision = 0

    def __contains__(self, situation: str) -> bool:
        return situation in self._index

    def __len__(self) -> int:
        return len(self.situations)

    # -- validation --------------------------------------------------------------------------
    def validate(self, objects, action) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Check a situation's features against these stores without storing anything
        (:func:`services.clustering.validation.validate_situation`: the shapes, the arguments,
        the arrays returned, the errors raised)."""
        return validate_situation(objects, action, self.modalities[COLOR].dim, self.modalities[SHAPE].dim)

    # -- the run -----------------------------------------------------------------------------
    def add_situation(self, situation: str, objects=None, action=None) -> ClusterResult:
        """Store one situation's percepts, recluster, return the run's result.

        Parameters
        ----------
        situation : str
            Non-empty name, not seen before.
        objects : list of (shape, color) or None
        action : array of length 30 or None

        Raises
        ------
        RepeatedSituation, ValueError
            Nothing is stored then.
        """
        shapes, colors, act = self.prepare(situation, objects, action)
        return self.commit(situation, shapes, colors, act)

    def prepare(self, situation: str, objects=None, action=None):
        """Check a situation before anything is stored (see :meth:`validate`).

        Returns
        -------
        shapes, colors, action : the validated arrays, for :meth:`commit`

        Raises
        ------
        RepeatedSituation, ValueError
        """
        if not isinstance(situation, str) or not situation.strip():
            raise ValueError("situation: must be a non-empty string")
        if situation in self._index:
            raise RepeatedSituation(f"situation {situation!r} already clustered")
        return self.validate(objects, action)

    def commit(self, situation: str, shapes, colors, action) -> ClusterResult:
        """Store arrays from :meth:`prepare` and recluster."""
        self._store(situation, shapes, colors, action)
        return self.run(situation)

    def commit_many(self, batch: list) -> list[ClusterResult]:
        """Store several situations, ``[(situation, (shapes, colors, action)), ...]`` from
        :meth:`prepare`, and recluster once: the situations that arrived together.

        One situation is exactly :meth:`commit`. For ``k`` the revision still grows by one per
        situation: result ``i`` has revision ``r + i`` and the percepts of the one run; the earlier
        situations that run relabeled are in the last result's ``relabeled``.
        """
        if len(batch) == 1:
            (situation, arrays), = batch
            return [self.commit(situation, *arrays)]
        for situation, (shapes, colors, action) in batch:
            self._store(situation, shapes, colors, action)
        names = [situation for situation, _ in batch]
        last = self.run(names[-1], also=names[:-1])
        first = self.revision - 1
        self.revision += len(batch) - 1
        out = [self._result(self._index[name], first + i + 1, {}) for i, name in enumerate(names[:-1])]
        last.revision = self.revision
        return out + [last]

    # -- restart -----------------------------------------------------------------------------
    def restore_situation(self, situation: str, shapes, colors, action) -> None:
        """Store a logged situation without clustering (restart; see :mod:`.state`)."""
        shapes = np.empty((0, SHAPE_LENGTH), np.float32) if shapes is None else shapes
        colors = np.empty((0, 0), np.float32) if colors is None else colors
        self._store(situation, shapes, colors, action)

    def restore_ids(self, revision: int, ids: dict, next_ids: dict) -> None:
        """Set the IDs published before a restart; the next run matches new clusters to them."""
        self.revision = int(revision)
        for m in MODALITIES:
            mod = self.modalities[m]
            mod.ids = np.asarray(ids[m], dtype=np.int64)[:mod.n].copy()
            mod.tenure = (mod.ids >= 0).astype(np.int64)  # not in ids.npz: restarts at one run
            mod.next_id = max(int(next_ids[m]), int(mod.ids.max(initial=-1)) + 1)
            mod._force_refit = True

    def snapshot(self) -> dict:
        """Everything the next runs depend on, except what the situations log rebuilds.

        Per modality every attribute of its clusterer but its settings and its raw
        feature store: the fitted embedding, ``eps``/``min_samples`` and the refit
        schedule and hysteresis (``fit_info``), the incremental DBSCAN, the IDs and
        the ID counter; and the revision. Taken whole (not field by field) so that
        state added to a clusterer later is kept too. The returned dict shares the
        live arrays: pickle it at once.
        """
        return {
            "situations": len(self.situations),
            "last": self.situations[-1].name if self.situations else None,
            "revision": self.revision,
            "configs": {m: mod.config for m, mod in self.modalities.items()},
            "modalities": {m: {k: v for k, v in vars(mod).items() if k not in _REBUILT}
                           for m, mod in self.modalities.items()},
        }

    def restore_snapshot(self, snap: dict) -> None:
        """Continue exactly from :meth:`snapshot`, once its situations are re-stored.

        Raises
        ------
        ValueError
            The snapshot is not of these situations (count, last name or a
            modality's store size differ) or not of these settings; the engine is
            left unchanged.
        """
        if snap["situations"] != len(self.situations) or (
                self.situations and snap["last"] != self.situations[-1].name):
            raise ValueError(f"snapshot of {snap['situations']} situations (last {snap['last']!r}), "
                             f"{len(self.situations)} stored")
        for m, mod in self.modalities.items():
            saved = snap["modalities"][m]
            if saved.get("n") != mod.n or saved.get("dim") != mod.dim:
                raise ValueError(f"snapshot of {saved.get('n')} {m} percepts of length {saved.get('dim')}, "
                                 f"{mod.n} of length {mod.dim} stored")
            try:
                same = snap["configs"][m] == mod.config
            except AttributeError:  # pickled before the settings gained a field
                same = False
            if not same:
                raise ValueError(f"snapshot taken with other {m} settings")
        for m, mod in self.modalities.items():
            for k, v in snap["modalities"][m].items():
                setattr(mod, k, v)
        self.revision = int(snap["revision"])

    def _store(self, situation: str, shapes, colors, act) -> SituationRecord:
        rec = SituationRecord(situation)
        s = len(self.situations)
        if len(shapes):
            rec.shape = self.modalities[SHAPE].add(shapes).tolist()
            rec.color = self.modalities[COLOR].add(colors).tolist()
            self._owner[SHAPE].extend([s] * len(shapes))
            self._owner[COLOR].extend([s] * len(colors))
        if act is not None:
            rec.action = int(self.modalities[ACTION].add(act)[0])
            self._owner[ACTION].append(s)
        self.situations.append(rec)
        self._index[situation] = s
        return rec

    def run(self, situation: str, also: list[str] = ()) -> ClusterResult:
        """Recluster every modality and build the result for ``situation`` (``also``: the other
        situations of its batch, new too, so never listed as relabeled)."""
        touched: set[int] = set()
        for m in MODALITIES:
            changed = self.modalities[m].update()
            if len(changed):
                owner = self._owner[m]  # O(changed), not a conversion of every stored percept's
                touched.update(owner[i] for i in changed.tolist())
        self.revision += 1
        current = self._index[situation]
        touched.discard(current)
        touched.difference_update(self._index[name] for name in also)
        return self._result(current, self.revision, sorted(touched))

    def _result(self, s: int, revision: int, relabeled: list[int]) -> ClusterResult:
        names = [self.situations[r].name for r in relabeled]
        return ClusterResult(self.situations[s].name, revision, self.percepts_of(s),
                             {n: self.percepts_of(r) for n, r in zip(names, relabeled)}, self.objects_of(s),
                             self.action_of(s), {n: self.objects_of(r) for n, r in zip(names, relabeled)})

    def _pid(self, modality: str, i: int | None) -> str | None:
        ids = self.modalities[modality].ids
        pid = int(ids[i]) if i is not None and i < len(ids) else -1
        return f"{modality}:{pid}" if pid >= 0 else None

    def objects_of(self, s: int) -> list[dict]:
        """Per object of the situation at position ``s``, in the order it was given: ``{"index":
        position, "percepts": [shape and colour percepts, noise left out]}``."""
        rec = self.situations[s]
        out = []
        for k, (i_shape, i_color) in enumerate(zip(rec.shape, rec.color)):
            own = [p for p in (self._pid(SHAPE, i_shape), self._pid(COLOR, i_color)) if p is not None]
            out.append({"index": k, "percepts": own})
        return out

    def action_of(self, s: int) -> str | None:
        """The action percept of the situation at position ``s`` (None: no action, or noise)."""
        return self._pid(ACTION, self.situations[s].action)

    def percepts_of(self, s: int) -> list[str]:
        """Percept list of the situation at position ``s`` (see module doc)."""
        rec = self.situations[s]
        out: list[str] = []
        for i_shape, i_color in zip(rec.shape, rec.color):
            for p in (self._pid(SHAPE, i_shape), self._pid(COLOR, i_color)):
                if p is not None and p not in out:
                    out.append(p)
        action = self._pid(ACTION, rec.action)
        if action is not None:
            out.append(action)
        return out

    def percepts(self, situation: str) -> list[str]:
        """Current percept list of a situation by name (KeyError when unknown)."""
        return self.percepts_of(self._index[situation])

    def objects(self, situation: str) -> list[dict]:
        """Current per-object percepts of a situation by name (:meth:`objects_of`; KeyError when unknown)."""
        return self.objects_of(self._index[situation])

    def action_percept(self, situation: str) -> str | None:
        """Current action percept of a situation by name (:meth:`action_of`; KeyError when unknown)."""
        return self.action_of(self._index[situation])

    def labels(self, modality: str) -> np.ndarray:
        """Current public IDs of every stored percept of a modality, shape (n,), -1 noise."""
        return self.modalities[modality].ids.copy()
