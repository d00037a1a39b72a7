"""The clustering stage's state on disk: every situation's features, the IDs and the engine.

Four files in the state directory:

* ``situations.log`` — append-only, one msgpack record per clustered
  situation (its name, the raw shape/colour histograms of its objects and its
  action vector), written to the file (the OS's page cache: a killed process
  loses none of it) before the situation is clustered, and fsynced by the
  writer thread, before any ``ids.npz`` or ``engine.pickle`` that covers it is
  written. It is the percept store: replaying it rebuilds every modality. A
  power cut may lose the records of the last fsync still under way, whose
  results went out (the restart then does not know those situations, and an
  ID they were given may be handed out again); ``fsync_before_clustering``
  makes the worker fsync each record before it clusters the situation, as it
  did before: an fsync of this machine's disk takes 0.6 ms median and 50-270
  ms at times, which every situation queued behind it waited for.
* ``published`` — 40 bytes overwritten in place after each run's result went
  out: the number of situations published, the revision and the next fresh ID
  per modality. O(1) per run, and not fsynced: it survives a killed process
  (the page cache does), and after a power loss it may lag, which only makes
  the restart publish a result again (a repeat, harmless by the contract).
* ``ids.npz`` — the public ID of every stored percept per modality, the ID
  counters, the revision and the situations covered; handed to the writer
  thread (a copy of the arrays) with every snapshot and otherwise at most every
  ``ids_interval`` seconds (the newest run's; :meth:`ClusteringState.flush`
  and a clean stop hand over the last), written whole (temporary file, fsync,
  rename), so it may lag that long. Written after every run it cost as much
  as a run (1.8 ms of formatting and an fsync at 20,000 percepts).
* ``engine.pickle`` — a snapshot of everything else a run depends on
  (:meth:`ClusteringEngine.snapshot`: per modality the fitted embedding,
  eps/min_samples, refit schedule and eps hysteresis, the incremental DBSCAN,
  IDs and counters; the revision), taken after every run in which a modality
  refitted, after ``checkpoint_every`` runs otherwise, and on a clean stop.
  The worker pickles it (it shares live arrays); the writer thread writes it
  (fsync, rename), so the disk never holds up a situation.

On restart (:meth:`ClusteringState.load`) the situations up to the snapshot
are stored again from the log, the snapshot is restored on top, and the
situations logged after it are **replayed** through the same
:meth:`ClusteringEngine.commit` calls the running engine made. The engine then
equals the one that was stopped or killed, so its next outputs (IDs,
``relabeled``, revisions) are those of an uninterrupted run. A situation logged
but not recorded as published (killed before its result went out) is replayed
too, and its result handed to the service to publish
(:attr:`ClusteringState.unpublished`). The replay is checked against
``ids.npz``; should it differ, the saved IDs win.

Without a usable snapshot (a state directory written before snapshots
existed, an unreadable file, or other clustering settings than the ones it
was taken with) the stores are rebuilt from the log and the saved IDs loaded
(with the counters of ``published``, so that no ID is handed out twice);
the next run reclusters everything and matches the clusters to the saved IDs
by overlap, so IDs continue where they were, but the runs after it may differ
from an uninterrupted run (a warning says so). A torn last record (a crash
while appending) is dropped with a warning.

The files are written whole and atomically, off the worker, by :class:`.file_writer.FileWriter`.
"""

from __future__ import annotations

import io
import logging
import os
import pickle
import time
from pathlib import Path

import msgpack
import numpy as np

from .engine import MODALITIES, SHAPE_LENGTH, ClusterResult, ClusteringEngine
from .file_writer import FileWriter

LOG_NAME = "situations.log"
IDS_NAME = "ids.npz"
PUBLISHED_NAME = "published"
SNAPSHOT_NAME = "engine.pickle"
SNAPSHOT_FORMAT = 1

log = logging.getLogger("groundling.clustering.state")


def _pack(a: np.ndarray | None):
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype="<f4")
    return {"shape": list(a.shape), "data": a.tobytes()}


def _unpack(d) -> np.ndarray | None:
    if d is None:
        return None
    return np.frombuffer(d["data"], dtype="<f4").reshape(d["shape"]).copy()


def _published_record(engine: ClusteringEngine) -> bytes:
    counters = [len(engine), engine.revision] + [engine.modalities[m].next_id for m in MODALITIES]
    return np.asarray(counters, dtype="<i8").tobytes()


class ClusteringState:
    """Durable storage of a :class:`~services.clustering.engine.ClusteringEngine`.

    Parameters
    ----------
    directory : str or Path
        Created when missing.
    checkpoint_every : int
        Longest run of situations without an engine snapshot (bounds the replay
        on restart; each run with a refit writes one anyway).
    ids_interval : float
        Seconds between two hand-overs of ``ids.npz`` between snapshots (0: after every run).
    fsync_before_clustering : bool
        The worker fsyncs each batch's log records before they are clustered (a power cut then
        loses no situation whose result went out); False: the writer thread does (module doc).

    Attributes
    ----------
    unpublished : list of ClusterResult
        After :meth:`load`: results of the replayed situations whose run had
        not been saved (so not published) before the stop; publish them.
    """

    def __init__(self, directory, checkpoint_every: int = 100, ids_interval: float = 0.5,
                 fsync_before_clustering: bool = False):
        self.dir = Path(directory)
        self.fsync_before_clustering = bool(fsync_before_clustering)
        self.ids_interval = float(ids_interval)
        self._ids_at = -np.inf  # when the IDs were last handed to the writer (time.monotonic)
        self._ids_held = None  # the engine whose newest IDs were held back
        self.dir.mkdir(parents=True, exist_ok=True)
        self.checkpoint_every = int(checkpoint_every)
        self._log = None
        self._published = None
        self._writer = FileWriter(self.dir)
        self.unpublished: list[ClusterResult] = []
        self._snap_at = 0  # situations covered by the newest snapshot taken
        self._snap_fits = None  # each modality's fit at that snapshot (a refit since makes one due)

    # -- writing -----------------------------------------------------------------------------
    def append(self, situation: str, shapes: np.ndarray, colors: np.ndarray, action: np.ndarray | None) -> None:
        """Log one situation's validated features (before it is clustered)."""
        self.append_many([(situation, (shapes, colors, action))])

    def append_many(self, situations: list) -> None:
        """Log ``[(situation, (shapes, colors, action)), ...]``, to be clustered together
        (:meth:`ClusteringEngine.commit_many`): written with one flush, fsynced once (by the writer
        thread, or here with ``fsync_before_clustering``)."""
        if self._log is None:
            self._log = open(self.dir / LOG_NAME, "ab")
        for i, (situation, (shapes, colors, action)) in enumerate(situations):
            rec = {"situation": situation, "shapes": _pack(shapes), "colors": _pack(colors),
                   "action": _pack(action)}
            if i == 0 and len(situations) > 1:
                rec["batch"] = len(situations)  # clustered together: the replay does the same
            self._log.write(msgpack.packb(rec, use_bin_type=True))
        self._log.flush()
        if self.fsync_before_clustering:
            os.fsync(self._log.fileno())
        else:
            # The disk's slowest fsyncs (50-270 ms on this machine, 0.6 ms median) held up every
            # situation queued behind them; the writer fsyncs it before the IDs and snapshots that
            # cover these situations, so those never reach the disk ahead of the log.
            self._writer.sync(self._log.fileno())

    def save(self, engine: ClusteringEngine) -> None:
        """After each run, once its result went out: record it as published, hand the IDs to the
        writer thread, and snapshot when due."""
        self.mark_published(engine)
        if (_fits(engine) != self._snap_fits
                or len(engine) - self._snap_at >= self.checkpoint_every):
            self.write_snapshot(engine, wait=False)  # hands the IDs over too
        elif time.monotonic() - self._ids_at >= self.ids_interval:
            self._put_ids(engine)
        else:
            self._ids_held = engine

    @property
    def holding(self) -> bool:
        """Whether the newest IDs were held back (:meth:`idle` hands them over)."""
        return self._ids_held is not None

    def idle(self) -> None:
        """Hand the newest IDs to the writer thread if they were held back (the worker is idle)."""
        if self._ids_held is not None:
            self._put_ids(self._ids_held)

    def _put_ids(self, engine: ClusteringEngine) -> None:
        self._writer.put(IDS_NAME, _ids_maker(engine))
        self._ids_at, self._ids_held = time.monotonic(), None

    def mark_published(self, engine: ClusteringEngine) -> None:
        """Record that the results of the engine's situations so far went out (``published``)."""
        if self._published is None:
            fd = os.open(self.dir / PUBLISHED_NAME, os.O_RDWR | os.O_CREAT, 0o644)
            self._published = os.fdopen(fd, "r+b", buffering=0)
        os.pwrite(self._published.fileno(), _published_record(engine), 0)

    def write_snapshot(self, engine: ClusteringEngine, wait: bool = True) -> None:
        """Snapshot the engine (:meth:`ClusteringEngine.snapshot`, every situation in it logged)
        and its IDs; ``wait=False`` leaves the writing to the writer thread."""
        if not len(engine):
            return
        snap = pickle.dumps(dict(engine.snapshot(), format=SNAPSHOT_FORMAT), protocol=pickle.HIGHEST_PROTOCOL)
        self._put_ids(engine)
        self._writer.put(SNAPSHOT_NAME, snap)
        self._snap_at, self._snap_fits = len(engine), _fits(engine)
        if wait:
            self._writer.flush()

    def flush(self) -> None:
        """Return once every logged situation, every snapshot taken so far and the newest IDs are
        on disk."""
        self.idle()
        self._writer.flush()

    def close(self, engine: ClusteringEngine | None = None) -> None:
        """Close the files; given the (idle) engine, snapshot it first so a restart replays nothing."""
        if engine is not None and len(engine) != self._snap_at:
            self.write_snapshot(engine, wait=False)
        self.flush()
        for f in (self._log, self._published):
            if f is not None:
                f.close()
        self._log = self._published = None

    # -- reading -----------------------------------------------------------------------------
    def batches(self):
        """Yield the logged situations as they were clustered: lists of ``(situation, (shapes,
        colors, action))``, one list per run (a batch torn by a crash is a shorter one)."""
        group, size = [], 1
        for situation, shapes, colors, action, batch in self._records():
            if not group:
                size = batch
            group.append((situation, (*_stored_arrays(shapes, colors), action)))
            if len(group) >= size:
                yield group
                group = []
        if group:
            yield group

    def records(self):
        """Yield ``(situation, shapes, colors, action)`` of every complete logged record."""
        for situation, shapes, colors, action, _ in self._records():
            yield situation, shapes, colors, action

    def _records(self):
        path = self.dir / LOG_NAME
        if not path.exists():
            return
        with open(path, "rb") as f:
            unpacker = msgpack.Unpacker(f, raw=False)
            good = 0
            try:
                for rec in unpacker:
                    yield (rec["situation"], _unpack(rec["shapes"]), _unpack(rec["colors"]), _unpack(rec["action"]),
                           int(rec.get("batch", 1)))
                    good = unpacker.tell()
            except (msgpack.exceptions.ExtraData, msgpack.exceptions.UnpackException, ValueError, KeyError) as exc:
                log.warning("dropping a torn record at byte %d of %s: %s", good, path, exc)
        size = path.stat().st_size
        if good < size:
            log.warning("truncating %d trailing bytes of %s (a record torn by a crash)", size - good, path)
            with open(path, "r+b") as f:
                f.truncate(good)

    def load(self, engine: ClusteringEngine) -> int:
        """Fill an empty engine from disk; returns the number of situations restored.

        See the module doc: snapshot + replay of the log after it when there is a
        usable snapshot (or no saved IDs at all: then the whole log is replayed),
        otherwise the stores plus the saved IDs. Sets :attr:`unpublished`.
        """
        self.unpublished = []
        saved = self._read_ids()
        snap = self._read_snapshot()
        published = self._read_published()
        covered = int(saved["situations"]) if saved is not None else -1  # situations ids.npz covers
        done = max(covered, published[0] if published is not None else 0)  # situations published
        replay = snap is not None or saved is None
        at = snap["situations"] if snap is not None else 0  # where the snapshot goes on
        restored = snap is None
        n = 0
        for batch in self.batches():
            if replay and not restored and n == at:
                restored = replay = self._restore(engine, snap)
                if restored and n == covered and not self._check(engine, saved):
                    engine.restore_ids(**_saved_ids(saved, published))
            if replay and restored:
                results = engine.commit_many(batch)
                n += len(batch)
                if n == covered and not self._check(engine, saved):
                    engine.restore_ids(**_saved_ids(saved, published))
                self.unpublished += results[len(results) - max(0, n - done):]
            else:
                for situation, (shapes, colors, action) in batch:
                    engine.restore_situation(situation, shapes, colors, action)
                n += len(batch)
        if replay and not restored:
            restored = replay = n == at and self._restore(engine, snap)
            if n != at:
                log.warning("the engine snapshot covers %d situations, the log only %d", at, n)
        if not replay:
            log.warning("no usable engine snapshot in %s: IDs continue from ids.npz, but the next runs "
                        "recluster everything and may differ from an uninterrupted run", self.dir)
            engine.restore_ids(**_saved_ids(saved, published))
            self.unpublished = []
        self._snap_at = at if (snap is not None and replay) else 0
        self._snap_fits = None  # the first save after a restart writes a snapshot
        return n

    def _read_published(self) -> tuple[int, int, dict] | None:
        """``(situations, revision, next ID per modality)`` of the last published run, or None."""
        path = self.dir / PUBLISHED_NAME
        if not path.exists():
            return None
        raw = path.read_bytes()
        if len(raw) != 8 * (2 + len(MODALITIES)):
            log.warning("ignoring %s: %d bytes, not a published record", path, len(raw))
            return None
        v = np.frombuffer(raw, dtype="<i8").tolist()
        return v[0], v[1], dict(zip(MODALITIES, v[2:]))

    def _read_ids(self) -> dict | None:
        path = self.dir / IDS_NAME
        if not path.exists():
            return None
        with np.load(path) as z:
            return {k: z[k] for k in z.files}

    def _read_snapshot(self) -> dict | None:
        path = self.dir / SNAPSHOT_NAME
        if not path.exists():
            return None
        try:
            with open(path, "rb") as f:
                snap = pickle.load(f)
            if snap.get("format") != SNAPSHOT_FORMAT:
                raise ValueError(f"format {snap.get('format')!r}, expected {SNAPSHOT_FORMAT}")
            return snap
        except Exception as exc:  # unreadable, or of classes that changed since: fall back
            log.warning("ignoring the engine snapshot %s: %s", path, exc)
            return None

    def _restore(self, engine: ClusteringEngine, snap: dict) -> bool:
        try:
            engine.restore_snapshot(snap)
            return True
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("engine snapshot not usable: %s", exc)
            return False

    def _check(self, engine: ClusteringEngine, saved: dict | None) -> bool:
        """Whether the replay reached the IDs saved before the stop (it should, exactly)."""
        if saved is None:
            return True
        differ = [m for m in MODALITIES
                  if not (np.array_equal(engine.modalities[m].ids, saved[f"{m}_ids"])
                          and engine.modalities[m].next_id == int(saved[f"{m}_next"]))]
        if differ or engine.revision != int(saved["revision"]):
            log.error("restoring gave other IDs (%s) or revision (%d, saved %d) than were saved; "
                      "continuing from the saved ones", ", ".join(differ) or "none", engine.revision,
                      int(saved["revision"]))
            return False
        return True


def _ids_maker(engine: ClusteringEngine):
    """What makes ``ids.npz`` (every modality's IDs, the ID counters, the revision, the situations
    covered) from copies taken now: the copying is the worker's, the formatting the writer's."""
    arrays = {"revision": np.array(engine.revision), "situations": np.array(len(engine))}
    for m in MODALITIES:
        mod = engine.modalities[m]
        arrays[f"{m}_ids"] = mod.ids.astype(np.int64)  # a copy
        arrays[f"{m}_next"] = np.array(mod.next_id)

    def make() -> bytes:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()
    return make


def _fits(engine: ClusteringEngine) -> tuple:
    """One value per modality that changes when it refits (a new fit is worth a snapshot)."""
    return tuple(mod.fit_info.n for mod in engine.modalities.values())


def _stored_arrays(shapes, colors):
    """The log's arrays as :meth:`ClusteringEngine.prepare` gave them (None: no object)."""
    if shapes is None:
        shapes = np.empty((0, SHAPE_LENGTH), np.float32)
    if colors is None:
        colors = np.empty((0, 0), np.float32)
    return shapes, colors


def _saved_ids(saved: dict | None, published: tuple | None = None) -> dict:
    """:meth:`ClusteringEngine.restore_ids` arguments from ``ids.npz``, with the revision and ID
    counters raised to the last published run's (IDs handed out after the ids were written)."""
    if saved is None:
        out = {"revision": 0, "ids": {m: np.empty(0, np.int64) for m in MODALITIES},
               "next_ids": {m: 0 for m in MODALITIES}}
    else:
        out = {"revision": int(saved["revision"]), "ids": {m: saved[f"{m}_ids"] for m in MODALITIES},
               "next_ids": {m: int(saved[f"{m}_next"]) for m in MODALITIES}}
    if published is not None:
        out["revision"] = max(out["revision"], published[1])
        out["next_ids"] = {m: max(out["next_ids"][m], published[2][m]) for m in MODALITIES}
    return out
