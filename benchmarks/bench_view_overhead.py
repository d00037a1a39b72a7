"""What an attached ``groundling view`` costs the stack: the CPU time the perception and
clustering service processes spend per situation, with no view and with ``groundling view
--save`` connected to the same router (as a separate process, as a user runs it).

    .venv/bin/python benchmarks/bench_view_overhead.py [--blocks 4] [--conditions off view raw]
        [--stages perception clustering] [--scenes 0 4 8 ...] [--rounds 1] [--situations 1000]
        [--rate 50] [--window 100] [--busy 1.0]

Conditions: ``off`` no view; ``view`` ``groundling view --save FILE`` (it segments each cloud in
its own process); ``raw`` the same with ``--no-segments``; ``sub`` a bare Zenoh client subscribed
to the view's keys (the view's place on the router, nothing done with the messages); ``busy`` no
view, a process spending ``--busy`` of a core (a CPU load in place of a viewer). Each block runs
every condition once, the order rotated block by block (off view raw, view raw off, ...), so that
all conditions see about the same machine load.

Perception: ``perception_service_timing.bench_service`` (``bench_perception.py``'s through-the-service run:
cold mOSD frames put on ``robot/cloud`` to their ``features/object``, one fresh service per
block): per frame, the user + system CPU time of the service process (every thread, /proc) from
the put to the arrival of the features. Clustering: ``benchmarks/bench_clustering_service.py``'s
steady-rate run (:func:`run`: ``features/*`` put at ``--rate`` per second to their
``percepts/clusters``): the service's CPU time read from /proc at the first ``features/object``
and at every ``percepts/clusters`` (a 10 ms clock tick), per situation over windows of
``--window`` situations; its CPU per situation by thread (Zenoh's named threads apart from
CPython's), and how many situations each of its runs clustered together (from its situations
log: a service that is behind clusters what queued up in one run). Wall latency (put to answer)
is printed too, with the load average; the view's own CPU time is read before it is stopped.

Prints per condition the median CPU time per situation, its ratio to ``off`` with a 95 %
bootstrap interval (resampling frames, or clustering windows, within each condition), and the
per-block ratios (each block's median against the same block's ``off``); for clustering, the
situations per run and their rank correlation with the CPU per situation over every block.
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
import perception_service_timing  # noqa: E402
from service_cpu import ClusteringCpu, clustering_runs, cpu_seconds  # noqa: E402

from common.keys import Keys  # noqa: E402
from common.runtime import HelpFormatter  # noqa: E402
from common.zenoh_config import build_config  # noqa: E402

CONDITIONS = {"off": None, "view": [], "raw": ["--no-segments"], "sub": "sub", "busy": "busy"}
# A client that only subscribes to the view's keys (each payload copied out, nothing done with
# it): the view's place on the router without Rerun or a perception run.
_SUBSCRIBER = """import signal, sys, threading
import zenoh
from common.keys import Keys
from common.zenoh_config import build_config
keys = Keys(sys.argv[2] or None)
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *_: stop.set())
with zenoh.open(build_config("client", connect=[sys.argv[1]])) as session:
    subs = [session.declare_subscriber(k, lambda s: s.payload.to_bytes()) for k in
            (keys.cloud, keys.joints, keys.utterance, keys.object_features, keys.clusters, keys.updates)]
    stop.wait()
"""
# A process that only spends CPU, ``duty`` of every 50 ms: a load in place of a viewer.
_SPIN = """import sys, time
duty = float(sys.argv[1])
while True:
    t = time.perf_counter()
    while time.perf_counter() - t < 0.05 * duty:
        pass
    time.sleep(0.05 * (1 - duty))
"""


@contextlib.contextmanager
def attached_view(endpoint: str, namespace: str | None, rrd: Path, flags: list[str], record: dict):
    """``groundling view --save rrd [flags]`` on ``endpoint`` until the block ends (``flags`` "sub":
    a bare subscriber to the view's keys instead); ready once it subscribes to
    ``grounding/updates`` (no service of these benchmarks does). ``record`` gets the view's CPU
    time (s) and the size of its recording (bytes)."""
    if flags == "sub":
        cmd = [sys.executable, "-c", _SUBSCRIBER, endpoint, namespace or ""]
    else:
        cmd = [sys.executable, "-m", "deploy.cli", "view", "--save", str(rrd), "--connect", endpoint, *flags]
        if namespace:
            cmd += ["--namespace", namespace]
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
        ready = cpu_seconds(proc.pid)
        yield proc
    finally:
        done = cpu_seconds(proc.pid)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()
        record["view_cpu"] = (done - ready) if done is not None and ready is not None else float("nan")
        record["rrd_bytes"] = rrd.stat().st_size if rrd.exists() else 0


@contextlib.contextmanager
def cpu_load(duty: float, record: dict):
    """A process spending ``duty`` of a core (busy ``duty`` of every 50 ms) until the block ends,
    instead of a viewer; ``record`` gets its CPU time (s) as ``view_cpu``."""
    proc = subprocess.Popen([sys.executable, "-c", _SPIN, str(duty)])
    try:
        ready = cpu_seconds(proc.pid) or 0.0
        yield proc
    finally:
        done = cpu_seconds(proc.pid)
        proc.kill()
        proc.wait(10)
        record["view_cpu"] = (done - ready) if done is not None else float("nan")
        record["rrd_bytes"] = 0


def bootstrap_ratio(on: np.ndarray, off: np.ndarray, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % interval of median(on) / median(off), resampling each condition with replacement."""
    rng = np.random.default_rng(seed)
    r = [np.median(rng.choice(on, len(on))) / np.median(rng.choice(off, len(off))) for _ in range(n)]
    return float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))


def summary(name: str, unit: float, blocks: list[dict[str, np.ndarray]], conditions: list[str]) -> dict:
    """Median per condition (in 1/unit s), ratio to ``off`` with a bootstrap interval, per-block ratios."""
    blocks = [{c: v[~np.isnan(v)] for c, v in b.items()} for b in blocks]
    blocks = [b for b in blocks if all(len(b[c]) for c in conditions)]  # a block without a reading is left out
    if not blocks:
        return {}
    pooled = {c: np.concatenate([b[c] for b in blocks]) for c in conditions}
    out = {}
    for c in conditions:
        fig = {"median": float(np.median(pooled[c]) / unit), "n": int(len(pooled[c])),
               "blocks": [float(np.median(b[c]) / unit) for b in blocks]}
        if c != "off" and "off" in conditions:
            fig["ratio"] = float(np.median(pooled[c]) / np.median(pooled["off"]))
            fig["ci95"] = bootstrap_ratio(pooled[c], pooled["off"])
            fig["block_ratios"] = [float(np.median(b[c]) / np.median(b["off"])) for b in blocks]
        out[c] = fig
    return out


def print_table(title: str, unit: str, figs: dict) -> None:
    print(f"\n{title}")
    print(f"{'condition':>10} {'median ' + unit:>12} {'n':>6} {'ratio':>7} {'95% CI':>15}  per block / per-block ratio")
    for c, f in figs.items():
        blocks = " ".join(f"{v:.1f}" for v in f["blocks"])
        if "ratio" in f:
            br = " ".join(f"{v:.2f}" for v in f["block_ratios"])
            print(f"{c:>10} {f['median']:>12.2f} {f['n']:>6} {f['ratio']:>7.3f} "
                  f"{f['ci95'][0]:>7.3f}-{f['ci95'][1]:<7.3f}  {blocks} / {br}")
        else:
            print(f"{c:>10} {f['median']:>12.2f} {f['n']:>6} {'':>7} {'':>15}  {blocks}")


def figures(blocks: dict[str, list], conds: list[str]) -> dict:
    """The four tables from per-block arrays (``pc``/``pw`` perception CPU/wall, ``cc``/``cw``
    clustering CPU/wall, in s)."""
    return {"perception_cpu_ms_per_frame": summary("", 1e-3, blocks["pc"], conds),
            "perception_wall_ms": summary("", 1e-3, blocks["pw"], conds),
            "clustering_cpu_ms_per_situation": summary("", 1e-3, blocks["cc"], conds),
            "clustering_wall_ms": summary("", 1e-3, blocks["cw"], conds)}


def print_figures(figs: dict, window: int) -> None:
    print_table("perception service, CPU time per cold frame", "ms", figs["perception_cpu_ms_per_frame"])
    print_table(f"clustering service, CPU time per situation (windows of {window})", "ms",
                figs["clustering_cpu_ms_per_situation"])
    print_table("perception, wall latency put -> features/object", "ms", figs["perception_wall_ms"])
    print_table("clustering, wall latency put -> percepts/clusters", "ms", figs["clustering_wall_ms"])


def print_threads(blocks: list[dict[str, dict[str, float]]], conds: list[str]) -> None:
    """The clustering service's CPU per situation by thread group: per condition the median over
    blocks (ms), the groups ordered by their share under ``off``."""
    blocks = [b for b in blocks if all(b.get(c) for c in conds)]
    if not blocks:
        return
    groups = sorted({g for b in blocks for c in conds for g in b[c]},
                    key=lambda g: -np.median([b[conds[0]].get(g, 0.0) for b in blocks]))
    print(f"\nclustering service, CPU per situation by thread (ms, median of {len(blocks)} blocks)")
    print(f"{'thread':>16} " + " ".join(f"{c:>8}" for c in conds))
    for g in groups:
        med = [np.median([b[c].get(g, 0.0) for b in blocks]) * 1e3 for c in conds]
        if max(med) >= 0.05:
            print(f"{g:>16} " + " ".join(f"{m:>8.2f}" for m in med))


def print_runs(blocks: list[dict], conds: list[str]) -> None:
    """Situations per clustering run per condition, and how each (block, condition)'s CPU per
    situation goes with its situations per run and its wall latency (Spearman's rank correlation
    over every block and condition: a service that is further behind clusters more situations in
    one run)."""
    from scipy.stats import spearmanr

    rows = [(np.median(b["cc"][c]), b["cr"][c], np.median(b["cw"][c]), c) for b in blocks for c in conds
            if c in b.get("cr", {}) and len(b["cc"][c]) and len(b["cw"][c]) and not np.isnan(b["cc"][c]).all()]
    if len(rows) < 3:
        return
    print("\nclustering, situations per run (median over blocks): "
          + ", ".join(f"{c} {np.median([r[1] for r in rows if r[3] == c]):.2f}" for c in conds))
    cpu, per_run, wall = (np.array([r[i] for r in rows]) for i in range(3))
    rho_run, p_run = spearmanr(cpu, per_run)
    rho_wall, p_wall = spearmanr(cpu, wall)
    print(f"CPU per situation against situations per run over {len(rows)} (block, condition) pairs: "
          f"Spearman {rho_run:.2f} (p {p_run:.3f}); against wall latency {rho_wall:.2f} (p {p_wall:.3f})")
    for cpu_ms, run, lat, c in sorted(rows, key=lambda r: r[1]):
        print(f"  {c:>5}: {run:.2f} situations per run, wall {lat * 1e3:.0f} ms, CPU {cpu_ms * 1e3:.2f} ms/situation")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    p.add_argument("--blocks", type=int, default=4, help="blocks; each runs every condition once")
    p.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=["off", "view", "raw"],
                   help="off: no view; view: groundling view --save; raw: the same with --no-segments; "
                        "sub: a bare Zenoh subscriber to the view's keys; busy: no view, a process spending --busy "
                        "of a core")
    p.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)), help="mOSD learn scenes")
    p.add_argument("--rounds", type=int, default=1, help="cold frames of each scene per perception block")
    p.add_argument("--situations", type=int, default=1000, help="situations per clustering block")
    p.add_argument("--rate", type=float, default=50.0, help="clustering: situations per second")
    p.add_argument("--window", type=int, default=100, help="clustering: situations per CPU reading")
    p.add_argument("--drain", type=float, default=600.0,
                   help="clustering: seconds to wait for the last answers (a starved service takes minutes)")
    p.add_argument("--busy", type=float, default=1.0,
                   help="condition busy: the share of a core its process spends (0-1), in place of a viewer")
    p.add_argument("--stages", nargs="+", choices=["perception", "clustering"], default=["perception", "clustering"],
                   help="which services' benchmarks the blocks run")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--summary", type=Path, default=None, metavar="FILE.blocks.json",
                   help="print the tables of the blocks a run wrote (--json) and measure nothing")
    args = p.parse_args(argv)
    conds = args.conditions
    if args.summary:
        blocks = json.loads(args.summary.read_text())
        figs = figures({k: [{c: np.array(v) for c, v in b[k].items()} for b in blocks] for k in ("pc", "pw", "cc", "cw")},
                       [c for c in conds if c in blocks[0]["pc"]])
        print(f"{len(blocks)} blocks from {args.summary}")
        print_figures(figs, args.window)
        if "ct" in blocks[0]:
            print_threads([b["ct"] for b in blocks], [c for c in conds if c in blocks[0]["ct"]])
        if "cr" in blocks[0]:
            print_runs([{k: ({c: np.array(v) for c, v in b[k].items()} if k in ("cc", "cw") else b[k]) for k in b}
                        for b in blocks], [c for c in conds if c in blocks[0]["cr"]])
        return 0
    load = [os.getloadavg()[0]]
    done_blocks: list[dict] = []
    views: dict[str, list] = {c: [] for c in conds}
    lost = {c: 0 for c in conds}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for b in range(args.blocks):
            order = conds[b % len(conds):] + conds[:b % len(conds)]
            blk = {k: {} for k in ("pc", "pw", "cc", "cw", "ct", "cr")}
            for cond in order:
                label = f"{cond}{b}"

                def view(ns, what, record):
                    if CONDITIONS[cond] is None:
                        return None
                    if CONDITIONS[cond] == "busy":
                        return lambda endpoint: cpu_load(args.busy, record)
                    return lambda endpoint: attached_view(endpoint, ns, tmp / f"{what}-{label}.rrd",
                                                          CONDITIONS[cond], record)

                rec_p, rec_c = {}, {}
                got = {"cpu": [], "latency": []}
                if "perception" in args.stages:
                    got = perception_service_timing.bench_service(args.scenes, args.rounds, {label: REPO}, tmp,
                                                                  timeout=240,
                                                                  attach=view(label, "perception", rec_p))[label]
                    if len(got["cpu"]) != len(got["latency"]):
                        raise RuntimeError("the perception service's CPU time could not be read from /proc")
                blk["pc"][cond], blk["pw"][cond] = np.array(got["cpu"]), np.array(got["latency"])
                if "clustering" not in args.stages:
                    blk["cc"][cond], blk["cw"][cond] = np.array([]), np.array([])
                    views[cond].append({"perception": rec_p, "clustering": {}})
                    load.append(os.getloadavg()[0])
                    print(f"block {b} {cond:>4}: perception CPU {np.median(got['cpu']) * 1e3:.0f} ms/frame "
                          f"(wall {np.median(got['latency']) * 1e3:.0f} ms); load {load[-1]:.1f}"
                          + (f"; the view's CPU {rec_p['view_cpu']:.1f} s" if rec_p else ""), flush=True)
                    continue

                def attach(endpoint, rec_c=rec_c, label=label):
                    stack = contextlib.ExitStack()
                    v = view(None, "clustering", rec_c)
                    if v is not None:
                        stack.enter_context(v(endpoint))
                    rec_c["cpu"] = stack.enter_context(ClusteringCpu(endpoint).attached())
                    return stack

                for attempt in range(3):
                    state = tmp / f"state-{label}-{attempt}"
                    try:
                        latency, n_lost = bench_clustering_service.run(REPO, args.situations, args.rate, state,
                                                                       args.drain, attach=attach)
                        break
                    except RuntimeError as exc:  # a service starved of CPU past its start timeout
                        if attempt == 2:
                            raise
                        print(f"block {b} {cond}: {exc}; again", flush=True)
                cpu = rec_c["cpu"].per_situation(args.window)
                if len(cpu) == 0:
                    print(f"block {b} {cond}: no CPU reading of the clustering service ({rec_c['cpu'].diagnosis()})",
                          flush=True)
                    cpu = np.array([np.nan])
                blk["cc"][cond], blk["cw"][cond] = cpu, latency[~np.isnan(latency)]
                blk["ct"][cond] = rec_c["cpu"].threads_per_situation()
                n_logged, n_runs = clustering_runs(state)
                blk["cr"][cond] = n_logged / max(n_runs, 1)
                lost[cond] += n_lost
                views[cond].append({"perception": rec_p, "clustering": {k: v for k, v in rec_c.items() if k != "cpu"}})
                load.append(os.getloadavg()[0])
                by_cpu = sorted(blk["ct"][cond].items(), key=lambda kv: -kv[1])
                threads = " ".join(f"{k} {v * 1e3:.2f}" for k, v in by_cpu if v >= 5e-5)
                print(f"block {b} {cond:>4}: perception CPU {np.median(got['cpu'] or [np.nan]) * 1e3:.0f} ms/frame "
                      f"(wall {np.median(got['latency'] or [np.nan]) * 1e3:.0f} ms), clustering CPU "
                      f"{np.median(cpu) * 1e3:.2f} ms/situation (wall {np.nanmedian(latency) * 1e3:.0f} ms, "
                      f"{n_lost} lost; {blk['cr'][cond]:.2f} situations per run; by thread, ms/situation: {threads}); "
                      f"load {load[-1]:.1f}"
                      + (f"; the view's CPU {rec_p.get('view_cpu', 0.0):.1f} + {rec_c['view_cpu']:.1f} s"
                         if rec_c.get("view_cpu") is not None else ""), flush=True)
            done_blocks.append(blk)
            if args.json:  # every block as it ends, so that a run cut short keeps what it measured
                args.json.with_suffix(".blocks.json").write_text(json.dumps(
                    [{k: {c: (v if k in ("ct", "cr") else v.tolist()) for c, v in d.items()} for k, d in blk_.items()}
                     for blk_ in done_blocks]))
    figs = figures({k: [blk[k] for blk in done_blocks] for k in ("pc", "pw", "cc", "cw")}, conds)
    print(f"\n{args.blocks} blocks, conditions {' '.join(conds)} in rotated turns; load average (1 min) "
          f"{min(load):.1f}-{max(load):.1f} (median {np.median(load):.1f}); "
          f"{len(args.scenes) * args.rounds} cold frames and {args.situations} situations at {args.rate:g}/s per block")
    print_figures(figs, args.window)
    if "clustering" in args.stages:
        print_threads([blk["ct"] for blk in done_blocks], conds)
        print_runs(done_blocks, conds)
        print(f"\nlost clustering answers: {lost}")
    for c in conds:
        if CONDITIONS[c] is not None and "perception" in args.stages:
            vc = [v["perception"]["view_cpu"] for v in views[c]]
            mb = [v["perception"]["rrd_bytes"] / 1e6 for v in views[c]]
            print(f"the view ({c}): CPU {np.median(vc):.1f} s per perception block (median), "
                  f"recordings {np.median(mb):.1f} MB per perception block")
    if args.json:
        args.json.write_text(json.dumps({"figures": figs, "lost": lost, "load": load, "views": views,
                                         "args": {k: str(v) for k, v in vars(args).items()}}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
