"""Scenes with several objects through the services: the experiment's features played into the real
clustering and grounding processes, scored as ``groundling experiment --objects K`` scores.

For each ordering asked, a router, ``services.clustering`` and ``services.grounding`` are started
(:class:`deploy.launcher.Stack`, the one-host deployment's settings, fresh state), and the
situations of that ordering (:func:`experiments.paper.orderings`, the experiment's) are published
one at a time as perception, actions and the speech front end would: each object's features on
``features/object``, the action's on ``features/action``, the instruction on ``robot/utterance``;
the next once ``grounding/updates`` counts the situation learned. The features are a features file
of the experiment (``--features``, e.g. the cache ``groundling experiment --features-cache DIR``
wrote), so the services see exactly the experiment's percept stream. The final
``grounding/mappings`` is scored with the experiment's per-object truth
(:mod:`experiments.scenes`: each percept's majority concept over the perceived objects it was on,
from the PerceptClusters the run published); ``--compare`` also runs the experiment's core
(:func:`experiments.scenes.run_scenes`, ``SceneLearner``) in-process on the same ordering.

    nice .venv/bin/python benchmarks/service_scenes.py --features CACHE/features-seed0x3n350-....npz \\
        [--objects 3] [--situations 250] [--orderings 0 1 2] [--compare] [--union] [--out DIR]

Prints one JSON line per ordering: correct and false mappings through the service, and the core's.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.messages import (ActionFeatures, ObjectFeature, ObjectFeatures, PerceptClusters,  # noqa: E402
                             Utterance, decode, encode)
from deploy.launcher import Stack  # noqa: E402
from experiments.features import load_features  # noqa: E402
from experiments.paper import orderings  # noqa: E402
from experiments.scenes import _Percepts, run_scenes  # noqa: E402
from experiments.scoring import majority_concepts, score_mappings  # noqa: E402
from services.grounding.engine import CrossSituationalLearner  # noqa: E402
from services.simulator.scenario import Scenario  # noqa: E402

BLOCK = zenoh.CongestionControl.BLOCK


def play(scenario: Scenario, features: dict, order: list[int], run_dir: Path, timeout: float = 300.0) -> dict:
    """Publish ``order``'s situations into a fresh clustering + grounding stack; the final mappings,
    the PerceptClusters published (in arrival order) and the seconds it took."""
    stack = Stack("one-host", services=["clustering", "grounding"], run_dir=run_dir, state_dir=run_dir / "state")
    stack.start()
    got: list[PerceptClusters] = []
    count = [0]
    cond = threading.Condition()

    def on_clusters(sample):
        with cond:
            got.append(decode(PerceptClusters, sample.payload.to_bytes()))

    def on_update(sample):
        with cond:
            count[0] = max(count[0], int(msgpack.unpackb(sample.payload.to_bytes())["situations"]))
            cond.notify_all()

    t0 = time.monotonic()
    try:
        with zenoh.open(stack.client_config()) as session:
            keys = stack.keys
            subs = [session.declare_subscriber(keys.clusters, on_clusters),
                    session.declare_subscriber(keys.updates, on_update)]
            time.sleep(1.0)  # the router learns of these subscribers before the first put
            for pos, index in enumerate(order):
                sit, feat = scenario[index], features[scenario[index].situation]
                objects = [ObjectFeature(index=k, centroid=[0.0, 0.0, 0.0], extent=[float(x) for x in e],
                                         n_points=1000, shape=s, color=c) for k, (s, c, e) in enumerate(feat.objects)]
                session.put(keys.utterance, encode(Utterance(sit.situation, sit.text)), congestion_control=BLOCK)
                session.put(keys.object_features, encode(ObjectFeatures(sit.situation, [0.0, 0.0, 1.0, -0.7], objects)),
                            congestion_control=BLOCK)
                session.put(keys.action_features, encode(ActionFeatures(sit.situation, feat.action, feat.n_subactions)),
                            congestion_control=BLOCK)
                with cond:
                    if not cond.wait_for(lambda: count[0] >= pos + 1, timeout):
                        raise TimeoutError(f"{sit.situation} ({pos + 1}th) not learned in {timeout:.0f} s; "
                                           f"logs in {run_dir}")
            seconds = time.monotonic() - t0
            time.sleep(1.0)  # the last relabels, if any, reach the listener too
            reply = next(r for r in session.get(keys.mappings, timeout=10.0) if r.ok is not None)
            mappings = msgpack.unpackb(reply.ok.payload.to_bytes())
            for s in subs:
                s.undeclare()
    finally:
        stack.stop()
    with cond:
        return {"mappings": mappings, "clusters": list(got), "seconds": seconds}


def score(scenario: Scenario, features: dict, order: list[int], clusters: list[PerceptClusters],
          mappings: dict, lexicon: dict) -> tuple[int, int]:
    """Correct and false mappings with the experiment's per-object truth (module doc)."""
    state = _Percepts()
    for c in clusters:
        for sid, percepts in c.relabeled.items():
            state.update(sid, percepts, c.relabeled_objects.get(sid, []))
        state.update(c.situation, c.percepts, c.objects or [])
    learned = [scenario[i] for i in order]
    return score_mappings(mappings, majority_concepts(*state.items(learned, features)), lexicon)


def union_learner(scenario: Scenario, clusters: list[PerceptClusters]) -> CrossSituationalLearner:
    """The plain learner fed the same PerceptClusters' flat percepts (the union of the objects'):
    what the service learned before it resolved referents."""
    learner = CrossSituationalLearner()
    texts = {s.situation: s.text for s in scenario}
    for c in clusters:
        for sid, percepts in c.relabeled.items():
            learner.relabel(sid, percepts)
        if c.situation in learner:
            learner.relabel(c.situation, c.percepts)
        else:
            learner.partial_fit(c.situation, c.percepts, text=texts[c.situation])
    return learner


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", required=True, help="a features file of the experiment (.npz)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--situations", type=int, default=250)
    ap.add_argument("--orderings", type=int, nargs="+", default=[0],
                    help="which of the experiment's orderings (-1: the scenario's own order, as the demo plays it)")
    ap.add_argument("--compare", action="store_true", help="also the experiment's core on the same ordering")
    ap.add_argument("--union", action="store_true",
                    help="also the plain learner on the flat percepts the run published (and whether the service's "
                         "lexicon is the same)")
    ap.add_argument("--out", default=None, help="run directories (logs, state); default a temporary one")
    args = ap.parse_args(argv)
    features_list = load_features(args.features, args.seed, objects=args.objects, any_code=True)
    scenario = Scenario(args.seed, objects=args.objects, count=len(features_list))
    features = {f.situation: f for f in features_list}
    lexicon = Scenario(args.seed).lexicon()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="service-scenes-"))
    n = args.situations if args.objects > 1 else len(scenario)
    every = orderings(max(args.orderings) + 1, args.seed, n)
    for k in args.orderings:
        order = every[k] if k >= 0 else list(range(n))
        run = play(scenario, features, order, out / f"ordering{k}")
        correct, false = score(scenario, features, order, run["clusters"], run["mappings"], lexicon)
        line = {"ordering": k, "situations": run["mappings"]["situations"], "correct": correct, "false": false,
                "seconds": round(run["seconds"], 1)}
        if args.compare:
            core = run_scenes(scenario, features_list, order, lexicon).splits["proposed"]["all"]
            line.update(core_correct=core.correct_mappings, core_false=core.false_mappings)
        if args.union:
            union = union_learner(scenario, run["clusters"]).mappings()
            line["union_correct"], line["union_false"] = score(scenario, features, order, run["clusters"], union,
                                                               lexicon)
            line["same_lexicon_as_union"] = ({w: e["percept"] for w, e in union["words"].items()} ==
                                             {w: e["percept"] for w, e in run["mappings"]["words"].items()}
                                             and union["auxiliary"] == run["mappings"]["auxiliary"])
            line["scenes_of_several_objects"] = sum(len(c.objects or []) > 1 for c in run["clusters"])
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
