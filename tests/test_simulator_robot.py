"""The simulated robot as its own process publishes each situation's cloud, utterance and joints."""
from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from common.keys import Keys
from common.messages import JointSamples, PointCloud, Utterance, decode
from services.simulator.scenario import Scenario
from conftest import REPO, wait_for


@pytest.mark.parametrize("namespace", [None, "hsr1"])
def test_robot_process_publishes_the_scenario(router, zsession, namespace):
    keys = Keys(namespace)
    got = {"cloud": [], "joints": [], "utterance": []}
    lock = threading.Lock()

    def collect(kind, cls):
        def _cb(sample):
            msg = decode(cls, bytes(sample.payload.to_bytes()))
            with lock:
                got[kind].append((str(sample.key_expr), str(sample.encoding), msg))
        return _cb

    subs = [zsession.declare_subscriber(keys.cloud, collect("cloud", PointCloud)),
            zsession.declare_subscriber(keys.joints, collect("joints", JointSamples)),
            zsession.declare_subscriber(keys.utterance, collect("utterance", Utterance))]
    argv = [sys.executable, "-m", "services.simulator", "--connect", router, "--seed", "5",
            "--start", "10", "--count", "3", "--pace", "0.3"]
    if namespace:
        argv += ["--namespace", namespace]
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert wait_for(lambda: len(got["cloud"]) == 3 and len(got["utterance"]) == 3
                    and sum(m.end for _, _, m in got["joints"]) == 3, timeout=10), {k: len(v) for k, v in got.items()}
    for s in subs:
        s.undeclare()

    scenario = Scenario(5)
    expected = [scenario[i] for i in (10, 11, 12)]
    assert [m.situation for _, _, m in got["cloud"]] == [s.situation for s in expected]
    assert [m.text for _, _, m in got["utterance"]] == [s.text for s in expected]
    for key, encoding, msg in got["cloud"]:
        assert key == keys.cloud and encoding.startswith("application/msgpack")
        assert (msg.width, msg.height) == (640, 480) and msg.colors is not None
        assert np.isfinite(msg.points).all(axis=1).mean() > 0.5
    for sit in expected:
        chunks = [m for _, _, m in got["joints"] if m.situation == sit.situation]
        t = np.concatenate([c.t for c in chunks])
        assert len(t) == len(sit.trajectory.t) and chunks[-1].end


def test_robot_rejects_bad_options(router):
    proc = subprocess.run([sys.executable, "-m", "services.simulator", "--connect", router, "--start", "200"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--start" in proc.stderr
