"""``grounding/mappings`` and ``grounding/interpret`` through the service at 5,000 words, against
the code path of a baseline commit, side by side in the same run.

A learner of ``--words`` words is trained in-process (synthetic: ``words / 5`` percepts in three
modalities, five synonyms each, three percepts and their words plus "the" and "please" per
situation) and saved as a grounding snapshot. Two grounding services start on copies of it behind
one in-process router on loopback: this checkout's (namespace ``current``) and the baseline
commit's (``git archive``, namespace ``baseline``). Queries alternate between the two, from one
client session, round trip timed (``session.get`` until the reply):

* ``mappings``: the whole lexicon, msgpack, the same selector again and again;
* ``mappings json``: the same with ``format=json``;
* ``mappings word=``: a different word each time (never the same selector twice);
* ``interpret``: the same instruction again and again;
* ``interpret distinct``: a different instruction each time;
* ``echo``: a queryable in its own process answering 100 constant bytes, the floor that Zenoh's
  round trip on loopback sets on this machine at this moment; ``echo lexicon-sized``: the same
  answering as many bytes as the whole lexicon, the floor for moving that answer.

The two echoes take turns, as the two services do, so that no process is queried in a tight
loop (whose threads never park) while the others wait between their turns. Each is read two
ways: as a plain ``session.get`` (its default consolidation holds a
reply back until the query's final message, since it would keep only the latest per key), and
as a client wanting the answer soonest reads it, ``consolidation=NONE`` and the first reply
(one service answers each key, so there is nothing to consolidate).

    python benchmarks/bench_queries.py [--words 5000] [--queries 200] [--baseline c7726a5]

Prints the median and p90 ms of each, and the ratio baseline / current. First, in-process, what
the read path costs the worker per change at that size: ``mappings()`` (what the worker computed
after every change before) against ``view()`` (``mappings()`` and the view's copies), each after a
new situation.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from common.runtime import HelpFormatter
from revision_tree import export_tree
from common.wire import packb
from common.zenoh_config import build_config
from services.grounding.engine import CrossSituationalLearner
from services.grounding.store import GroundingStore

REPO = Path(__file__).resolve().parents[1]
BASELINE = "c7726a5"  # reads today's learner state (cf46f0d, the last commit before views, reads only its own)


def train(n_words: int, seed: int = 0, hearings: int = 4) -> CrossSituationalLearner:
    """A learner of about ``n_words`` grounded words (see the module docstring)."""
    rng = np.random.default_rng(seed)
    n_percepts = n_words // 5
    percepts = [f"{('shape', 'color', 'action')[i % 3]}:{i // 3}" for i in range(n_percepts)]
    words = [[f"w{p}x{k}" for k in range(5)] for p in range(n_percepts)]
    learner = CrossSituationalLearner()
    n_situations = hearings * n_words // 3
    for s in range(n_situations):
        chosen = rng.choice(n_percepts, 3, replace=False)
        said = [words[p][int(rng.integers(5))] for p in chosen]
        aux = ["please"] if s % 2 else []
        learner.partial_fit(f"s{s}", [percepts[p] for p in chosen], tokens=aux + ["the"] + said)
    return learner


def snapshot(learner: CrossSituationalLearner, state_dir: Path) -> None:
    store = GroundingStore(state_dir, fsync=False)
    store.recover(lambda snap: None, lambda *_: None)
    store.write_snapshot({"learner": learner.get_state(), "revisions": {}})
    store.close()


def start(code: Path, state_dir: Path, endpoint: str, namespace: str, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(code), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "services.grounding", "--connect", endpoint, "--namespace",
                             namespace, "--state-dir", str(state_dir), "--no-fsync"], cwd=code, env=env,
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT)


def wait_ready(session: zenoh.Session, namespace: str, proc: subprocess.Popen, log: Path, timeout=300.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{namespace} exited:\n{log.read_text()}")
        if any(True for _ in session.liveliness().get(f"{namespace}/services/grounding", timeout=1.0)):
            return
        time.sleep(0.2)
    raise RuntimeError(f"{namespace} not ready:\n{log.read_text()}")


ECHO = """
import sys, time, zenoh
from common.zenoh_config import build_config
endpoint, namespace, size = sys.argv[1], sys.argv[2], int(sys.argv[3])
with zenoh.open(build_config("client", connect=[endpoint])) as s:
    answer = bytes(size)
    q = s.declare_queryable(namespace + "/grounding/mappings", lambda q: q.reply(q.key_expr, answer))
    tok = s.liveliness().declare_token(namespace + "/services/grounding")
    sys.stdin.read()
"""


def timed_get(session: zenoh.Session, selector: str, first: bool = False) -> float:
    """Seconds from ``get`` to the answer: all replies (``first`` False) or the first one, unconsolidated."""
    t0 = time.perf_counter()
    if first:
        reply = session.get(selector, timeout=10.0, consolidation=zenoh.ConsolidationMode.NONE).recv()
        dt = time.perf_counter() - t0
        if reply.ok is None:
            raise RuntimeError(f"{selector}: error reply")
        return dt
    replies = list(session.get(selector, timeout=10.0))
    dt = time.perf_counter() - t0
    if len(replies) != 1 or replies[0].ok is None:
        raise RuntimeError(f"{selector}: no answer")
    return dt


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--words", type=int, default=5000, help="words the learner knows")
    parser.add_argument("--queries", type=int, default=200, help="queries per kind and service")
    parser.add_argument("--baseline", default=BASELINE, help="commit of the baseline code path")
    parser.add_argument("--port", type=int, default=17660, help="the in-process router's loopback port")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    learner = train(args.words)
    m = learner.mappings()
    print(f"trained: {learner.n_situations} situations, {len(m['words'])} words grounded "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    words = list(m["words"])
    cost = {"mappings()": [], "view()": []}
    for i in range(40):
        kind = ("mappings()", "view()")[i % 2]
        learner.partial_fit(f"extra-{i}", ["shape:1", "color:2"], tokens=["the", words[i], words[i + 40]])
        t1 = time.perf_counter()
        learner.mappings() if kind == "mappings()" else learner.view()
        cost[kind].append(time.perf_counter() - t1)
    print("worker per change: " + ", ".join(f"{k} {1e3 * statistics.median(v):.1f} ms" for k, v in cost.items()),
          flush=True)
    rng = np.random.default_rng(1)
    echoes = {"echo": 100, "echo-lexicon": len(packb(learner.mappings()))}
    with tempfile.TemporaryDirectory(prefix="bench-queries-") as tmp:
        tmp = Path(tmp)
        base_code = export_tree(args.baseline, tmp / "baseline-code")
        snapshot(learner, tmp / "state-current")
        shutil.copytree(tmp / "state-current", tmp / "state-baseline")
        endpoint = f"tcp/127.0.0.1:{args.port}"
        with zenoh.open(build_config("router", listen=[endpoint])), \
                zenoh.open(build_config("client", connect=[endpoint])) as session:
            procs = {"current": start(REPO, tmp / "state-current", endpoint, "current", tmp / "current.log"),
                     "baseline": start(base_code, tmp / "state-baseline", endpoint, "baseline", tmp / "baseline.log"),
                     **{ns: subprocess.Popen([sys.executable, "-c", ECHO, endpoint, ns, str(size)], cwd=REPO,
                                             stdin=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=str(REPO)))
                        for ns, size in echoes.items()}}
            try:
                for ns, p in procs.items():
                    wait_ready(session, ns, p, tmp / f"{ns}.log")
                sentence = "please " + " ".join(words[:3])
                kinds = {
                    "mappings": lambda i: "grounding/mappings",
                    "mappings json": lambda i: "grounding/mappings?format=json",
                    "mappings word=": lambda i: f"grounding/mappings?word={words[(i * 7919) % len(words)]}",
                    "interpret": lambda i: f"grounding/interpret?text={sentence}",
                    "interpret distinct": lambda i: "grounding/interpret?text=the " + " ".join(
                        words[int(j)] for j in rng.integers(0, len(words), 4)),
                }
                # The echoes take turns as the services do below (two queries to one process, then
                # the other's), so that their threads are as awake as the services' are.
                echo = {(ns, first): [] for ns in echoes for first in (False, True)}
                for i in range(args.queries):
                    for ns in (list(echoes) if i % 2 else list(echoes)[::-1]):
                        for first in (False, True):
                            echo[ns, first].append(timed_get(session, f"{ns}/grounding/mappings", first=first))
                for ns, size in echoes.items():
                    print(f"echo of {size:,} B (Zenoh's round trip floor): " + "; ".join(
                        f"{('get', 'first reply')[first]} median {1e3 * statistics.median(echo[ns, first]):.2f} ms, "
                        f"p90 {1e3 * float(np.percentile(echo[ns, first], 90)):.2f}" for first in (False, True)))
                print(f"{'query':<20} {'current ms':>11} {'p90':>7} {'baseline ms':>12} {'p90':>7} {'ratio':>7}"
                      f" {'first reply ms':>15} {'p90':>7}")
                for kind, selector in kinds.items():
                    times = {"current": [], "baseline": [], "first": []}
                    for i in range(args.queries):
                        sel = selector(i)
                        for ns in (("current", "baseline") if i % 2 else ("baseline", "current")):
                            times[ns].append(timed_get(session, f"{ns}/{sel}"))
                        times["first"].append(timed_get(session, f"current/{sel}", first=True))
                    med = {ns: 1e3 * statistics.median(t) for ns, t in times.items()}
                    p90 = {ns: 1e3 * float(np.percentile(t, 90)) for ns, t in times.items()}
                    print(f"{kind:<20} {med['current']:>11.2f} {p90['current']:>7.2f} {med['baseline']:>12.2f} "
                          f"{p90['baseline']:>7.2f} {med['baseline'] / med['current']:>7.1f} {med['first']:>15.2f} "
                          f"{p90['first']:>7.2f}", flush=True)
            finally:
                for p in procs.values():
                    p.terminate()
                    p.wait(30)
                    if p.stdin:
                        p.stdin.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
