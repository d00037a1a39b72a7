"""Figures of words as people use them, with perfect percepts (the true concepts as percept IDs)
and on the Rollins corpus: what docs/grounding.md reports for one-shot words, homonyms and tutor
feedback.

- per vocabulary (``reconstructed``, ``paper``, ``homonyms``), 10 orderings of scenario seed 0: correct
  mappings after all 125 situations and at 60/40, the 60/40 held-out accuracy, every word heard
  in the first 75 (``experiments.proposed.run_perfect_percepts``, the experiment's ablation);
- homonyms: per ordering, the homonyms with every sense and the false senses of any word
  (``experiments.scoring.score_senses``);
- feedback on 10 % of the situations (``experiments.tutor.SimulatedTutor``): situations needed to
  reach 40 correct mappings with and without;
- Rollins (FGT coding): F1 in the file's order and over 12 shuffled orders, with the default
  engine and with one-shot words and senses off.

Run: ``python benchmarks/words_figures.py [VOCABULARY ...]`` (about 3 minutes of CPU; with
vocabularies named, those only and no Rollins).
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np

from experiments import paper
from experiments.proposed import run_perfect_percepts
from experiments.scoring import score_senses
from experiments.tutor import SimulatedTutor
from services.grounding import corpus
from services.grounding.engine import CrossSituationalLearner
from services.simulator.scenario import Scenario

ROLLINS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "corpora" / "fgt-rollins"


def robot(vocabulary: str) -> None:
    sc = Scenario(0, vocabulary=vocabulary)
    lexicon, senses = sc.lexicon(), sc.senses()
    full, split, heard, acc, homonyms, false, to40, to40_fb, given = [], [], [], [], [], [], [], [], []
    for k, order in enumerate(paper.orderings(10, 0)):
        curve: list = []
        homonym = senses if any(len(c) > 1 for c in senses.values()) else None
        r = run_perfect_percepts(sc, order, lexicon, curve=curve, senses=homonym)
        full.append(r["all"].correct_mappings)
        split.append(r["60/40"].correct_mappings)
        heard.append(len({u for i in order[:75] for u in sc[i].units}))
        acc.append(r["60/40"].test.accuracy())
        learner = CrossSituationalLearner()
        for i in order:
            learner.partial_fit(sc[i].situation, list(sc[i].truth.values()), text=sc[i].text)
        s = score_senses(learner.mappings(), {c: c for c in lexicon.values()}, senses)
        homonyms.append(s["complete"])
        false.append(s["false_senses"])
        tutor, taught = SimulatedTutor(0.1, k), []
        run_perfect_percepts(sc, order, lexicon, tutor=tutor, curve=taught, senses=homonym)
        to40.append(paper.situations_to_reach(np.array(curve), 40))
        to40_fb.append(paper.situations_to_reach(np.array(taught), 40))
        given.append(tutor.given)
    a = {m: float(np.mean([x[m] for x in acc])) for m in ("shape", "color", "action", "sentence")}
    print(f"{vocabulary}: all {np.mean(full):.1f} {full}; 60/40 {np.mean(split):.1f} {split}; words heard in "
          f"the first 75 {heard}; 60/40 accuracy " + ", ".join(f"{m} {v:.3f}" for m, v in a.items()))
    print(f"{vocabulary}: homonyms with every sense {homonyms} of {sum(len(c) > 1 for c in senses.values())}; "
          f"false senses {false}")
    print(f"{vocabulary}: situations to 40 correct, without feedback {to40} (mean {np.mean(to40):.1f}), with "
          f"feedback on 10 % {to40_fb} (mean {np.mean(to40_fb):.1f}), feedback given {given}")


def rollins() -> None:
    if not ROLLINS.is_dir():
        print(f"Rollins: {ROLLINS} absent")
        return
    situations, gold = corpus.read_corpus_and_gold(ROLLINS / "rollins-fgt.txt", ROLLINS / "rollins-fgt.gold")
    for name, params in (("default", {}), ("no one-shot words, no senses", {"one_shot_max": 0, "sense_min_count": 0})):
        f1 = []
        for seed in range(-1, 12):
            order = list(situations)
            if seed >= 0:
                random.Random(seed).shuffle(order)
            f1.append(corpus.score(corpus.lexicon(corpus.learn(order, CrossSituationalLearner(**params))), gold)["f1"])
        print(f"Rollins {name:<30} F1 file order {f1[0]:.3f}; 12 shuffled orders mean {np.mean(f1[1:]):.3f} "
              f"sd {np.std(f1[1:]):.3f} min {min(f1[1:]):.3f} max {max(f1[1:]):.3f}")


def main() -> None:
    import sys

    for vocabulary in sys.argv[1:] or ("reconstructed", "paper", "homonyms"):
        robot(vocabulary)
    if len(sys.argv) == 1:
        rollins()


if __name__ == "__main__":
    main()
