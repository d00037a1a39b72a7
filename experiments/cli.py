"""``groundling experiment --out DIR``: the paper's experiment; summary.json, summary.md and figures."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from services.simulator.vocabulary import DEFAULT_VOCABULARY, VOCABULARIES


def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="where summary.json, summary.md and the PNG figures go")
    parser.add_argument("--orderings", type=int, default=10, help="orderings of the 125 situations (the paper: 10)")
    parser.add_argument("--seed", type=int, default=0, help="scenario and orderings seed")
    parser.add_argument("--no-baseline", action="store_true", help="skip the Bayesian baseline")
    parser.add_argument("--automatic-split", action="store_true",
                        help="split actions from the joint channels alone, ignoring the teleoperator's marks")
    parser.add_argument("--features-cache", metavar="DIR", default=None,
                        help="keep the rendered and perceived features in DIR, under a name that follows "
                             "the code, and reuse them")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes rendering and perceiving the situations (one per CPU, at most 2)")
    parser.add_argument("--perfect-percepts", action="store_true",
                        help="also report the ablation: the grounding engine fed the true concepts (labels) as percepts")
    parser.add_argument("--vocabulary", choices=sorted(VOCABULARIES), default=DEFAULT_VOCABULARY,
                        help="the tutor's words: the reconstruction of the paper's table, the paper-faithful "
                             "words with their uneven frequencies, or those with homonyms (docs/experiment.md)")
    parser.add_argument("--feedback", type=float, default=0.0, metavar="SHARE",
                        help="also run every ordering with a simulated tutor giving feedback on this share of "
                             "the situations (0.1: 10 %%); summary.json's feedback: situations to reach 40 "
                             "correct mappings with and without")
    parser.add_argument("--json", action="store_true", help="print summary.json on standard output")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(name: str, args: argparse.Namespace) -> int:
    from experiments import figures, paper

    if args.orderings < 1:
        print("--orderings must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = paper.run_experiment(args.orderings, args.seed, baseline=not args.no_baseline,
                                  use_marks=not args.automatic_split, progress=not args.quiet,
                                  workers=args.workers, perfect_percepts=args.perfect_percepts,
                                  features_cache=args.features_cache, vocabulary=args.vocabulary,
                                  feedback=args.feedback)
    summary = paper.summarize(result)
    summary["actions_split"] = "automatic" if args.automatic_split else "marks"
    summary["vocabulary_name"] = args.vocabulary
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(figures.markdown(summary))
    paths = figures.write_figures(summary, out)
    if args.json:
        print(json.dumps(summary))
    else:
        for split in paper.SPLITS:
            p = summary["proposed"][split]
            acc = ", ".join(f"{k} {100 * v:.1f} %" for k, v in p["accuracy"].items())
            print(f"proposed {split}: correct mappings {p['correct_mappings_mean']:.1f} ± {p['correct_mappings_sd']:.1f}, "
                  f"false {p['false_mappings_mean']:.1f}; accuracy {acc}")
            b = summary["baseline"]
            if b.get("status") == "run":
                acc = ", ".join(f"{k} {100 * v:.1f} %" for k, v in b[split]["accuracy"].items())
                print(f"baseline {split}: correct mappings {b[split]['correct_mappings_mean']:.1f} ± "
                      f"{b[split]['correct_mappings_sd']:.1f}, false {b[split]['false_mappings_mean']:.1f}; accuracy {acc}")
        if "feedback" in summary:
            f = summary["feedback"]
            print(f"feedback on {100 * args.feedback:.0f} % of situations ({f['given_mean']:.1f} given per ordering): "
                  f"situations to reach {f['target_correct']} correct mappings {f['situations_to_target_with']} "
                  f"(mean {f['situations_to_target_with_mean']}), without {f['situations_to_target_without']} "
                  f"(mean {f['situations_to_target_without_mean']})")
        if summary["baseline"].get("status") != "run":
            print(f"baseline: not run ({summary['baseline'].get('reason', '')})")
        print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0
