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

import pytest
import zenoh

from common.keys import Keys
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
            argv = ["--connect", router, *args]
            if namespace:
                argv += ["--namespace", namespace]
            sp = ServiceProcess(name, argv, tmp_path / f"{name}-{len(started)}.log")
            started.append(sp)
            if not wait_for(lambda: sp.proc.poll() is not None or service_alive(watcher, name, namespace), timeout):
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
    pipeline, joint streams through the actions core (``experiments.paper.cached_features``, cached
    in pytest's cache under a name that follows the code; rendering takes about two minutes)."""
    paper = pytest.importorskip("experiments.paper")
    scenario_mod = pytest.importorskip("services.simulator.scenario")
    pytest.importorskip("services.perception.pipeline")
    scenario = scenario_mod.Scenario(0)
    return scenario, paper.cached_features(scenario, request.config.cache.mkdir("simulated-features"), workers=2)
