"""Several robots, one workstation: the clustering and grounding services serving three namespaces
at once (``--namespaces '*'``), as their own processes behind an in-process router; and the
namespace rules of :mod:`common.namespaces`."""

from __future__ import annotations

import json
import subprocess
import sys

import msgpack
import pytest

from common.keys import Keys
from common.namespaces import Namespaces, qualify, route_relabels, split
from experiments.fleet import fleet_situations, get_mappings, learned_lines, play_fleet, summarize, Tap
from conftest import REPO


def test_qualified_names_split_back_and_keys_give_the_namespace():
    assert split(qualify("lab/hsr1", "sit:7")) == ("lab/hsr1", "sit:7")
    with pytest.raises(ValueError):
        split("no-namespace")
    any_ns = Namespaces(["*"])
    assert any_ns.keys("features/object") == ["*/features/object"]
    assert any_ns.namespace_of("hsr1/features/object", "features/object") == "hsr1"
    for bad in ("features/object", "a/b/features/object", "*/features/object", "hsr1/features/action"):
        with pytest.raises(ValueError):
            any_ns.namespace_of(bad, "features/object")
    two = Namespaces(["hsr2", "lab/hsr1"])
    assert two.keys("robot/utterance") == ["hsr2/robot/utterance", "lab/hsr1/robot/utterance"]
    assert two.namespace_of("lab/hsr1/robot/utterance", "robot/utterance") == "lab/hsr1"
    with pytest.raises(ValueError):
        two.namespace_of("hsr3/robot/utterance", "robot/utterance")
    with pytest.raises(ValueError):
        Namespaces(["hsr1", "hsr1"])
    with pytest.raises(ValueError):
        Namespaces(["bad name"])


def test_a_pooled_result_is_routed_to_every_namespace_it_relabels():
    routed = route_relabels("a:s3", ["shape:1"], {"a:s1": ["shape:2"], "b:s1": ["shape:2"], "b:s2": ["color:0"]})
    assert routed == [("a", "s3", ["shape:1"], {"s1": ["shape:2"]}),
                      ("b", "s1", ["shape:2"], {"s2": ["color:0"]})]
    assert route_relabels("a:s1", [], {}) == [("a", "s1", [], {})]


def test_bad_namespaces_option_is_a_usage_error():
    for service in ("clustering", "grounding"):
        r = subprocess.run([sys.executable, "-m", f"services.{service}", "--namespaces", "ok,bad name"],
                           cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "namespace" in r.stderr, r.stderr
        r = subprocess.run([sys.executable, "-m", f"services.{service}", "--namespaces", "a", "--namespace", "b"],
                           cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "not both" in r.stderr, r.stderr


def test_three_robots_share_one_workstation_and_nothing_is_lost(router, start_service, zsession, tmp_path):
    clustering = start_service("clustering", "--namespaces", "*", "--state-dir", str(tmp_path / "c"), "--wait", "20")
    grounding = start_service("grounding", "--namespaces", "*", "--state-dir", str(tmp_path / "g"), "--no-fsync")
    # A robot that has not played yet is answered, as a one-robot service with nothing learned is.
    assert get_mappings(zsession, Keys("robot09").mappings)["situations"] == 0
    fleet = fleet_situations(3, 20, seed=0)
    tap = Tap(zsession)
    played = play_fleet(router, fleet, timeout=30.0)
    r = summarize(fleet, played, tap, zsession, grounding.log(), clustering.log())
    tap.close()
    # Every robot names its situations sit-000 ...: kept apart by namespace, each clustered and learned once.
    assert r["clustered"] == 60 and r["clustered_unknown"] == 0, r
    assert r["learned_once"] == 60 and r["learned_twice_or_more"] == 0, learned_lines(grounding.log())
    assert r["pooled_situations"] == 60
    assert r["own_situations"] == {"robot00": 20, "robot01": 20, "robot02": 20}
    # Shared percept IDs: a percept means the same for every robot (one true concept per percept).
    votes = {}
    for (ns, sid), percepts in tap.percepts.items():
        truth = next(s.truth for s in fleet[ns] if s.situation == sid)
        for p in percepts:
            votes.setdefault(p, set()).add(truth[p.partition(":")[0]])
    assert votes and all(len(v) == 1 for v in votes.values()), votes
    # The pooled lexicon learned from three times the situations of any robot's own.
    pooled_correct = r["correct_false"]["pooled"][0]
    assert pooled_correct > max(c for c, _ in r["correct_false"]["own"].values()), r["correct_false"]

    # Queries: the pooled lexicon at the bare keys, a robot's own under its namespace, JSON alike.
    own = get_mappings(zsession, Keys("robot01").mappings)
    pooled = get_mappings(zsession, "grounding/mappings")
    assert own["situations"] == 20 and pooled["situations"] == 60
    word = next(iter(pooled["words"]))
    narrowed = get_mappings(zsession, f"grounding/mappings?word={word}")
    assert list(narrowed["words"]) == [word] and narrowed["words"][word] == pooled["words"][word]
    reply = list(zsession.get(Keys("robot01").interpret + "?text=please push the red cup;format=json", timeout=10))
    interp = json.loads(reply[0].ok.payload.to_bytes())
    assert [g["token"] for g in interp["grounded"]] == ["please", "push", "the", "red", "cup"]
    reply = list(zsession.get("grounding/interpret?text=the", timeout=10))
    assert msgpack.unpackb(reply[0].ok.payload.to_bytes())["grounded"][0]["auxiliary"]
    bad = list(zsession.get("a/b/grounding/mappings", timeout=5))
    assert not bad  # not a key the service answers (a two-level namespace under '*')

    # A restart of both services restores the pooled and the per-robot state.
    clustering.stop()
    grounding.stop()
    start_service("grounding", "--namespaces", "*", "--state-dir", str(tmp_path / "g"), "--no-fsync")
    assert get_mappings(zsession, "grounding/mappings") == pooled
    assert get_mappings(zsession, Keys("robot01").mappings) == own
