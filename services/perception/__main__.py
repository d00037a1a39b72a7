"""``python -m services.perception``: the perception service (robot/cloud -> features/object)."""

from __future__ import annotations

import sys

from common.runtime import run_service, service_parser

DEFAULT_QUEUE = 8
DEFAULT_MAX_MB = 64


def start(session, keys, args, log):
    # Imported here so that --help answers without loading open3d.
    from threadpoolctl import threadpool_limits  # a dependency of scikit-learn

    from services.perception.node import PerceptionNode
    from services.perception.pipeline import PerceptionPipeline
    from services.perception.warmup import compile_kernels

    # Before subscribing: no cloud waits for the compiler (seconds without numba's cache).
    log.info("perception kernels ready in %.1f s", compile_kernels())

    # The pipeline's matrix products are on (N, 3) arrays, far too small for several BLAS threads;
    # a second OpenBLAS thread only spins and takes a core from Zenoh and the other services.
    threadpool_limits(1, "blas")
    return PerceptionNode(session, keys, PerceptionPipeline(), log, queue_size=args.queue_size,
                          max_bytes=int(args.max_cloud_mb * 1024 * 1024), max_points=args.max_points)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("perception", "Point clouds to tabletop objects with VFH and colour descriptors.")
    parser.add_argument("--queue-size", type=int, default=DEFAULT_QUEUE, metavar="N",
                        help="clouds waiting at most; beyond, the oldest is dropped")
    parser.add_argument("--max-cloud-mb", type=float, default=DEFAULT_MAX_MB, metavar="MB",
                        help="largest PointCloud payload accepted, in MiB")
    parser.add_argument("--max-points", type=int, default=640 * 480, metavar="N",
                        help="per-frame point budget of an organized cloud; a larger one is strided down to it, "
                             "an unorganized one to a third of it (640 x 480: a VGA depth image)")
    args = parser.parse_args(argv)
    if args.queue_size < 1:
        parser.error("--queue-size must be at least 1")
    if args.max_points < 1000:
        parser.error("--max-points must be at least 1000")
    if args.max_cloud_mb <= 0:
        parser.error("--max-cloud-mb must be positive")
    return run_service("perception", args, start)


if __name__ == "__main__":
    sys.exit(main())
