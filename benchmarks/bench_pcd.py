"""Benchmark: read_pcd / write_pcd on the 640x480 mOSD scenes, beside pypcd4 reading the same files.

    .venv/bin/python benchmarks/bench_pcd.py [--scenes 0 1 2 ...] [--repeats 5]

Prints the median time per scene of reading (binary_compressed, as stored), of writing each
encoding, and the ratio of read_pcd to pypcd4.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.runtime import HelpFormatter  # noqa: E402
from services.perception.pcd import read_pcd, write_pcd  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "mosd-learn"


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 5)), help="mOSD learn scene numbers")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per scene and operation (median)")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    try:
        from pypcd4 import PointCloud as PypcdCloud
    except ImportError:
        PypcdCloud = None
    rows: dict[str, list[float]] = {"read_pcd (binary_compressed)": [], "pypcd4 read (same file)": [],
                                    "write_pcd binary_compressed": [], "write_pcd binary": [],
                                    "write_pcd ascii": [], "read_pcd ascii": []}
    with tempfile.TemporaryDirectory() as tmp:
        for s in args.scenes:
            path = DATA / f"learn{s}.pcd"
            rows["read_pcd (binary_compressed)"].append(median_time(lambda: read_pcd(path), args.repeats))
            if PypcdCloud is not None:
                rows["pypcd4 read (same file)"].append(median_time(lambda: PypcdCloud.from_path(path), args.repeats))
            cloud = read_pcd(path)
            for fmt in ("binary_compressed", "binary"):
                rows[f"write_pcd {fmt}"].append(
                    median_time(lambda: write_pcd(Path(tmp) / f"{fmt}.pcd", cloud, fmt), args.repeats))
            # ascii is slow by nature; one run per scene is enough.
            rows["write_pcd ascii"].append(median_time(lambda: write_pcd(Path(tmp) / "a.pcd", cloud, "ascii"), 1))
            rows["read_pcd ascii"].append(median_time(lambda: read_pcd(Path(tmp) / "a.pcd"), 1))
    base = np.median(rows["pypcd4 read (same file)"]) if rows["pypcd4 read (same file)"] else float("nan")
    print(f"{len(args.scenes)} mOSD scenes, 307200 points each (fields label x y z rgba)")
    print(f"{'operation':32s} {'median ms/scene':>16s} {'vs pypcd4 read':>15s}")
    for key, ts in rows.items():
        if ts:
            print(f"{key:32s} {np.median(ts) * 1e3:16.1f} {np.median(ts) / base:14.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
