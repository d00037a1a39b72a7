"""The actions service as its own process behind an in-process router: chunked streams of the five
actions in any order with repeats, and bad input that must not disturb the other situations."""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import ActionFeatures, JointSamples, decode, encode
from services.actions.pipeline import ActionPipeline
from services.simulator.trajectories import ACTIONS, Trajectory, simulate_action, split_into_chunks
from conftest import wait_for

K = Keys()


def _messages(situation: str, tr, seconds: float = 0.8, drop_end: bool = False) -> list[JointSamples]:
    out = []
    for c in split_into_chunks(tr, seconds):
        if drop_end and c["end"]:
            continue
        out.append(JointSamples(situation=situation, t=c["t"], channels=c["channels"], seq=c["seq"],
                                subaction=c["subaction"], end=c["end"]))
    return out


def test_service_turns_joint_chunks_into_action_features(start_service, zsession):
    # Shuffled chunks: an end chunk may come first, the chunks numbered before it up to the whole burst later.
    svc = start_service("actions", "--quiet-time", "2.0")
    got: dict[str, ActionFeatures] = {}
    copies: dict[str, list[bytes]] = {}
    lock = threading.Lock()

    def on_feature(sample):
        raw = sample.payload.to_bytes()
        msg = decode(ActionFeatures, raw)
        with lock:
            got.setdefault(msg.situation, msg)
            copies.setdefault(msg.situation, []).append(raw)

    sub = zsession.declare_subscriber(K.action_features, on_feature)
    rng = np.random.default_rng(42)
    good = {f"ok-{a.replace(' ', '_')}": simulate_action(a, rng) for a in ACTIONS}
    batches = [_messages(s, tr) for s, tr in good.items()]

    # Bad input, interleaved with the good streams.
    tr_nan = simulate_action("grab", rng)
    tr_nan.channels["arm_flex"][[30, 31, 90]] = np.nan
    batches.append(_messages("nan-samples", tr_nan))
    tr_missing = simulate_action("pull", rng)
    del tr_missing.channels["wrist_roll"]
    batches.append(_messages("missing-channel", tr_missing))
    batches.append(_messages("no-end", simulate_action("push", rng), drop_end=True))
    # The same situation sent twice, the second time re-stamped 8 s later with halved values under the
    # same seq numbers (a driver's republication; a restarted service gets both from the delivery
    # cache), each first-copy chunk before its repeat: one feature, the first copy's.
    tr_twice = simulate_action("move", rng)
    resent = Trajectory(tr_twice.action, tr_twice.t + 8.0, {k: v * 0.5 for k, v in tr_twice.channels.items()},
                        tr_twice.subaction, tr_twice.subactions, tr_twice.motion + 8.0)
    twice = [m for pair in zip(_messages("twice", tr_twice), _messages("twice", resent)) for m in pair]
    tr_bad = simulate_action("move", rng)
    bad_len = JointSamples(situation="mismatched", t=tr_bad.t, seq=0, end=True,
                           channels=dict(tr_bad.channels, torso_lift=tr_bad.channels["torso_lift"][:-5]))

    payloads = []
    order = np.random.default_rng(0)
    for batch in batches:
        msgs = list(batch)
        perm = order.permutation(len(msgs))
        payloads.append([encode(msgs[i]) for i in perm] + [encode(msgs[perm[0]])])   # shuffled, one repeat
    payloads.append([encode(m) for m in twice])
    zsession.put(K.joints, b"\x93garbage")
    zsession.put(K.joints, encode(bad_len))
    # Round-robin across situations: chunks of different actions interleave on the wire.
    while any(payloads):
        for p in payloads:
            if p:
                # BLOCK: Zenoh's default drops a put under load, and a lost chunk is a gap the
                # service fills by interpolation, which is not the stream the offline run sees.
                zsession.put(K.joints, p.pop(0), congestion_control=zenoh.CongestionControl.BLOCK)

    expected = set(good) | {"nan-samples", "no-end", "twice"}
    assert wait_for(lambda: expected <= set(got), timeout=20), (sorted(got), svc.log())
    assert svc.proc.poll() is None
    offline = ActionPipeline()
    for s, tr in good.items():
        want = offline.run(tr.t, tr.channels, tr.subaction).feature
        np.testing.assert_allclose(got[s].vector, want.vector, atol=1e-6)
        assert got[s].n_subactions == want.n_subactions
        assert got[s].stamp == tr.t[-1]
    assert got["nan-samples"].n_subactions == 3
    want = offline.run(tr_twice.t, tr_twice.channels, tr_twice.subaction).feature
    np.testing.assert_array_equal(got["twice"].vector, want.vector)
    assert got["twice"].n_subactions == want.n_subactions and got["twice"].stamp == tr_twice.t[-1]
    assert "missing-channel" not in got and "mismatched" not in got

    # A stream sent again after its features went out gives the very same features again, once per
    # sending (on its end chunk): they may be what was lost on the way to clustering.
    assert all(len(set(c)) == 1 for c in copies.values()), "a repeat published other features"
    before = len(copies["ok-grab"])
    for m in _messages("ok-grab", good["ok-grab"]):
        zsession.put(K.joints, encode(m), congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: len(copies["ok-grab"]) == before + 1, timeout=10), svc.log()
    time.sleep(1.0)
    assert len(copies["ok-grab"]) == before + 1 and len(set(copies["ok-grab"])) == 1
    assert all(len(set(c)) == 1 for c in copies.values())
    log = svc.log()
    assert "dropped JointSamples" in log and "channels.torso_lift" in log
    assert "missing-channel: no action feature" in log and "wrist_roll" in log
    assert "no-end: no end chunk within 2.0 s" in log
    assert "nan-samples: 3 NaN samples" in log
    assert [line for line in log.splitlines() if "situation twice:" in line and " INFO " not in line] == []
    sub.undeclare()
    assert svc.stop() == 0


def test_command_line_options(tmp_path):
    import subprocess
    import sys

    from conftest import REPO

    def run(*args):
        return subprocess.run([sys.executable, "-m", "services.actions", *args], cwd=REPO, capture_output=True,
                              text=True, timeout=60)

    helped = run("--help")
    assert helped.returncode == 0
    for option in ("--quiet-time", "--channel-map", "--ignore-marks", "--connect", "--namespace", "--mode"):
        assert option in helped.stdout
    bad = tmp_path / "bad.json"
    bad.write_text('{"elbow": "x"}')
    for value in (str(bad), "no-such-robot"):
        r = run("--channel-map", value)
        assert r.returncode == 2 and "--channel-map" in r.stderr, r.stderr
