"""Per-object percepts (contract v2's PerceptClusters ``objects``, ``action``, ``relabeled_objects``):
the clustering core keeps which percepts belong to which object, and the service publishes them
under the ObjectFeatures indices."""
from __future__ import annotations

import dataclasses

import zenoh

from common.keys import Keys
from common.messages import ActionFeatures, ObjectFeatures, PerceptClusters, decode, encode
from services.clustering.engine import ClusteringEngine
from tests.conftest import separated_situations, wait_for

K = Keys()
BLOCK = zenoh.CongestionControl.BLOCK


def _two_object_situations(n: int):
    """Situations with two objects each: the first from one family of shapes and colours, the
    second from another; (name, [object, object], action, [(shape, colour), (shape, colour)], action)."""
    a, b = separated_situations(n, 0), separated_situations(n, 1)
    return [(sa, [oa, ob], va, [ta[:2], (10 + tb[0], 10 + tb[1])], ta[2])
            for (sa, oa, va, ta), (_, ob, _, tb) in zip(a, b)]


def _consistent(view: dict, sits) -> None:
    """Each true shape/colour has one percept, kept by every object that shows it."""
    by_truth: dict = {}
    for sid, _, _, truth, _ in sits:
        objects = view[sid]
        assert [o["index"] for o in objects] == [3, 7] or [o["index"] for o in objects] == [0, 1]
        for o, (shape, colour) in zip(objects, truth):
            shapes = [p for p in o["percepts"] if p.startswith("shape:")]
            colours = [p for p in o["percepts"] if p.startswith("color:")]
            assert len(shapes) == 1 and len(colours) == 1, (sid, objects)
            by_truth.setdefault(("shape", shape), set()).add(shapes[0])
            by_truth.setdefault(("color", colour), set()).add(colours[0])
    assert all(len(v) == 1 for v in by_truth.values()), by_truth
    assert len({next(iter(v)) for v in by_truth.values()}) == len(by_truth)


def test_engine_keeps_each_objects_percepts_and_the_action():
    engine = ClusteringEngine()
    sits = _two_object_situations(27)
    view, actions = {}, {}
    for sid, objs, vec, _, _ in sits:
        r = engine.add_situation(sid, objects=[(o.shape, o.color, o.extent) for o in objs], action=vec)
        assert set(r.relabeled_objects) == set(r.relabeled)
        view.update(r.relabeled_objects)
        view[sid] = r.objects
        actions[sid] = r.action
        flat = [p for o in r.objects for p in o["percepts"]] + ([r.action] if r.action else [])
        assert sorted(set(flat)) == sorted(r.percepts), "the flat list is the objects' percepts and the action"
        assert engine.objects(sid) == r.objects and engine.action_percept(sid) == r.action
    _consistent(view, sits)
    final = {sid: engine.objects(sid) for sid, *_ in sits}
    assert final == view, "the relabels kept every situation's objects up to date"
    by_action: dict = {}
    for sid, *_, action in sits:
        by_action.setdefault(action, set()).add(engine.action_percept(sid))
    assert all(len(v) == 1 and None not in v for v in by_action.values())


def test_service_publishes_objects_under_their_indices(start_service, zsession, tmp_path):
    svc = start_service("clustering", "--state-dir", str(tmp_path / "state"), "--wait", "2.0")
    got: list[PerceptClusters] = []
    sub = zsession.declare_subscriber(K.clusters, lambda s: got.append(decode(PerceptClusters, s.payload.to_bytes())))
    sits = _two_object_situations(20)
    for sid, objs, vec, _, _ in sits:
        # Indices 3 and 7, sent in the other order: entries go in index order, with their indices.
        numbered = [dataclasses.replace(objs[1], index=7), dataclasses.replace(objs[0], index=3)]
        # BLOCK: a burst of plain puts is dropped (Zenoh's default) when the loaded machine keeps the
        # session's send queue full for longer than a millisecond.
        zsession.put(K.object_features, encode(ObjectFeatures(situation=sid, plane=[0.0, 0.0, 1.0, -1.0],
                                                              objects=numbered)), congestion_control=BLOCK)
        zsession.put(K.action_features, encode(ActionFeatures(situation=sid, vector=vec, n_subactions=3)),
                     congestion_control=BLOCK)
    assert wait_for(lambda: len(got) >= len(sits), 60), svc.log()
    view = {}
    for m in got:
        assert m.objects is not None and set(m.relabeled_objects) == set(m.relabeled)
        assert m.action is None or (m.action in m.percepts and m.action.startswith("action:"))
        view.update(m.relabeled_objects)
        view[m.situation] = m.objects
    _consistent(view, sits)
    sub.undeclare()
    assert sum(m.action is not None for m in got) >= len(sits) - 5
