"""The repository's tree at a git revision, exported for a benchmark's baseline run.

A benchmark that compares this code with an older commit runs both side by side in one invocation;
the baseline's code is unpacked with ``git archive`` into a scratch directory, so no work tree is
touched and the baseline imports its own ``services`` (``PYTHONPATH=<tree>``).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def export_tree(revision: str, into: Path) -> Path:
    """Unpack the tree of git ``revision`` into ``into`` (created) and return ``into``."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", revision], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into
