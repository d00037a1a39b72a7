"""``groundling vfh`` and ``groundling replay``: perception commands that work on PCD files.

``groundling vfh FILE.pcd [--pcl-compat] [--json]``
    The VFH (308 bins) of one object cloud. The file's own normals are used
    when it has ``normal_x normal_y normal_z``; otherwise they are estimated
    (k nearest neighbours, oriented to the viewpoint). ``--json`` prints
    ``{"vfh": [308 floats]}`` and nothing else.

``groundling replay FILE.pcd ... [--rate HZ] [--situation-prefix P]``
    Publishes each file as one PointCloud on ``robot/cloud``. The situation of
    a file is ``P + stem`` (``replay:learn0`` for ``scenes/learn0.pcd`` with the
    default prefix), so replaying the same file again repeats its situation
    (which the contract makes harmless); distinct files that share a stem get
    ``-2``, ``-3``, ... appended in the order given.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from services.perception.pcd import PcdError, read_pcd

DEFAULT_SITUATION_PREFIX = "replay:"
DEFAULT_RATE_HZ = 1.0


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    if name == "vfh":
        parser.add_argument("file", metavar="FILE.pcd", help="one object's cloud")
        parser.add_argument("--pcl-compat", action="store_true",
                            help="reproduce pcl::VFHEstimation / pcl_vfh_estimation (PCL 1.13) bin for bin")
        parser.add_argument("--json", action="store_true", help='print {"vfh": [308 floats]} only')
        parser.add_argument("--viewpoint", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
                            help="sensor origin (when not given: the file's VIEWPOINT; (0,0,0) with --pcl-compat, "
                                 "as pcl_vfh_estimation)")
        parser.add_argument("--k", type=int, default=None,
                            help="neighbours per normal when the file has no normals (when not given: the estimator's DEFAULT_K)")
    elif name == "replay":
        from common.runtime import add_connection_arguments

        parser.add_argument("files", nargs="+", metavar="FILE.pcd", help="recorded clouds, published in order")
        add_connection_arguments(parser)
        parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                            help="clouds per second (0: as fast as possible)")
        parser.add_argument("--situation-prefix", default=DEFAULT_SITUATION_PREFIX, metavar="P",
                            help="situation = P + file stem")
        parser.add_argument("--frame", default="camera", help="frame name put in each PointCloud")
        parser.add_argument("--loop", type=int, default=1, metavar="N",
                            help="publish the whole list N times")
        parser.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                            help="wait for this service's liveliness token first (repeatable), e.g. perception")
        parser.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                            help="give up waiting after S seconds")
        parser.add_argument("--json", action="store_true",
                            help='print {"published": n, "situations": [...]} only')
        parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                            help="least severe log lines written")
    else:
        raise ValueError(f"services.perception.cli has no subcommand {name!r}")


def run(name: str, args: argparse.Namespace) -> int:
    if name == "vfh":
        return _run_vfh(args)
    if name == "replay":
        return _run_replay(args)
    raise ValueError(f"services.perception.cli has no subcommand {name!r}")


# --------------------------------------------------------------------------- vfh

def object_vfh(path, pcl_compat: bool = False, viewpoint=None, k: int | None = None):
    """The VFH of the object cloud in ``path`` and how it was obtained.

    Returns
    -------
    vfh : ndarray of float32, shape (308,)
    info : dict
        ``points`` (count used), ``normals`` ("file" or "estimated"), ``viewpoint``.
    """
    from services.perception.normals import DEFAULT_K, estimate_normals
    from services.perception.vfh import compute_vfh

    cloud = read_pcd(path)
    if cloud.points is None:
        raise PcdError(f"{path}: no x y z fields")
    if viewpoint is None:
        viewpoint = (0.0, 0.0, 0.0) if pcl_compat else cloud.origin
    viewpoint = np.asarray(viewpoint, dtype=np.float64)
    points, normals = cloud.points, cloud.normals
    source = "file"
    if normals is None or not pcl_compat:
        # pcl_vfh_estimation keeps invalid rows (they land in its first and
        # last bins); the published definition has no use for them.
        keep = np.isfinite(points).all(axis=1)
        if normals is not None:
            keep &= np.isfinite(normals).all(axis=1)
        points = points[keep]
        normals = normals[keep] if normals is not None else None
    if normals is None:
        normals = estimate_normals(points, viewpoint, k=k or DEFAULT_K)
        source = "estimated"
        ok = np.isfinite(normals).all(axis=1)
        points, normals = points[ok], normals[ok]
    vfh = compute_vfh(points, normals, viewpoint=viewpoint, pcl_compat=pcl_compat)
    return vfh, {"points": int(len(points)), "normals": source, "viewpoint": viewpoint.tolist()}


def _run_vfh(args: argparse.Namespace) -> int:
    from services.perception.vfh import VFH_BLOCKS

    try:
        vfh, info = object_vfh(args.file, args.pcl_compat, args.viewpoint, args.k)
    except (OSError, PcdError, ValueError) as exc:
        print(f"groundling vfh: {exc}", file=sys.stderr)
        return 1
    if args.json:
        json.dump({"vfh": [float(x) for x in vfh]}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    mode = "pcl_compat (pcl::VFHEstimation, PCL 1.13)" if args.pcl_compat else "published definition"
    print(f"VFH of {args.file}: {mode}; {info['points']} points, normals {info['normals']}, "
          f"viewpoint {info['viewpoint']}")
    for block, sl in VFH_BLOCKS.items():
        values = " ".join(f"{x:.6g}" for x in vfh[sl])
        print(f"{block} [{sl.start}:{sl.stop}] sum {vfh[sl].sum():.6g}: {values}")
    return 0


# --------------------------------------------------------------------------- replay

def situation_names(files, prefix: str = DEFAULT_SITUATION_PREFIX) -> list[str]:
    """One situation name per file: ``prefix + stem``, ``-2``, ``-3``... for distinct files sharing a stem."""
    names, by_stem = [], {}
    for f in files:
        resolved = str(Path(f).resolve())
        seen = by_stem.setdefault(Path(f).stem, [])
        if resolved not in seen:
            seen.append(resolved)
        i = seen.index(resolved)
        names.append(prefix + Path(f).stem + (f"-{i + 1}" if i else ""))
    return names


def cloud_message(path, situation: str, frame: str = "camera", stamp: float | None = None):
    """The contract's PointCloud for the PCD file ``path``."""
    from common.messages import PointCloud

    cloud = read_pcd(path)
    if cloud.points is None:
        raise PcdError(f"{path}: no x y z fields")
    return PointCloud(situation=situation, points=cloud.points, width=cloud.width, height=cloud.height,
                      colors=cloud.colors, stamp=time.time() if stamp is None else stamp, frame=frame,
                      viewpoint=[float(x) for x in cloud.origin])


def _wait_for(session, keys, names, timeout: float, log) -> bool:
    deadline = time.monotonic() + timeout
    missing = list(names)
    while missing:
        missing = [n for n in missing
                   if not any(True for _ in session.liveliness().get(keys.service(n), timeout=1.0))]
        if missing and time.monotonic() > deadline:
            log.error("services not alive after %.0f s: %s", timeout, ", ".join(missing))
            return False
        if missing:
            time.sleep(0.2)
    return True


def _run_replay(args: argparse.Namespace) -> int:
    import zenoh

    from common.keys import Keys
    from common.messages import encode
    from common.runtime import configure_logging, session_config
    from common.wire import MSGPACK

    log = configure_logging("replay", args.log_level)
    if args.rate < 0 or args.loop < 1:
        log.error("--rate must be >= 0 and --loop >= 1")
        return 2
    missing = [f for f in args.files if not Path(f).is_file()]
    if missing:
        log.error("no such file: %s", ", ".join(missing))
        return 2
    try:
        keys = Keys(args.namespace)
        conf = session_config(args)
    except Exception as exc:
        log.error("%s", exc)
        return 2
    names = situation_names(args.files, args.situation_prefix)
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    published, failed = [], 0
    with zenoh.open(conf) as session:
        if args.wait_for and not _wait_for(session, keys, args.wait_for, args.wait_timeout, log):
            return 1
        # BLOCK rather than the default DROP: a 640x480 cloud is ~4.6 MB and must not be
        # silently discarded when the link is momentarily full.
        pub = session.declare_publisher(keys.cloud, encoding=zenoh.Encoding(MSGPACK),
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        try:
            next_t = time.monotonic()
            for _ in range(args.loop):
                for path, situation in zip(args.files, names):
                    try:
                        payload = encode(cloud_message(path, situation, args.frame))
                    except (OSError, ValueError) as exc:  # PcdError and ContractError are ValueErrors
                        log.error("%s: %s", path, exc)
                        failed += 1
                        continue
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    pub.put(payload)
                    next_t = max(next_t + period, time.monotonic()) if period else next_t
                    published.append(situation)
                    log.info("published %s (%s, %.1f MB) on %s", situation, path, len(payload) / 1e6, keys.cloud)
            # Let the last samples leave the socket before the session closes.
            time.sleep(0.3)
        finally:
            pub.undeclare()
    if args.json:
        json.dump({"published": len(published), "failed": failed, "situations": published}, sys.stdout)
        sys.stdout.write("\n")
    return 0 if not failed else 1
