"""``groundling replay-bag BAG [--view | --view-save FILE.rrd]``: a ROS recording played into a
running stack (:mod:`services.ros2.replay`), watched in Rerun while it learns.

With a view, a second Zenoh session subscribes to the stack's keys for :class:`deploy.view.StackView`
before the bag plays; after the last situation it waits (``--view-wait``) until it has drawn every
message the bag put, the clusters of each situation and a lexicon learned from all of them (by its
count of situations), so the recording ends with what the stack learned from the bag.
"""

from __future__ import annotations

import argparse
import logging

from common.keys import Keys
from services.ros2 import replay

log = logging.getLogger("groundling.replay-bag")


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    replay.add_arguments(name, parser)
    view = parser.add_mutually_exclusive_group()
    view.add_argument("--view", action="store_true",
                      help="watch the stack learn from the bag in Rerun's viewer (spawned; needs groundling[view])")
    view.add_argument("--view-save", default=None, metavar="FILE.rrd",
                      help="record what the view shows to a Rerun file instead (no display)")
    parser.add_argument("--view-wait", type=float, default=60.0, metavar="S",
                        help="with a view: seconds to wait after the bag for the stack to cluster and ground "
                             "what it heard")


def run(name: str, args: argparse.Namespace) -> int:
    if not (args.view or args.view_save):
        return replay.run(name, args)
    import zenoh

    from common import runtime
    from deploy.view import StackView, open_recording, subscribe

    runtime.configure_logging(replay.NAME, args.log_level)
    try:
        conf = runtime.session_config(args)
        recording = open_recording(save=args.view_save)
    except (OSError, ValueError, RuntimeError) as exc:
        log.error("%s", exc)
        return 1
    with zenoh.open(conf) as session:
        keys = Keys(args.namespace)
        view = StackView(recording)
        learned = learned_before(session, keys)
        played = 0

        def expect(sit) -> None:
            nonlocal played
            played += 1
            view.expect(sit.situation, sit.cloud is not None, len(sit.joints))

        with subscribe(session, keys, view):
            code = replay.run(name, args, on_published=expect)
            if code == 0 and played:
                view.expect_learned(learned + played)
                if not view.wait_caught_up(args.view_wait):
                    missing = view.missing()
                    log.warning("the stack had not clustered and grounded every situation heard after %.0f s; "
                                "the view ends here. Not in: %s%s", args.view_wait, "; ".join(missing[:5]),
                                f" (and {len(missing) - 5} more)" if len(missing) > 5 else "")
    recording.flush()
    return code


def learned_before(session, keys: Keys, timeout: float = 5.0) -> int:
    """How many situations the stack's lexicon had learned before the bag (0 without an answer):
    the view waits for a lexicon of that many more than the bag's. A situation grounding had
    learned before is not learned again, so a bag played twice waits out ``--view-wait``."""
    from deploy.client import get_one

    try:
        return int(get_one(session, keys.mappings, timeout).get("situations", 0))
    except (LookupError, ValueError, TypeError) as exc:
        log.warning("no lexicon before the bag (%s); waiting for one of the bag's situations alone", exc)
        return 0
