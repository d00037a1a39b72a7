"""The clustering service: features/object + features/action -> percepts/clusters.

Zenoh callbacks only decode and enqueue; one worker thread owns the join
buffer, the engine and the state, so situations are clustered one at a time in
arrival order and a slow disk never stalls Zenoh's receive threads. The worker
wakes for each message and for the join deadline of the oldest half-situation.

Per situation: validate (a bad message is logged and skipped), log the features
to disk, recluster, publish a PerceptClusters, record it as published. A repeat of a half
already received, or of a situation already clustered, is logged at debug
level and changes nothing. A half that arrives after its situation went on
alone (its wait expired) is dropped with a warning: the situation was
published and the contract makes a situation's messages idempotent.

With ``--namespaces`` (:mod:`common.namespaces`) one node serves several robots: their percepts
are pooled in one engine under namespace-qualified situation names, so that every robot's
percept IDs mean the same, and each result goes to the namespaces it concerns.
"""

from __future__ import annotations

import argparse
import gc
import logging
import queue
import threading
import time

import zenoh

from common.delivery import declare_publisher, declare_subscriber
from common.keys import Keys
from common import namespaces as fleet
from common.messages import ActionFeatures, ObjectFeatures, PerceptClusters, decode, encode
from common.wire import ContractError

from .engine import ClusteringEngine, RepeatedSituation, default_configs
from .join import JoinBuffer
from .modality import ModalityConfig
from .refit import shutdown_pool, start_pool
from .state import ClusteringState

_STOP = object()
# Seconds the worker listens, after a stretch of work, before a half whose wait ran out goes alone.
LISTEN_GRACE = 0.2
# Queued messages the worker takes at once (their situations logged with one write).
MAX_BATCH = 256
# Stored percepts per modality below which every situation is a full refit in the service (the
# paper's procedure), refits beside the worker from there on. It keeps a robot's first scenario
# exact: 125 situations are 128-129 object percepts on the simulator's frames (perception finds a
# second segment in a few), and a lower threshold moves their clusters (colour ARI 0.79 against the
# paper's procedure at the end of one ordering, with 64). The core's default,
# ModalityConfig.full_below = 300, stays the experiment's path: a full refit costs more the larger
# the store (docs/clustering.md, "Through the service"), beyond a situation's 10 ms at 100 per second.
SERVICE_FULL_BELOW = 160
# Runs between two moves of what the worker keeps (situation records, ...) out of the garbage
# collector's reach (gc.freeze): a full collection traverses every tracked object, and with a store
# of 10,000 situations one took 120 ms of the worker's time in a single situation.
FREEZE_EVERY = 100


class ClusteringNode:
    """Subscribers, worker thread and publisher around a :class:`ClusteringEngine`.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    log : logging.Logger
    state_dir : str or None
        Where the state lives; None keeps it in memory only.
    wait : float
        Join timeout, seconds.
    max_pending_bytes : int
        Bytes of features the half-joined situations may hold; the oldest is dropped beyond.
    configs : dict, optional
        Per-modality settings (:func:`~services.clustering.engine.default_configs`).
    namespaces : common.namespaces.Namespaces, optional
        Serve these robots' namespaces, pooled (``keys`` is then unused); None: ``keys`` alone.
    max_batch : int
        Situations that queued up while the worker was busy are clustered together, this many
        at most in one run (:meth:`ClusteringEngine.commit_many`); 1 clusters each on its own.
    fsync_before_clustering : bool
        The worker fsyncs the situations log before it clusters (:class:`ClusteringState`); by
        default the state's writer thread does.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, log: logging.Logger, state_dir=None,
                 wait: float = 5.0, configs=None, repeat_percepts: bool = False,
                 max_pending_bytes: int = 64 * 1024 * 1024, namespaces: fleet.Namespaces | None = None,
                 max_batch: int = 16, fsync_before_clustering: bool = False):
        self.log = log
        self.max_batch = max(1, int(max_batch))
        self._runs = 0
        self.namespaces = namespaces
        self.repeat_percepts = repeat_percepts
        self.engine = ClusteringEngine(configs or service_configs())
        # The ObjectFeatures indices of the situations whose objects are not numbered 0, 1, ...
        # (the engine numbers them by position); lost on a restart, when positions are published.
        self._indices: dict[str, list[int]] = {}
        self.state = (ClusteringState(state_dir, fsync_before_clustering=fsync_before_clustering)
                      if state_dir else None)
        if self.state is not None:
            n = self.state.load(self.engine)
            if n:
                log.info("restored %d situations (revision %d) from %s", n, self.engine.revision, state_dir)
        self.join = JoinBuffer(wait, max_bytes=max_pending_bytes)
        try:
            start_pool()  # before the service says it is ready, so the first refit does not wait for it
        except Exception as exc:  # refits then wait for the process, or run in place without one
            log.warning("the refit process is not ready: %s", exc)
        self._queue: queue.Queue = queue.Queue()
        if namespaces is None:
            self._pub = declare_publisher(session, keys.clusters)
        else:
            self._pubs = fleet.PerNamespace(lambda ns: declare_publisher(session, Keys(ns).clusters))
        if self.state is not None and self.state.unpublished:
            # Logged, then killed before the result went out: the replay computed it again.
            for result in self.state.unpublished:
                self._publish(result)
                log.info("situation %s -> %s (revision %d, replayed after a restart)", result.situation,
                         result.percepts, result.revision)
            self.state.save(self.engine)
        self._worker = threading.Thread(target=self._run, name="clustering-worker", daemon=True)
        self._worker.start()
        inputs = {"objects": "features/object", "action": "features/action"}
        self._subs = [declare_subscriber(session, key, lambda s, kind=kind: self._enqueue(kind, s))
                      for kind, suffix in inputs.items()
                      for key in (namespaces.keys(suffix) if namespaces else [keys.key(suffix)])]
        self._suffix = inputs
        self._tokens = namespaces.declare_tokens(session, "clustering") if namespaces else []

    # -- Zenoh side --------------------------------------------------------------------------
    def _enqueue(self, kind: str, sample: zenoh.Sample) -> None:
        try:
            payload = sample.payload.to_bytes()
            ns = None if self.namespaces is None else self.namespaces.namespace_of(sample.key_expr,
                                                                                  self._suffix[kind])
        except Exception as exc:  # a payload we cannot even read, or a key of no namespace served
            self.log.error("unreadable %s payload on %s: %s", kind, sample.key_expr, exc)
            return
        self._queue.put((kind, payload, ns))

    # -- worker ------------------------------------------------------------------------------
    def _run(self) -> None:
        overdue = None  # when the worker found the oldest half's wait over after being busy
        while True:
            deadline = self.join.next_deadline()
            now = time.monotonic()
            if deadline is None or now < deadline:
                overdue = None
                timeout = None if deadline is None else deadline - now
            else:
                # The wait ran out while the worker was clustering: the partner half may have
                # arrived meanwhile with its callback still waiting for the GIL to enqueue it.
                # Listen for LISTEN_GRACE before giving up on it (once per wait that ran out).
                overdue = now if overdue is None else overdue
                timeout = max(0.0, overdue + LISTEN_GRACE - now)
            if self.state is not None and self.state.holding:
                # IDs held back by the state's rate limit are handed over once nothing comes in.
                timeout = self.state.ids_interval if timeout is None else min(timeout, self.state.ids_interval)
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
                if self.state is not None:
                    self.state.idle()
            if item is _STOP:
                return
            try:
                if item is not None:
                    self._receive(*item)
                    # What queued up meanwhile is taken too, so that its situations are logged
                    # with one write and fsync (each is still clustered on its own, in order).
                    for _ in range(MAX_BATCH):
                        try:
                            more = self._queue.get_nowait()
                        except queue.Empty:
                            break
                        if more is _STOP:
                            self._queue.put(_STOP)
                            break
                        self._receive(*more)
                now = time.monotonic()
                expire = item is None or (overdue is not None and now >= overdue + LISTEN_GRACE)
                self._cluster(self.join.ready(now, expire=expire))
            except Exception:  # never let one situation kill the worker
                self.log.exception("clustering failed")

    def _receive(self, kind: str, payload: bytes, namespace: str | None = None) -> None:
        now = time.monotonic()
        try:
            if kind == "objects":
                msg = decode(ObjectFeatures, payload)
            else:
                msg = decode(ActionFeatures, payload)
        except (ContractError, ValueError) as exc:
            self.log.error("skipping bad %s message: %s", kind, exc)
            return
        sit = msg.situation if namespace is None else fleet.qualify(namespace, msg.situation)
        if sit in self.engine:
            self._ignore_clustered(sit, kind, now)
            if self.repeat_percepts:
                # A repeat changes nothing, but it is answered with the situation's current
                # percepts, so that a grounding that missed them (it was restarting) can join it,
                # and with every other situation's, since it may have missed relabels as well.
                others = {r.name: self.engine.percepts_of(i) for i, r in enumerate(self.engine.situations)
                          if r.name != sit}
                self._put(sit, self.engine.revision, self.engine.percepts(sit), others)
            return
        try:
            if kind == "objects":
                ordered = sorted(msg.objects, key=lambda o: o.index)
                objects = [(o.shape, o.color, o.extent) for o in ordered]
                self.engine.validate(objects, None)
                fresh = self.join.add_objects(sit, objects, now)
                indices = [o.index for o in ordered]
                if fresh and indices != list(range(len(indices))):
                    self._indices[sit] = indices
            else:
                self.engine.validate(None, msg.vector)
                fresh = self.join.add_action(sit, msg.vector, now)
        except ValueError as exc:
            self.log.error("skipping bad %s message of situation %s: %s", kind, sit, exc)
            return
        if not fresh:
            self.log.debug("repeated %s message of situation %s ignored", kind, sit)
        for old, pending in self.join.over_budget():
            self.log.warning("too many half-joined situations (> %d or > %d bytes): dropped %s, which waited "
                             "for its %s", self.join.max_count, self.join.max_bytes, old,
                             "action" if pending.has_objects else "objects")

    def _ignore_clustered(self, sit: str, kind: str, now: float) -> None:
        went_alone = self.join.late(sit, kind)
        if went_alone is not None:
            self.log.warning("late %s of situation %s dropped: it arrived %.1f s after the situation was "
                             "clustered without it", kind, sit, now - went_alone)
        else:
            self.log.debug("situation %s already clustered; %s message ignored", sit, kind)

    def _cluster(self, ready: list) -> None:
        """Cluster the situations that are ready, in order, up to ``max_batch`` in one run (the
        situations that queued up while the worker was busy), each batch logged with one write."""
        batch = []
        for situation, pending in ready:
            if not pending.complete:
                missing = "action" if pending.has_objects else "objects"
                self.log.warning("situation %s: no %s after %.1f s, clustering what arrived",
                                 situation, missing, self.join.wait)
            try:
                batch.append((situation, self.engine.prepare(situation, pending.objects, pending.action)))
            except RepeatedSituation:
                self.log.debug("situation %s already clustered", situation)
            except ValueError as exc:
                self.log.error("skipping situation %s: %s", situation, exc)
        for lo in range(0, len(batch), self.max_batch):
            part = batch[lo:lo + self.max_batch]
            t0 = time.perf_counter()
            if self.state is not None:
                self.state.append_many(part)
            results = self.engine.commit_many(part)
            for result in results:
                self._publish(result)
            ms = (time.perf_counter() - t0) * 1e3
            for result in results:
                self.log.info("situation %s -> %s (revision %d, %d relabeled, %.1f ms%s)", result.situation,
                              result.percepts, result.revision, len(result.relabeled), ms,
                              f", one run for {len(part)}" if len(part) > 1 else "")
            if self.state is not None:
                # After the puts: a kill in between makes the restart publish them again (a harmless
                # repeat), never not at all.
                self.state.save(self.engine)
            self._runs += 1
            if self._runs % FREEZE_EVERY == 0:
                # What is still alive after a young collection lives on (the stores, the records):
                # leave it out of later full collections. Cyclic garbage is collected first.
                gc.collect(1)
                gc.freeze()

    def _publish(self, result) -> None:
        objects = dict(result.relabeled_objects)
        objects[result.situation] = result.objects
        self._put(result.situation, result.revision, result.percepts, result.relabeled, objects,
                  {result.situation: result.action})

    def _objects(self, situation: str, objects: dict | None) -> list[dict] | None:
        """The objects of a (qualified) situation with their ObjectFeatures indices: from this run's
        result when it has them, else the engine's current ones (None for an unknown situation)."""
        if objects is not None and situation in objects:
            own = objects[situation]
        elif situation in self.engine:
            own = self.engine.objects(situation)
        else:
            return None
        indices = self._indices.get(situation)
        if indices is None:
            return own
        return [{"index": indices[o["index"]], "percepts": o["percepts"]} for o in own]

    def _message(self, ns: str | None, situation: str, revision: int, percepts: list[str], relabeled: dict,
                 objects: dict | None, actions: dict | None) -> PerceptClusters:
        """One PerceptClusters; ``objects`` and ``actions`` are keyed by qualified names."""
        q = (lambda s: s) if ns is None else (lambda s: fleet.qualify(ns, s))
        own = self._objects(q(situation), objects)
        if actions is not None and q(situation) in actions:
            action = actions[q(situation)]
        else:
            action = self.engine.action_percept(q(situation)) if q(situation) in self.engine else None
        relabeled_objects = {name: o for name in relabeled if (o := self._objects(q(name), objects)) is not None}
        return PerceptClusters(situation=situation, revision=revision, percepts=percepts, relabeled=relabeled,
                               objects=own, action=action if own is not None else None,
                               relabeled_objects=relabeled_objects)

    def _put(self, situation: str, revision: int, percepts: list[str], relabeled: dict, objects: dict | None = None,
             actions: dict | None = None) -> None:
        if self.namespaces is None:
            self._pub.put(encode(self._message(None, situation, revision, percepts, relabeled, objects, actions)))
            return
        for ns, sit, own, others in fleet.route_relabels(situation, percepts, relabeled):
            self._pubs[ns].put(encode(self._message(ns, sit, revision, own, others, objects, actions)))

    def close(self) -> None:
        for s in self._subs + self._tokens:
            s.undeclare()
        self._queue.put(_STOP)
        self._worker.join(timeout=10)
        shutdown_pool()  # a refit still computing is dropped: the snapshot's pending refit redoes it
        for pub in [self._pub] if self.namespaces is None else self._pubs.values():
            pub.undeclare()
        if self.state is not None:
            # An idle engine is snapshotted, so the next start replays nothing; a worker still busy
            # (a long refit) is not: the log and the last snapshot restore it exactly anyway.
            self.state.close(None if self._worker.is_alive() else self.engine)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The clustering service's own options (beyond the contract's)."""
    parser.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="seconds a situation's objects or action wait for the other half")
    parser.add_argument("--max-pending-mb", type=float, default=64.0, metavar="MB",
                        help="MiB of features half-joined situations may hold; the oldest is dropped beyond")
    parser.add_argument("--max-batch", type=int, default=16, metavar="N",
                        help="situations that queued up while the worker was busy are clustered together, "
                             "at most N in one run (1: each on its own, as the paper re-clusters after each)")
    parser.add_argument("--fsync-before-clustering", action="store_true",
                        help="fsync each situation's log record before clustering it, so that a power cut "
                             "loses no situation whose result went out (without it the state's writer thread "
                             "fsyncs it, before the IDs and snapshots that cover it: a slow fsync then holds "
                             "up no situation, and a killed process loses nothing either way)")
    parser.add_argument("--repeat-percepts", action="store_true",
                        help="answer a repeat of a clustered situation by publishing its current percepts "
                             "again (lets a restarted grounding catch up; the deployments turn it on)")
    for m in ("shape", "color", "action"):
        parser.add_argument(f"--{m}-eps", type=float, default=None, metavar="EPS",
                            help=f"DBSCAN eps for {m} in embedded units; unset, it is chosen from the data")
        parser.add_argument(f"--{m}-min-samples", type=int, default=None, metavar="N",
                            help=f"DBSCAN min_samples for {m}; unset, round(ln n) clipped to [2, 2 dim]")
    parser.add_argument("--shape-vfh-weight", type=float, default=ModalityConfig.vfh_weight, metavar="W",
                        help="weight of the VFH against the table-frame size in the shape modality")
    parser.add_argument("--full-below", type=int, default=SERVICE_FULL_BELOW, metavar="N",
                        help="below N stored percepts of a modality every situation is a full refit (the "
                             "paper's procedure); from N on, refits run beside the worker")
    fleet.add_argument(parser)


def service_configs(full_below: int = None, **overrides) -> dict:
    """The service's per-modality settings: the engine's defaults with ``full_below`` lowered to
    :data:`SERVICE_FULL_BELOW` (``overrides`` as :func:`~.engine.default_configs`)."""
    return default_configs(full_below=SERVICE_FULL_BELOW if full_below is None else int(full_below), **overrides)


def start(session: zenoh.Session, keys: Keys, args: argparse.Namespace, log: logging.Logger) -> ClusteringNode:
    overrides = {}
    for m in ("shape", "color", "action"):
        per = {}
        if getattr(args, f"{m}_eps") is not None:
            per["eps"] = getattr(args, f"{m}_eps")
        if getattr(args, f"{m}_min_samples") is not None:
            per["min_samples"] = getattr(args, f"{m}_min_samples")
        if m == "shape" and getattr(args, "shape_vfh_weight", None) is not None:
            per["vfh_weight"] = args.shape_vfh_weight
        if per:
            overrides[m] = per
    return ClusteringNode(session, keys, log, state_dir=args.state_dir, wait=args.wait,
                          configs=service_configs(getattr(args, "full_below", None), **overrides),
                          repeat_percepts=getattr(args, "repeat_percepts", False),
                          max_pending_bytes=int(getattr(args, "max_pending_mb", 64.0) * 2**20),
                          namespaces=fleet.from_args(args), max_batch=getattr(args, "max_batch", 16),
                          fsync_before_clustering=getattr(args, "fsync_before_clustering", False))
