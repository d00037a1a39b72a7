"""Per-situation latency of the clustering service at a steady rate, this code against a baseline.

A real ``python -m services.clustering`` process behind an in-process Zenoh router on loopback;
the benchmark puts each situation's ``features/object`` and ``features/action`` at ``--rate``
situations per second (``experiments.synthetic.separated``: five shapes, colours and actions) and times, per situation, from the put of its action to the
arrival of its ``percepts/clusters``. A situation whose answer has not come when the run ends
counts as lost (reported, not timed).

    .venv/bin/python benchmarks/bench_clustering_service.py [--situations 20000] [--rate 100]
                                                            [--baseline REV] [--every 2000]

``--baseline REV`` runs the same load, one after the other, on the services of a git revision
(``git archive`` into a temporary directory), so both medians and tails are printed side by side
from one invocation. Prints per block of ``--every`` situations: median, p99 and max latency.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.runtime import HelpFormatter  # noqa: E402
from common.keys import Keys  # noqa: E402
from common.messages import ActionFeatures, ObjectFeature, ObjectFeatures, PerceptClusters, decode, encode  # noqa: E402
from common.zenoh_config import build_config  # noqa: E402
from deploy.client import wait_for_receiver  # noqa: E402
from experiments.synthetic import separated  # noqa: E402
from revision_tree import export_tree  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def checkout(rev: str, into: Path) -> Path:
    """The tree of ``rev``, unpacked (no work tree of ours is touched)."""
    return export_tree(rev, into / "tree")


def run(tree: Path, n: int, rate: float, state: Path, drain: float, attach=None) -> tuple[np.ndarray, int]:
    """Latency per situation (NaN when lost) through the clustering service of ``tree``;
    ``attach(endpoint)``, when given, is a context manager held while the service runs (another
    client of the router: a viewer)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = separated(n)
    keys = Keys(None)
    sent = np.full(n, np.nan)
    got = np.full(n, np.nan)
    with zenoh.open(build_config("router", listen=[endpoint])), \
            zenoh.open(build_config("client", connect=[endpoint])) as session, \
            (attach(endpoint) if attach else contextlib.nullcontext()):
        env = dict(os.environ, PYTHONPATH=str(tree), PYTHONUNBUFFERED="1")
        log = open(state.parent / f"{state.name}.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "services.clustering", "--connect", endpoint,
                                 "--state-dir", str(state), "--log-level", "WARNING"],
                                cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while not any(True for _ in session.liveliness().get(keys.service("clustering"), timeout=1.0)):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"the clustering service did not start (see {log.name})")
            done = threading.Event()
            count = [0]

            def on_clusters(sample: zenoh.Sample) -> None:
                msg = decode(PerceptClusters, sample.payload.to_bytes())
                i = int(msg.situation[1:])
                if np.isnan(got[i]):
                    got[i] = time.perf_counter()
                    count[0] += 1
                    if count[0] == n:
                        done.set()

            sub = session.declare_subscriber(keys.clusters, on_clusters)
            objects_pub = session.declare_publisher(keys.object_features,
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
            action_pub = session.declare_publisher(keys.action_features,
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
            # The service's token says its subscribers are declared, not that the router has told this
            # client's publishers of them yet; a put before that may be dropped at the publisher,
            # unseen. So the run starts once both publishers match a subscriber.
            for pub in (objects_pub, action_pub):
                if not wait_for_receiver(pub, 60.0):
                    raise RuntimeError(f"no subscriber matched {pub.key_expr} within 60 s (see {log.name})")
            time.sleep(1.0)
            t0 = time.perf_counter()
            for i in range(n):
                # A steady rate: sleep until this situation's slot.
                pause = t0 + i / rate - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
                name = f"s{i}"
                obj = ObjectFeature(index=0, centroid=[0.0, 0.0, 0.8], extent=data.extents[i].tolist(), n_points=500,
                                    shape=data.shapes[i], color=data.colors[i])
                objects_pub.put(encode(ObjectFeatures(situation=name, plane=[0.0, 0.0, 1.0, -0.75], objects=[obj])))
                sent[i] = time.perf_counter()
                action_pub.put(encode(ActionFeatures(situation=name, stamp=0.0, vector=data.actions[i], n_subactions=1)))
            done.wait(drain)
            sub.undeclare()
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
    latency = got - sent
    return latency, int(np.isnan(latency).sum())


def report(label: str, latency: np.ndarray, lost: int, every: int) -> None:
    print(f"{label}: {len(latency) - lost} of {len(latency)} answered, {lost} lost")
    print(f"{'situations':>14} {'median ms':>10} {'p99 ms':>10} {'max ms':>10}")
    for lo in range(0, len(latency), every):
        block = latency[lo:lo + every]
        block = block[~np.isnan(block)] * 1e3
        if len(block) == 0:
            print(f"{lo:>6}-{lo + every:<7} {'-':>10} {'-':>10} {'-':>10}")
            continue
        print(f"{lo:>6}-{lo + every:<7} {np.median(block):>10.1f} {np.percentile(block, 99):>10.1f} "
              f"{block.max():>10.1f}")
    ok = latency[~np.isnan(latency)] * 1e3
    if len(ok):
        print(f"{'all':>14} {np.median(ok):>10.1f} {np.percentile(ok, 99):>10.1f} {ok.max():>10.1f}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--situations", type=int, default=20000, help="situations put at the target rate")
    p.add_argument("--rate", type=float, default=100.0, help="situations per second")
    p.add_argument("--every", type=int, default=2000, help="situations per reported block")
    p.add_argument("--baseline", default=None, metavar="REV", help="also run the services of this git revision")
    p.add_argument("--baseline-situations", type=int, default=None,
                   help="situations for the baseline run (when not given: as many as --situations)")
    p.add_argument("--drain", type=float, default=60.0, help="seconds to wait for the last answers")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        latency, lost = run(REPO, args.situations, args.rate, tmp / "state-current", args.drain)
        report("this code", latency, lost, args.every)
        if args.baseline:
            tree = checkout(args.baseline, tmp)
            latency, lost = run(tree, args.baseline_situations or args.situations, args.rate,
                                tmp / "state-baseline", args.drain)
            report(f"baseline {args.baseline}", latency, lost, args.every)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
