"""Refusals at decode that a person can act on: physically implausible values, malformed dtypes,
msgpack errors with a reason, oversized texts and percept lists; and log lines that show text from
the wire safely."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest

from common.log_text import EscapingFilter, shown
from common.messages import (ActionFeatures, JointSamples, ObjectFeature, ObjectFeatures, PerceptClusters, PointCloud,
                             Utterance, decode, encode)
from common.wire import ContractError, pack_array, packb, unpackb
from conftest import REPO


def _object(**over):
    d = ObjectFeature(0, [0.1, 0.2, 0.8], [0.05, 0.05, 0.2], 812, np.full(308, 1 / 308, np.float32),
                      np.full(40, 1 / 40, np.float32)).to_wire()
    d.update(over)
    return {"situation": "s", "plane": [0.0, -1.0, 0.0, 0.7], "objects": [d]}


def _refused(cls, wire: dict, field: str) -> str:
    with pytest.raises(ContractError) as e:
        decode(cls, packb(wire))
    assert e.value.field == field, e.value
    return e.value.reason


@pytest.mark.parametrize("over, field", [
    ({"extent": [1e30, 1e30, 1e30]}, "objects[0].extent"),
    ({"extent": [-0.1, 0.1, 0.1]}, "objects[0].extent"),
    ({"centroid": [0.0, 3e38, 1.0]}, "objects[0].centroid"),
    ({"shape": pack_array(np.full(308, 3e38, np.float32))}, "objects[0].shape"),
    ({"color": pack_array(np.full(40, -1.0, np.float32))}, "objects[0].color"),
])
def test_implausible_object_features_are_refused_naming_the_field(over, field):
    reason = _refused(ObjectFeatures, _object(**over), field)
    assert "plausible" in reason or "below 0" in reason, reason


def test_a_real_object_passes():
    assert decode(ObjectFeatures, packb(_object())).objects[0].extent == pytest.approx([0.05, 0.05, 0.2])


def test_an_action_vector_of_3e38_is_refused():
    wire = ActionFeatures("s", np.full(30, 3e38, np.float32), 3).to_wire()
    assert "3e+38" in _refused(ActionFeatures, wire, "vector")


def test_a_velocity_channel_of_3e38_and_an_infinite_channel_are_refused():
    t = np.linspace(0, 1, 5)
    for value, text in ((3e38, "3e+38"), (np.inf, "inf")):
        wire = JointSamples("s", t, {"base_velocity": np.full(5, value)}, seq=0, end=True).to_wire()
        assert text in _refused(JointSamples, wire, "channels.base_velocity")


def test_a_cloud_with_a_point_1e30_m_away_is_refused_but_nan_rows_pass():
    pts = np.zeros((4, 3), np.float32)
    pts[1] = np.nan
    assert decode(PointCloud, encode(PointCloud("s", pts.copy(), width=4))).points.shape == (4, 3)
    pts[2, 0] = 1e30
    _refused(PointCloud, PointCloud("s", pts, width=4).to_wire(), "points")


@pytest.mark.parametrize("dtype", ["(-1,)f4", "(2,)f4", "f4,f4", "<f4)", "xyz"])
def test_a_malformed_dtype_is_a_contract_error_naming_the_field(dtype):
    wire = ActionFeatures("s", np.zeros(30, np.float32), 3).to_wire()
    wire["vector"]["dtype"] = dtype
    _refused(ActionFeatures, wire, "vector")


@pytest.mark.parametrize("payload, word", [(b"\x91" * 5000, "nested"), (b"\xc1", "starts no msgpack value")])
def test_msgpack_errors_without_a_message_get_one(payload, word):
    with pytest.raises(ContractError) as e:
        unpackb(payload)
    assert word in str(e.value) and not str(e.value).rstrip().endswith(":")


def test_a_1_mb_utterance_and_a_million_percepts_are_refused():
    _refused(Utterance, {"situation": "s", "text": "red " * 250_000}, "text")
    _refused(PerceptClusters, {"situation": "s", "revision": 1, "percepts": ["shape:1"] * 20_000}, "percepts")
    assert "more than the 100000" in _refused(
        PerceptClusters, {"situation": "s", "revision": 1, "percepts": ["shape:1"] * 1_000_000}, "payload")


def test_shown_escapes_control_and_bidi_characters_and_truncates():
    assert shown("sim0\x00\u202eevil\n") == "sim0\\x00\\u202eevil\\x0a"
    long = shown("x" * 1_000_000)
    assert len(long) < 450 and long.endswith("…(+999600 chars)")
    assert shown("sim0-007 ü") == "sim0-007 ü"


def test_log_records_show_wire_text_escaped_and_numbers_unchanged():
    record = logging.LogRecord("t", logging.INFO, __file__, 1, "situation %s: %d objects in %.1f ms",
                               ("a\u202e" + "b" * 900, 3, 2.25), None)
    EscapingFilter().filter(record)
    line = record.getMessage()
    assert "\u202e" not in line and "\\u202e" in line and line.endswith(": 3 objects in 2.2 ms") and len(line) < 500


def test_a_service_logs_numpy_warnings_as_one_line():
    code = ("from common.runtime import configure_logging; import numpy as np; configure_logging('x');"
            "np.mean(np.array([]))")
    err = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60).stderr
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines and all(" x WARNING RuntimeWarning in " in ln for ln in lines), err


def test_an_all_inf_channel_is_reported_as_infinite_not_nan():
    from services.actions.pipeline import ActionPipeline

    t = np.linspace(0, 4, 200)
    pipe = ActionPipeline()
    src = pipe.channel_map.sources()["arm_flex"]
    chans = {s: np.zeros_like(t) for s in set(pipe.channel_map.sources().values())}
    chans[src] = np.full_like(t, np.inf)
    with pytest.raises(ValueError) as e:
        pipe.run(t, chans, None)
    assert "200 infinite" in str(e.value) and "NaN" not in str(e.value)
