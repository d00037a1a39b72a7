"""``python -m services.simulator``: the simulated robot publishing the paper's scenario on ``robot/*``."""

from __future__ import annotations

import argparse
import sys

from common.runtime import HelpFormatter
from services.simulator.robot import add_arguments, main_with_args


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.simulator", formatter_class=HelpFormatter,
                                     description="The simulated robot: publishes robot/cloud, robot/utterance and "
                                                 "robot/joints for each situation of the paper's scenario.")
    add_arguments(parser)
    return main_with_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
