"""The wire contract in code: round trips, and validation that names the wrong field."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest
import zenoh

from common.keys import Keys
from common.messages import (ActionFeatures, Interpretation, JointSamples, Mappings, ObjectFeature, ObjectFeatures,
                             PerceptClusters, PointCloud, Utterance, decode, encode)
from common.wire import ContractError, dumps_json, pack_array, packb, unpack_array
from common.zenoh_config import build_config


def _cloud(n_w=4, n_h=3):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(n_w * n_h, 3)).astype(np.float32)
    pts[1] = np.nan
    return PointCloud("s1", pts, width=n_w, height=n_h, colors=rng.integers(0, 255, (n_w * n_h, 3), dtype=np.uint8),
                      stamp=1.5, viewpoint=[0.0, 0.0, 0.1])


def _objects():
    obj = ObjectFeature(0, [0.1, 0.2, 0.8], [0.05, 0.05, 0.2], 812, np.full(308, 1 / 308, np.float32),
                        np.full(30, 1 / 30, np.float32))
    return ObjectFeatures("s1", [0.0, -1.0, 0.0, 0.7], [obj], stamp=2.0)


def test_array_round_trip_keeps_dtype_shape_and_values():
    for a in (np.arange(12, dtype=np.float32).reshape(4, 3), np.arange(5, dtype=np.int64), np.zeros((0, 3), np.uint8)):
        m = pack_array(a)
        assert m["dtype"] == a.dtype.str and m["shape"] == list(a.shape)
        np.testing.assert_array_equal(unpack_array(m, "a"), a)


def test_big_endian_input_is_sent_little_endian():
    a = np.arange(3, dtype=">f8")
    m = pack_array(a)
    assert m["dtype"] == "<f8"
    np.testing.assert_array_equal(unpack_array(m, "a"), [0, 1, 2])


@pytest.mark.parametrize("msg", [
    _cloud(),
    JointSamples("s1", np.linspace(0, 1, 5), {"torso_lift": np.zeros(5), "gripper_closing": np.ones(5)},
                 seq=3, end=True, subaction=np.array([0, 0, 1, 1, 1])),
    Utterance("s1", "please lift up the red coke", tokens=["please", "lift up", "the", "red", "coke"]),
    _objects(),
    ActionFeatures("s1", np.arange(30, dtype=np.float32), 4),
    PerceptClusters("s1", 3, ["shape:1", "color:0", "action:2"], {"s0": ["shape:1"]}),
    PerceptClusters("s1", 3, ["shape:1", "color:0", "shape:2", "action:2"], {"s0": ["shape:1"]},
                    [{"index": 0, "percepts": ["shape:1", "color:0"]}, {"index": 2, "percepts": ["shape:2"]}],
                    "action:2", {"s0": [{"index": 0, "percepts": ["shape:1"]}]}),
    Mappings(2, {"coke": {"percept": "shape:1", "count": 2, "confidence": 0.5}},
             {"shape:1": {"word": "coke", "count": 2, "confidence": 0.5}}, ["the"], ["lift up"]),
    Interpretation(["the"], [{"token": "the", "percept": None, "auxiliary": True, "confidence": 1.0}]),
])
def test_every_message_round_trips(msg):
    back = decode(type(msg), encode(msg))
    a, b = msg.to_wire(), back.to_wire()
    assert msgpack.packb(a, use_bin_type=True) == msgpack.packb(b, use_bin_type=True)


def _wire(msg, **changes):
    d = msg.to_wire()
    d.update(changes)
    return packb(d)


@pytest.mark.parametrize("cls,payload,field", [
    (PointCloud, _wire(_cloud(), situation=None), "situation"),
    (PointCloud, packb({k: v for k, v in _cloud().to_wire().items() if k != "situation"}), "situation"),
    (PointCloud, _wire(_cloud(), width=5), "points"),
    (PointCloud, _wire(_cloud(), points=pack_array(np.zeros((12, 3), np.float64))), "points"),
    (PointCloud, _wire(_cloud(), points=pack_array(np.zeros((12, 2), np.float32))), "points"),
    (PointCloud, _wire(_cloud(), colors=pack_array(np.zeros((12, 3), np.float32))), "colors"),
    (PointCloud, _wire(_cloud(), width="4"), "width"),
    (PointCloud, _wire(_cloud(), viewpoint=[0, 0]), "viewpoint"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {"arm_flex": pack_array(np.zeros(4))},
                          "seq": 0, "end": True}), "channels.arm_flex"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.array([0, np.nan, 1.0])), "channels": {}, "seq": 0,
                          "end": True}), "t"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "seq": 0}), "end"),
    # seq is required (a version-1 chunk without it is refused) and an integer >= 0.
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "end": True}), "seq"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "seq": -1, "end": True}), "seq"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "seq": 1.0, "end": True}), "seq"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "seq": True, "end": True}), "seq"),
    (JointSamples, packb({"situation": "s", "t": pack_array(np.zeros(3)), "channels": {}, "seq": "0", "end": True}), "seq"),
    (ObjectFeatures, packb({**_objects().to_wire(), "objects": [{**_objects().objects[0].to_wire(),
                                                                "shape": pack_array(np.zeros(307, np.float32))}]}),
     "objects[0].shape"),
    (ObjectFeatures, packb({**_objects().to_wire(), "objects": [{**_objects().objects[0].to_wire(),
                                                                "color": pack_array(np.full(30, np.nan, np.float32))}]}),
     "objects[0].color"),
    (ActionFeatures, _wire(ActionFeatures("s", np.zeros(30, np.float32), 1), vector=pack_array(np.zeros(29, np.float32))),
     "vector"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]), percepts=["shape1"]), "percepts"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]), relabeled={"s0": "shape:1"}), "relabeled.s0"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]), objects=[{"index": 1, "percepts": []},
                                                                           {"index": 0, "percepts": []}]),
     "objects[1]"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]), objects=[{"index": -1, "percepts": []}]),
     "objects[0].index"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]), action="action2"), "action"),
    (PerceptClusters, _wire(PerceptClusters("s", 1, ["shape:1"]),
                            relabeled_objects={"s0": [{"index": 0, "percepts": ["shape"]}]}),
     "relabeled_objects.s0[0].percepts"),
    (Utterance, packb({"situation": "s", "text": 3}), "text"),
    (Utterance, b"\xc1garbage", "payload"),
    (Utterance, msgpack.packb([1, 2]), "payload"),
])
def test_validation_names_the_wrong_field(cls, payload, field):
    with pytest.raises(ContractError) as info:
        decode(cls, payload)
    assert info.value.field == field, str(info.value)


def test_version_2_messages_with_their_optional_fields_decode():
    """A version-2 publisher's optional fields (per-object percepts, senses, a resolved referent) are
    accepted: decoding them gives the fields this code reads, and no error."""
    clusters = packb({"situation": "s2", "revision": 4, "percepts": ["shape:1", "color:0", "action:2"],
                      "relabeled": {"s1": ["shape:1"]}, "objects": [{"index": 0, "percepts": ["shape:1", "color:0"]}],
                      "action": "action:2", "relabeled_objects": {"s1": [{"index": 0, "percepts": ["shape:1"]}]}})
    c = decode(PerceptClusters, clusters)
    assert c.percepts == ["shape:1", "color:0", "action:2"] and c.relabeled == {"s1": ["shape:1"]}
    assert c.objects == [{"index": 0, "percepts": ["shape:1", "color:0"]}] and c.action == "action:2"
    assert c.relabeled_objects == {"s1": [{"index": 0, "percepts": ["shape:1"]}]}
    v1 = decode(PerceptClusters, packb({"situation": "s", "revision": 0, "percepts": ["shape:1"], "relabeled": {}}))
    assert (v1.objects, v1.action, v1.relabeled_objects) == (None, None, {})
    assert "objects" not in v1.to_wire(), "a message without objects stays a version-1 message"
    assert decode(PerceptClusters, packb({"situation": "s", "revision": 0, "percepts": [], "action": None})).percepts == []
    sense = {"percept": "shape:1", "count": 3, "confidence": 0.75}
    mappings = packb({"situations": 3, "words": {"coke": {**sense, "senses": [sense, {**sense, "percept": "color:2"}]}},
                      "percepts": {"shape:1": {"word": "coke", "count": 3, "confidence": 0.75}},
                      "auxiliary": ["the"], "phrases": ["coca cola"]})
    m = decode(Mappings, mappings)
    assert m.words["coke"]["percept"] == "shape:1" and m.percepts["shape:1"]["word"] == "coke"
    assert [x["percept"] for x in m.words["coke"]["senses"]] == ["shape:1", "color:2"]


@pytest.mark.parametrize("senses, field", [
    ([], "words.coke.senses"),
    ("shape:1", "words.coke.senses"),
    ([{"percept": "color:2", "count": 1, "confidence": 0.5}], "words.coke.senses"),
    ([{"percept": "shape:1", "count": 3, "confidence": 0.75}, {"percept": "shape:1", "count": 1, "confidence": 0.1}],
     "words.coke.senses"),
    ([{"percept": "shape:1", "count": -1, "confidence": 0.75}], "words.coke.senses[0].count"),
    ([{"percept": "shape:1", "count": 3}], "words.coke.senses[0].confidence"),
])
def test_bad_senses_are_refused_naming_the_field(senses, field):
    entry = {"percept": "shape:1", "count": 3, "confidence": 0.75, "senses": senses}
    with pytest.raises(ContractError) as err:
        decode(Mappings, packb({"situations": 3, "words": {"coke": entry}}))
    assert err.value.field == field


def test_mappings_without_senses_still_decode():
    m = decode(Mappings, packb({"situations": 1, "words": {"coke": {"percept": "shape:1", "count": 1, "confidence": 1.0}}}))
    assert m.words["coke"] == {"percept": "shape:1", "count": 1, "confidence": 1.0}
    interpretation = packb({"tokens": ["lift up", "the", "coke"],
                            "grounded": [{"token": "lift up", "percept": "action:2", "auxiliary": False, "confidence": 0.9},
                                         {"token": "the", "percept": None, "auxiliary": True, "confidence": 1.0},
                                         {"token": "coke", "percept": "shape:1", "auxiliary": False, "confidence": 0.8}],
                            "referent": {"object": 0, "confidence": 0.8, "candidates": [{"object": 0, "score": 0.8}]},
                            "action": {"percept": "action:2", "confidence": 0.9}})
    assert decode(Interpretation, interpretation).tokens == ["lift up", "the", "coke"]


def test_payload_over_the_limit_is_refused_before_decoding():
    big = packb({"situation": "s", "text": "x" * (Utterance.max_bytes + 1)})
    with pytest.raises(ContractError) as info:
        decode(Utterance, big)
    assert info.value.field == "payload" and "limit" in info.value.reason


def test_json_for_generic_clients_is_plain():
    d = json.loads(dumps_json({"a": np.float32(0.5), "b": np.arange(3), "c": float("nan")}))
    assert d == {"a": 0.5, "b": [0, 1, 2], "c": None}


def test_keys_with_and_without_namespace():
    assert Keys().cloud == "robot/cloud" and Keys().service("grounding") == "services/grounding"
    k = Keys("hsr1")
    assert k.cloud == "hsr1/robot/cloud" and k.mappings == "hsr1/grounding/mappings" and k.services == "hsr1/services/*"
    with pytest.raises(ValueError):
        Keys("bad ns/**")


def test_config_is_loopback_and_quiet_by_default():
    conf = json.loads(build_config("peer", connect=["tcp/127.0.0.1:7447"]).get_json("scouting/multicast/enabled"))
    assert conf is False
    listen = json.loads(build_config("peer").get_json("listen/endpoints"))
    assert listen == [] or listen == {"peer": []} or not any(listen.values() if isinstance(listen, dict) else listen)
    with pytest.raises(ValueError):
        build_config("satellite")


def test_put_and_get_through_an_in_process_router(router):
    got = []
    with zenoh.open(build_config("client", connect=[router])) as a, zenoh.open(build_config("client", connect=[router])) as b:
        sub = b.declare_subscriber(Keys().utterance, lambda s: got.append(decode(Utterance, s.payload.to_bytes())))
        import time
        for _ in range(50):  # wait for the subscription to propagate through the router
            a.put(Keys().utterance, encode(Utterance("s1", "hello")))
            time.sleep(0.05)
            if got:
                break
        sub.undeclare()
    assert got and got[0].text == "hello"


def test_the_contract_document_states_the_size_limits_of_the_code():
    from pathlib import Path

    text = " ".join((Path(__file__).resolve().parents[1] / "docs" / "contract.md").read_text().split())
    for cls in (PointCloud, JointSamples, PerceptClusters, ObjectFeatures, Utterance, ActionFeatures):
        n = cls.max_bytes
        size = f"{n // 1024 ** 2} MiB" if n >= 1024 ** 2 else f"{n // 1024} KiB"
        assert f"{cls.__name__} {size}" in text, (cls.__name__, size)
    from common.wire import DEFAULT_MAX_BYTES, MAX_LIST_LEN
    assert f"others {DEFAULT_MAX_BYTES // 1024 ** 2} MiB" in text and f"{MAX_LIST_LEN:,}" in text
