"""``groundling simulate``: the simulated robot, publishing the paper's scenario on ``robot/*``, or
with ``--bag`` writing it as a ROS 2 recording (rosbag2, MCAP)."""

from __future__ import annotations

import argparse

from services.simulator.robot import add_arguments as _add_robot_arguments
from services.simulator.robot import main_with_args


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    _add_robot_arguments(parser)
    parser.add_argument("--bag", default=None, metavar="PATH",
                        help="write the scenario as a rosbag2 recording instead of publishing it: PATH.mcap a single "
                             "MCAP file, any other PATH a rosbag2 directory (HSR topics, real message types, no "
                             "situation IDs)")
    parser.add_argument("--bag-distro", default="jazzy", choices=("humble", "jazzy"),
                        help="ROS 2 distribution whose message definitions the bag records")


def run(name: str, args: argparse.Namespace) -> int:
    if args.bag is None:
        return main_with_args(args)
    import time

    from common.runtime import configure_logging
    from services.simulator.bag import write_bag
    from services.simulator.robot import scenario_of

    log = configure_logging("simulator", args.log_level)
    try:
        scenario = scenario_of(args)
        if not 0 <= args.start < len(scenario) or (args.count is not None and args.count < 1):
            raise ValueError(f"--start must be in 0..{len(scenario) - 1} and --count >= 1")
        counts = write_bag(args.bag, scenario, args.start, args.count, t0=time.time(), distro=args.bag_distro, log=log)
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    log.info("wrote %s: %s", args.bag, ", ".join(f"{n} {k}" for k, n in counts.items()))
    return 0
