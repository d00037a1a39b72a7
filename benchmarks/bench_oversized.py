"""RSS of grounding and perception under the oversized-input batches, and how long a huge cloud
holds perception up.

Each service runs as its own process behind an in-process router on loopback, from the code tree
given by ``--code`` (default this checkout), so an older tree can be measured side by side in the
same run. Batches:

* grounding: 20 ``percepts/clusters`` of 1M percepts each (new situations, no utterance);
* grounding: 200 utterances of 1 MB (new situations, no percepts);
* perception: one valid 50 MB cloud (4.37M random points, unorganized), then one simulated
  situation's cloud: the seconds until that situation's features appear.

RSS (MB, psutil) is read before a batch, at its peak (sampled every 0.1 s) and 5 s after.

    .venv/bin/python benchmarks/bench_oversized.py [--code DIR ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.runtime import HelpFormatter  # noqa: E402
from common.keys import Keys  # noqa: E402
from common.messages import PointCloud, encode  # noqa: E402
from common.wire import packb  # noqa: E402
from common.zenoh_config import build_config  # noqa: E402

K = Keys()
MB = 1e6


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(code: Path, name: str, endpoint: str, tmp: Path, session: zenoh.Session) -> subprocess.Popen:
    args = [sys.executable, "-m", f"services.{name}", "--connect", endpoint]
    if name == "grounding":
        args += ["--state-dir", str(tmp / name), "--no-fsync"]
    log = open(tmp / f"{name}.log", "ab")
    p = subprocess.Popen(args, cwd=code, env=dict(os.environ, PYTHONPATH=str(code), PYTHONUNBUFFERED="1"),
                         stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if any(True for _ in session.liveliness().get(K.service(name), timeout=1.0)):
            return p
        time.sleep(0.2)
    raise RuntimeError(f"{name} did not start: {(tmp / f'{name}.log').read_text()[-2000:]}")


class Peak:
    """Samples a process's RSS every 0.1 s while active."""

    def __init__(self, pid: int):
        self.proc, self.peak, self._stop = psutil.Process(pid), 0.0, threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def rss(self) -> float:
        return self.proc.memory_info().rss / MB

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.peak = max(self.peak, self.rss())

    def __enter__(self):
        self.peak = self.rss()
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()


def batch(proc, send) -> tuple[float, float, float]:
    mon = Peak(proc.pid)
    before = mon.rss()
    with mon:
        send()
        time.sleep(5.0)
    return before, mon.peak, mon.rss()


def measure(code: Path) -> dict:
    from services.simulator.scenario import Scenario

    out = {}
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    with tempfile.TemporaryDirectory(prefix="bench-oversized-") as tmpd, \
            zenoh.open(build_config("router", listen=[endpoint])), \
            zenoh.open(build_config("client", connect=[endpoint])) as s:
        tmp = Path(tmpd)
        g = _start(code, "grounding", endpoint, tmp, s)
        p = _start(code, "perception", endpoint, tmp, s)
        block = zenoh.CongestionControl.BLOCK
        try:
            time.sleep(2.0)
            percepts = ["shape:1"] * 1_000_000
            for rep in (1, 2):  # twice: bounded means the second batch adds little or nothing
                # new situations each time, which no utterance ever joins
                clusters = [packb({"situation": f"big-{rep}-{i}", "revision": 20 * rep + i, "percepts": percepts})
                            for i in range(20)]
                out[f"grounding: 20 percepts/clusters of 1M percepts (#{rep})"] = batch(
                    g, lambda: [s.put(K.clusters, c, congestion_control=block) for c in clusters])
            del clusters
            text = "word " * 200_000
            for rep in (1, 2):
                out[f"grounding: 200 utterances of 1 MB (#{rep})"] = batch(
                    g, lambda: [s.put(K.utterance, packb({"situation": f"u-{rep}-{i}", "text": text}),
                                      congestion_control=block) for i in range(200)])
            rng = np.random.default_rng(0)
            huge = encode(PointCloud("huge", rng.uniform(-2, 2, (4_370_000, 3)).astype(np.float32), width=4_370_000))
            real = encode(Scenario(0)[0].cloud_message())
            seen: dict[str, float] = {}
            sub = s.declare_subscriber(K.object_features, lambda smp: seen.setdefault(
                "real" if b"sim0-000" in smp.payload.to_bytes() else "huge", time.monotonic()))
            t0 = [0.0]

            def send_cloud():
                t0[0] = time.monotonic()
                s.put(K.cloud, huge, congestion_control=block)
                s.put(K.cloud, real, congestion_control=block)
                deadline = time.monotonic() + 300
                while "real" not in seen and time.monotonic() < deadline:
                    time.sleep(0.05)

            out["perception: a 50 MB cloud, then a real one"] = batch(p, send_cloud)
            sub.undeclare()
            out["perception: s from the 50 MB cloud's put to the real situation's features"] = (
                seen["real"] - t0[0] if "real" in seen else None)
        finally:
            for proc in (g, p):
                proc.terminate()
                proc.wait(30)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.split("\n\n")[0])
    ap.add_argument("--code", action="append", type=Path, default=None, metavar="DIR",
                    help="code tree(s) to run the services from (when not given: this checkout)")
    args = ap.parse_args()
    for code in args.code or [REPO]:
        print(f"== {code}")
        for what, v in measure(code.resolve()).items():
            if isinstance(v, tuple):
                print(f"  {what:<52} RSS before {v[0]:7.0f} MB  peak {v[1]:7.0f} MB  after {v[2]:7.0f} MB")
            else:
                print(f"  {what:<52} {'n/a' if v is None else f'{v:.1f} s'}")


if __name__ == "__main__":
    main()
