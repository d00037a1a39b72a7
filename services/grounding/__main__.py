"""``python -m services.grounding``: the CSL grounding service."""

from __future__ import annotations

import sys

from common import namespaces as fleet
from common.runtime import run_service, service_parser


def start(session, keys, args, log):
    # Imported here so that --help answers without loading the learner.
    from services.grounding.node import GroundingNode
    from services.grounding.store import GroundingStore

    store = GroundingStore(args.state_dir, snapshot_every=args.snapshot_every, fsync=not args.no_fsync)
    return GroundingNode(session, keys, store, log, mode=args.learner_mode, max_pending=args.max_pending,
                         pending_timeout=args.pending_timeout, max_pending_bytes=int(args.max_pending_mb * 2**20),
                         namespaces=fleet.from_args(args))


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("grounding", "Cross-situational grounding of words in percepts (Roesler 2020).", state=True)
    parser.add_argument("--learner-mode", choices=("refined", "paper"), default="refined",
                        help="refined: resolves ambiguity inside a situation; paper: Algorithm as written")
    parser.add_argument("--max-pending", type=int, default=1000,
                        help="half-joined situations kept while waiting for their other half")
    parser.add_argument("--max-pending-mb", type=float, default=16.0, metavar="MB",
                        help="MiB the half-joined situations may hold; the oldest is dropped beyond")
    parser.add_argument("--pending-timeout", type=float, default=300.0,
                        help="seconds a half-joined situation waits before it is dropped")
    parser.add_argument("--snapshot-every", type=int, default=200, help="log records between snapshots")
    parser.add_argument("--no-fsync", action="store_true", help="do not fsync each record (survives crashes, not power cuts)")
    fleet.add_argument(parser)
    args = parser.parse_args(argv)
    fleet.check_arguments(parser, args)
    return run_service("grounding", args, start)


if __name__ == "__main__":
    sys.exit(main())
