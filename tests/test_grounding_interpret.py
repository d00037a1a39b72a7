"""Instructions resolved against a scene: the pure resolution core, and
``grounding/interpret?text=...;situation=ID|latest`` through the real service and ``groundling
interpret TEXT --situation``."""
from __future__ import annotations

import json
import subprocess
import sys

import msgpack
import numpy as np

from common.keys import Keys
from common.messages import Interpretation, PerceptClusters, Utterance, decode, encode
from services.grounding.referents import resolve, resolve_referent
from services.simulator.vocabulary import CONCEPTS, perfect_percepts, percept_of, scenario
from conftest import REPO, wait_for

K = Keys()


def _g(token, percept, confidence=1.0, auxiliary=False):
    return {"token": token, "percept": percept, "auxiliary": auxiliary, "confidence": confidence}


def test_the_object_that_explains_the_words_is_the_referent():
    grounded = [_g("lift up", "action:1", 0.9), _g("the", None, 1.0, True), _g("red", "color:3", 0.8),
                _g("cup", "shape:1", 0.6)]
    objects = [{"index": 0, "percepts": ["shape:1", "color:4"]},   # a white cup
               {"index": 2, "percepts": ["shape:1", "color:3"]},   # the red cup
               {"index": 5, "percepts": ["shape:2", "color:3"]}]   # a red box
    out = resolve(grounded, objects)
    ref = out["referent"]
    assert ref["object"] == 2
    assert [c["object"] for c in ref["candidates"]] == [2, 5, 0]
    scores = {c["object"]: c["score"] for c in ref["candidates"]}
    assert scores[2] == 1.0 and np.isclose(scores[5], 0.8 / 1.4) and np.isclose(scores[0], 0.6 / 1.4)
    assert np.isclose(ref["confidence"], 1 - 0.8 / 1.4)
    assert out["action"] == {"percept": "action:1", "confidence": 0.9}
    # Words that do not tell two objects apart: a tie, confidence 0; nothing grounded: no referent.
    tie = resolve_referent([_g("red", "color:3")], objects)
    assert tie["object"] == 2 and tie["confidence"] == 0.0
    none = resolve([_g("the", None, 1.0, True), _g("blorp", None, 0.0)], objects)
    assert none["referent"]["object"] is None and none["action"] == {"percept": None, "confidence": 0.0}
    assert resolve_referent([_g("red", "color:3")], [])["candidates"] == []


def _scene(combo, rng):
    """Three objects: the combination's target and two others of other shapes and colours."""
    shape, color, _ = combo.concepts()
    others = [(m, n) for m in ("shape",) for n in CONCEPTS["shape"] if (m, n) != shape]
    colours = [("color", n) for n in CONCEPTS["color"] if ("color", n) != color]
    pick = rng.permutation(len(others))[:2]
    objs = [[percept_of(shape), percept_of(color)]] + [[percept_of(others[i]), percept_of(colours[i])] for i in pick]
    order = rng.permutation(3)
    return [{"index": int(k), "percepts": objs[i]} for k, i in enumerate(order)], int(np.argmax(order == 0))


def _ask(session, selector):
    replies = list(session.get(selector, timeout=10.0))
    assert len(replies) == 1
    return replies[0]


def test_service_resolves_an_instruction_against_a_scene(start_service, zsession, router, tmp_path):
    svc = start_service("grounding", "--state-dir", str(tmp_path / "state"))
    rng = np.random.default_rng(0)
    situations = list(scenario(3))
    for i, (combo, sentence) in enumerate(situations):
        objects, _ = _scene(combo, rng)
        action = perfect_percepts(combo)[2]
        flat = [p for o in objects for p in o["percepts"]] + [action]
        zsession.put(K.clusters, encode(PerceptClusters(f"sit-{i:03d}", i + 1, flat, objects=objects, action=action)))
        zsession.put(K.utterance, encode(Utterance(f"sit-{i:03d}", sentence.text)))

    def learned():
        r = _ask(zsession, K.mappings)
        return r.ok is not None and msgpack.unpackb(r.ok.payload.to_bytes())["situations"] == len(situations)

    assert wait_for(learned, 60), svc.log()
    # A new scene, clustered, never spoken about: a red cup among a red box and a white cup.
    red, white = percept_of(("color", "red")), percept_of(("color", "white"))
    cup, box = percept_of(("shape", "cup")), percept_of(("shape", "box"))
    scene = [{"index": 0, "percepts": [box, red]}, {"index": 1, "percepts": [cup, white]},
             {"index": 2, "percepts": [cup, red]}]
    lift = percept_of(("action", "lift up"))
    zsession.put(K.clusters, encode(PerceptClusters("new-1", len(situations) + 1, [box, red, cup, white, lift],
                                                    objects=scene, action=lift)))
    text = "please lift up the red cup"

    def answer(situation):
        r = _ask(zsession, f"{K.interpret}?text=please%20lift%20up%20the%20red%20cup;situation={situation}")
        return None if r.ok is None else decode(Interpretation, r.ok.payload.to_bytes())

    assert wait_for(lambda: answer("new-1") is not None, 20), svc.log()
    for situation in ("new-1", "latest"):
        it = answer(situation)
        assert it.referent["object"] == 2, (situation, it.referent)
        assert it.referent["confidence"] > 0 and len(it.referent["candidates"]) == 3
        assert it.referent["candidates"][0] == {"object": 2, "score": 1.0}
        assert it.action["percept"] == lift and it.action["confidence"] > 0.5
    # Without situation= the answer is the word-by-word one, as before.
    plain = decode(Interpretation, _ask(zsession, f"{K.interpret}?text=please%20lift%20up%20the%20red%20cup").ok.payload.to_bytes())
    assert plain.referent is None and plain.tokens == answer("new-1").tokens
    # JSON too.
    r = _ask(zsession, f"{K.interpret}?text=red%20cup;situation=new-1;format=json")
    assert json.loads(r.ok.payload.to_bytes())["referent"]["object"] == 2
    # Unknown scenes get reply_err naming the problem.
    for bad in ("nope", "sit-000x", ""):
        r = _ask(zsession, f"{K.interpret}?text=red%20cup;situation={bad}")
        assert r.err is not None and "situation" in msgpack.unpackb(r.err.payload.to_bytes())["error"]

    # The command line prints it.
    cmd = [sys.executable, "-m", "deploy.cli", "interpret", text, "--situation", "latest", "--connect", router]
    done = subprocess.run(cmd + ["--json"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["referent"]["object"] == 2 and doc["action"]["percept"] == lift
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "referent: object 2" in done.stdout, done.stdout + done.stderr
    bad = subprocess.run(cmd[:-3] + ["--situation", "nope", "--connect", router], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode != 0 and "situation" in bad.stderr
