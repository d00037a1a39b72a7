"""Many robots, one workstation: simulated robots feeding one clustering and one grounding service.

Each robot has its own namespace (``robot00`` ... ``robotNN``) and plays the paper's scenario of its
own seed (its own order and choice of synonyms) at the features level: per situation it publishes
``features/object``, ``features/action`` and ``robot/utterance`` under its namespace, then waits until
its own ``grounding/updates`` count says the situation was learned (as the demo's driver does; after
``timeout`` seconds it publishes the situation again). All robots play at once, each from its own
Zenoh session. Every robot names its situations ``sit-000`` ... so that the services must keep
them apart by namespace.

The features are the perfect-percept path at the features level
(:mod:`experiments.fleet_situations`).

    python -m experiments.fleet [--robots 20] [--situations 125] [--out DIR] [--json]

Starts an in-process Zenoh router on loopback, ``python -m services.clustering --namespaces '*'``
and ``python -m services.grounding --namespaces '*'`` as their own processes, plays, then checks
that nothing was lost (every situation clustered and grounded once, per robot and pooled) and prints
what it cost: latency per situation, the clustering time per situation, bytes per situation on the
wire and on disk, and the correct mappings of the pooled lexicon against each robot's own.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from common.delivery import declare_publisher
from common.keys import Keys
from common.messages import PerceptClusters, decode
from common.runtime import HelpFormatter
from common.zenoh_config import build_config
from experiments.fleet_situations import RobotSituation, fleet_situations, vocabulary_concepts
from experiments.scoring import majority_concepts, score_mappings

REPO = Path(__file__).resolve().parents[1]


@dataclass
class RobotReport:
    namespace: str
    latencies: list[float] = field(default_factory=list)
    republished: int = 0
    count: int = 0


class Robot:
    """One simulated robot: its session, its publishers, its own grounding count.

    Parameters
    ----------
    endpoint : str
        The workstation router.
    situations : list of RobotSituation
    timeout : float
        Seconds to wait for a situation to be learned before publishing it again.
    """

    def __init__(self, endpoint: str, situations: list[RobotSituation], timeout: float = 30.0):
        self.situations = situations
        self.timeout = timeout
        ns = situations[0].namespace
        self.keys = Keys(ns)
        self.report = RobotReport(ns)
        self.session = zenoh.open(build_config("client", connect=[endpoint]))
        self._pubs = [declare_publisher(self.session, k)
                      for k in (self.keys.object_features, self.keys.action_features, self.keys.utterance)]
        self._cond = threading.Condition()
        self._sub = self.session.declare_subscriber(self.keys.updates, self._on_update)

    def _on_update(self, sample: zenoh.Sample) -> None:
        n = int(msgpack.unpackb(sample.payload.to_bytes())["situations"])
        with self._cond:
            self.report.count = max(self.report.count, n)
            self._cond.notify_all()

    def _publish(self, s: RobotSituation) -> None:
        for pub, payload in zip(self._pubs, (s.objects, s.action, s.utterance)):
            pub.put(payload)

    def play(self) -> RobotReport:
        """Play every situation, each until it is learned; returns the report."""
        for i, s in enumerate(self.situations):
            t0 = time.perf_counter()
            self._publish(s)
            with self._cond:
                while self.report.count < i + 1:
                    if not self._cond.wait(self.timeout) and self.report.count < i + 1:
                        self.report.republished += 1
                        self._publish(s)
            self.report.latencies.append(time.perf_counter() - t0)
        return self.report

    def close(self) -> None:
        self._sub.undeclare()
        for p in self._pubs:
            p.undeclare()
        self.session.close()


class Tap:
    """Counts what the workstation publishes: clusters per namespace, updates, their bytes."""

    def __init__(self, session: zenoh.Session):
        self.clusters_bytes = 0
        self.updates_bytes = {"pooled": 0, "own": 0}
        self.percepts: dict[tuple[str, str], list[str]] = {}
        self.clustered: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber("*/percepts/clusters", self._on_clusters),
                      session.declare_subscriber("grounding/updates", lambda s: self._on_update("pooled", s)),
                      session.declare_subscriber("*/grounding/updates", lambda s: self._on_update("own", s))]

    def _on_clusters(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        m = decode(PerceptClusters, raw)
        ns = str(sample.key_expr)[:-len("/percepts/clusters")]
        with self._lock:
            self.clusters_bytes += len(raw)
            self.clustered.add((ns, m.situation))
            for sid, p in m.relabeled.items():
                self.percepts[(ns, sid)] = p
            self.percepts[(ns, m.situation)] = m.percepts

    def _on_update(self, which: str, sample: zenoh.Sample) -> None:
        with self._lock:
            self.updates_bytes[which] += len(sample.payload.to_bytes())

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def play_fleet(endpoint: str, fleet: dict[str, list[RobotSituation]], timeout: float = 30.0) -> dict:
    """Every robot plays at once (one thread and one session each); returns per-robot reports and
    the wall-clock time."""
    robots = [Robot(endpoint, sits, timeout) for sits in fleet.values()]
    try:
        time.sleep(1.0)  # the publishers' and subscribers' declarations reach the router
        reports: dict[str, RobotReport] = {}
        t0 = time.perf_counter()
        threads = [threading.Thread(target=lambda r=r: reports.__setitem__(r.report.namespace, r.play()))
                   for r in robots]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return {"reports": reports, "seconds": time.perf_counter() - t0}
    finally:
        for r in robots:
            r.close()


def get_mappings(session: zenoh.Session, key: str, timeout: float = 10.0) -> dict:
    replies = list(session.get(key, timeout=timeout))
    if len(replies) != 1 or replies[0].ok is None:
        raise RuntimeError(f"{key}: {len(replies)} replies, {replies[0].err.payload.to_bytes() if replies and replies[0].err else ''}")
    return msgpack.unpackb(replies[0].ok.payload.to_bytes())


def learned_lines(grounding_log: str) -> Counter:
    """How often the grounding log says each qualified situation was learned."""
    return Counter(re.findall(r"learned (\S+) \(", grounding_log))


def clustering_ms(clustering_log: str) -> list[float]:
    """Per situation, the clustering worker's time (log, state, recluster, publish), ms."""
    return [float(x) for x in re.findall(r"relabeled, ([0-9.]+) ms\)", clustering_log)]


def directory_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def summarize(fleet: dict[str, list[RobotSituation]], played: dict, tap: Tap, session: zenoh.Session,
              grounding_log: str, clustering_log: str, state: dict[str, Path] | None = None) -> dict:
    """Checks and figures of a fleet run (see the module docstring)."""
    total = sum(len(s) for s in fleet.values())
    pooled = get_mappings(session, "grounding/mappings")
    own = {ns: get_mappings(session, Keys(ns).mappings) for ns in fleet}
    learned = learned_lines(grounding_log)
    truth = {(s.namespace, s.situation): s.truth for sits in fleet.values() for s in sits}
    flat_truth = {f"{ns}:{sid}": t for (ns, sid), t in truth.items()}
    flat_percepts = {f"{ns}:{sid}": p for (ns, sid), p in tap.percepts.items()}
    majority = majority_concepts(flat_percepts, flat_truth)
    lexicon = vocabulary_concepts()
    scores = {ns: score_mappings(m, majority, lexicon) for ns, m in own.items()}
    latencies = [x for r in played["reports"].values() for x in r.latencies]
    ms = clustering_ms(clustering_log)
    sent = sum(len(s.objects) + len(s.action) + len(s.utterance) for sits in fleet.values() for s in sits)
    out = {
        "robots": len(fleet), "situations": total,
        "pooled_situations": pooled["situations"],
        "own_situations": {ns: m["situations"] for ns, m in own.items()},
        "clustered": len(tap.clustered & set(truth)), "clustered_unknown": len(tap.clustered - set(truth)),
        "learned_once": sum(1 for k in flat_truth if learned.get(k) == 1),
        "learned_twice_or_more": sum(1 for k in flat_truth if learned.get(k, 0) > 1),
        "republished": sum(r.republished for r in played["reports"].values()),
        "seconds": played["seconds"], "situations_per_second": total / played["seconds"],
        "latency_ms": {"median": 1e3 * statistics.median(latencies),
                       "p90": 1e3 * float(np.percentile(latencies, 90)), "max": 1e3 * max(latencies)},
        "clustering_ms": {"median": statistics.median(ms), "p99": float(np.percentile(ms, 99)), "max": max(ms)}
        if ms else None,
        "correct_false": {"pooled": score_mappings(pooled, majority, lexicon),
                          "own_median_correct": statistics.median(c for c, _ in scores.values()),
                          "own": scores},
        "wire_bytes_per_situation": {"robot_inputs": sent / total, "clusters": tap.clusters_bytes / total,
                                     "updates_own": tap.updates_bytes["own"] / total,
                                     "updates_pooled": tap.updates_bytes["pooled"] / total},
    }
    if state:
        out["disk_bytes_per_situation"] = {name: directory_bytes(d) / total for name, d in state.items()}
    return out


class ServiceRun:
    """``python -m services.<name>`` with the fleet's options, its output in ``log``."""

    def __init__(self, name: str, endpoint: str, state_dir: Path, log: Path, *extra: str):
        self.name, self.log_path = name, log
        self._log = open(log, "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
        self.proc = subprocess.Popen([sys.executable, "-m", f"services.{name}", "--connect", endpoint,
                                      "--namespaces", "*", "--state-dir", str(state_dir), *extra],
                                     cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT, env=env)

    def wait_ready(self, session: zenoh.Session, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}:\n{self.log()}")
            if any(True for _ in session.liveliness().get(f"services/{self.name}", timeout=1.0)):
                return
            time.sleep(0.2)
        raise RuntimeError(f"{self.name} not ready after {timeout} s:\n{self.log()}")

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()
        return self.proc.returncode


def run(n_robots: int, per_robot: int, seed: int, out: Path, port: int, timeout: float) -> dict:
    """Router, services, the fleet's play, the summary (also written to ``out/fleet.json``)."""
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{port}"
    fleet = fleet_situations(n_robots, per_robot, seed)
    state = {"clustering": out / "state-clustering", "grounding": out / "state-grounding"}
    for d in state.values():
        if d.exists() and any(d.iterdir()):
            raise SystemExit(f"{d} is not empty: a fleet run learns from scratch (give another --out)")
    with zenoh.open(build_config("router", listen=[endpoint])), \
            zenoh.open(build_config("client", connect=[endpoint])) as session:
        services = [ServiceRun("clustering", endpoint, state["clustering"], out / "clustering.log", "--wait", "20"),
                    ServiceRun("grounding", endpoint, state["grounding"], out / "grounding.log", "--no-fsync")]
        try:
            for s in services:
                s.wait_ready(session)
            tap = Tap(session)
            played = play_fleet(endpoint, fleet, timeout)
            time.sleep(1.0)
            result = summarize(fleet, played, tap, session, services[1].log(), services[0].log(), state)
            tap.close()
        finally:
            codes = [s.stop() for s in services]
    result["exit_codes"] = codes
    (out / "fleet.json").write_text(json.dumps(result, indent=1))
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.fleet", description=__doc__.splitlines()[0],
                                     formatter_class=HelpFormatter)
    parser.add_argument("--robots", type=int, default=20, help="simulated robots, one namespace each")
    parser.add_argument("--situations", type=int, default=125, help="situations per robot (at most 125)")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed of the first robot (robot k plays seed + k)")
    parser.add_argument("--port", type=int, default=17650, help="the in-process router's loopback port")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds before a robot publishes a situation again")
    parser.add_argument("--out", type=Path, default=None, help="directory for logs, state and fleet.json (when not given: a temporary one)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="fleet-") as tmp:
        r = run(args.robots, args.situations, args.seed, args.out or Path(tmp), args.port, args.timeout)
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"{r['robots']} robots x {r['situations'] // r['robots']} situations = {r['situations']}, "
          f"played in {r['seconds']:.1f} s ({r['situations_per_second']:.1f} situations/s)")
    print(f"clustered {r['clustered']} ({r['clustered_unknown']} unknown); learned once {r['learned_once']}, "
          f"more than once {r['learned_twice_or_more']}; republished {r['republished']}")
    print(f"pooled lexicon: {r['pooled_situations']} situations; per robot: {sorted(set(r['own_situations'].values()))}")
    cf = r["correct_false"]
    print(f"correct/false mappings of 45: pooled {cf['pooled'][0]}/{cf['pooled'][1]}, "
          f"robots' own median {cf['own_median_correct']} correct")
    lat = r["latency_ms"]
    print(f"latency per situation (publish -> own update): median {lat['median']:.0f} ms, p90 {lat['p90']:.0f}, "
          f"max {lat['max']:.0f}")
    if r["clustering_ms"]:
        c = r["clustering_ms"]
        print(f"clustering worker per situation: median {c['median']:.1f} ms, p99 {c['p99']:.1f}, max {c['max']:.1f}")
    print("wire bytes per situation: " + ", ".join(f"{k} {v:.0f}" for k, v in r["wire_bytes_per_situation"].items()))
    print("disk bytes per situation: " + ", ".join(f"{k} {v:.0f}" for k, v in r["disk_bytes_per_situation"].items()))
    ok = (r["pooled_situations"] == r["situations"] and r["learned_once"] == r["situations"]
          and r["clustered"] == r["situations"] and all(codes == 0 for codes in r["exit_codes"]))
    print("nothing lost" if ok else "SOMETHING LOST")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
