"""``groundling demo``: the whole system on this machine, the simulated robot through the scenario.

It starts the embedded router and every service as its own process (:class:`deploy.launcher.Stack`),
plays the simulated robot's situations over Zenoh (:class:`ScenarioDriver`), then prints what was
learned: each word, the percept it is grounded in, and the true concept that percept stands for
(the majority true label, from the scenario's ground truth, of the situations the percept was seen
in: the percepts of each situation come from listening to ``percepts/clusters``). It stops every
process it started, also on Ctrl-C.

The driver paces the robot by the system's own progress: it publishes a situation (with Zenoh's delivery cache, :mod:`common.delivery`), waits until
grounding's ``grounding/updates`` count says it was learned, and publishes it again (services are
idempotent per situation) when that takes longer than ``timeout`` seconds. So a service that
crashes and is restarted by the launcher costs time, never a situation.

One module although it is long: the driver, the evaluation against the scenario's truth and the
report are the demo's three steps, and nothing else uses the evaluation.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common.keys import Keys
from common.delivery import declare_publisher
from common.messages import Interpretation, Mappings, PerceptClusters, decode, encode
from common.runtime import configure_logging, stop_on_signals
from common.wire import ContractError, unpackb
from common.zenoh_config import DEFAULT_ENDPOINT

log = logging.getLogger("groundling.demo")


@dataclass
class DriveReport:
    """What one drive through the scenario did."""

    situations: list[str]
    grounded: int
    resent: dict[str, int]
    failed: list[str]
    seconds: float
    percepts: dict[str, list[str]]
    history: list[dict] = field(default_factory=list)  # Mappings after each learned situation


class ScenarioDriver:
    """Plays a scenario's situations into a running system, one after the other, over Zenoh.

    Parameters
    ----------
    session : zenoh.Session
        Allowed to publish ``robot/*`` and to read ``percepts/clusters`` and ``grounding/updates``
        (behind a secured router: the user ``robot``).
    keys : Keys
    scenario : services.simulator.scenario.Scenario
    timeout : float
        Seconds to wait for a situation to be learned before publishing it again.
    first_timeout : float
        The same for the first situation (services warm up: imports, first clustering).
    retries : int
        Publications of one situation after the first before it is given up.
    query_session : zenoh.Session, optional
        Asks ``grounding/mappings`` (behind a secured router: the user ``client``); default ``session``.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, scenario, *, timeout: float = 30.0,
                 first_timeout: float = 45.0, retries: int = 4, chunk_seconds: float = 1.0,
                 query_session: zenoh.Session | None = None):
        self.session, self.keys, self.scenario = session, keys, scenario
        self.query_session = query_session or session
        self.timeout, self.first_timeout, self.retries = timeout, first_timeout, retries
        self.chunk_seconds = chunk_seconds
        # The simulated robot's messages, published with Zenoh's delivery cache (common.delivery):
        # a perception or actions restarted in the middle of a situation gets it from the cache.
        # Clouds are ~5 MB, so only the last few are kept.
        self._cloud = declare_publisher(session, keys.cloud, cache=4)
        self._joints = declare_publisher(session, keys.joints, cache=32)
        self._utterance = declare_publisher(session, keys.utterance, cache=32)
        # (index, cloud, utterance, joint chunks) of the situation published last, encoded once.
        self._payloads: tuple[int, bytes, bytes, list[bytes]] | None = None
        self._cond = threading.Condition()
        self.count = 0
        self.percepts: dict[str, list[str]] = {}
        self.history: list[dict] = []
        self._subs = [session.declare_subscriber(keys.clusters, self._on_clusters),
                      session.declare_subscriber(keys.updates, self._on_update)]
        self._wait_for_subscribers()

    def _wait_for_subscribers(self, timeout: float = 10.0) -> None:
        # A session opened a moment ago does not know the routers' subscribers yet, and Zenoh drops
        # a put that matches no known subscriber (measured: the first cloud was lost every time).
        probes = [self.session.declare_publisher(k) for k in (self.keys.cloud, self.keys.joints, self.keys.utterance)]
        deadline = time.monotonic() + timeout
        try:
            while not all(p.matching_status for p in probes) and time.monotonic() < deadline:
                time.sleep(0.05)
            if not all(p.matching_status for p in probes):
                log.warning("no subscriber to robot/* after %.0f s; publishing anyway", timeout)
        finally:
            for p in probes:
                p.undeclare()

    def publish_situation(self, index: int, utterance: bool = True) -> None:
        """What the robot's sensors and speech front end give for situation ``index``: its camera
        frame, its instruction (unless not ``utterance``: a scene seen, nothing said) and its joint
        stream (as :class:`SimulatedRobot` publishes them).

        Publishing the same situation again puts the very same payloads again, stamps included,
        and each joint chunk under its ``seq``: the actions service keeps the first chunk of each
        ``(situation, seq)``, so a service that restarted in between and gets both publications
        from the delivery cache assembles one stream, not two.
        """
        if self._payloads is None or self._payloads[0] != index:
            sit = self.scenario[index]
            now = time.time()
            self._payloads = (index, encode(sit.cloud_message(stamp=now)), encode(sit.utterance_message()),
                              [encode(chunk) for chunk in sit.joint_messages(self.chunk_seconds, t0=now)])
        _, cloud, utterance_payload, chunks = self._payloads
        self._cloud.put(cloud)
        if utterance:
            self._utterance.put(utterance_payload)
        for chunk in chunks:
            self._joints.put(chunk)

    def _on_clusters(self, sample: zenoh.Sample) -> None:
        try:
            c = decode(PerceptClusters, sample.payload.to_bytes())
        except ContractError as exc:
            log.error("bad percepts/clusters message: %s", exc)
            return
        with self._cond:
            self.percepts[c.situation] = list(c.percepts)
            for sid, plist in c.relabeled.items():
                self.percepts[sid] = list(plist)

    def _on_update(self, sample: zenoh.Sample) -> None:
        try:
            m = Mappings.from_wire(unpackb(sample.payload.to_bytes()))
        except ContractError as exc:
            log.error("bad grounding/updates message: %s", exc)
            return
        with self._cond:
            if m.situations > self.count:
                self.history.append(m.to_wire())
            self.count = max(self.count, m.situations)
            self._cond.notify_all()

    def current_count(self, timeout: float = 5.0) -> int:
        """Situations grounding holds now (asked, not heard: a restarted grounding says it too)."""
        try:
            for r in self.query_session.get(self.keys.mappings, timeout=timeout):
                if r.ok is not None:
                    return Mappings.from_wire(unpackb(r.ok.payload.to_bytes())).situations
        except Exception as exc:  # noqa: BLE001 - a router restart in the middle: just ask later
            log.debug("mappings query failed: %s", exc)
        return -1

    def _wait_count(self, target: int, timeout: float, stop: threading.Event) -> bool:
        deadline = time.monotonic() + timeout
        next_ask = time.monotonic() + 2.0
        with self._cond:
            while self.count < target and not stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.5))
                if self.count < target and time.monotonic() > next_ask:
                    # An update may be lost while a service or the router restarts: ask as well.
                    self._cond.release()
                    try:
                        asked = self.current_count(2.0)
                    finally:
                        self._cond.acquire()
                    self.count = max(self.count, asked)
                    next_ask = time.monotonic() + 2.0
            return self.count >= target

    def run(self, indices: Sequence[int], stop: threading.Event | None = None,
            on_situation: Callable[[int, int], None] | None = None) -> DriveReport:
        """Publish the situations ``indices`` in turn, each until it is learned (or given up).

        ``on_situation(position, index)`` is called before each situation is first published (the
        fault tests use it to kill processes in the middle of a run).
        """
        stop = stop or threading.Event()
        t0 = time.monotonic()
        start = max(0, self.current_count(10.0))
        with self._cond:
            self.count = max(self.count, start)
        grounded = start
        resent: dict[str, int] = {}
        failed: list[str] = []
        sids = []
        for pos, index in enumerate(indices):
            if stop.is_set():
                break
            if on_situation is not None:
                on_situation(pos, index)
            sid = self.scenario[index].situation
            sids.append(sid)
            for attempt in range(self.retries + 1):
                try:
                    self.publish_situation(index)
                except Exception as exc:  # noqa: BLE001 - the router restarting under us
                    log.warning("%s: publishing failed (%s); trying again", sid, exc)
                wait = self.first_timeout if pos == 0 else self.timeout
                if self._wait_count(grounded + 1, wait, stop):
                    break
                if stop.is_set():
                    break
                resent[sid] = resent.get(sid, 0) + 1
                log.warning("%s not learned after %.0f s; publishing it again (%d)", sid, wait, attempt + 1)
            else:
                failed.append(sid)
                log.error("%s given up after %d publications", sid, self.retries + 1)
            with self._cond:
                grounded = self.count
        with self._cond:
            percepts = {k: list(v) for k, v in self.percepts.items()}
            history = list(self.history)
        return DriveReport(sids, grounded, resent, failed, time.monotonic() - t0, percepts, history)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in (self._cloud, self._joints, self._utterance):
            p.undeclare()


# -- scoring and the report ------------------------------------------------------------------------

def query_mappings(session: zenoh.Session, keys: Keys, timeout: float = 10.0) -> dict:
    for r in session.get(keys.mappings, timeout=timeout):
        if r.ok is not None:
            return Mappings.from_wire(unpackb(r.ok.payload.to_bytes())).to_wire()
    raise LookupError("grounding did not answer grounding/mappings")


def interpret(session: zenoh.Session, keys: Keys, text: str, timeout: float = 10.0) -> dict:
    from urllib.parse import quote

    for r in session.get(f"{keys.interpret}?text={quote(text, safe='')}", timeout=timeout):
        if r.ok is not None:
            return Interpretation.from_wire(unpackb(r.ok.payload.to_bytes())).to_wire()
    raise LookupError(f"grounding did not interpret {text!r}")


def evaluate(session: zenoh.Session, keys: Keys, scenario, report: DriveReport, mappings: dict) -> dict:
    """Word -> percept -> true concept, correct/false mappings and accuracy (learned and tested on
    the situations played), with the experiment's own scoring (:mod:`experiments.paper`)."""
    from experiments.scoring import majority_concepts

    played = [scenario[int(sid.rsplit("-", 1)[1])] for sid in report.situations]
    truth = {s.situation: s.truth for s in played}
    percepts = {sid: p for sid, p in report.percepts.items() if sid in truth}
    return score_played(session, keys, played, report, mappings, majority_concepts(percepts, truth))


def score_played(session: zenoh.Session, keys: Keys, played: list, report: DriveReport, mappings: dict,
                 majority: dict[str, str], observed: dict[str, list[str]] | None = None) -> dict:
    """The demo's result for the situations ``played`` given each percept's true concept
    (``majority``); ``observed``: per situation, the percepts a test word must be grounded in
    (``HeldOutScore.add``), None for any."""
    from experiments.scoring import HeldOutScore, score_mappings

    lexicon: dict[str, str] = {}
    for s in played:
        for unit, concept in zip(s.units, s.concepts):
            lexicon.setdefault(unit, concept)
    correct, false = score_mappings(mappings, majority, lexicon)
    score = HeldOutScore()
    for s in played:
        score.add(s.units, s.concepts, interpret(session, keys, s.text)["grounded"], majority,
                  None if observed is None else observed[s.situation])
    curve = []
    for m in report.history:
        c, f = score_mappings(m, majority, lexicon)
        curve.append({"situations": m["situations"], "correct": c, "false": f})
    rows = []
    for word, concept in sorted(lexicon.items(), key=lambda kv: (kv[1], kv[0])):
        entry = mappings["words"].get(word)
        percept = entry["percept"] if entry else None
        rows.append({"word": word, "concept": concept, "percept": percept,
                     "percept_is": majority.get(percept) if percept else None,
                     "auxiliary": word in mappings.get("auxiliary", []),
                     "confidence": entry["confidence"] if entry else None})
    acc = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in score.accuracy().items()}
    return {"situations_played": len(report.situations), "situations_grounded": mappings["situations"],
            "vocabulary": len(lexicon), "correct_mappings": correct, "false_mappings": false,
            "accuracy": acc, "words": rows, "curve": curve, "resent": report.resent, "failed": report.failed,
            "seconds": round(report.seconds, 1)}


def write_figures(result: dict, out: Path) -> list[Path]:
    """The correct/false mappings after each learned situation, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    curve = result["curve"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([c["situations"] for c in curve], [c["correct"] for c in curve], label="correct")
    ax.plot([c["situations"] for c in curve], [c["false"] for c in curve], label="false")
    ax.axhline(result["vocabulary"], color="grey", lw=0.8, ls="--", label=f"vocabulary ({result['vocabulary']})")
    ax.set_xlabel("situations learned")
    ax.set_ylabel("mappings")
    ax.set_title("groundling demo: mappings after each situation")
    ax.legend()
    fig.tight_layout()
    path = out / "demo_mappings.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def print_report(result: dict, figures: list[Path], summary: Path) -> None:
    print(f"\n{result['situations_grounded']} of {result['situations_played']} situations grounded "
          f"in {result['seconds']:.0f} s", end="")
    print(f" ({sum(result['resent'].values())} publications repeated)" if result["resent"] else "")
    print(f"\n{'word':<14} {'percept':<11} {'stands for':<20} {'should be':<20}")
    for r in result["words"]:
        if r["concept"] == "auxiliary":
            continue
        mark = "ok" if r["percept_is"] == r["concept"] else "--"
        print(f"{r['word']:<14} {r['percept'] or '-':<11} {r['percept_is'] or '-':<20} {r['concept']:<20} {mark}")
    aux = [r["word"] for r in result["words"] if r["concept"] == "auxiliary"]
    flagged = [w for w in aux if next(r for r in result["words"] if r["word"] == w)["auxiliary"]]
    print(f"auxiliary words flagged: {', '.join(flagged) or 'none'} (of {', '.join(aux)})")
    print(f"\ncorrect mappings {result['correct_mappings']} of {result['vocabulary']}, "
          f"false {result['false_mappings']}")
    acc = result["accuracy"]
    print("accuracy: " + ", ".join(f"{k} {v:.1%}" if v is not None else f"{k} n/a" for k, v in acc.items()))
    for f in figures:
        print(f"figure: {f}")
    print(f"summary: {summary}")


# -- the command -------------------------------------------------------------------------------------

def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--situations", type=int, default=None, metavar="N",
                        help="situations to play (when not given: the 125 of one object, 250 with --objects > 1)")
    parser.add_argument("--objects", type=int, default=1, metavar="K",
                        help="objects side by side on the table in every scene, 1 to 4; the instruction names one")
    parser.add_argument("--new-scenes", type=int, default=25, metavar="M",
                        help="with --objects > 1: scenes seen after learning, nothing said, whose instructions "
                             "grounding/interpret resolves")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed")
    parser.add_argument("--listen", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                        help="the embedded router's endpoint")
    parser.add_argument("--out", default="demo-out", metavar="DIR", help="figures, demo.json, logs")
    parser.add_argument("--timeout", type=float, default=30.0, metavar="S",
                        help="seconds before a situation not yet learned is published again")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")
    parser.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="least severe log lines written")
    view = parser.add_mutually_exclusive_group()
    view.add_argument("--view", action="store_true",
                      help="watch it learn in Rerun's viewer (spawned; needs groundling[view])")
    view.add_argument("--view-save", default=None, metavar="FILE.rrd",
                      help="record what the view shows to a Rerun file instead (no display)")


def run(name: str, args: argparse.Namespace) -> int:
    configure_logging("demo", args.log_level)
    from services.simulator.scenario import Scenario

    from deploy.launcher import Stack

    out = Path(args.out)
    stop = stop_on_signals()
    if not 1 <= args.objects <= 4 or args.new_scenes < 0:
        print("groundling demo: --objects must be 1 to 4 and --new-scenes >= 0", file=sys.stderr)
        return 2
    scenes = args.objects > 1
    if not scenes:
        scenario = Scenario(args.seed)
        n = max(1, min(args.situations or len(scenario), len(scenario)))
    else:  # the situations to learn, then candidates for the new scenes
        n = max(1, args.situations or 250)
        scenario = Scenario(args.seed, objects=args.objects, count=n + 4 * args.new_scenes)
    say = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    say(f"starting the router on {args.listen} and the services (logs in {out / 'run'}) ...")
    stack = Stack("one-host", listen=[args.listen], run_dir=out / "run", state_dir=out / "run" / "state")
    # A demo learns from scratch: state from an earlier demo would be counted twice.
    import shutil

    shutil.rmtree(out / "run" / "state", ignore_errors=True)
    try:
        stack.start()
    except (RuntimeError, TimeoutError) as exc:
        print(f"groundling demo: {exc}", file=sys.stderr)
        return 1
    try:
        with zenoh.open(stack.client_config()) as session:
            keys = stack.keys
            view_subs, recording = [], None
            if args.view or args.view_save:
                from deploy.view import StackView, Truth, open_recording, subscribe

                try:
                    recording = open_recording(save=args.view_save)
                except RuntimeError as exc:
                    print(f"groundling demo: {exc}", file=sys.stderr)
                    return 1
                played = [scenario[i] for i in range(n)]
                lexicon: dict[str, str] = {}
                for s in played:
                    for unit, concept in zip(s.units, s.concepts):
                        lexicon.setdefault(unit, concept)
                truth = Truth({s.situation: s.truth for s in played}, lexicon)
                view_subs = subscribe(session, keys, StackView(recording, truth=truth))
            listener = None
            if scenes:
                from deploy.demo_scenes import SceneListener

                listener = SceneListener(session, keys)
            driver = ScenarioDriver(session, keys, scenario, timeout=args.timeout)
            t0 = time.monotonic()

            def progress(pos: int, _index: int) -> None:
                if pos and pos % 10 == 0:
                    say(f"  {pos}/{n} situations played ({time.monotonic() - t0:.0f} s)")

            say(f"playing {n} situations of the simulated robot (seed {args.seed}) ...")
            try:
                report = driver.run(range(n), stop, on_situation=progress)
                mappings = query_mappings(session, keys)
                new = []
                if scenes and not stop.is_set():
                    from deploy.demo_scenes import play_new_scenes
                    from experiments.scenes import novel_scenes

                    new = novel_scenes(scenario, range(n), range(n, len(scenario)))[:args.new_scenes]
                    say(f"showing {len(new)} new scenes, nothing said ...")
                    new = play_new_scenes(driver, listener, new, args.timeout, stop)
            finally:
                driver.close()
            if stop.is_set():
                say("interrupted")
                return 130
            if scenes:
                from deploy.demo_scenes import evaluate_scenes

                result = evaluate_scenes(session, keys, scenario, report, mappings, listener, new)
                listener.close()
            else:
                result = evaluate(session, keys, scenario, report, mappings)
            if recording is not None:
                time.sleep(1.0)  # the last situation's update reaches the view too
                for sub in view_subs:
                    sub.undeclare()
                recording.flush()
    finally:
        stack.stop()
    result["restarts"] = {k: v for k, v in stack.restarts.items() if v}
    figures = write_figures(result, out)
    summary = out / "demo.json"
    summary.write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
    else:
        print_report(result, figures, summary)
        if scenes:
            from deploy.demo_scenes import print_referents

            print_referents(result)
    return 0 if result["situations_grounded"] == n else 1
