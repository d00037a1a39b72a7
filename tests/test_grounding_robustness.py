"""Grounding against forged, repeated and oversized input: a forged revision cannot make genuine
relabels look stale, the first utterance of a situation stands, waiting halves are bounded in
bytes, query parameters are parsed strictly and a huge instruction is refused at once."""

from __future__ import annotations

import time

import msgpack
import pytest
import zenoh

from common.keys import Keys
from common.messages import PerceptClusters, Utterance, encode
from common.wire import packb
from conftest import wait_for
from services.grounding.join import HalfJoin
from services.grounding.queries import QueryError, parse_parameters
from services.grounding.store import read_records

K = Keys()


def _records(state, situation):
    return [r for _, r in read_records(state / "situations.log") if r["situation"] == situation]


def _learned(session, n, timeout=20.0):
    def count():
        for r in session.get(K.mappings, timeout=2.0):
            if r.ok is not None:
                return msgpack.unpackb(r.ok.payload.to_bytes())["situations"]
        return -1
    return wait_for(lambda: count() >= n, timeout)


# -- the join, as a pure module ----------------------------------------------------------------------

def test_the_first_utterance_of_a_situation_stands():
    j = HalfJoin()
    slot, taken = j.add_utterance(Utterance("s", "lift the red cup"), now=0.0)
    assert taken
    slot, taken = j.add_utterance(Utterance("s", "push the blue box"), now=1.0)
    assert not taken and slot.utterance.text == "lift the red cup"


def test_waiting_halves_are_bounded_in_bytes_oldest_dropped_first():
    j = HalfJoin(max_count=1000, max_bytes=100_000)
    for i in range(40):
        j.add_utterance(Utterance(f"s{i}", "x" * 9_000), now=float(i))
    dropped = [s for s, _ in j.over_budget()]
    assert dropped == [f"s{i}" for i in range(len(dropped))] and len(dropped) >= 28
    assert j.nbytes <= 100_000 and f"s39" in j
    for s in list(j.slots):
        j.pop(s)
    assert j.nbytes == 0


def test_a_later_clustering_run_replaces_waiting_percepts_an_earlier_does_not():
    j = HalfJoin()
    j.add_clusters(PerceptClusters("s", 5, ["shape:1"]), now=0.0)
    assert not j.add_clusters(PerceptClusters("s", 4, ["shape:2"]), now=0.0)[1]
    slot, taken = j.add_clusters(PerceptClusters("s", 6, ["shape:3", "color:1"]), now=0.0)
    assert taken and slot.clusters.percepts == ["shape:3", "color:1"]


@pytest.mark.parametrize("params", ["word=red;word=blue", "word=red&format=json", "word=%ZZ", "word=%ff"])
def test_query_parameters_are_parsed_strictly(params):
    with pytest.raises(QueryError) as e:
        parse_parameters(params)
    assert str(e.value)


def test_good_query_parameters_are_decoded():
    assert parse_parameters("word=lift%20up;format=json") == {"word": "lift up", "format": "json"}
    assert parse_parameters("word=%26") == {"word": "&"}


# -- the service on the wire ------------------------------------------------------------------------

@pytest.fixture
def grounding(start_service, zsession, tmp_path):
    state = tmp_path / "state"
    svc = start_service("grounding", "--state-dir", str(state), "--max-pending-mb", "1")
    for i, (text, percepts) in enumerate([("lift the red cup", ["shape:0", "color:0", "action:0"]),
                                          ("push the blue box", ["shape:1", "color:1", "action:1"]),
                                          ("lift the blue cup", ["shape:0", "color:1", "action:0"])]):
        zsession.put(K.utterance, encode(Utterance(f"s{i}", text)))
        zsession.put(K.clusters, encode(PerceptClusters(f"s{i}", i + 1, percepts)))
    assert _learned(zsession, 3), svc.log()
    return svc, state


def test_a_forged_revision_does_not_make_genuine_relabels_stale(grounding, zsession):
    svc, state = grounding
    zsession.put(K.clusters, encode(PerceptClusters("s0", 10**9, ["shape:7", "color:7", "action:7"])))
    time.sleep(1.0)
    # the genuine clustering run 4 relabels s0
    zsession.put(K.utterance, encode(Utterance("s3", "push the red box")))
    zsession.put(K.clusters, encode(PerceptClusters("s3", 4, ["shape:1", "color:0", "action:1"],
                                                    {"s0": ["shape:2", "color:0", "action:0"]})))
    assert _learned(zsession, 4), svc.log()
    assert wait_for(lambda: any(r.get("revision") == 4 for r in _records(state, "s0")), 10), _records(state, "s0")
    assert all(r.get("revision") != 10**9 for r in _records(state, "s0"))
    assert "revision 1000000000 is more than 100000 ahead" in svc.log()


def test_two_utterances_before_the_join_the_first_is_learned(grounding, zsession):
    svc, state = grounding
    zsession.put(K.utterance, encode(Utterance("new", "grab the white book")))
    time.sleep(0.3)
    zsession.put(K.utterance, encode(Utterance("new", "pull the pink car")))
    time.sleep(0.3)
    zsession.put(K.clusters, encode(PerceptClusters("new", 4, ["shape:3", "color:3", "action:3"])))
    assert _learned(zsession, 4), svc.log()
    assert [r["text"] for r in _records(state, "new") if r["op"] == "learn"] == ["grab the white book"]
    assert wait_for(lambda: "pull the pink car" in svc.log() and "stands" in svc.log(), 5), svc.log()


def test_many_large_waiting_utterances_are_bounded_with_a_warning(grounding, zsession):
    svc, _state = grounding
    for i in range(150):
        # BLOCK: with Zenoh's default (drop when the send queue is full) a burst of 150 puts loses
        # most of them before they leave this process.
        zsession.put(K.utterance, encode(Utterance(f"wait-{i}", "word " * 1_900)),
                     congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: "dropped wait-0," in svc.log(), 20), svc.log()[-2000:]
    assert svc.proc.poll() is None


@pytest.mark.parametrize("selector", ["grounding/mappings?word=red;word=blue", "grounding/mappings?word=red&format=json",
                                      "grounding/mappings?word=%ZZ"])
def test_malformed_query_parameters_get_reply_err(grounding, zsession, selector):
    replies = list(zsession.get(selector, timeout=10.0))
    assert len(replies) == 1 and replies[0].err is not None, selector
    assert msgpack.unpackb(replies[0].err.payload.to_bytes())["error"]


def test_an_interpret_of_a_1_mb_text_is_refused(grounding, zsession):
    replies = list(zsession.get(K.interpret, payload=packb({"text": "lift the red cup " * 60_000}), timeout=10.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert "at most" in msgpack.unpackb(replies[0].err.payload.to_bytes())["error"]
