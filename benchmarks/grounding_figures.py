"""The engine's figures: the paper's vocabulary with perfect percepts (both modes), and Rollins.

For each mode, 10 seeded orderings of the 125 situations: correct mappings out of 45 when all are
learned, and with the first 60 % learned and the rest held out, the correct mappings and the
shape / colour / action accuracy of the held-out sentences' words (interpreted from their text);
whether "the" was detected as auxiliary in every run, and which words were. Then the Rollins corpus
with the fixed defaults (``groundling corpus`` gives the same numbers), each mechanism's share
and F1 over 12 seeded shuffles of the corpus's order.

Run: ``.venv/bin/python benchmarks/grounding_figures.py`` (about 60 s).
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np

from services.grounding import corpus
from services.grounding.engine import CrossSituationalLearner
from services.simulator import vocabulary as V

ROLLINS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "corpora" / "fgt-rollins"


def run(mode: str, seed: int, fraction: float):
    learner = CrossSituationalLearner(mode)
    situations = list(V.scenario(seed))
    n = int(round(fraction * len(situations)))
    for i, (combo, sentence) in enumerate(situations[:n]):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    accuracy = V.held_out_accuracy(lambda text: learner.interpret(text=text), situations[n:])
    m = learner.mappings()
    return V.correct_mappings(m), m["auxiliary"], accuracy


def main() -> None:
    for mode in ("refined", "paper"):
        for fraction in (1.0, 0.6):
            res = [run(mode, seed, fraction) for seed in range(10)]
            scores = [r[0] for r in res]
            line = (f"{mode:<8} {'all' if fraction == 1 else '60/40':<6} correct mappings "
                    f"{np.mean(scores):.1f} +- {np.std(scores):.2f} of 45 {scores}")
            if fraction < 1:
                acc = {k: np.mean([r[2][k] for r in res]) for k in V.MODALITIES}
                line += "  held-out accuracy " + " ".join(f"{k} {v:.3f}" for k, v in acc.items())
            auxes = sorted({w for r in res for w in r[1]})
            line += f"  'the' auxiliary in all runs: {all('the' in r[1] for r in res)}; auxiliary seen: {auxes}"
            print(line)
    if not ROLLINS.is_dir():
        print(f"Rollins: {ROLLINS} absent")
        return
    situations, gold = corpus.read_corpus_and_gold(ROLLINS / "rollins-fgt.txt", ROLLINS / "rollins-fgt.gold")
    for mode in ("refined", "paper"):
        t, c = time.perf_counter(), time.process_time()
        learner = corpus.learn(situations, CrossSituationalLearner(mode))
        lex = corpus.lexicon(learner)
        seconds, cpu = time.perf_counter() - t, time.process_time() - c
        s = corpus.score(lex, gold)
        print(f"Rollins {mode:<8} P {s['precision']:.3f} R {s['recall']:.3f} F1 {s['f1']:.3f} "
              f"({s['correct']} of {s['lexicon_size']} correct; {len(situations)} situations in "
              f"{seconds * 1000:.0f} ms wall, {cpu * 1000:.0f} ms CPU)")
    # each mechanism's share (the others kept), and the file's order against shuffled orders
    variants = {
        "default": ({}, {}),
        "no inflections": ({}, {"inflections": ()}),
        "no null word": ({"null_word": 0.0}, {}),
        "fixed chance 1e-3": ({}, {"max_chance": 1e-3}),
        "none (null 0, no infl., 1e-3, conf 0.4)": ({"null_word": 0.0},
                                                     {"inflections": (), "max_chance": 1e-3,
                                                      "min_confidence": 0.4}),
    }
    for name, (params, rule) in variants.items():
        f1 = []
        for seed in range(-1, 12):
            order = list(situations)
            if seed >= 0:
                random.Random(seed).shuffle(order)
            lex = corpus.lexicon(corpus.learn(order, CrossSituationalLearner(**params)), **rule)
            f1.append(corpus.score(lex, gold)["f1"])
        print(f"Rollins refined, {name:<40} F1 file order {f1[0]:.3f}; 12 shuffled orders "
              f"mean {np.mean(f1[1:]):.3f} sd {np.std(f1[1:]):.3f} min {min(f1[1:]):.3f} "
              f"max {max(f1[1:]):.3f}")


if __name__ == "__main__":
    main()
