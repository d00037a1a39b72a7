"""Scenes with several objects through the real clustering and grounding services, as processes.

The simulator's three-object scenes and instructions, with each object's features drawn around its
true shape, colour and action (``conftest.synthetic_scene_features``: what a perfect perception
would publish, so that the run is short), published on ``features/object`` and
``features/action`` as perception and actions would. Grounding must learn exactly what
``SceneLearner`` learns from the PerceptClusters clustering published (the core the experiment
uses), also across a SIGKILL and restart in the middle, and ``grounding/interpret?situation=`` must
pick the instruction's object of a new scene, before and after a restart."""
from __future__ import annotations

import threading

import msgpack
import zenoh

from common.keys import Keys
from common.messages import (ActionFeatures, Interpretation, ObjectFeature, ObjectFeatures, PerceptClusters,
                             Utterance, decode, encode)
from services.grounding.engine import CrossSituationalLearner
from services.grounding.referential import SceneLearner
from services.simulator.scenario import Scenario
from conftest import synthetic_scene_features, wait_for

K = Keys()
BLOCK = zenoh.CongestionControl.BLOCK
LEARNED, NEW = 100, 6


def _objects(feat) -> list[ObjectFeature]:
    return [ObjectFeature(index=k, centroid=[0.2 * k - 0.2, 0.0, 0.8], extent=[float(x) for x in extent],
                          n_points=800, shape=shape, color=color)
            for k, (shape, color, extent) in enumerate(feat.objects)]


def _publish(session, sit, feat, spoken: bool) -> None:
    if spoken:
        session.put(K.utterance, encode(Utterance(sit.situation, sit.text)), congestion_control=BLOCK)
    session.put(K.object_features, encode(ObjectFeatures(sit.situation, [0.0, 0.0, 1.0, -0.7], _objects(feat))),
                congestion_control=BLOCK)
    session.put(K.action_features, encode(ActionFeatures(sit.situation, feat.action, feat.n_subactions)),
                congestion_control=BLOCK)


def _count(session) -> int:
    replies = [r for r in session.get(K.mappings, timeout=5.0) if r.ok is not None]
    return msgpack.unpackb(replies[0].ok.payload.to_bytes())["situations"] if replies else -1


def _lexicon(m: dict) -> dict:
    return {"words": {w: e["percept"] for w, e in m["words"].items()}, "auxiliary": sorted(m["auxiliary"]),
            "situations": m["situations"]}


def _resolve(session, sit) -> Interpretation | None:
    from urllib.parse import quote

    replies = list(session.get(f"{K.interpret}?text={quote(sit.text, safe='')};situation={sit.situation}",
                               timeout=10.0))
    return decode(Interpretation, replies[0].ok.payload.to_bytes()) if replies and replies[0].ok else None


def test_services_learn_scenes_as_the_core_does_and_resolve_referents_across_a_restart(
        start_service, zsession, tmp_path):
    scenario = Scenario(0, objects=3, count=LEARNED + NEW)
    features = synthetic_scene_features(scenario)
    clustering = start_service("clustering", "--state-dir", str(tmp_path / "clustering"), "--wait", "2.0")
    state = str(tmp_path / "grounding")
    grounding = start_service("grounding", "--state-dir", state, "--snapshot-every", "17")
    got: list[PerceptClusters] = []
    lock = threading.Lock()

    def on_clusters(sample):
        with lock:
            got.append(decode(PerceptClusters, sample.payload.to_bytes()))

    sub = zsession.declare_subscriber(K.clusters, on_clusters)
    for i in range(LEARNED):
        _publish(zsession, scenario[i], features[i], spoken=True)
        assert wait_for(lambda: _count(zsession) == i + 1, 60), (clustering.log()[-3000:], grounding.log()[-3000:])
        if i == LEARNED // 2:  # kill -9 between two situations: the snapshot and the log after it restore it
            grounding.kill()
            grounding = start_service("grounding", "--state-dir", state, "--snapshot-every", "17")
            assert wait_for(lambda: _count(zsession) == i + 1, 20), grounding.log()[-3000:]
    for i in range(LEARNED, LEARNED + NEW):  # new scenes, seen, never spoken about
        _publish(zsession, scenario[i], features[i], spoken=False)
    news = [scenario[i] for i in range(LEARNED, LEARNED + NEW)]
    assert wait_for(lambda: all(_resolve(zsession, s) is not None for s in news), 60), grounding.log()[-3000:]

    # The core, fed the very PerceptClusters clustering published, in their order.
    core = SceneLearner(CrossSituationalLearner())
    texts = {scenario[i].situation: scenario[i].text for i in range(LEARNED)}
    with lock:
        messages = list(got)
    multi = 0
    for c in messages:
        for sid, percepts in c.relabeled.items():
            core.relabel(sid, percepts, c.relabeled_objects.get(sid))
        if c.situation in core.learner:
            core.relabel(c.situation, c.percepts, c.objects)
        elif c.situation in texts:
            multi += len(c.objects or []) > 1
            core.partial_fit(c.situation, c.percepts, objects=c.objects, action=c.action, text=texts[c.situation])
    assert multi >= LEARNED - 5, "scenes of several objects reached grounding"
    service = msgpack.unpackb(next(r for r in zsession.get(K.mappings, timeout=5.0) if r.ok).ok.payload.to_bytes())
    assert _lexicon(service) == _lexicon(core.mappings())
    assert sum(s.chosen is not None for s in core.scenes.values()) >= LEARNED // 2, "referents were resolved"

    def referents() -> list[int | None]:
        out = []
        for i, sit in enumerate(news):
            it = _resolve(zsession, sit)
            assert it is not None and len(it.referent["candidates"]) == 3, it
            k = it.referent["object"]
            out.append(None if k is None else features[LEARNED + i].object_truth[k])
        return out

    before = referents()
    assert before.count(0) >= NEW - 1, before  # 0: the scene object the instruction names
    grounding.kill()
    grounding = start_service("grounding", "--state-dir", state)
    # (the router learns of the new process's queryable a moment after its liveliness token)
    assert wait_for(lambda: all(_resolve(zsession, s) is not None for s in news), 20), grounding.log()[-3000:]
    assert referents() == before, "the scene book came back with the learner"
    assert _lexicon(msgpack.unpackb(next(r for r in zsession.get(K.mappings, timeout=5.0) if r.ok)
                                    .ok.payload.to_bytes())) == _lexicon(service)
    sub.undeclare()
