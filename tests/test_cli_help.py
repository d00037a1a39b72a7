"""Every command's --help: defaults come from argparse, never retyped by hand into a help string."""

from __future__ import annotations

import importlib
import re

import pytest

from deploy.cli import COMMANDS, build_parser

#: argparse's own note, at the very end of an option's help
ARGPARSE_DEFAULT = re.compile(r"\s*\(default: [^()]*\)$")

ENTRY_POINTS = ["services.perception.__main__", "services.actions.__main__", "services.grounding.__main__",
                "services.clustering.__main__", "services.ros2.__main__",
                "services.simulator.__main__", "deploy.router", "deploy.security", "experiments.fleet"]


def _option_helps(text: str) -> list[str]:
    """Each option's help of a --help text, joined onto one line."""
    body = text.split("options:", 1)[1]
    blocks = re.split(r"\n  (?=-)", body)
    return [" ".join(b.split()) for b in blocks if b.strip()]


def _check(text: str) -> None:
    helps = _option_helps(text)
    assert helps
    for h in helps:
        # what is left once argparse's note is off must not name a default again ("(default 5)")
        assert not re.search(r"\bdefault\b", ARGPARSE_DEFAULT.sub("", h)), h


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_groundling_subcommand_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser([command]).parse_args([command, "--help"])
    assert exit_.value.code == 0
    _check(capsys.readouterr().out)


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_entry_point_help(module, capsys):
    with pytest.raises(SystemExit) as exit_:
        importlib.import_module(module).main(["--help"])
    assert exit_.value.code == 0
    _check(capsys.readouterr().out)


def test_a_default_is_shown_once_and_none_is_not_shown(capsys):
    with pytest.raises(SystemExit):
        build_parser(["demo"]).parse_args(["demo", "--help"])
    helps = {h.split()[0]: h for h in _option_helps(capsys.readouterr().out)}
    assert helps["--timeout"].endswith("(default: 30.0)")
    assert "(default" not in helps["--json"]  # a flag's False says nothing
