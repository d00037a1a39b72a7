"""How long the clustering worker stalls when a refit is sent to the refit process, by store size.

The worker stores one percept per situation and, when the store has grown by ``refit_growth``,
sends a refit of the store to the refit process (:class:`services.clustering.refit.BackgroundRefit`).
Two ways of sending, side by side in one run on the same store:

* ``whole store``: the first ``n`` rows go with the refit (``mirror=None``): the pool's feeder
  thread pickles all of them under the GIL the worker needs;
* ``mirror``: the rows went to the refit process in batches of ``MIRROR_BATCH`` as they were
  stored (:class:`~services.clustering.refit.StoreMirror`), and the refit carries only the rows not
  sent yet.

A worker thread stands in for the service's: each step stores a row of ``--dim`` floats and does
about ``--work`` ms of numpy and Python work; the refit is sent at a step, and the steps of the
``--window`` seconds after it are timed (wall clock). The refit itself is a no-op in the refit
process (``np.shape`` of the rows), so what is measured is the sending alone. Prints per size the
median step, the longest step after the submission and the time lost over the window (sum of the
steps' excess over the median), for each way, and the ratio of the longest steps.

    .venv/bin/python benchmarks/bench_refit_submission.py [--sizes 10000 50000 100000] [--dim 308] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from common.runtime import HelpFormatter
from services.clustering import refit


def step(rng: np.random.Generator, work: float) -> None:
    """About ``work`` ms of the worker's kind of load: small numpy calls between Python lines."""
    t_end = time.perf_counter() + work / 1e3
    a = rng.random(64)
    while time.perf_counter() < t_end:
        a = np.sort(a * 1.0001)
        _ = sum(float(v) for v in a[:8])


def run_once(n: int, dim: int, use_mirror: bool, work: float, window: float, rng) -> tuple[float, float, float]:
    """(median step ms, longest step after the submission ms, ms lost over the window)."""
    store = np.empty((2 * n + 10_000, dim), dtype=np.float32)
    store[:n] = rng.random((n, dim), dtype=np.float32)
    size = n
    mirror = refit.StoreMirror() if use_mirror else None
    if mirror is not None:
        mirror.sync(store[:size])
        refit.refit_pool().submit(len, b"").result(120)  # the batches are in the refit process

    def situation() -> float:
        """One worker step: a row stored (and sent on, with the mirror), the work; its seconds."""
        nonlocal size
        t0 = time.perf_counter()
        store[size] = rng.random(dim, dtype=np.float32)
        size += 1
        if mirror is not None:
            mirror.sync(store[:size])
        step(rng, work)
        return time.perf_counter() - t0

    before = [situation() for _ in range(200)]
    pending = refit.BackgroundRefit(np.shape, lambda: store[:size], size, size + 10**6, mirror=mirror)
    after = []
    t_window = time.perf_counter() + window
    while time.perf_counter() < t_window:
        after.append(situation())
    pending._future.result(120)
    if mirror is not None:
        mirror.drop()
    med = float(np.median(before)) * 1e3
    after_ms = np.array(after) * 1e3
    return med, float(after_ms.max()), float(np.clip(after_ms - med, 0, None).sum())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10000, 50000, 100000], help="stored percepts")
    p.add_argument("--dim", type=int, default=308, help="floats per percept (308: a VFH)")
    p.add_argument("--repeats", type=int, default=3, help="submissions per size and way (alternating)")
    p.add_argument("--work", type=float, default=1.0, metavar="MS", help="the worker's work per step")
    p.add_argument("--window", type=float, default=1.0, metavar="S", help="seconds timed after the submission")
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    refit.start_pool()
    print(f"load average before: {os.getloadavg()[0]:.2f}; dim {args.dim}, {args.work} ms of work per step, "
          f"median of {args.repeats} submissions per way")
    print(f"{'stored':>8} {'way':>12} {'step ms':>8} {'longest ms':>11} {'lost ms':>8}")
    for n in args.sizes:
        got: dict[bool, list] = {False: [], True: []}
        for _ in range(args.repeats):
            for use_mirror in (False, True):
                got[use_mirror].append(run_once(n, args.dim, use_mirror, args.work, args.window, rng))
        for use_mirror in (False, True):
            med, longest, lost = np.median(np.array(got[use_mirror]), axis=0)
            print(f"{n:>8} {'mirror' if use_mirror else 'whole store':>12} {med:>8.2f} {longest:>11.1f} {lost:>8.1f}")
        ratio = np.median([g[1] for g in got[False]]) / np.median([g[1] for g in got[True]])
        print(f"{'':>8} {'whole/mirror':>12} {'':>8} {ratio:>10.1f}x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    refit.shutdown_pool()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
