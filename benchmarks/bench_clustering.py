"""Time per situation of the clustering core at 1k, 10k and 100k stored percepts.

Two strategies on the same stored percepts (see ``services/clustering/modality.py``):

* ``full``: what the paper does — every situation refits the embedding, re-chooses eps and
  min_samples and reruns scikit-learn's DBSCAN over everything, all three modalities;
* ``incremental`` (the default): the embedding and parameters are cached and refitted when the
  store has grown by 25 %; in between each new percept goes through the incremental DBSCAN.
  The refit itself is timed separately and reported amortized over the situations it serves.

The stored percepts are synthetic (no renderer could make 100k): per modality ``n / 100`` classes
(a robot that has met many objects), shape = 308-bin and colour = 28-bin histograms drawn from a
Dirichlet around a per-class histogram, action = 30 values around a per-class vector with
Gaussian noise. One object and one action per situation, so ``n`` stored percepts per modality.

    .venv/bin/python benchmarks/bench_clustering.py [--sizes 1000 10000 100000] [--situations 30]
    .venv/bin/python benchmarks/bench_clustering.py --ari 20000 [--ari-every 500] [--sized] [--full-below N]

    .venv/bin/python benchmarks/bench_clustering.py --full-curve 300

``--full-curve N``: the CPU per situation of the core's full refit (every situation below 300 stored
percepts, the paper's procedure) in blocks of 25 situations. ``--ari N`` instead feeds ``N`` situations of separated percepts (``experiments.synthetic``: five
shapes, colours and actions) one at a time, as a robot would, and prints the ARI per modality,
the number of clusters, the model's size and the ms per situation (median, max) every
``--ari-every`` situations, with the CPU time of the feeding thread (the service's worker): the
clusters must not change with the size of the store.

Prints, per size: median ms per situation of each strategy and their ratio, the refit time and
its amortized share. ``full`` at 100k is timed on fewer situations (``--full-situations``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sklearn.metrics import adjusted_rand_score

from common.runtime import HelpFormatter
from experiments.synthetic import separated
from services.clustering.engine import MODALITIES, ClusteringEngine, default_configs
from services.clustering.refit import refit_pids, start_pool
from perception_service_timing import _cpu_seconds


def make_data(n: int, rng: np.random.Generator):
    k = max(5, n // 100)
    shape_base = rng.dirichlet(np.full(308, 0.2), size=k)
    color_base = rng.dirichlet(np.full(28, 0.2), size=k)
    act_base = rng.normal(0, 1, (k, 30))
    cls = rng.integers(0, k, (n, 3))
    shapes = np.stack([rng.dirichlet(shape_base[c] * 2000 + 1e-3) for c in cls[:, 0]]).astype(np.float32)
    colors = np.stack([rng.dirichlet(color_base[c] * 2000 + 1e-3) for c in cls[:, 1]]).astype(np.float32)
    actions = (act_base[cls[:, 2]] + rng.normal(0, 0.05, (n, 30))).astype(np.float32)
    return shapes, colors, actions


def filled_engine(strategy: str, shapes, colors, actions, n: int) -> tuple[ClusteringEngine, float]:
    """An engine holding the first n situations, clustered once (as after a restart); returns the refit time."""
    engine = ClusteringEngine(default_configs(strategy=strategy))
    for i in range(n - 1):
        engine.restore_situation(f"s{i}", shapes[i:i + 1], colors[i:i + 1], actions[i:i + 1])
    for m in engine.modalities.values():
        m._force_refit = True
    t0 = time.perf_counter()
    engine.add_situation(f"s{n - 1}", [(shapes[n - 1], colors[n - 1])], actions[n - 1])
    return engine, time.perf_counter() - t0


def time_situations(engine: ClusteringEngine, shapes, colors, actions, start: int, count: int) -> list[float]:
    out = []
    for i in range(start, start + count):
        t0 = time.perf_counter()
        engine.add_situation(f"s{i}", [(shapes[i], colors[i])], actions[i])
        out.append(time.perf_counter() - t0)
    return out


def ari_over_time(n: int, every: int, sized: bool, seed: int, full_below: int | None = None) -> None:
    """ARI per modality every ``every`` situations of separated percepts, fed one at a time
    (``full_below``: the modalities' setting, None for the core's default), and the time per
    situation: wall clock, and the CPU of the calling thread (the service's worker; refits beside it
    run in a child process), which holds on a loaded machine."""
    data = separated(n, seed)
    engine = ClusteringEngine(default_configs() if full_below is None else default_configs(full_below=full_below))
    start_pool()  # as the service does: the first refit does not wait for the refit process to start
    times: list[float] = []
    cpu: list[float] = []
    print(f"{'situations':>10} " + " ".join(f"{m + ' ARI':>10} {'k':>3}" for m in MODALITIES)
          + f" {'model':>6} {'ms med':>7} {'ms max':>8} {'cpu med':>8} {'cpu p99':>8} {'cpu max':>8}")
    process0 = time.process_time()
    for i in range(n):
        t0, c0 = time.perf_counter(), time.thread_time()
        engine.add_situation(f"s{i}", data.objects(i, sized), data.actions[i])
        cpu.append(time.thread_time() - c0)
        times.append(time.perf_counter() - t0)
        if (i + 1) % every == 0:
            cells = []
            for j, m in enumerate(MODALITIES):
                labels = engine.labels(m)
                noise = labels < 0
                labels[noise] = -1 - np.arange(noise.sum())  # noise never counts as agreement
                cells.append(f"{adjusted_rand_score(data.truth[:i + 1, j], labels):>10.3f} "
                             f"{len(set(engine.labels(m).tolist()) - {-1}):>3}")
            block = np.array(times[-every:]) * 1e3
            cblock = np.array(cpu[-every:]) * 1e3
            model = engine.modalities["action"]._model.dbscan.n
            print(f"{i + 1:>10} " + " ".join(cells) + f" {model:>6} {np.median(block):>7.1f} {block.max():>8.1f}"
                  f" {np.median(cblock):>8.2f} {np.percentile(cblock, 99):>8.1f} {cblock.max():>8.1f}", flush=True)
    c = np.array(cpu) * 1e3
    refits = sum(_cpu_seconds(pid) or 0.0 for pid in refit_pids())
    print(f"worker CPU per situation: median {np.median(c):.2f} ms, p99 {np.percentile(c, 99):.1f} ms, "
          f"max {c.max():.1f} ms, {int((c > 20).sum())} of {n} over 20 ms; the process's CPU "
          f"{(time.process_time() - process0) / n * 1e3:.2f} ms per situation, the refit process's "
          f"{refits / n * 1e3:.2f} ms", flush=True)


def full_curve(n: int, seed: int, block: int = 25) -> None:
    """CPU per situation of the full refit (the core's defaults: every situation below
    ``full_below`` = 300 is one) by stored percepts, separated percepts with their size."""
    data = separated(n, seed)
    engine = ClusteringEngine()
    cpu = []
    for i in range(n):
        t0 = time.process_time()
        engine.add_situation(f"s{i}", data.objects(i, True), data.actions[i])
        cpu.append(time.process_time() - t0)
    cpu = np.array(cpu) * 1e3
    print(f"{'stored':>9} {'cpu ms median':>14} {'max':>7}")
    for lo in range(0, n, block):
        print(f"{lo:>4}-{lo + block:<4} {np.median(cpu[lo:lo + block]):>14.1f} {cpu[lo:lo + block].max():>7.1f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000], help="stored percepts per modality")
    parser.add_argument("--situations", type=int, default=30, help="timed situations per size (incremental)")
    parser.add_argument("--full-situations", type=int, default=None,
                        help="timed situations per size for the full strategy (when not given: 30 up to 10k, 3 above)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic data")
    parser.add_argument("--ari", type=int, default=None, metavar="N",
                        help="instead: ARI per modality while N situations of separated percepts arrive")
    parser.add_argument("--ari-every", type=int, default=500, metavar="K", help="with --ari: the ARI every K situations")
    parser.add_argument("--sized", action="store_true", help="--ari: objects carry their size (shape = VFH + size)")
    parser.add_argument("--full-below", type=int, default=None, metavar="N",
                        help="--ari: full refits below N stored percepts (unset: the core's 300; the "
                             "service's is services.clustering.node.SERVICE_FULL_BELOW)")
    parser.add_argument("--full-curve", type=int, default=None, metavar="N",
                        help="instead: CPU per situation of the full refit for the first N situations")
    args = parser.parse_args(argv)
    if args.full_curve:
        full_curve(args.full_curve, args.seed)
        return 0
    if args.ari:
        ari_over_time(args.ari, args.ari_every, args.sized, args.seed, args.full_below)
        return 0
    rng = np.random.default_rng(args.seed)
    print(f"{'stored':>8} {'full ms':>10} {'incr. ms':>10} {'ratio':>7} {'incr. p90':>10} "
          f"{'refit s':>8} {'refit/situation ms':>19}")
    for n in args.sizes:
        count = args.situations
        full_count = args.full_situations or (count if n <= 10_000 else 3)
        shapes, colors, actions = make_data(n + max(count, full_count), rng)
        inc, refit = filled_engine("incremental", shapes, colors, actions, n)
        inc_t = time_situations(inc, shapes, colors, actions, n, count)
        full, _ = filled_engine("full", shapes, colors, actions, n)
        full_t = time_situations(full, shapes, colors, actions, n, full_count)
        if n < default_configs()["shape"].full_below:
            note = " (below full_below: both strategies refit every situation)"
        else:
            note = ""
        # A refit happens when the store grows by refit_growth: amortized over 0.25 n situations.
        amortized = refit / (default_configs()["shape"].refit_growth * n)
        print(f"{n:>8} {np.median(full_t) * 1e3:>10.1f} {np.median(inc_t) * 1e3:>10.1f} "
              f"{np.median(full_t) / np.median(inc_t):>7.1f} {np.percentile(inc_t, 90) * 1e3:>10.1f} "
              f"{refit:>8.2f} {amortized * 1e3:>19.2f}{note}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
