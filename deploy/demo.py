"""``groundling demo``: the whole system on this machine, the simulated robot through the scenario.

It starts the embedded router and every service as its own process (:class:`deploy.launcher.Stack`),
plays the simulated robot's situations over Zenoh (:class:`deploy.scenario_driver.ScenarioDriver`),
then prints what was learned: each word, the percept it is grounded in, and the true concept that
percept stands for (the majority true label, from the scenario's ground truth, of the situations the
percept was seen in: the percepts of each situation come from listening to ``percepts/clusters``).
It stops every process it started, also on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import zenoh

from common.keys import Keys
from common.messages import Interpretation, Mappings
from common.runtime import configure_logging, stop_on_signals
from common.wire import unpackb
from common.zenoh_config import DEFAULT_ENDPOINT
from deploy.scenario_driver import DriveReport, ScenarioDriver

__all__ = ["DriveReport", "ScenarioDriver", "add_arguments", "evaluate", "interpret", "print_report",
           "query_mappings", "run", "write_figures"]

log = logging.getLogger("groundling.demo")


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
            view, view_subs, recording = None, None, None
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
                view = StackView(recording, truth=truth)
                view_subs = subscribe(session, keys, view)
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
                # the recording ends with every situation played and the lexicon queried above
                for s in played:
                    view.expect(s.situation, cloud=True, chunks=0)
                view.expect_learned(int(mappings.get("situations", 0)))
                if not view.wait_caught_up(30.0):
                    print(f"groundling demo: the view had not seen all of the stack's answers after 30 s: "
                          f"{'; '.join(view.missing()[:3])}", file=sys.stderr)
                view_subs.close()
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
