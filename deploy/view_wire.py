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


def subscribe(session: zenoh.Session, keys: Keys, view) -> list:
    """Subscribers feeding ``view`` (a :class:`deploy.view_entities.StackView`) from the stack's
    keys; undeclare them (or close the session).

    The callbacks only copy each payload into a queue that one thread of the view drains in
    order: drawing a cloud takes tens of milliseconds, and a callback that held Zenoh's receiving
    thread that long let the router's queue to this session overflow on a loaded machine, where
    it drops what the stack publishes (a 4.4 MiB cloud is some seventy batches).
    """
    handlers: dict[str, tuple[type, Callable]] = {
        keys.cloud: (PointCloud, view.on_cloud), keys.object_features: (ObjectFeatures, view.on_objects),
        keys.joints: (JointSamples, view.on_joints), keys.utterance: (Utterance, view.on_utterance),
        keys.clusters: (PerceptClusters, view.on_clusters), keys.updates: (Mappings, view.on_mappings),
    }
    received: queue.SimpleQueue = queue.SimpleQueue()

    def show(cls, fn, key, payload: bytes) -> None:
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

    def drain() -> None:
        while True:
            show(*received.get())

    def make(cls, fn):
        def callback(sample: zenoh.Sample) -> None:
            received.put((cls, fn, str(sample.key_expr), sample.payload.to_bytes()))
        return callback

    threading.Thread(target=drain, name="view-draw", daemon=True).start()
    return [session.declare_subscriber(key, make(cls, fn)) for key, (cls, fn) in handlers.items()]
