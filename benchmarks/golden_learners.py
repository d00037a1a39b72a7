"""The learners' outputs on fixed inputs, written to a file or compared with one written before.

A restructuring of the grounding engine or of the Bayesian baseline must not move any figure: run
this on the code before (``--write``) and after (``--check``); every float is compared exactly.

What it runs (scenario seed 0; the experiment's seeded orderings):

- the grounding engine in both modes on the true concepts as percepts, orderings 0-2: mappings,
  interpretations, tokens and co-occurrences after 75 and 125 situations, the experiment's scoring
  of the ablation (``run_perfect_percepts``), and a digest of ``get_state``;
- the same with relabels: the first 60 situations learned with two shapes and two actions merged
  into one percept, then relabeled to the truth while the rest is learned;
- the experiment's proposed run through the real clustering core (``run_proposed``, both modes)
  on the experiment's features, orderings 0 and 7 (curves, splits, accuracies);
- the fleet's pooled learner: three robots, each its own ordering, interleaved; pooled and own
  mappings and states;
- a state directory written by :class:`~services.grounding.store.GroundingStore` (snapshot after
  100 situations, 25 more and 3 relabels in the log), recovered and grounded (``--write`` also
  writes the directory, ``--check`` recovers the one written before);
- the Bayesian baseline, seed 0: one fit on all 125 situations of ordering 0 (mappings, percepts
  per situation, log joint trace, word classes, interpretations of token lists and of text) and
  ``run_baseline`` on ordering 1.

Run: ``python benchmarks/golden_learners.py --features FEATURES.npz --write DIR`` then
``--check DIR``; FEATURES is the experiment's seed-0 features (``experiments.features.save_features``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import msgpack
import numpy as np

from experiments import baseline, paper
from experiments import features as features_mod
from services.grounding.engine import CrossSituationalLearner
from services.grounding.situation_log import apply_record
from services.grounding.pooled import PooledLearner
from services.grounding.store import GroundingStore
from services.simulator.scenario import Scenario

try:
    from experiments.bayes import BayesianGrounder
except ImportError:  # the code before the baseline moved to experiments/
    from services.grounding.bayes import BayesianGrounder


def canon(x):
    """Plain JSON types; floats kept exactly (json writes repr)."""
    if isinstance(x, dict):
        return {str(k): canon(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [canon(v) for v in x]
    if isinstance(x, np.ndarray):
        return canon(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def digest(state) -> str:
    return hashlib.sha256(msgpack.packb(state, use_bin_type=True)).hexdigest()


def split_result(r) -> dict:
    return {"correct": r.correct_mappings, "false": r.false_mappings, "accuracy": r.test.accuracy(),
            "word_right": dict(r.test.word_right), "word_total": dict(r.test.word_total)}


def engine_read_out(learner, scenario) -> dict:
    texts = [s.text for s in scenario]
    return {"mappings": learner.mappings(),
            "interpret": [learner.interpret(text=t) for t in texts],
            "tokenize": [learner.tokenize(t) for t in texts[:20]] + [learner.tokenize("lift up the coca cola now")],
            "cooccurrence": [learner.cooccurrence(w, p) for w in ("lift up", "red", "the", "coke")
                             for p in ("shape:0", "color:3", "action:0")],
            "state": digest(learner.get_state())}


MERGE = {"shape:1": "shape:0", "action:2": "action:1"}


def engine_runs(scenario) -> dict:
    lexicon = scenario.lexicon()
    out = {}
    for mode in ("refined", "paper"):
        for k, order in enumerate(paper.orderings(3, 0)):
            learner = CrossSituationalLearner(mode=mode)
            for step, i in enumerate(order):
                sit = scenario[i]
                learner.partial_fit(sit.situation, list(sit.truth.values()), text=sit.text)
                if step + 1 == 75:
                    out[f"{mode}/{k}/75"] = engine_read_out(learner, scenario)
            out[f"{mode}/{k}/125"] = engine_read_out(learner, scenario)
            res = paper.run_perfect_percepts(scenario, order, lexicon, mode)
            out[f"{mode}/{k}/ablation"] = {s: split_result(r) for s, r in res.items()}
            # relabels: coarse percepts first, the truth later
            learner = CrossSituationalLearner(mode=mode)
            for step, i in enumerate(order):
                sit = scenario[i]
                percepts = list(sit.truth.values())
                if step < 60:
                    percepts = [MERGE.get(p, p) for p in percepts]
                learner.partial_fit(sit.situation, percepts, text=sit.text)
                if step >= 60 and step - 60 < 60:
                    early = scenario[order[step - 60]]
                    learner.relabel(early.situation, list(early.truth.values()))
                if step + 1 == 90:
                    out[f"{mode}/{k}/relabel/90"] = engine_read_out(learner, scenario)
            out[f"{mode}/{k}/relabel/125"] = engine_read_out(learner, scenario)
            again = CrossSituationalLearner.from_state(learner.get_state())
            out[f"{mode}/{k}/relabel/from_state"] = engine_read_out(again, scenario)
    return out


def proposed_runs(scenario, features) -> dict:
    lexicon = scenario.lexicon()
    out = {}
    ords = paper.orderings(10, 0)
    for k in (0, 7):
        r = paper.run_proposed(scenario, features, ords[k], lexicon, ("refined", "paper"))
        out[str(k)] = {"correct_curve": r.correct_curve, "false_curve": r.false_curve,
                       "clusters": r.clusters, "errors": r.errors,
                       "splits": {name: {s: split_result(v) for s, v in d.items()} for name, d in r.splits.items()}}
    return out


def fleet_run(scenario) -> dict:
    out = {}
    for mode in ("refined", "paper"):
        pooled = PooledLearner(mode=mode)
        ords = paper.orderings(3, 5)
        for step in range(len(scenario)):
            for r, order in enumerate(ords):
                sit = scenario[order[step]]
                percepts = list(sit.truth.values())
                if step < 40:
                    percepts = [MERGE.get(p, p) for p in percepts]
                pooled.partial_fit(f"r{r}:{sit.situation}", percepts, text=sit.text)
                if 40 <= step < 80:
                    early = scenario[order[step - 40]]
                    pooled.relabel(f"r{r}:{early.situation}", list(early.truth.values()))
        out[mode] = {"pooled": engine_read_out(pooled.pooled, scenario),
                     "own": {ns: engine_read_out(l, scenario) for ns, l in sorted(pooled.own.items())},
                     "state": digest(pooled.get_state())}
        again = PooledLearner.from_state(pooled.get_state())
        out[mode]["from_state"] = digest(again.get_state())
    return out


def write_state_dir(scenario, path: Path) -> None:
    store = GroundingStore(path, snapshot_every=10**9, fsync=False)
    learner = store.recover(lambda snap: CrossSituationalLearner(), lambda l, rec: None)
    order = paper.orderings(1, 3)[0]
    for step, i in enumerate(order):
        sit = scenario[i]
        percepts = [MERGE.get(p, p) for p in sit.truth.values()]
        rec = {"op": "learn", "situation": sit.situation, "percepts": percepts, "text": sit.text,
               "revision": step}
        store.append(rec)
        apply_record(learner, rec, {})
        if step == 99:
            store.write_snapshot({"learner": learner.get_state(), "revisions": {}})
    for j, i in enumerate(order[:3]):
        sit = scenario[i]
        rec = {"op": "relabel", "situation": sit.situation, "percepts": list(sit.truth.values()),
               "revision": 200 + j}
        store.append(rec)
    store.close()


def read_state_dir(scenario, path: Path) -> dict:
    store = GroundingStore(path, snapshot_every=10**9, fsync=False)
    revisions: dict = {}
    learner = store.recover(lambda snap: CrossSituationalLearner() if snap is None
                            else CrossSituationalLearner.from_state(snap["learner"]),
                            lambda l, rec: apply_record(l, rec, revisions))
    store.close()
    return engine_read_out(learner, scenario)


def bayes_runs(scenario, features) -> dict:
    lexicon = scenario.lexicon()
    order = paper.orderings(2, 0)[0]
    batch = [{"situation": scenario[i].situation, "tokens": list(scenario[i].units),
              "features": baseline.baseline_features(features[i])} for i in order]
    model = BayesianGrounder(n_iter=100, seed=0).fit(batch)
    texts = [scenario[i].text for i in order[:30]]
    out = {"fit": {"mappings": model.mappings(), "situation_percepts": model.situation_percepts(),
                   "log_joint": model.log_joint_, "best_iteration": model.best_iteration_,
                   "start_log_joints": model.start_log_joints_, "word_modalities": model.word_modalities(),
                   "interpret_tokens": [model.interpret(list(scenario[i].units), features=b["features"])
                                        for i, b in zip(order, batch)],
                   "interpret_text": [model.interpret(t) for t in texts + ["lift up the coca cola now"]],
                   "predict": model.predict_components([b["features"] for b in batch])}}
    base = paper.run_baseline(scenario, features, paper.orderings(2, 0)[1], lexicon, seed=1)
    out["run_baseline"] = {s: split_result(r) for s, r in base.items()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--features", type=Path, required=True, help="the experiment's seed-0 features (.npz)")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", type=Path, help="directory to write the outputs to")
    g.add_argument("--check", type=Path, help="directory written before by --write")
    ap.add_argument("--skip-bayes", action="store_true")
    args = ap.parse_args(argv)
    scenario = Scenario(0)
    features = features_mod.load_features(args.features, 0)
    target = args.write or args.check
    if args.write:
        target.mkdir(parents=True, exist_ok=True)
        write_state_dir(scenario, target / "state-dir")
    parts = {"engine": lambda: engine_runs(scenario), "proposed": lambda: proposed_runs(scenario, features),
             "fleet": lambda: fleet_run(scenario), "state_dir": lambda: read_state_dir(scenario, target / "state-dir"),
             "bayes": lambda: bayes_runs(scenario, features)}
    failed = 0
    for name, run in parts.items():
        if name == "bayes" and args.skip_bayes:
            continue
        got = json.loads(json.dumps(canon(run())))
        path = target / f"{name}.json"
        if args.write:
            path.write_text(json.dumps(got, sort_keys=True))
            print(f"{name}: written ({path.stat().st_size} bytes)")
            continue
        want = json.loads(path.read_text())
        diff = first_difference(want, got)
        print(f"{name}: {'identical' if diff is None else 'DIFFERS at ' + diff}")
        failed += diff is not None
    return 1 if failed else 0


def first_difference(a, b, where: str = "") -> str | None:
    if type(a) is not type(b):
        return f"{where} ({type(a).__name__} vs {type(b).__name__})"
    if isinstance(a, dict):
        if a.keys() != b.keys():
            return f"{where} keys {sorted(set(a) ^ set(b))[:5]}"
        for k in a:
            d = first_difference(a[k], b[k], f"{where}/{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{where} length {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{where}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, float) and a != a and b != b:  # NaN (an accuracy over no words)
        return None
    return None if a == b else f"{where}: {a!r} vs {b!r}"


if __name__ == "__main__":
    sys.exit(main())
