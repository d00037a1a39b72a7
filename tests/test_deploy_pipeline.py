"""The simulated scenario through the deployed system: one host, two hosts over TLS, and faults.

A short scenario (the first ``N`` situations of seed 0) keeps the three runs within the deploy
tests' time budget: the claim is "same mappings and every situation grounded", which needs the
same input in each layout, not all 125 situations (``groundling demo`` plays those).

- reference: everything on one host, no fault;
- two hosts: the robot's router (perception, actions) and the workstation's (clustering,
  grounding), linked over mutual TLS with passwords and access control, the robot's data published
  as user ``robot``: the same mappings as the reference;
- faults, on the two-host layout: ``kill -9`` of perception, actions, grounding in turn in the
  middle of a situation, then of the robot's router; the launcher restarts each, and the run still
  grounds every situation, with the same mappings;
- clustering killed in the middle of a situation (its own one-host run): every situation grounded,
  with the same mappings (its restart from --state-dir continues exactly as the uninterrupted run);
- the driver's republication of a situation is the same bytes as its first publication.
"""

from __future__ import annotations

import importlib.util
import shutil
import signal
import threading

import pytest
import zenoh

from common.messages import JointSamples, decode
from conftest import free_port, learned_lexicon, lexicon_diff, wait_for
from deploy.demo import ScenarioDriver, query_mappings
from deploy.launcher import Stack
from deploy.security import make_test_etc

N = 16
#: Seconds before the driver publishes a situation again; a spurious repeat is harmless.
TIMEOUT = 8.0

missing = [m for m in ("perception", "actions", "clustering", "grounding")
           if importlib.util.find_spec(f"services.{m}.__main__") is None]
pytestmark = [
    pytest.mark.skipif(bool(missing), reason=f"services not available yet: {missing}"),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make test certificates"),
]


def _drive(publish_cfg: zenoh.Config, query_cfg: zenoh.Config, keys, on_situation=None):
    from services.simulator.scenario import Scenario

    with zenoh.open(publish_cfg) as pub, zenoh.open(query_cfg) as q:
        driver = ScenarioDriver(pub, keys, Scenario(0), timeout=TIMEOUT, query_session=q)
        try:
            report = driver.run(range(N), on_situation=on_situation)
        finally:
            driver.close()
        return report, query_mappings(q, keys)


@pytest.fixture(scope="module")
def etc(tmp_path_factory):
    return make_test_etc(tmp_path_factory.mktemp("etc"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    run = tmp_path_factory.mktemp("one-host")
    with Stack("one-host", listen=[f"tcp/127.0.0.1:{free_port()}"], run_dir=run) as st:
        report, mappings = _drive(st.client_config(), st.client_config(), st.keys)
    assert report.failed == [] and mappings["situations"] == N, report
    return mappings


class TwoHosts:
    def __init__(self, etc, run):
        tcp, tls = free_port(), free_port()
        self.robot = Stack("robot", listen=[f"tcp/127.0.0.1:{tcp}", f"tls/127.0.0.1:{tls}"], etc=etc,
                           run_dir=run / "robot")
        self.workstation = Stack("workstation", listen=[f"tcp/127.0.0.1:{free_port()}"],
                                 connect=[f"tls/localhost:{tls}"], etc=etc, run_dir=run / "workstation")

    def __enter__(self):
        self.robot.start()
        try:
            self.workstation.start()
        except BaseException:
            self.robot.close()
            raise
        return self

    def __exit__(self, *exc):
        self.workstation.close()
        self.robot.close()


def test_two_hosts_over_tls_learn_the_same_mappings_as_one_host(reference, etc, tmp_path):
    with TwoHosts(etc, tmp_path) as hosts:
        report, mappings = _drive(hosts.robot.client_config("robot"), hosts.robot.client_config("client"),
                                  hosts.robot.keys)
    assert report.failed == []
    assert mappings["situations"] == N
    assert learned_lexicon(mappings) == learned_lexicon(reference), lexicon_diff(mappings, reference)


def test_a_situation_published_again_is_the_same_data(router):
    """The driver's republication of a situation not learned in time is a repeat, byte for byte,
    every joint chunk under the same ``seq`` (numbered 0, 1, ... with ``end`` on the last)."""
    from common.keys import Keys
    from common.zenoh_config import build_config
    from services.simulator.scenario import Scenario

    keys = Keys()
    heard: dict[str, list[bytes]] = {k: [] for k in (keys.cloud, keys.joints, keys.utterance)}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            heard[str(sample.key_expr)].append(sample.payload.to_bytes())

    with zenoh.open(build_config("client", connect=[router])) as listener, \
            zenoh.open(build_config("client", connect=[router])) as pub:
        subs = [listener.declare_subscriber(k, on_sample) for k in heard]
        driver = ScenarioDriver(pub, keys, Scenario(0), query_session=pub)
        try:
            driver.publish_situation(0)
            driver.publish_situation(0)
            n_chunks = len(Scenario(0)[0].joint_messages(driver.chunk_seconds))
            expected = {keys.cloud: 2, keys.joints: 2 * n_chunks, keys.utterance: 2}

            def all_heard() -> bool:
                with lock:
                    return all(len(heard[k]) >= n for k, n in expected.items())

            wait_for(all_heard, timeout=10.0)
        finally:
            driver.close()
            for s in subs:
                s.undeclare()
    for key, n in expected.items():
        got = heard[key]
        assert len(got) == n, (key, len(got), n)
        assert got[:n // 2] == got[n // 2:], f"{key}: the second publication differs from the first"
    chunks = [decode(JointSamples, p) for p in heard[keys.joints][:n_chunks]]
    assert [c.seq for c in chunks] == list(range(n_chunks))
    assert [c.end for c in chunks] == [False] * (n_chunks - 1) + [True]


def _faulty_run(stacks: dict, faults: dict, publish_cfg, query_cfg, keys):
    """Drive the scenario, killing ``faults[pos]`` (a name in ``stacks``) 0.3 s after situation
    ``pos`` starts to be published, so that the kill lands while it is in flight."""
    killed, timers = [], []

    def fault(pos: int, _index: int) -> None:
        if pos in faults:
            name = faults[pos]
            stack = stacks[name]
            t = threading.Timer(0.3, lambda: killed.append((name, stack.kill(name, signal.SIGKILL))))
            t.start()
            timers.append(t)

    report, mappings = _drive(publish_cfg, query_cfg, keys, on_situation=fault)
    for t in timers:
        t.join()
    restarts = {name: stacks[name].restarts[name] for name in faults.values()}
    return [n for n, _ in killed], restarts, report, mappings


def test_kill_9_of_each_service_and_a_robot_router_restart_lose_no_situation(reference, etc, tmp_path):
    with TwoHosts(etc, tmp_path) as hosts:
        stacks = {"perception": hosts.robot, "actions": hosts.robot, "grounding": hosts.workstation,
                  "router": hosts.robot}
        faults = {2: "perception", 5: "actions", 9: "grounding", 13: "router"}
        killed, restarts, report, mappings = _faulty_run(
            stacks, faults, hosts.robot.client_config("robot"), hosts.robot.client_config("client"), hosts.robot.keys)
    assert killed == ["perception", "actions", "grounding", "router"]
    assert all(n >= 1 for n in restarts.values()), restarts
    assert report.failed == []
    assert mappings["situations"] == N  # every situation grounded, none twice
    assert learned_lexicon(mappings) == learned_lexicon(reference), lexicon_diff(mappings, reference)


@pytest.fixture(scope="module")
def clustering_killed(tmp_path_factory):
    """One-host run with clustering killed in the middle of a situation (its own run: see below)."""
    with Stack("one-host", listen=[f"tcp/127.0.0.1:{free_port()}"], run_dir=tmp_path_factory.mktemp("kill-clu")) as st:
        return _faulty_run({"clustering": st}, {6: "clustering"}, st.client_config(), st.client_config(), st.keys)


def test_kill_9_of_clustering_loses_no_situation(clustering_killed):
    killed, restarts, report, mappings = clustering_killed
    assert killed == ["clustering"] and restarts["clustering"] >= 1
    assert report.failed == []
    assert mappings["situations"] == N


def test_kill_9_of_clustering_keeps_the_same_mappings(clustering_killed, reference):
    _killed, _restarts, _report, mappings = clustering_killed
    assert learned_lexicon(mappings) == learned_lexicon(reference), lexicon_diff(mappings, reference)
