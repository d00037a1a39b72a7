"""What an attached ``groundling view`` costs the stack: perception and clustering through their
services, with no view and with ``groundling view --save`` connected to the same router.

    .venv/bin/python benchmarks/bench_view_overhead.py [--blocks 2] [--scenes 0 4 8 ...]
        [--rounds 2] [--situations 2000] [--rate 100] [--no-segments]

Perception: ``benchmarks/bench_perception.py``'s through-the-service run (:func:`bench_service`:
cold mOSD frames put on ``robot/cloud`` to their ``features/object``, one fresh service per
block). Clustering: ``benchmarks/bench_clustering_service.py``'s steady-rate run (:func:`run`:
``features/*`` put at ``--rate`` per second to their ``percepts/clusters``). Each runs
``--blocks`` times without the view and with it, in turns (off, on, off, on, ...), so both
conditions see about the same machine load; the view is a separate process
(``python -m deploy.cli view --save FILE --namespace NS --connect <the router>``), started before
the service and stopped after it, recording to a temporary file (its size is printed, so one
sees it recorded). ``--no-segments`` runs the view without its own segmentation of each cloud.
Prints per condition the median (and for clustering the p99) of all blocks, and on/off ratios.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_clustering_service  # noqa: E402
import bench_perception  # noqa: E402

from common.keys import Keys  # noqa: E402
from common.runtime import HelpFormatter  # noqa: E402
from common.zenoh_config import build_config  # noqa: E402


@contextlib.contextmanager
def attached_view(endpoint: str, namespace: str | None, rrd: Path, segments: bool, sizes: list):
    """``groundling view --save rrd`` on ``endpoint`` until the block ends; ready once it
    subscribes to ``grounding/updates`` (no service of these benchmarks does)."""
    cmd = [sys.executable, "-m", "deploy.cli", "view", "--save", str(rrd), "--connect", endpoint]
    if namespace:
        cmd += ["--namespace", namespace]
    if not segments:
        cmd.append("--no-segments")
    log = open(rrd.with_suffix(".log"), "wb")
    proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=log,
                            stderr=subprocess.STDOUT)
    try:
        with zenoh.open(build_config("client", connect=[endpoint])) as session:
            probe = session.declare_publisher(Keys(namespace).updates)
            deadline = time.monotonic() + 120
            while not probe.matching_status.matching:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the view did not subscribe (see {log.name})")
                time.sleep(0.1)
            probe.undeclare()
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()
        sizes.append(rrd.stat().st_size if rrd.exists() else 0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    p.add_argument("--blocks", type=int, default=2, help="blocks per condition (off and on in turns)")
    p.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)), help="mOSD learn scenes")
    p.add_argument("--rounds", type=int, default=2, help="cold frames of each scene per perception block")
    p.add_argument("--situations", type=int, default=2000, help="situations per clustering block")
    p.add_argument("--rate", type=float, default=100.0, help="clustering: situations per second")
    p.add_argument("--no-segments", action="store_true", help="run the view with --no-segments")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as JSON")
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    perception: dict[str, list] = {"off": [], "on": []}
    clustering: dict[str, list] = {"off": [], "on": []}
    lost = {"off": 0, "on": 0}
    sizes: dict[str, list] = {"perception": [], "clustering": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for b in range(args.blocks):
            for cond in ("off", "on"):
                label = f"{cond}{b}"

                def view(ns, what):
                    if cond == "off":
                        return None
                    return lambda endpoint: attached_view(endpoint, ns, tmp / f"{what}-{label}.rrd",
                                                          not args.no_segments, sizes[what])

                got = bench_perception.bench_service(args.scenes, args.rounds, {label: REPO}, tmp, timeout=240,
                                                     attach=view(label, "perception"))
                perception[cond] += got[label]["latency"]
                latency, n_lost = bench_clustering_service.run(REPO, args.situations, args.rate,
                                                               tmp / f"state-{label}", 60.0,
                                                               attach=view(None, "clustering"))
                clustering[cond] += list(latency[~np.isnan(latency)])
                lost[cond] += n_lost
                print(f"block {b} {cond}: perception median {np.median(got[label]['latency']) * 1e3:.1f} ms, "
                      f"clustering median {np.nanmedian(latency) * 1e3:.1f} ms ({n_lost} lost)", flush=True)
    load1 = os.getloadavg()
    med = {k: {c: float(np.median(v[c]) * 1e3) for c in v} for k, v in (("perception", perception),
                                                                       ("clustering", clustering))}
    p99 = {c: float(np.percentile(clustering[c], 99) * 1e3) for c in clustering}
    view_kind = "groundling view --save" + (" --no-segments" if args.no_segments else "")
    print(f"\nload average {load0[0]:.1f} before, {load1[0]:.1f} after; {args.blocks} blocks per condition, "
          f"in turns; the view: {view_kind}")
    print(f"{'':44} {'no view':>10} {'view':>10} {'view/none':>10}")
    print(f"{'perception through the service, median ms':44} {med['perception']['off']:>10.1f} "
          f"{med['perception']['on']:>10.1f} {med['perception']['on'] / med['perception']['off']:>10.2f}"
          f"   ({len(perception['off'])} and {len(perception['on'])} cold frames)")
    print(f"{'clustering service, median ms':44} {med['clustering']['off']:>10.1f} {med['clustering']['on']:>10.1f} "
          f"{med['clustering']['on'] / med['clustering']['off']:>10.2f}"
          f"   ({len(clustering['off'])} and {len(clustering['on'])} situations at {args.rate:g}/s; "
          f"{lost['off']} and {lost['on']} lost)")
    print(f"{'clustering service, p99 ms':44} {p99['off']:>10.1f} {p99['on']:>10.1f} {p99['on'] / p99['off']:>10.2f}")
    print(f"recordings written by the view: perception {[round(s / 1e6, 1) for s in sizes['perception']]} MB, "
          f"clustering {[round(s / 1e6, 2) for s in sizes['clustering']]} MB")
    if args.json:
        args.json.write_text(json.dumps({"median_ms": med, "clustering_p99_ms": p99, "lost": lost,
                                         "load": [load0[0], load1[0]], "view": view_kind,
                                         "rrd_bytes": sizes}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
