"""The simulated robot: plays the paper's scenario onto the network as a real HSR driver would.

For each situation, in the scenario's order, it publishes what the robot's sensors and the speech
front end would: the head camera's frame on ``robot/cloud`` (the object has been placed), the
instruction on ``robot/utterance``, and the joint stream of the action on ``robot/joints`` (in
chunks, the last marked ``end``). Situations start ``pace`` seconds apart; rendering happens
inside that budget, so the pace is the period, not an extra wait.

Zenoh keeps no history: a subscriber that is not there yet misses what is published. The robot can
therefore wait for the liveliness tokens of the services it feeds before it starts.
"""
from __future__ import annotations

import argparse
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from common.keys import Keys
from common.messages import encode
from common.runtime import add_connection_arguments, configure_logging, session_config, stop_on_signals
from common.wire import MSGPACK
from services.simulator.scenario import Scenario

NAME = "simulator"


@dataclass
class PublishReport:
    """What a run published."""

    situations: int
    clouds: int
    joint_chunks: int
    utterances: int
    seconds: float


def wait_for_services(session: zenoh.Session, keys: Keys, names: list[str], timeout: float,
                      stop: threading.Event, log: logging.Logger) -> bool:
    """Block until every named service's liveliness token is seen (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    missing = list(names)
    while missing and not stop.is_set():
        missing = [n for n in missing if not any(True for _ in session.liveliness().get(keys.service(n), timeout=1.0))]
        if not missing:
            break
        if time.monotonic() > deadline:
            log.error("services not alive after %.0f s: %s", timeout, ", ".join(missing))
            return False
        stop.wait(0.2)
    return not missing


class SimulatedRobot:
    """Publishes a :class:`Scenario` situation by situation.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    scenario : Scenario
    pace : float
        Seconds between the starts of consecutive situations.
    chunk_seconds : float
        Length of one ``robot/joints`` chunk, seconds of the stream.
    log : logging.Logger
    """

    def __init__(self, session: zenoh.Session, keys: Keys, scenario: Scenario, pace: float = 1.0,
                 chunk_seconds: float = 1.0, log: logging.Logger | None = None):
        if pace < 0:
            raise ValueError("pace must be >= 0")
        self.scenario, self.pace, self.chunk_seconds = scenario, pace, chunk_seconds
        self.log = log or logging.getLogger("groundling.simulator")
        enc = zenoh.Encoding(MSGPACK)
        # Block rather than drop when the network is congested: a 4.6 MB cloud is easily dropped by
        # Zenoh's default policy under load, and a lost message is a lost situation for the learner.
        block = zenoh.CongestionControl.BLOCK
        self._cloud = session.declare_publisher(keys.cloud, encoding=enc, congestion_control=block)
        self._joints = session.declare_publisher(keys.joints, encoding=enc, congestion_control=block)
        self._utterance = session.declare_publisher(keys.utterance, encoding=enc, congestion_control=block)

    def publish_situation(self, index: int) -> tuple[int, int]:
        """Publish situation ``index``; returns (clouds, joint chunks) published."""
        sit = self.scenario[index]
        now = time.time()
        self._cloud.put(encode(sit.cloud_message(stamp=now)))
        self._utterance.put(encode(sit.utterance_message()))
        chunks = sit.joint_messages(self.chunk_seconds, t0=now)
        for chunk in chunks:
            self._joints.put(encode(chunk))
        self.log.info("%s: %r (%s %s, %s), %d joint chunks", sit.situation, sit.text, sit.color, sit.shape,
                      sit.action, len(chunks))
        return 1, len(chunks)

    def run(self, start: int = 0, count: int | None = None, stop: threading.Event | None = None) -> PublishReport:
        """Publish situations ``start .. start + count - 1`` at the pace; stops early when ``stop`` is set."""
        stop = stop or threading.Event()
        end = len(self.scenario) if count is None else min(len(self.scenario), start + count)
        t0 = time.monotonic()
        clouds = chunks = done = 0
        for k, index in enumerate(range(start, end)):
            if stop.wait(max(0.0, t0 + k * self.pace - time.monotonic())):
                break
            c, j = self.publish_situation(index)
            clouds, chunks, done = clouds + c, chunks + j, done + 1
        return PublishReport(done, clouds, chunks, done, time.monotonic() - t0)

    def close(self) -> None:
        for pub in (self._cloud, self._joints, self._utterance):
            pub.undeclare()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulator's options (connection options of the contract included)."""
    add_connection_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="scenario seed: order, scenes, trajectories, sentences")
    parser.add_argument("--pace", type=float, default=1.0, metavar="S", help="seconds between situations")
    parser.add_argument("--objects", type=int, default=1, metavar="K",
                        help="objects side by side on the table in every scene, 1 to 4; the instruction names one "
                             "(1: the paper's 125 situations; more: as many situations as --start + --count ask, "
                             "at least 125)")
    parser.add_argument("--start", type=int, default=0, help="first situation index")
    parser.add_argument("--count", type=int, default=None, help="number of situations (when not given: all from --start on)")
    parser.add_argument("--chunk-seconds", type=float, default=1.0, help="seconds of joint stream per robot/joints message")
    parser.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                        help="wait for this service's liveliness token before publishing (repeatable)")
    parser.add_argument("--wait-timeout", type=float, default=60.0, help="seconds to wait for --wait-for services")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="least severe log lines written")


def scenario_of(args: argparse.Namespace) -> Scenario:
    """The scenario ``--seed``, ``--objects``, ``--start`` and ``--count`` ask for (ValueError when
    they do not make one)."""
    if args.objects == 1:
        return Scenario(args.seed)
    count = None if args.count is None else max(1, args.start + args.count)
    return Scenario(args.seed, objects=args.objects, count=max(125, count or 0))


def main_with_args(args: argparse.Namespace) -> int:
    """Run the simulated robot; exits 0 when the scenario is published or on SIGINT/SIGTERM."""
    log = configure_logging(NAME, args.log_level)
    stop = stop_on_signals(log)
    try:
        keys = Keys(args.namespace)
        conf = session_config(args)
        scenario = scenario_of(args)
        if not 0 <= args.start < len(scenario):
            raise ValueError(f"--start must be in 0..{len(scenario) - 1}")
        if args.count is not None and args.count < 1:
            raise ValueError("--count must be >= 1")
        if args.pace < 0 or args.chunk_seconds <= 0:
            raise ValueError("--pace must be >= 0 and --chunk-seconds > 0")
    except Exception as exc:
        log.error("%s", exc)
        return 2
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(keys.service(NAME))
        try:
            if args.wait_for and not wait_for_services(session, keys, args.wait_for, args.wait_timeout, stop, log):
                return 1
            robot = SimulatedRobot(session, keys, scenario, args.pace, args.chunk_seconds, log)
            try:
                report = robot.run(args.start, args.count, stop)
            finally:
                robot.close()
            log.info("published %d situations (%d clouds, %d joint chunks, %d utterances) in %.1f s",
                     report.situations, report.clouds, report.joint_chunks, report.utterances, report.seconds)
        finally:
            token.undeclare()
    return 0
