"""``python -m services.ros2``: a ROS 2 robot's topics over rmw_zenoh -> situations on ``robot/*``."""

from __future__ import annotations

import sys

from common.runtime import run_service, service_parser
from services.ros2.replay import add_cutter_arguments, build_cutter


def start(session, keys, args, log):
    from services.ros2.node import Ros2Node

    topics, cutter = build_cutter(args, log)
    return Ros2Node(session, keys, topics, cutter, log, domain=args.domain,
                    mappings_topic=args.mappings_topic or None, node_name=args.node_name,
                    ros_namespace=args.ros_namespace, bridge=args.bridge)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("ros2", "A ROS 2 robot (rmw_zenoh) into groundling: PointCloud2, JointState, Twist and "
                                    "the speech recogniser's String cut into situations on robot/*.")
    parser.add_argument("--domain", type=int, default=0, metavar="ID", help="ROS domain ID")
    parser.add_argument("--mappings-topic", default="/groundling/mappings", metavar="TOPIC",
                        help="ROS topic (std_msgs/String, JSON) the lexicon is published on after each situation; "
                             "'' for none")
    parser.add_argument("--node-name", default="groundling", metavar="NAME",
                        help="the node's name in the ROS graph (ros2 node list)")
    parser.add_argument("--ros-namespace", default="/", metavar="NS", help="the node's ROS namespace")
    parser.add_argument("--bridge", nargs="?", const="", default=None, metavar="NS",
                        help="read zenoh-bridge-ros2dds keys (the topic name alone, under the bridge's namespace NS "
                             "when given) instead of rmw_zenoh's; no liveliness tokens then")
    add_cutter_arguments(parser)
    args = parser.parse_args(argv)
    if not args.node_name or "/" in args.node_name or not args.ros_namespace.startswith("/"):
        parser.error("--node-name is a name without '/', --ros-namespace starts with '/'")
    try:
        build_cutter(args, None)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    return run_service("ros2", args, start)


if __name__ == "__main__":
    sys.exit(main())
