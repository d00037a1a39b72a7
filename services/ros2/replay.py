"""``groundling replay-bag BAG``: a ROS recording played into a running stack.

The bag's streams go through the converters and the situation cutter
(:mod:`services.ros2.situations`), and each situation's utterance, cloud and joint chunks are
published on ``robot/*`` as the simulated robot publishes them.
"""

from __future__ import annotations

import argparse
import threading
import time

from common.delivery import declare_publisher
from common.keys import Keys
from common.messages import encode
from common.runtime import add_connection_arguments, configure_logging, session_config

NAME = "replay-bag"


def add_cutter_arguments(parser: argparse.ArgumentParser) -> None:
    """The situation cutter's options, shared with the live service."""
    parser.add_argument("--topics", default=None, metavar="FILE.json5",
                        help="topic map: which topics hold the cloud, joints, base velocity and utterance, the ROS 2 "
                             "distribution and the joint names (default: the HSR's)")
    parser.add_argument("--quiet-time", type=float, default=2.0, metavar="S",
                        help="an action is over when the robot has been still this long")
    parser.add_argument("--motion-timeout", type=float, default=15.0, metavar="S",
                        help="close a situation without an action when no motion comes this long after the utterance")
    parser.add_argument("--max-action", type=float, default=120.0, metavar="S",
                        help="cut an action that has not come to rest this long after its first motion")
    parser.add_argument("--cloud-timeout", type=float, default=5.0, metavar="S",
                        help="close a situation without an object frame when no cloud comes this long after the "
                             "utterance")
    parser.add_argument("--chunk-seconds", type=float, default=1.0, metavar="S",
                        help="seconds of joint stream per robot/joints message")


def build_cutter(args: argparse.Namespace, log):
    """The topic map and the cutter the options describe (ValueError on bad options)."""
    from services.ros2.situations import CutterConfig, SituationCutter
    from services.ros2.topics import TopicMap

    topics = TopicMap.from_file(args.topics) if args.topics else TopicMap()
    config = CutterConfig(quiet_time=args.quiet_time, motion_timeout=args.motion_timeout, max_action=args.max_action,
                          cloud_timeout=args.cloud_timeout, chunk_seconds=args.chunk_seconds)
    return topics, SituationCutter(args.namespace, config, topics.joint_map, log)


class RobotPublisher:
    """Publishes cut situations on ``robot/utterance``, ``robot/cloud`` and ``robot/joints``."""

    def __init__(self, session, keys: Keys):
        self._pubs = {"utterance": declare_publisher(session, keys.utterance, cache=32),
                      "cloud": declare_publisher(session, keys.cloud, cache=4),
                      "joints": declare_publisher(session, keys.joints, cache=32)}

    def wait_for_subscribers(self, session, keys: Keys, timeout: float, log) -> bool:
        """Wait until ``robot/*`` has subscribers (Zenoh drops a put that matches none the session
        knows of, and a session opened a moment ago knows none yet); False after ``timeout`` s."""
        probes = [session.declare_publisher(k) for k in (keys.utterance, keys.cloud, keys.joints)]
        deadline = time.monotonic() + timeout
        try:
            while not all(p.matching_status for p in probes) and time.monotonic() < deadline:
                time.sleep(0.05)
            ok = all(p.matching_status for p in probes)
        finally:
            for p in probes:
                p.undeclare()
        if not ok:
            log.warning("no subscriber to every robot/* key after %.0f s; publishing anyway", timeout)
        return ok

    def publish(self, sit) -> int:
        """Publish one CutSituation; returns the number of messages."""
        self._pubs["utterance"].put(encode(sit.utterance))
        if sit.cloud is not None:
            self._pubs["cloud"].put(encode(sit.cloud))
        for chunk in sit.joints:
            self._pubs["joints"].put(encode(chunk))
        return len(sit.messages)

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="a rosbag2 directory (MCAP or sqlite3), a .mcap file or a ROS 1 .bag")
    add_connection_arguments(parser)
    add_cutter_arguments(parser)
    parser.add_argument("--rate", type=float, default=1.0, metavar="R",
                        help="play R times as fast as recorded; 0: as fast as possible")
    parser.add_argument("--wait", type=float, default=10.0, metavar="S",
                        help="wait up to S seconds for subscribers to robot/* before publishing")
    parser.add_argument("--linger", type=float, default=1.0, metavar="S",
                        help="seconds to stay connected after the last situation, for late subscribers")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def run(name: str, args: argparse.Namespace, on_published=None) -> int:
    """Play the bag ``args`` names; ``on_published(situation)``, if given, is called with each
    CutSituation once its messages are put. 0 when the bag was played, 1 on an unreadable bag,
    2 on bad options."""
    import signal

    import zenoh
    from tqdm import tqdm

    from services.ros2.bags import cut_bag

    log = configure_logging(NAME, args.log_level)
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    try:
        if args.rate < 0:
            raise ValueError("--rate must be >= 0")
        keys = Keys(args.namespace)
        topics, cutter = build_cutter(args, log)
        conf = session_config(args)
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    situations = messages = 0
    with zenoh.open(conf) as session:
        pub = RobotPublisher(session, keys)
        try:
            pub.wait_for_subscribers(session, keys, args.wait, log)
            wall0 = bag0 = None
            with tqdm(desc="situations", unit="sit", disable=None) as bar:
                for bag_time, sit in cut_bag(args.bag, topics, cutter, log):
                    if wall0 is None:
                        wall0, bag0 = time.monotonic(), bag_time
                    if args.rate > 0 and stop.wait(max(0.0, wall0 + (bag_time - bag0) / args.rate - time.monotonic())):
                        break
                    if stop.is_set():
                        break
                    messages += pub.publish(sit)
                    if on_published is not None:
                        on_published(sit)
                    situations += 1
                    bar.update(1)
            stop.wait(args.linger)
        except Exception as exc:  # an unreadable bag (rosbags' reader errors), a missing file
            log.error("%s: %s", args.bag, exc)
            return 1
        finally:
            pub.close()
    log.info("published %d situations (%d messages), %d dropped", situations, messages, cutter.dropped)
    return 0
