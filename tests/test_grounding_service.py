"""The grounding service as its own process behind an in-process router: learning over Zenoh,
queries in msgpack and JSON, bad input, and recovery after SIGKILL."""

from __future__ import annotations

import json
import time

import msgpack
import pytest
import zenoh

from common.keys import Keys
from common.messages import Mappings, PerceptClusters, Utterance, encode
from common.wire import packb
from services.grounding.store import GroundingStore, read_records
from services.simulator.vocabulary import ground_truth, perfect_percepts, scenario
from conftest import wait_for

K = Keys()


def _situations(seed: int = 3):
    return [(f"sit-{i:03d}", combo, sentence) for i, (combo, sentence) in enumerate(scenario(seed))]


def _updates(session):
    seen = []
    sub = session.declare_subscriber(K.updates, lambda s: seen.append(msgpack.unpackb(s.payload.to_bytes())))
    return sub, seen


def _publish_all(session, situations, clusters_first_every=2):
    for i, (sid, combo, sentence) in enumerate(situations):
        u = encode(Utterance(sid, sentence.text))
        c = encode(PerceptClusters(sid, i + 1, perfect_percepts(combo)))
        # either half may come first
        first, second = ((K.clusters, c), (K.utterance, u)) if i % clusters_first_every == 0 else ((K.utterance, u), (K.clusters, c))
        session.put(*first)
        session.put(*second)


def _get(session, selector, timeout=10.0):
    replies = list(session.get(selector, timeout=timeout))
    assert len(replies) == 1, f"{len(replies)} replies to {selector}"
    return replies[0]


def _mappings(session, params=""):
    r = _get(session, K.mappings + (f"?{params}" if params else ""))
    assert r.ok is not None, r.err.payload.to_bytes() if r.err else None
    return r.ok.payload.to_bytes()


def _correct(words: dict) -> int:
    truth = ground_truth()
    from services.simulator.vocabulary import concept_of_percept
    return sum(1 for w, e in words.items() if truth.get(w) not in (None, ("auxiliary", None))
               and concept_of_percept(e["percept"]) == truth[w])


def test_store_cuts_a_torn_tail_and_replays_after_the_snapshot(tmp_path):
    store = GroundingStore(tmp_path, snapshot_every=3, fsync=False)
    applied = []
    assert store.recover(lambda s: list(s or []), lambda l, r: l.append(r["n"])) == []
    for n in range(5):
        store.append({"n": n})
        if store.snapshot_due():
            store.write_snapshot([0, 1, 2])
    store.close()
    with open(tmp_path / "situations.log", "ab") as f:
        f.write(b"\x10\x00\x00\x00garbage")  # a record torn by a crash mid-write
    store = GroundingStore(tmp_path, fsync=False)
    state = store.recover(lambda s: list(s or []), lambda l, r: (l.append(r["n"]), applied.append(r["n"])))
    assert state == [0, 1, 2, 3, 4] and applied == [3, 4]
    store.append({"n": 5})
    store.close()
    assert [r["n"] for _, r in read_records(tmp_path / "situations.log")] == [0, 1, 2, 3, 4, 5]


def test_service_learns_answers_and_survives_sigkill(start_service, zsession, tmp_path):
    state = tmp_path / "state"
    svc = start_service("grounding", "--state-dir", str(state), "--snapshot-every", "50")
    sub, seen = _updates(zsession)
    time.sleep(0.5)
    situations = _situations()
    _publish_all(zsession, situations)
    assert wait_for(lambda: seen and seen[-1]["situations"] == 125, 60), (seen[-1:] if seen else None, svc.log())

    raw = _mappings(zsession)
    m = Mappings.from_wire(msgpack.unpackb(raw))
    assert m.situations == 125
    assert "the" in m.auxiliary
    assert _correct(m.words) == 43, m.words
    as_json = json.loads(_mappings(zsession, "format=json"))
    assert as_json["words"] == msgpack.unpackb(raw)["words"]

    one = msgpack.unpackb(_mappings(zsession, "word=coke"))
    assert list(one["words"]) == ["coke"] and one["percepts"] == {}
    p = m.words["coke"]["percept"]
    assert list(msgpack.unpackb(_mappings(zsession, f"percept={p}"))["percepts"]) == [p]

    r = _get(zsession, K.interpret + "?text=please lift up the red coke;format=json")
    interp = json.loads(r.ok.payload.to_bytes())
    by_token = {g["token"]: g for g in interp["grounded"]}
    assert by_token["the"]["auxiliary"] and by_token["coke"]["percept"] == p

    # a repeat of a learned situation changes nothing
    n_updates = len(seen)
    _publish_all(zsession, situations[:5])
    time.sleep(1.0)
    assert msgpack.unpackb(_mappings(zsession))["situations"] == 125 and len(seen) == n_updates

    # a stale PerceptClusters (an older revision, e.g. replayed from a publisher's cache) changes nothing
    sid0 = situations[0][0]
    zsession.put(K.clusters, encode(PerceptClusters("sit-new", 0, ["shape:9"], {sid0: ["shape:9", "color:9"]})))
    time.sleep(1.0)
    assert _mappings(zsession) == raw

    svc.kill()
    svc2 = start_service("grounding", "--state-dir", str(state))
    assert _mappings(zsession) == raw, svc2.log()
    sub.undeclare()


@pytest.mark.parametrize("selector,needle", [
    ("grounding/mappings?word=a;percept=b", "not both"),
    ("grounding/mappings?colour=red", "unknown parameter"),
    ("grounding/mappings?format=xml", "format"),
    ("grounding/interpret", "text="),
])
def test_bad_queries_get_reply_err(start_service, zsession, tmp_path, selector, needle):
    start_service("grounding", "--state-dir", str(tmp_path / "s"))
    r = _get(zsession, selector)
    assert r.err is not None
    assert needle in msgpack.unpackb(r.err.payload.to_bytes())["error"]


def test_malformed_messages_are_logged_and_change_nothing(start_service, zsession, tmp_path):
    svc = start_service("grounding", "--state-dir", str(tmp_path / "s"))
    zsession.put(K.utterance, b"\x00not msgpack")
    zsession.put(K.utterance, packb({"text": "no situation"}))
    zsession.put(K.clusters, packb({"situation": "x", "revision": 1, "percepts": ["noColon"]}))
    zsession.put(K.clusters, packb({"situation": "y", "revision": 1, "percepts": ["shape:1"],
                                    "relabeled": {"never-seen": ["shape:2"]}}))
    assert wait_for(lambda: "never-seen" in svc.log() and svc.log().count("dropped") >= 3, 15), svc.log()
    assert msgpack.unpackb(_mappings(zsession))["situations"] == 0
    assert svc.proc.poll() is None
    assert svc.stop() == 0
