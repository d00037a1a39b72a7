"""The clustering service as its own process behind an in-process router: the join in either order,
the wait for a missing half, repeats, bad input, and a restart that continues the IDs."""

from __future__ import annotations

import msgpack
import numpy as np

from common.keys import Keys
from common.messages import ActionFeatures, ObjectFeature, ObjectFeatures, PerceptClusters, decode, encode
from common.wire import packb
from conftest import separated_situations, wait_for

K = Keys()





def listen(session):
    got: list[PerceptClusters] = []
    sub = session.declare_subscriber(K.clusters, lambda s: got.append(decode(PerceptClusters, s.payload.to_bytes())))
    return sub, got


def publish(session, sid, obj, vec, action_first):
    o = encode(ObjectFeatures(situation=sid, plane=[0.0, 0.0, 1.0, -1.0], objects=[obj]))
    a = encode(ActionFeatures(situation=sid, vector=vec, n_subactions=3))
    for key, payload in ((K.action_features, a), (K.object_features, o))[:: 1 if action_first else -1]:
        session.put(key, payload)


def test_service_clusters_joins_and_restarts(start_service, zsession, tmp_path):
    state = tmp_path / "state"
    svc = start_service("clustering", "--state-dir", str(state), "--wait", "2.0")
    sub, got = listen(zsession)
    sits = separated_situations(27)
    for i, (sid, obj, vec, _) in enumerate(sits[:20]):
        publish(zsession, sid, obj, vec, action_first=i % 2 == 0)
        # Repeats change nothing.
        if i == 5:
            publish(zsession, sid, obj, vec, action_first=False)
    assert wait_for(lambda: len(got) >= 20, 60), svc.log()
    assert [m.situation for m in got] == [s[0] for s in sits[:20]]
    assert [m.revision for m in got] == list(range(1, 21))
    # Every situation's latest percepts: its own message, then any relabel of it.
    view = {}
    for m in got:
        view.update(m.relabeled)
        view[m.situation] = m.percepts
    last = {sid: view[sid] for sid, *_ in sits[:20]}
    by_truth = {}
    for sid, _, _, truth in sits[:20]:
        for j, modality in enumerate(("shape", "color", "action")):
            ids = {p for p in last[sid] if p.startswith(modality + ":")}
            assert len(ids) == 1, (sid, last[sid], svc.log())
            by_truth.setdefault((modality, truth[j]), set()).update(ids)
    assert all(len(v) == 1 for v in by_truth.values()), by_truth  # one ID per true percept
    assert len({next(iter(v)) for v in by_truth.values()}) == len(by_truth)  # distinct IDs

    # Bad input: logged and skipped, the service goes on.
    zsession.put(K.object_features, b"\x00not msgpack")
    zsession.put(K.action_features, packb({"situation": "bad-1", "vector": [1.0, 2.0], "n_subactions": 1}))
    bad_obj = ObjectFeature(0, [0.0, 0.0, 1.0], [0.1, 0.1, 0.1], 10, np.full(308, np.nan, np.float32),
                            np.ones(28, np.float32))
    zsession.put(K.object_features, packb({"situation": "bad-2", "plane": [0, 0, 1, -1], "stamp": 0.0,
                                           "objects": [bad_obj.to_wire()]}))
    wrong_k = ObjectFeature(0, [0.0, 0.0, 1.0], [0.1, 0.1, 0.1], 10, np.ones(308, np.float32), np.ones(5, np.float32))
    zsession.put(K.object_features, encode(ObjectFeatures("bad-3", [0.0, 0.0, 1.0, -1.0], [wrong_k])))
    # A half with no partner: published alone after the wait.
    sid, obj, vec, _ = sits[20]
    zsession.put(K.action_features, encode(ActionFeatures(situation=sid, vector=vec, n_subactions=3)))
    assert wait_for(lambda: len(got) >= 21, 30), svc.log()
    alone = got[20]
    assert alone.situation == sid and all(p.startswith("action:") for p in alone.percepts)
    assert alone.percepts == [p for p in last[sits[2][0]] if p.startswith("action:")]  # same action as sits[2]
    log = svc.log()
    assert "bad-1" in log or "vector" in log
    assert "bad-3" in log and "color" in log
    assert {m.situation for m in got}.isdisjoint({"bad-1", "bad-2", "bad-3"})

    # Restart: state on disk, IDs continue.
    assert svc.stop() == 0
    svc2 = start_service("clustering", "--state-dir", str(state), "--wait", "2.0")
    for sid, obj, vec, _ in sits[:2]:  # already clustered before the restart: ignored
        publish(zsession, sid, obj, vec, action_first=True)
    for sid, obj, vec, _ in sits[21:27]:
        publish(zsession, sid, obj, vec, action_first=False)
    assert wait_for(lambda: len(got) >= 27, 60), svc2.log()
    after = got[21:27]
    assert [m.situation for m in after] == [s[0] for s in sits[21:27]]
    assert [m.revision for m in after] == list(range(22, 28))
    for m, (_, _, _, truth) in zip(after, sits[21:27]):
        for j, modality in enumerate(("shape", "color", "action")):
            ids = {p for p in m.percepts if p.startswith(modality + ":")}
            assert ids == by_truth[(modality, truth[j])], (m.situation, m.percepts)
    sub.undeclare()


def test_restart_publishes_the_situation_a_kill_caught_in_flight(start_service, zsession, tmp_path):
    """kill -9 after a situation was logged, before its result went out: the restarted service
    publishes that result, exactly as the uninterrupted engine computed it."""
    from services.clustering.engine import ClusteringEngine
    from services.clustering.node import service_configs
    from services.clustering.state import ClusteringState

    sits = separated_situations(12, seed=3)
    # The state directory as the killed service left it: 11 situations saved, the 12th only logged.
    engine, state = ClusteringEngine(service_configs()), ClusteringState(tmp_path / "state")
    for i, (sid, obj, vec, _) in enumerate(sits):
        arrays = engine.prepare(sid, [(obj.shape, obj.color, obj.extent)], vec)  # as the node passes them
        state.append(sid, *arrays)
        expected = engine.commit(sid, *arrays)
        if i < len(sits) - 1:
            state.save(engine)
    state.close()
    sub, got = listen(zsession)
    svc = start_service("clustering", "--state-dir", str(tmp_path / "state"), "--wait", "1.0")
    assert wait_for(lambda: len(got) >= 1, 30), svc.log()
    m = got[0]
    assert (m.situation, m.revision, m.percepts, m.relabeled) == (
        expected.situation, expected.revision, expected.percepts, expected.relabeled)
    # Its repeat is a repeat; the next situation continues at the next revision.
    sid, obj, vec, _ = separated_situations(13, seed=3)[-1]
    publish(zsession, sits[-1][0], sits[-1][1], sits[-1][2], action_first=True)
    publish(zsession, sid, obj, vec, action_first=True)
    assert wait_for(lambda: len(got) >= 2, 30), svc.log()
    assert [g.situation for g in got] == [sits[-1][0], sid] and got[1].revision == expected.revision + 1
    sub.undeclare()
