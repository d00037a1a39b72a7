"""Clustering's join within a memory budget, and the late half that is dropped with a log line."""

from __future__ import annotations

import time

import numpy as np

from common.keys import Keys
from common.messages import ActionFeatures, ObjectFeatures, encode
from conftest import wait_for
from services.clustering.join import JoinBuffer
from conftest import separated_situations

K = Keys()


def test_waiting_halves_are_bounded_in_bytes_oldest_first():
    j = JoinBuffer(wait=100.0, max_bytes=10_000)
    shape, color = np.ones(308, np.float32), np.ones(40, np.float32)  # 1392 bytes an object
    for i in range(20):
        j.add_objects(f"s{i}", [(shape, color, [0.1, 0.1, 0.1])], now=float(i))
    dropped = [s for s, _ in j.over_budget()]
    assert dropped == [f"s{i}" for i in range(len(dropped))] and 10 <= len(dropped) < 20
    assert j.nbytes <= 10_000 and "s19" in j


def test_a_waiting_half_holds_a_copy_not_its_payload():
    payload = bytearray(np.ones(308 + 40, np.float32).tobytes())
    view = np.frombuffer(payload, np.float32)
    j = JoinBuffer()
    j.add_objects("s", [(view[:308], view[308:], None)], now=0.0)
    payload[:4] = b"\0\0\0\0"
    assert j.pending["s"].objects[0][0][0] == 1.0


def test_the_half_that_missed_its_situation_is_known_as_late():
    j = JoinBuffer(wait=1.0)
    j.add_action("s", np.zeros(30, np.float32), now=0.0)
    assert j.ready(now=2.0)[0][0] == "s"
    assert j.late("s", "objects") == 2.0 and j.late("s", "action") is None and j.late("t", "objects") is None


def test_service_logs_a_late_half_and_bounds_waiting_bytes(start_service, zsession, tmp_path):
    svc = start_service("clustering", "--state-dir", str(tmp_path / "state"), "--wait", "0.5",
                        "--max-pending-mb", "0.0025")
    sid, obj, vec, _ = separated_situations(1)[0]
    zsession.put(K.action_features, encode(ActionFeatures(sid, vec, 3)))
    assert wait_for(lambda: "clustering what arrived" in svc.log(), 15), svc.log()
    zsession.put(K.object_features, encode(ObjectFeatures(sid, [0.0, 0.0, 1.0, -1.0], [obj])))
    assert wait_for(lambda: f"late objects of situation {sid} dropped" in svc.log(), 10), svc.log()
    # 2.5 KiB hold one object's features (1.4 KiB): the second situation waiting drops the first
    for i in range(3):
        zsession.put(K.object_features, encode(ObjectFeatures(f"big-{i}", [0.0, 0.0, 1.0, -1.0], [obj])))
        time.sleep(0.05)  # within the 0.5 s wait: both wait together
    assert wait_for(lambda: "dropped big-0" in svc.log(), 10), svc.log()
    assert svc.proc.poll() is None


def test_a_half_whose_wait_ran_out_while_the_worker_was_busy_still_meets_its_partner(zsession, monkeypatch):
    """The partner's callback may enqueue it only after a long clustering run ends (it waited for the
    GIL or a core): the worker listens a moment before letting the waiting half go alone."""
    import logging
    import threading

    from services.clustering.node import ClusteringNode

    (a, a_obj, a_vec, _), (b, b_obj, b_vec, _) = separated_situations(2)
    node = ClusteringNode(zsession, K, logging.getLogger("test"), wait=0.3)
    busy_done = threading.Event()
    clustered = []
    cluster = node._cluster

    def slow_cluster(ready):
        clustered.extend((situation, pending.complete) for situation, pending in ready)
        cluster(ready)
        if any(situation == a for situation, _ in ready):
            time.sleep(0.8)  # B's wait runs out meanwhile
            busy_done.set()

    monkeypatch.setattr(node, "_cluster", slow_cluster)
    try:
        node._queue.put(("action", encode(ActionFeatures(b, b_vec, 3)), None))
        node._queue.put(("objects", encode(ObjectFeatures(a, [0.0, 0.0, 1.0, -1.0], [a_obj])), None))
        node._queue.put(("action", encode(ActionFeatures(a, a_vec, 3)), None))
        # B's objects reach the queue just after the busy run, as a starved callback's would.
        assert busy_done.wait(10)
        time.sleep(0.02)
        node._queue.put(("objects", encode(ObjectFeatures(b, [0.0, 0.0, 1.0, -1.0], [b_obj])), None))
        assert wait_for(lambda: len(clustered) == 2, 10), clustered
        assert clustered == [(a, True), (b, True)]
    finally:
        node.close()
