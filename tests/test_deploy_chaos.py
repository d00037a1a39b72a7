"""Chaos: 300 situations through clustering and grounding while a random one of them or the router
is SIGKILLed every 10-20 s; the launcher restarts it, and the end mappings equal a clean run's.

The situations are fed at the features and utterance level (ObjectFeatures, ActionFeatures,
Utterance), so the test exercises the stateful half of the system (the join, the clustering and
grounding state, the delivery caches, the router) at a pace where 300 situations take about a
minute or more (the chaos run is paced at 0.25 s a situation at least, so that it spans several
faults), not the half hour perception would need for 300 clouds. The driver publishes a situation,
waits until grounding counts it and publishes it again (a repeat changes nothing) when no progress
is seen for a while, as the simulator's driver does.
"""

from __future__ import annotations

import random
import threading
import time

import numpy as np
import pytest
import zenoh

from common.delivery import declare_publisher
from common.messages import ActionFeatures, ObjectFeature, ObjectFeatures, Utterance, encode
from conftest import free_port, learned_lexicon, lexicon_diff
from deploy.demo import query_mappings
from deploy.launcher import Stack
from services.simulator.vocabulary import ACTIONS, COLORS, SHAPES, scenario

N = 300
#: Seconds without progress before the driver publishes a situation again.
REPUBLISH = 6.0
#: Least seconds per situation in the chaos run, so that the 300 situations span several faults
#: however fast the services are (a robot gives a situation every few seconds, not every 0.1 s).
PACE = 0.25
TARGETS = ("clustering", "grounding", "router")

pytestmark = pytest.mark.slow


def situations(n: int = N):
    """``n`` situations (the 125 combinations in three seeded orders): id, text, object, action."""
    rng = np.random.default_rng(7)
    shape_base = {s: rng.dirichlet(np.full(308, 0.3)) for s in SHAPES}
    color_base = {c: rng.dirichlet(np.full(40, 0.3)) for c in COLORS}
    action_base = {a: rng.normal(0, 1, 30) for a in ACTIONS}
    out = []
    for seed in range(3):
        for i, (combo, sentence) in enumerate(scenario(seed)):
            obj = ObjectFeature(index=0, centroid=[0.0, 0.0, 1.0], extent=[0.1, 0.1, 0.2], n_points=800,
                                shape=rng.dirichlet(shape_base[combo.shape] * 3000 + 1e-3).astype(np.float32),
                                color=rng.dirichlet(color_base[combo.color] * 2000 + 1e-3).astype(np.float32))
            vec = (action_base[combo.action] + rng.normal(0, 0.02, 30)).astype(np.float32)
            out.append((f"chaos{seed}-{i:03d}", sentence.text, obj, vec))
    return out[:n]


def drive(stack: Stack, sits, on_progress=None, pace: float = 0.0) -> dict:
    """Publish each situation until grounding has learned it, at most one every ``pace`` seconds;
    returns the end mappings."""
    keys = stack.keys
    with zenoh.open(stack.client_config()) as s:
        pubs = {k: declare_publisher(s, k) for k in (keys.object_features, keys.action_features, keys.utterance)}
        try:
            for i, (sid, text, obj, vec) in enumerate(sits):
                started = time.monotonic()
                payloads = [(keys.object_features, encode(ObjectFeatures(sid, [0.0, 0.0, 1.0, -1.0], [obj]))),
                            (keys.action_features, encode(ActionFeatures(sid, vec, 3))),
                            (keys.utterance, encode(Utterance(sid, text)))]
                deadline = time.monotonic() + 300.0
                while True:
                    for key, payload in payloads:
                        pubs[key].put(payload)
                    if _wait_learned(s, keys, i + 1, REPUBLISH):
                        break
                    assert time.monotonic() < deadline, f"situation {sid} not learned in 300 s"
                if on_progress is not None:
                    on_progress(i)
                time.sleep(max(0.0, started + pace - time.monotonic()))
            return query_mappings(s, keys)
        finally:
            for p in pubs.values():
                p.undeclare()


def _wait_learned(session, keys, n: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if query_mappings(session, keys, timeout=1.0)["situations"] >= n:
                return True
        except LookupError:  # grounding or the router restarting
            time.sleep(0.2)
        time.sleep(0.01)
    return False


def _stack(tmp_path, name):
    return Stack("one-host", listen=[f"tcp/127.0.0.1:{free_port()}"], services=["clustering", "grounding"],
                 run_dir=tmp_path / name)


def test_sigkill_every_10_to_20_s_during_300_situations_keeps_the_clean_runs_mappings(tmp_path):
    sits = situations()
    with _stack(tmp_path, "clean") as st:
        clean = drive(st, sits)
    assert clean["situations"] == N

    rng = random.Random(18)
    killed: list[tuple[float, str]] = []
    done = threading.Event()
    with _stack(tmp_path, "chaos") as st:
        t0 = time.monotonic()

        def chaos() -> None:
            while not done.wait(rng.uniform(10.0, 20.0)):
                name = rng.choice(TARGETS)
                if st.processes[name].running():
                    st.kill(name)
                    killed.append((round(time.monotonic() - t0, 1), name))

        monkey = threading.Thread(target=chaos, daemon=True)
        monkey.start()
        try:
            mappings = drive(st, sits, pace=PACE)
        finally:
            done.set()
            monkey.join()
        restarts = st.restarts
    assert len(killed) >= 2, f"the run was too short for the faults: {killed}"
    assert all(restarts[name] >= 1 for _, name in killed), (killed, restarts)
    assert mappings["situations"] == N
    assert learned_lexicon(mappings) == learned_lexicon(clean), (killed, lexicon_diff(mappings, clean))
