"""Property-based fuzzing (hypothesis) of every message decoder and of each service on the wire.

The decoders: any msgpack map (valid messages with fields replaced, removed or added, packed arrays
with wrong dtypes, shapes and data) and any bytes either decode into the message or raise
:class:`~common.wire.ContractError` naming a field; nothing else escapes, and what decodes
round-trips. The services (their own processes behind an in-process router, as in production): a
stream of such payloads on each input key leaves every service running, logs no traceback, and
each one still does its work on a valid message afterwards.

Bounded in time: 90 decoder examples per message type and 50 payloads per service.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.keys import Keys
from common.messages import (ActionFeatures, Interpretation, JointSamples, Mappings, ObjectFeature, ObjectFeatures,
                             PerceptClusters, PointCloud, Utterance, decode, encode)
from common.wire import ContractError, pack_array, packb
from common.zenoh_config import build_config
from conftest import ServiceProcess, free_port, service_alive, wait_for

K = Keys()


def _valid() -> dict[type, dict]:
    pts = np.zeros((6, 3), np.float32)
    pts[0] = np.nan
    return {
        PointCloud: PointCloud("s", pts, width=3, height=2, colors=np.zeros((6, 3), np.uint8)).to_wire(),
        JointSamples: JointSamples("s", np.linspace(0, 1, 4), {"arm_flex_joint": np.zeros(4)}, seq=0, end=True,
                                   subaction=np.zeros(4, np.int32)).to_wire(),
        Utterance: Utterance("s", "lift the cup", tokens=["lift", "the", "cup"]).to_wire(),
        ObjectFeatures: ObjectFeatures("s", [0.0, 0.0, 1.0, -1.0], [ObjectFeature(
            0, [0.0, 0.0, 1.0], [0.1, 0.1, 0.1], 10, np.full(308, 1 / 308, np.float32),
            np.full(40, 1 / 40, np.float32))]).to_wire(),
        ActionFeatures: ActionFeatures("s", np.zeros(30, np.float32), 2).to_wire(),
        PerceptClusters: PerceptClusters("s", 1, ["shape:0"], {"r": ["color:1"]}).to_wire(),
        Mappings: Mappings(1, {"cup": {"percept": "shape:0", "count": 1, "confidence": 0.5}},
                           {"shape:0": {"word": "cup", "count": 1, "confidence": 0.5}}, ["the"], []).to_wire(),
        Interpretation: Interpretation(["cup"], [{"token": "cup", "percept": "shape:0", "auxiliary": False,
                                                  "confidence": 0.5}]).to_wire(),
    }


VALID = _valid()
DTYPES = ["<f4", "<f8", "|u1", "<i4", "<i8", ">f4", "(-1,)f4", "(2,)f4", "f4,f4", "<U4", "O", "", "<f2", "|b1", "xx"]

scalars = (st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1)
           | st.floats(allow_nan=True, allow_infinity=True) | st.floats(width=32)
           | st.text(max_size=20) | st.binary(max_size=64) | st.sampled_from(["s", "", "\x00", "\u202e", "shape:1"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=5), max_leaves=20)
arrays = st.fixed_dictionaries({
    "dtype": st.sampled_from(DTYPES) | st.text(max_size=6) | values,
    "shape": st.lists(st.integers(-2, 400), max_size=3) | values,
    "data": st.binary(max_size=2048) | values,
})


@st.composite
def mutated(draw, cls: type) -> dict:
    """A valid message of ``cls`` with a few fields (at any depth) replaced, removed or added."""
    import copy

    d = copy.deepcopy(VALID[cls])
    for _ in range(draw(st.integers(1, 3))):
        node, path = d, []
        while True:  # walk down to a random container
            keys = list(node) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
            if not keys or draw(st.integers(0, 3)) == 0:
                break
            k = draw(st.sampled_from(keys))
            if not isinstance(node[k], (dict, list)) or not node[k]:
                break
            node, path = node[k], path + [k]
        if isinstance(node, dict) and "dtype" in node and draw(st.booleans()):
            part = draw(st.sampled_from(["dtype", "shape", "data"]))  # a packed array: break one part
            node[part] = draw({"dtype": st.sampled_from(DTYPES), "shape": st.lists(st.integers(0, 400), max_size=3),
                               "data": st.binary(max_size=2048)}[part] | arrays.map(lambda a: a[part]))
        elif isinstance(node, dict):
            action = draw(st.sampled_from(["replace", "remove", "add", "array"]))
            key = draw(st.sampled_from(list(node))) if node else "x"
            if action == "remove":
                node.pop(key, None)
            elif action == "add":
                node[draw(st.text(max_size=8))] = draw(values)
            elif action == "array":
                node[key] = draw(arrays)
            else:
                node[key] = draw(values)
        elif isinstance(node, list) and node:
            node[draw(st.integers(0, len(node) - 1))] = draw(values | arrays)
    return d


def _check_decode(cls: type, payload: bytes) -> None:
    try:
        msg = decode(cls, payload)
    except ContractError as exc:
        assert exc.field and exc.reason, repr(exc)
        return
    again = decode(cls, encode(msg))
    assert type(again) is cls


FUZZ = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("cls", list(VALID), ids=lambda c: c.__name__)
@FUZZ
@given(data=st.data())
def test_decoders_refuse_mutated_messages_with_a_contract_error(cls, data):
    _check_decode(cls, packb(data.draw(mutated(cls))))


@pytest.mark.parametrize("cls", list(VALID), ids=lambda c: c.__name__)
@settings(max_examples=30, deadline=None, derandomize=True)
@given(raw=st.binary(max_size=512) | st.builds(packb, st.dictionaries(st.text(max_size=10), values, max_size=6)))
def test_decoders_refuse_arbitrary_bytes_with_a_contract_error(cls, raw):
    _check_decode(cls, raw)


def _array_paths(node, path=()):
    """Paths to every packed array in a wire map."""
    if isinstance(node, dict) and "dtype" in node:
        yield path
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from _array_paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _array_paths(v, path + (i,))


ARRAYS = [(cls, p) for cls, wire in VALID.items() for p in _array_paths(wire)]


@FUZZ
@given(target=st.sampled_from(ARRAYS), dtype=st.sampled_from(DTYPES) | st.text(max_size=8),
       shape=st.none() | st.lists(st.integers(0, 400), max_size=3), data=st.none() | st.binary(max_size=2048))
def test_decoders_refuse_any_dtype_shape_or_data_in_any_array(target, dtype, shape, data):
    import copy

    cls, path = target
    wire = copy.deepcopy(VALID[cls])
    node = wire
    for k in path:
        node = node[k]
    node["dtype"] = dtype
    if shape is not None:
        node["shape"] = shape
    if data is not None:
        node["data"] = data
    _check_decode(cls, packb(wire))


def test_the_valid_messages_decode():
    for cls, wire in VALID.items():
        assert type(decode(cls, packb(wire))) is cls


# -- the services on the wire ------------------------------------------------------------------------

INPUTS = {
    "perception": [(K.cloud, PointCloud)],
    "actions": [(K.joints, JointSamples)],
    "clustering": [(K.object_features, ObjectFeatures), (K.action_features, ActionFeatures)],
    "grounding": [(K.utterance, Utterance), (K.clusters, PerceptClusters)],
}


@pytest.fixture(scope="module")
def wire(tmp_path_factory):
    """An in-process router, the four services as processes, and a client session."""
    tmp: Path = tmp_path_factory.mktemp("fuzz")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(build_config("router", listen=[endpoint])), \
            zenoh.open(build_config("client", connect=[endpoint])) as session:
        procs = {}
        try:
            for name in INPUTS:
                extra = ["--state-dir", str(tmp / name)] if name in ("clustering", "grounding") else []
                if name == "clustering":
                    extra += ["--wait", "1"]
                procs[name] = ServiceProcess(name, ["--connect", endpoint, *extra], tmp / f"{name}.log")
            for name, sp in procs.items():
                assert wait_for(lambda: sp.proc.poll() is not None or service_alive(session, name), 60), sp.log()
            yield session, procs
        finally:
            for sp in procs.values():
                sp.stop()


@pytest.mark.parametrize("service", list(INPUTS))
@settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_services_survive_fuzzed_payloads(wire, service, data):
    session, _procs = wire
    key, cls = data.draw(st.sampled_from(INPUTS[service]))
    payload = data.draw(st.builds(packb, mutated(cls)) | st.binary(max_size=256))
    session.put(key, payload)


def _valid_situation(session, service: str) -> bool:
    """Publish one valid message for ``service`` and see its output."""
    sid = f"after-fuzz-{service}"
    out = {"perception": K.object_features, "actions": K.action_features, "clustering": K.clusters,
           "grounding": K.updates}[service]
    got = []
    sub = session.declare_subscriber(out, lambda s: got.append(s.payload.to_bytes()))
    time.sleep(0.3)
    try:
        if service == "perception":
            from services.simulator.scenario import Scenario
            cloud = Scenario(0)[0].cloud_message()
            cloud.situation = sid
            session.put(K.cloud, encode(cloud), congestion_control=zenoh.CongestionControl.BLOCK)
        elif service == "actions":
            t = np.linspace(0, 4, 200)
            chans = {c: np.sin(t * (i + 1)) * 0.2 for i, c in enumerate(
                ("torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing"))}
            session.put(K.joints, encode(JointSamples(sid, t, chans, seq=0, end=True)))
        elif service == "clustering":
            session.put(K.object_features, packb({**VALID[ObjectFeatures], "situation": sid}))
            session.put(K.action_features, packb({**VALID[ActionFeatures], "situation": sid}))
        else:
            session.put(K.clusters, encode(PerceptClusters(sid, 1, ["shape:0"])))
            session.put(K.utterance, encode(Utterance(sid, "the cup")))
        return wait_for(lambda: any(sid.encode() in g or service == "grounding" for g in got), 30)
    finally:
        sub.undeclare()


@pytest.mark.parametrize("service", list(INPUTS))
def test_services_still_work_after_the_fuzz(wire, service):
    session, procs = wire
    sp = procs[service]
    assert sp.proc.poll() is None, sp.log()[-3000:]
    assert _valid_situation(session, service), sp.log()[-3000:]
    assert "Traceback" not in sp.log(), sp.log()[-5000:]
    assert service_alive(session, service)
