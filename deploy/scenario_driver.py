"""The simulated robot played into a running system, one situation after the other, over Zenoh.

The driver paces the robot by the system's own progress: it publishes a situation (with Zenoh's
delivery cache, :mod:`common.delivery`), waits until grounding's ``grounding/updates`` count says
it was learned, and publishes it again (services are idempotent per situation) when that takes
longer than ``timeout`` seconds. So a service that crashes and is restarted by the launcher costs
time, never a situation. ``groundling demo`` (:mod:`deploy.demo`) and the pipeline tests drive
the stack with it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh

from common.delivery import declare_publisher
from common.keys import Keys
from common.messages import Mappings, PerceptClusters, decode, encode
from common.wire import ContractError, unpackb

log = logging.getLogger("groundling.demo")


@dataclass
class DriveReport:
    """What one drive through the scenario did."""

    situations: list[str]
    grounded: int
    resent: dict[str, int]
    failed: list[str]
    seconds: float
    percepts: dict[str, list[str]]
    history: list[dict] = field(default_factory=list)  # Mappings after each learned situation


class ScenarioDriver:
    """Plays a scenario's situations into a running system, one after the other, over Zenoh.

    Parameters
    ----------
    session : zenoh.Session
        Allowed to publish ``robot/*`` and to read ``percepts/clusters`` and ``grounding/updates``
        (behind a secured router: the user ``robot``).
    keys : Keys
    scenario : services.simulator.scenario.Scenario
    timeout : float
        Seconds to wait for a situation to be learned before publishing it again.
    first_timeout : float
        The same for the first situation (services warm up: imports, first clustering).
    retries : int
        Publications of one situation after the first before it is given up.
    query_session : zenoh.Session, optional
        Asks ``grounding/mappings`` (behind a secured router: the user ``client``); default ``session``.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, scenario, *, timeout: float = 30.0,
                 first_timeout: float = 45.0, retries: int = 4, chunk_seconds: float = 1.0,
                 query_session: zenoh.Session | None = None):
        self.session, self.keys, self.scenario = session, keys, scenario
        self.query_session = query_session or session
        self.timeout, self.first_timeout, self.retries = timeout, first_timeout, retries
        self.chunk_seconds = chunk_seconds
        # The simulated robot's messages, published with Zenoh's delivery cache (common.delivery):
        # a perception or actions restarted in the middle of a situation gets it from the cache.
        # Clouds are ~5 MB, so only the last few are kept.
        self._cloud = declare_publisher(session, keys.cloud, cache=4)
        self._joints = declare_publisher(session, keys.joints, cache=32)
        self._utterance = declare_publisher(session, keys.utterance, cache=32)
        # (index, cloud, utterance, joint chunks) of the situation published last, encoded once.
        self._payloads: tuple[int, bytes, bytes, list[bytes]] | None = None
        self._cond = threading.Condition()
        self.count = 0
        self.percepts: dict[str, list[str]] = {}
        self.history: list[dict] = []
        self._subs = [session.declare_subscriber(keys.clusters, self._on_clusters),
                      session.declare_subscriber(keys.updates, self._on_update)]
        self._wait_for_subscribers()

    def _wait_for_subscribers(self, timeout: float = 10.0) -> None:
        # A session opened a moment ago does not know the routers' subscribers yet, and Zenoh drops
        # a put that matches no known subscriber (measured: the first cloud was lost every time).
        probes = [self.session.declare_publisher(k) for k in (self.keys.cloud, self.keys.joints, self.keys.utterance)]
        deadline = time.monotonic() + timeout
        try:
            while not all(p.matching_status for p in probes) and time.monotonic() < deadline:
                time.sleep(0.05)
            if not all(p.matching_status for p in probes):
                log.warning("no subscriber to robot/* after %.0f s; publishing anyway", timeout)
        finally:
            for p in probes:
                p.undeclare()

    def publish_situation(self, index: int, utterance: bool = True) -> None:
        """What the robot's sensors and speech front end give for situation ``index``: its camera
        frame, its instruction (unless not ``utterance``: a scene seen, nothing said) and its joint
        stream (as :class:`SimulatedRobot` publishes them).

        Publishing the same situation again puts the very same payloads again, stamps included,
        and each joint chunk under its ``seq``: the actions service keeps the first chunk of each
        ``(situation, seq)``, so a service that restarted in between and gets both publications
        from the delivery cache assembles one stream, not two.
        """
        if self._payloads is None or self._payloads[0] != index:
            sit = self.scenario[index]
            now = time.time()
            self._payloads = (index, encode(sit.cloud_message(stamp=now)), encode(sit.utterance_message()),
                              [encode(chunk) for chunk in sit.joint_messages(self.chunk_seconds, t0=now)])
        _, cloud, utterance_payload, chunks = self._payloads
        self._cloud.put(cloud)
        if utterance:
            self._utterance.put(utterance_payload)
        for chunk in chunks:
            self._joints.put(chunk)

    def _on_clusters(self, sample: zenoh.Sample) -> None:
        try:
            c = decode(PerceptClusters, sample.payload.to_bytes())
        except ContractError as exc:
            log.error("bad percepts/clusters message: %s", exc)
            return
        with self._cond:
            self.percepts[c.situation] = list(c.percepts)
            for sid, plist in c.relabeled.items():
                self.percepts[sid] = list(plist)

    def _on_update(self, sample: zenoh.Sample) -> None:
        try:
            m = Mappings.from_wire(unpackb(sample.payload.to_bytes()))
        except ContractError as exc:
            log.error("bad grounding/updates message: %s", exc)
            return
        with self._cond:
            if m.situations > self.count:
                self.history.append(m.to_wire())
            self.count = max(self.count, m.situations)
            self._cond.notify_all()

    def current_count(self, timeout: float = 5.0) -> int:
        """Situations grounding holds now (asked, not heard: a restarted grounding says it too)."""
        try:
            for r in self.query_session.get(self.keys.mappings, timeout=timeout):
                if r.ok is not None:
                    return Mappings.from_wire(unpackb(r.ok.payload.to_bytes())).situations
        except Exception as exc:  # noqa: BLE001 - a router restart in the middle: just ask later
            log.debug("mappings query failed: %s", exc)
        return -1

    def _wait_count(self, target: int, timeout: float, stop: threading.Event) -> bool:
        deadline = time.monotonic() + timeout
        next_ask = time.monotonic() + 2.0
        with self._cond:
            while self.count < target and not stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.5))
                if self.count < target and time.monotonic() > next_ask:
                    # An update may be lost while a service or the router restarts: ask as well.
                    self._cond.release()
                    try:
                        asked = self.current_count(2.0)
                    finally:
                        self._cond.acquire()
                    self.count = max(self.count, asked)
                    next_ask = time.monotonic() + 2.0
            return self.count >= target

    def run(self, indices: Sequence[int], stop: threading.Event | None = None,
            on_situation: Callable[[int, int], None] | None = None) -> DriveReport:
        """Publish the situations ``indices`` in turn, each until it is learned (or given up).

        ``on_situation(position, index)`` is called before each situation is first published (the
        fault tests use it to kill processes in the middle of a run).
        """
        stop = stop or threading.Event()
        t0 = time.monotonic()
        start = max(0, self.current_count(10.0))
        with self._cond:
            self.count = max(self.count, start)
        grounded = start
        resent: dict[str, int] = {}
        failed: list[str] = []
        sids = []
        for pos, index in enumerate(indices):
            if stop.is_set():
                break
            if on_situation is not None:
                on_situation(pos, index)
            sid = self.scenario[index].situation
            sids.append(sid)
            for attempt in range(self.retries + 1):
                try:
                    self.publish_situation(index)
                except Exception as exc:  # noqa: BLE001 - the router restarting under us
                    log.warning("%s: publishing failed (%s); trying again", sid, exc)
                wait = self.first_timeout if pos == 0 else self.timeout
                if self._wait_count(grounded + 1, wait, stop):
                    break
                if stop.is_set():
                    break
                resent[sid] = resent.get(sid, 0) + 1
                log.warning("%s not learned after %.0f s; publishing it again (%d)", sid, wait, attempt + 1)
            else:
                failed.append(sid)
                log.error("%s given up after %d publications", sid, self.retries + 1)
            with self._cond:
                grounded = self.count
        with self._cond:
            percepts = {k: list(v) for k, v in self.percepts.items()}
            history = list(self.history)
        return DriveReport(sids, grounded, resent, failed, time.monotonic() - t0, percepts, history)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in (self._cloud, self._joints, self._utterance):
            p.undeclare()
