"""What the view reads from the wire: a Zenoh subscriber per stack key, each payload decoded and
checked (:mod:`common.messages`) before :class:`deploy.view_entities.StackView` sees it, and
contract v2's per-object percepts of a PerceptClusters, read off the wire map where
:mod:`common.messages` does not decode them."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

import zenoh

from common.keys import Keys
from common.messages import JointSamples, Mappings, ObjectFeatures, PerceptClusters, PointCloud, Utterance, decode
from common.wire import ContractError, unpackb

log = logging.getLogger("groundling.view")


def object_percepts(entries) -> dict[int, list[str]]:
    """Contract v2's ``objects`` list (``{"index": int, "percepts": [str]}`` maps, or objects with
    those attributes) as object index -> percepts; ContractError on anything else."""
    if not isinstance(entries, list):
        raise ContractError("objects", "expected a list")
    out = {}
    for i, e in enumerate(entries):
        index = e.get("index") if isinstance(e, dict) else getattr(e, "index", None)
        percepts = e.get("percepts") if isinstance(e, dict) else getattr(e, "percepts", None)
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ContractError(f"objects[{i}].index", "expected an int >= 0")
        if not isinstance(percepts, list) or not all(isinstance(p, str) and ":" in p for p in percepts):
            raise ContractError(f"objects[{i}].percepts", "expected a list of percept strings")
        out[index] = list(percepts)
    return out


def cluster_objects(msg: PerceptClusters, raw: dict) -> tuple[dict | None, dict | None]:
    """A PerceptClusters' per-object percepts (``objects``, ``relabeled_objects``), from the
    decoded message where :mod:`common.messages` has the fields, else from the wire map."""
    objects = getattr(msg, "objects", None)
    objects = raw.get("objects") if objects is None else objects
    relabeled = getattr(msg, "relabeled_objects", None)
    relabeled = raw.get("relabeled_objects") if relabeled is None else relabeled
    if relabeled is not None and not isinstance(relabeled, dict):
        raise ContractError("relabeled_objects", "expected a map situation -> objects list")
    return (object_percepts(objects) if objects is not None else None,
            {str(k): object_percepts(v) for k, v in relabeled.items()} if relabeled else None)


class ViewSubscription:
    """The subscribers feeding a view and the one thread that draws what they receive, in the
    order received. :meth:`close` (or leaving the ``with`` block) undeclares the subscribers and
    then waits for the thread to draw everything already received, so a recording closed after it
    holds every message the view was given."""

    def __init__(self, session: zenoh.Session, keys: Keys, view):
        handlers: dict[str, tuple[type, Callable]] = {
            keys.cloud: (PointCloud, view.on_cloud), keys.object_features: (ObjectFeatures, view.on_objects),
            keys.joints: (JointSamples, view.on_joints), keys.utterance: (Utterance, view.on_utterance),
            keys.clusters: (PerceptClusters, view.on_clusters), keys.updates: (Mappings, view.on_mappings),
        }
        self._received: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._drain, name="view-draw", daemon=True)
        self._thread.start()
        self._subs = [session.declare_subscriber(key, self._callback(cls, fn)) for key, (cls, fn) in handlers.items()]

    def _callback(self, cls, fn):
        def callback(sample: zenoh.Sample) -> None:
            self._received.put((cls, fn, str(sample.key_expr), sample.payload.to_bytes()))
        return callback

    def _drain(self) -> None:
        while (item := self._received.get()) is not None:
            _show(*item)

    def close(self, timeout: float = 30.0) -> bool:
        """Undeclare the subscribers, then wait up to ``timeout`` s for what they received to be
        drawn; False if the drawing thread had not finished by then."""
        for s in self._subs:
            s.undeclare()
        self._subs = []
        if self._thread.is_alive():
            self._received.put(None)
            self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("the view had not drawn everything it received after %.0f s", timeout)
            return False
        return True

    def __enter__(self) -> ViewSubscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _show(cls, fn, key, payload: bytes) -> None:
    """Decode and check one payload and hand it to the view's ``fn``; a bad one is a log line."""
    try:
        msg = decode(cls, payload)
        if cls is PerceptClusters:
            fn(msg, *cluster_objects(msg, unpackb(payload, max_bytes=PerceptClusters.max_bytes)))
            return
        fn(msg)
    except ContractError as exc:
        log.warning("not shown: bad %s on %s: %s", cls.__name__, key, exc)
    except Exception:  # the view must never take the stack's messages down with it
        log.exception("could not show a %s", cls.__name__)


def subscribe(session: zenoh.Session, keys: Keys, view) -> ViewSubscription:
    """Subscribers feeding ``view`` (a :class:`deploy.view_entities.StackView`) from the stack's
    keys; close the returned :class:`ViewSubscription` (or use it in ``with``) when done.

    The callbacks only copy each payload into a queue that one thread of the view drains in
    order: drawing a cloud takes tens of milliseconds, and a callback that held Zenoh's receiving
    thread that long backed up the router's queue to this session (a 4.4 MiB cloud is some
    seventy batches), and with congestion control BLOCK the router's forwarding to the stack's
    own services waits behind it. The order is the
    order of arrival, which Zenoh keeps per publisher only: a lexicon may arrive before the
    clusters it was learned from (see :meth:`deploy.view_entities.StackView.caught_up`).
    """
    return ViewSubscription(session, keys, view)
