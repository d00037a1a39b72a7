"""Shared fixtures: the real data beside the checkout, an in-process Zenoh router on loopback, and
services started as their own processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.keys import Keys
from common.messages import ObjectFeature
from common.zenoh_config import build_config

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate: Callable[[], bool], timeout: float = 20.0, interval: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds pass; returns its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


@pytest.fixture(scope="session", autouse=True)
def perception_kernels() -> None:
    """The perception kernels compiled (or loaded from numba's cache) once, before any test: the
    services each test starts then load them in a fraction of a second instead of compiling them
    within a test's timeouts."""
    from services.perception.warmup import compile_kernels

    compile_kernels()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the checkout; skips when a user's clone has none."""
    data = SHARED / "data"
    if not data.is_dir():
        pytest.skip(f"real data not available: {data} is absent (it sits beside the project checkout)")
    return data


@pytest.fixture
def router() -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(build_config("router", listen=[endpoint])):
        yield endpoint


@pytest.fixture
def zsession(router: str) -> Iterator[zenoh.Session]:
    """A client session connected to :func:`router`."""
    with zenoh.open(build_config("client", connect=[router])) as s:
        yield s


def service_alive(session: zenoh.Session, name: str, namespace: str | None = None) -> bool:
    key = Keys(namespace).service(name)
    return any(True for _ in session.liveliness().get(key, timeout=1.0))


class ServiceProcess:
    """A service run as ``python -m services.<name>``, its stderr kept in a log file."""

    def __init__(self, name: str, args: list[str], log_path: Path):
        self.name, self.args, self.log_path = name, args, log_path
        self._log = open(log_path, "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", f"services.{name}", *args], cwd=REPO,
                                     stdout=self._log, stderr=subprocess.STDOUT, env=env)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        self.proc.kill()
        self.proc.wait(10)

    def stop(self, timeout: float = 15.0) -> int:
        """SIGTERM and wait; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def start_service(router: str, tmp_path: Path) -> Iterator[Callable[..., ServiceProcess]]:
    """``start_service(name, *args, namespace=None)`` spawns a service connected to the router and
    returns once its liveliness token is seen. Every service started is stopped at teardown."""
    started: list[ServiceProcess] = []

    with zenoh.open(build_config("client", connect=[router])) as watcher:

        def _start(name: str, *args: str, namespace: str | None = None, timeout: float = 60.0) -> ServiceProcess:
            # A killed instance's liveliness token lingers until the router has seen its link
            # close; ready would then be read off the dead one's token, and a query sent at once
            # finds no queryable (the new one's declarations not yet at the router).
            if any(sp.name == name and sp.proc.poll() is not None for sp in started):
                if not wait_for(lambda: not service_alive(watcher, name, namespace), 15.0):
                    raise AssertionError(f"the killed {name}'s liveliness token was still seen after 15 s")
            argv = ["--connect", router, *args]
            if namespace:
                argv += ["--namespace", namespace]
            sp = ServiceProcess(name, argv, tmp_path / f"{name}-{len(started)}.log")
            started.append(sp)
            if not wait_for(lambda: sp.proc.poll() is not None
                            or ("ready as" in sp.log() and service_alive(watcher, name, namespace)), timeout):
                raise AssertionError(f"{name} did not become ready in {timeout}s:\n{sp.log()}")
            if sp.proc.poll() is not None:
                raise AssertionError(f"{name} exited with {sp.proc.returncode}:\n{sp.log()}")
            return sp

        try:
            yield _start
        finally:
            for sp in started:
                sp.stop()


@pytest.fixture(scope="session")
def scenario_features(request):
    """Scenario 0's 125 situations and their features: rendered frames through the perception
    pipeline, joint streams through the actions core (``experiments.features.cached_features``, cached
    in pytest's cache under a name that follows the code; rendering takes about two minutes)."""
    features_mod = pytest.importorskip("experiments.features")
    scenario_mod = pytest.importorskip("services.simulator.scenario")
    pytest.importorskip("services.perception.pipeline")
    scenario = scenario_mod.Scenario(0)
    return scenario, features_mod.cached_features(scenario, request.config.cache.mkdir("simulated-features"), workers=2)


# -- helpers shared by several test modules ------------------------------------------------------

def separated_situations(n: int, seed: int = 0) -> list[tuple]:
    """Situations of three shapes x three colours x three actions (well separated): tuples of
    situation name, ObjectFeature, action vector (30,) and the true (shape, colour, action) classes."""
    rng = np.random.default_rng(seed)
    shape_base = [rng.dirichlet(np.full(308, 0.3)) for _ in range(3)]
    color_base = [rng.dirichlet(np.full(28, 0.3)) for _ in range(3)]
    act_base = rng.normal(0, 1, (3, 30))
    combos = [(s, c, a) for s in range(3) for c in range(3) for a in range(3)]
    out = []
    for i in range(n):
        s, c, a = combos[(i * 10) % 27]  # all 27 once, each class 6-8 times in the first 20
        obj = ObjectFeature(index=0, centroid=[0.0, 0.0, 1.0], extent=[0.1, 0.1, 0.1], n_points=500,
                            shape=rng.dirichlet(shape_base[s] * 3000 + 1e-3).astype(np.float32),
                            color=rng.dirichlet(color_base[c] * 2000 + 1e-3).astype(np.float32))
        out.append((f"sit-{seed}-{i:03d}", obj, (act_base[a] + rng.normal(0, 0.02, 30)).astype(np.float32), (s, c, a)))
    return out


def noise_as_singletons(labels: np.ndarray) -> np.ndarray:
    """ARI input where every noise point is its own cluster (noise never counts as agreement)."""
    out = labels.copy()
    noise = out < 0
    out[noise] = out.max(initial=0) + 1 + np.arange(noise.sum())
    return out


def assert_ids_stable_once_settled(history: list, truth: np.ndarray, modality: str) -> None:
    """``history``: one modality's percept IDs after each situation (the store grows)."""
    named: dict[int, list[set]] = {}
    for ids in history:
        t = truth[: len(ids)]
        for pid in np.unique(ids[ids >= 0]):
            values, counts = np.unique(t[ids == pid], return_counts=True)
            named.setdefault(int(pid), []).append(set(values[counts == counts.max()]))
    for pid, seq in named.items():
        for k in range(10, len(seq) + 1):
            common = set.intersection(*seq[k - 10:k])
            if len(common) == 1:
                (percept,) = common
                bad = [i for i, later in enumerate(seq[k:], start=k) if percept not in later]
                assert not bad, (modality, pid, percept, [(i, sorted(seq[i])) for i in bad[:5]])
                break


def learned_lexicon(mappings: dict) -> dict:
    """What must agree between runs: which words share a percept, of which modality, and the
    auxiliary words. Percept IDs are names clustering gives; a restarted clustering may name a
    cluster differently, so a word is compared by its percept's modality and the words grounded in
    the same percept, not by the ID itself."""
    words = {w: e["percept"] for w, e in mappings["words"].items()}
    groups: dict[str, list[str]] = {}
    for w, p in words.items():
        groups.setdefault(p, []).append(w)
    return {"words": {w: (p.partition(":")[0], sorted(groups[p])) for w, p in words.items()},
            "auxiliary": sorted(mappings["auxiliary"]), "situations": mappings["situations"]}


def lexicon_diff(a: dict, b: dict) -> dict:
    """The words whose grounding differs between two runs (for the assertion message)."""
    wa, wb = learned_lexicon(a)["words"], learned_lexicon(b)["words"]
    return {w: (wa.get(w), wb.get(w)) for w in sorted(set(wa) | set(wb)) if wa.get(w) != wb.get(w)}


def listen_robot(session: zenoh.Session, keys: Keys) -> tuple[dict[str, list], list]:
    """Subscribers collecting the decoded ``robot/utterance``, ``robot/cloud`` and ``robot/joints``
    messages of ``keys``: returns ``(got, subscribers)``, ``got[kind]`` in arrival order."""
    import threading

    from common.messages import JointSamples, PointCloud, Utterance, decode

    got: dict[str, list] = {"utterance": [], "cloud": [], "joints": []}
    types = {"utterance": Utterance, "cloud": PointCloud, "joints": JointSamples}
    lock = threading.Lock()

    def on(kind):
        def cb(sample):
            with lock:
                got[kind].append(decode(types[kind], sample.payload.to_bytes()))
        return cb

    return got, [session.declare_subscriber(getattr(keys, k), on(k)) for k in got]


def synthetic_scene_features(scenario, seed: int = 0) -> list:
    """Per situation of a multi-object ``scenario``, ``SituationFeatures`` whose objects' features
    are drawn around each object's true shape, colour and action (well separated, like a perfect
    perception's), listed in a random order (``object_truth``: which scene object each one is)."""
    from experiments.features import SituationFeatures
    from services.simulator.scenario import COLORS, SHAPES
    from services.simulator.trajectories import ACTIONS

    rng = np.random.default_rng(seed)
    vfh = {s: rng.dirichlet(np.full(308, 0.3)) for s in SHAPES}
    extent = {s: rng.uniform(0.03, 0.25, 3) for s in SHAPES}
    color = {c: rng.dirichlet(np.full(40, 0.3)) for c in COLORS}
    action = {a: rng.normal(0, 1, 30) for a in ACTIONS}
    out = []
    for sit in scenario:
        objs = [(sit.shape, sit.color)] + list(sit.others)
        order = rng.permutation(len(objs))  # perception lists objects by size, not target first
        found = [(rng.dirichlet(vfh[objs[k][0]] * 3000 + 1e-3).astype(np.float32),
                  rng.dirichlet(color[objs[k][1]] * 2000 + 1e-3).astype(np.float32),
                  (extent[objs[k][0]] * rng.uniform(0.97, 1.03, 3)).astype(np.float32)) for k in order]
        out.append(SituationFeatures(sit.situation, found, (action[sit.action] + rng.normal(0, 0.02, 30)).astype(np.float32),
                                     3, object_truth=[int(k) for k in order]))
    return out
