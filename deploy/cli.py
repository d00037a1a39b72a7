"""The ``groundling`` command: one entry point for what users run.

Each subcommand lives in the module of the stage it belongs to; that module defines
``add_arguments(name, parser)`` and ``run(name, args) -> int``. Modules are imported only when
their subcommand runs, so ``groundling query`` does not pay for importing Open3D.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.runtime import HelpFormatter

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("deploy.demo", "the main job: router, every service as a process, the simulated robot, the mappings"),
    "up": ("deploy.launcher", "run a router and services as a deployment"),
    "status": ("deploy.client", "list the services alive on the network"),
    "query": ("deploy.client", "read the learned mappings (all, one word or one percept)"),
    "interpret": ("deploy.client", "ground an instruction word by word"),
    "say": ("deploy.client", "publish an utterance for a situation"),
    "feedback": ("deploy.client", "tutor feedback: a word does or does not refer to an object or percept"),
    "simulate": ("services.simulator.cli", "the simulated robot, publishing on robot/*"),
    "replay-bag": ("deploy.replay_bag", "play a rosbag2 (MCAP, sqlite3) or ROS 1 bag into the stack, situations cut from its streams"),
    "replay": ("services.perception.cli", "publish recorded PCD clouds on robot/cloud"),
    "vfh": ("services.perception.cli", "the VFH of one object cloud"),
    "evaluate-segmentation": ("services.perception.evaluation", "segment labelled PCD scenes; precision, recall, F1"),
    "view": ("deploy.view", "watch a running stack in Rerun: scenes, segments, percepts, the lexicon"),
    "experiment": ("experiments.cli", "the paper's experiment: figures, summary.md, summary.json"),
    "corpus": ("services.grounding.corpus", "learn from a word-object corpus; precision, recall, F1"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The top-level parser; only the chosen subcommand's module is imported to add its options."""
    parser = argparse.ArgumentParser(prog="groundling", description=__doc__.splitlines()[0],
                                     formatter_class=HelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        if name == chosen:
            importlib.import_module(module).add_arguments(name, p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    module = importlib.import_module(COMMANDS[args.command][0])
    return int(module.run(args.command, args) or 0)


if __name__ == "__main__":
    sys.exit(main())
