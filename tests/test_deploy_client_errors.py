"""Client commands that say what went wrong: ``say`` with nobody to receive it exits non-zero, and a
router refusing the credentials is told apart from no router at all."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from conftest import REPO, free_port
from deploy.launcher import Stack
from deploy.security import make_test_etc


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def test_say_with_no_subscriber_exits_non_zero_and_says_why(router):
    r = _cli("say", "lift the red cup", "--situation", "s1", "--connect", router, "--timeout", "1")
    assert r.returncode == 1 and "nothing receives robot/utterance" in r.stderr, r


def test_say_reaches_a_subscriber(router, zsession):
    from common.messages import Utterance, decode

    got = []
    sub = zsession.declare_subscriber("robot/utterance", lambda s: got.append(decode(Utterance, s.payload.to_bytes())))
    r = _cli("say", "lift the red cup", "--situation", "s1", "--connect", router)
    sub.undeclare()
    assert r.returncode == 0, r
    assert got and {u.text for u in got} == {"lift the red cup"}  # a repeat until confirmed is harmless


def test_no_router_is_told_apart_from_a_refusing_router(tmp_path):
    r = _cli("status", "--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "1")
    assert r.returncode == 1 and "no router at" in r.stderr, r
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    etc = make_test_etc(tmp_path / "etc")
    wrong = tmp_path / "wrong.txt"
    wrong.write_text("client:not-the-password\n")
    tcp = free_port()
    with Stack("robot", listen=[f"tcp/127.0.0.1:{tcp}"], etc=etc, services=[], run_dir=tmp_path / "robot"):
        for cmd in (["status"], ["query"]):
            r = _cli(*cmd, "--connect", f"tcp/127.0.0.1:{tcp}", "--user", "client", "--passwords", str(wrong),
                     "--timeout", "1")
            assert r.returncode == 1 and "refused by the router" in r.stderr and "credentials?" in r.stderr, r
