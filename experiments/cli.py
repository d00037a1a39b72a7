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
    parser.add_argument("--features", metavar="FILE", default=None,
                        help="replay the features saved in FILE (a --features-cache file, made by any code: the "
                             "very features an earlier run used) instead of rendering and perceiving the scenes")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes rendering and perceiving the situations (one per CPU, at most 2)")
    parser.add_argument("--perfect-percepts", action="store_true",
                        help="also report the ablation: the grounding engine fed the true concepts (labels) as percepts")
    parser.add_argument("--vocabulary", choices=sorted(VOCABULARIES), default=DEFAULT_VOCABULARY,
                        help="the tutor's words: the reconstruction of the paper's table, the paper-faithful "
                             "words with their uneven frequencies, or those with homonyms (docs/experiment.md); "
                             "several objects: the reconstruction only")
    parser.add_argument("--feedback", type=float, default=0.0, metavar="SHARE",
                        help="also run every ordering with a simulated tutor giving feedback on this share of "
                             "the situations (0.1: 10 %%); summary.json's feedback: situations to reach 40 "
                             "correct mappings with and without (one object only)")
    parser.add_argument("--objects", type=int, default=1, metavar="K",
                        help="objects side by side in every scene, 1 to 4; the instruction names one of them "
                             "(1: the paper's experiment)")
    parser.add_argument("--situations", type=int, default=None, metavar="N",
                        help="situations learned in each ordering with several objects; 250 when not given "
                             "(one object: always the paper's 125)")
    parser.add_argument("--new-scenes", type=int, default=None, metavar="M",
                        help="with several objects: scenes never seen in learning whose instruction is resolved "
                             "to an object after learning; 100 when not given")
    parser.add_argument("--beside", metavar="SUMMARY", default=None,
                        help="with several objects: the summary.json of a one-object run, whose learning curve "
                             "the scenes figure draws beside this one's")
    parser.add_argument("--json", action="store_true", help="print summary.json on standard output")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(name: str, args: argparse.Namespace) -> int:
    from experiments import figures, paper

    if args.orderings < 1:
        print("--orderings must be >= 1", file=sys.stderr)
        return 2
    objects = getattr(args, "objects", 1)
    situations, new_scenes = getattr(args, "situations", None), getattr(args, "new_scenes", None)
    if not 1 <= objects <= 4:
        print("--objects must be 1 to 4", file=sys.stderr)
        return 2
    if objects == 1 and (situations not in (None, 125) or new_scenes):
        print("--situations and --new-scenes need --objects 2 or more (one object: the paper's 125 situations)",
              file=sys.stderr)
        return 2
    if (situations is not None and situations < 2) or (new_scenes is not None and new_scenes < 0):
        print("--situations must be >= 2 and --new-scenes >= 0", file=sys.stderr)
        return 2
    vocabulary = getattr(args, "vocabulary", DEFAULT_VOCABULARY)
    feedback = getattr(args, "feedback", 0.0)
    if not 0.0 <= feedback <= 1.0:
        print("--feedback must be a share, 0 to 1", file=sys.stderr)
        return 2
    if objects > 1 and (vocabulary != DEFAULT_VOCABULARY or feedback > 0):
        # the scenes' learner and scoring know neither homonyms nor a tutor: refused, not mis-scored
        print(f"--vocabulary {vocabulary} and --feedback take one object per scene (--objects 1); scenes of "
              f"several objects use the {DEFAULT_VOCABULARY} vocabulary without feedback", file=sys.stderr)
        return 2
    features = None
    if getattr(args, "features", None):
        from experiments.features import load_features

        try:
            features = load_features(args.features, args.seed, use_marks=not args.automatic_split,
                                     objects=objects, any_code=True)
        except (OSError, KeyError, ValueError) as exc:
            print(f"--features {args.features}: {exc}", file=sys.stderr)
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = paper.run_experiment(args.orderings, args.seed, baseline=not args.no_baseline,
                                  use_marks=not args.automatic_split, progress=not args.quiet,
                                  features=features,
                                  workers=args.workers, perfect_percepts=args.perfect_percepts,
                                  features_cache=args.features_cache, objects=objects, situations=situations,
                                  new_scenes=new_scenes, vocabulary=vocabulary, feedback=feedback)
    summary = paper.summarize(result)
    summary["actions_split"] = "automatic" if args.automatic_split else "marks"
    summary["vocabulary_name"] = vocabulary
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(figures.markdown(summary))
    paths = figures.write_figures(summary, out)
    if objects > 1:
        beside = json.loads(Path(args.beside).read_text()) if getattr(args, "beside", None) else None
        paths.append(figures.plot_scenes(summary, out / "scenes.png", beside))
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
            print(f"feedback on {100 * feedback:.0f} % of situations ({f['given_mean']:.1f} given per ordering): "
                  f"situations to reach {f['target_correct']} correct mappings {f['situations_to_target_with']} "
                  f"(mean {f['situations_to_target_with_mean']}), without {f['situations_to_target_without']} "
                  f"(mean {f['situations_to_target_without_mean']})")
        for name, entry in summary.get("scenes", {}).items():
            r = entry.get("referents")
            if r:
                print(f"{name}: referent resolution on {r['scenes_per_ordering']} new scenes "
                      f"{100 * r['referent_accuracy_mean']:.1f} %, action {100 * r['action_accuracy_mean']:.1f} %, "
                      f"unresolved {r['unresolved_mean']:.1f} per ordering")
        if summary["baseline"].get("status") != "run":
            print(f"baseline: not run ({summary['baseline'].get('reason', '')})")
        print(f"wrote {out / 'summary.json'}, {out / 'summary.md'}, " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0
