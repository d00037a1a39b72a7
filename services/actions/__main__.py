"""``python -m services.actions``: the actions service (robot/joints -> features/action)."""

from __future__ import annotations

import sys
from pathlib import Path

from common.runtime import run_service, service_parser


def build_pipeline(args):
    """The :class:`ActionPipeline` the options describe."""
    from services.actions.channels import ChannelMap
    from services.actions.pipeline import ActionPipeline

    if args.channel_map is None:
        channel_map = ChannelMap()
    elif Path(args.channel_map).is_file():
        channel_map = ChannelMap.from_json(args.channel_map)
    else:
        channel_map = ChannelMap.builtin(args.channel_map)
    return ActionPipeline(channel_map=channel_map, use_marks=not args.ignore_marks,
                          max_nan_fraction=args.max_nan_fraction)


def start(session, keys, args, log):
    # Imported here so that --help answers without loading scipy.
    from services.actions.assembly import ActionAssembler
    from services.actions.node import ActionsNode

    assembler = ActionAssembler(quiet_time=args.quiet_time)
    return ActionsNode(session, keys, assembler, build_pipeline(args), log)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("actions", "Joint streams to the paper's 6x5 action features (Roesler 2020).")
    parser.add_argument("--quiet-time", type=float, default=5.0, metavar="S",
                        help="close an incomplete stream (no end chunk, or a chunk before it missing) after S seconds "
                             "without chunks, with a warning")
    parser.add_argument("--channel-map", default=None, metavar="FILE|NAME",
                        help="JSON map from the robot's joint names to the contract's channels, or a built-in "
                             "name ('hsr'); when not given, the stream uses the contract's names")
    parser.add_argument("--ignore-marks", action="store_true",
                        help="always split subactions automatically, even when the stream carries marks")
    parser.add_argument("--max-nan-fraction", type=float, default=0.2, metavar="F",
                        help="refuse an action when a channel has more than this fraction of NaN samples")
    args = parser.parse_args(argv)
    try:
        build_pipeline(args)
    except (OSError, ValueError, KeyError) as exc:
        parser.error(f"--channel-map: {exc}")
    return run_service("actions", args, start)


if __name__ == "__main__":
    sys.exit(main())
