"""``groundling replay-bag BAG [--view | --view-save FILE.rrd]``: a ROS recording played into a
running stack (:mod:`services.ros2.replay`), watched in Rerun while it learns.

With a view, a second Zenoh session subscribes to the stack's keys for :class:`deploy.view.StackView`
before the bag plays; after the last situation it waits (``--view-wait``) until every situation
heard has been clustered and grounding has published the lexicon after it, so the recording ends
with what the stack learned from the bag.
"""

from __future__ import annotations

import argparse
import logging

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
    from common.keys import Keys
    from deploy.view import StackView, open_recording, subscribe

    runtime.configure_logging(replay.NAME, args.log_level)
    try:
        conf = runtime.session_config(args)
        recording = open_recording(save=args.view_save)
    except (OSError, ValueError, RuntimeError) as exc:
        log.error("%s", exc)
        return 1
    with zenoh.open(conf) as session:
        view = StackView(recording)
        subs = subscribe(session, Keys(args.namespace), view)
        try:
            code = replay.run(name, args)
            if code == 0 and not view.wait_caught_up(args.view_wait):
                log.warning("the stack had not clustered and grounded every situation heard after %.0f s; "
                            "the view ends here", args.view_wait)
        finally:
            for s in subs:
                s.undeclare()
    recording.flush()
    return code
