"""``python -m services.clustering``: percept IDs from DBSCAN over every percept seen so far."""

from __future__ import annotations

import sys

from common.namespaces import check_arguments as check_namespaces
from common.runtime import run_service, service_parser


def start(session, keys, args, log):
    # Imported here: the node pulls in scikit-learn, which --help does not need.
    from services.clustering.node import start as start_node

    return start_node(session, keys, args, log)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("clustering", "Cluster object and action features into stable percept IDs "
                            "(DBSCAN per modality, Roesler 2020).", state=True)
    from services.clustering.node import add_arguments

    add_arguments(parser)
    args = parser.parse_args(argv)
    check_namespaces(parser, args)
    return run_service("clustering", args, start)


if __name__ == "__main__":
    sys.exit(main())
