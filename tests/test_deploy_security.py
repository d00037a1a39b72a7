"""The secured layouts with real Zenoh 1.10: TLS between routers, user/password, access control.

Routers run as their own processes from the shipped configurations (``deploy/configs``), with
trial certificates and passwords made at test time by ``deploy.security`` (openssl).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
import zenoh

from common.delivery import declare_publisher, declare_subscriber
from conftest import free_port, wait_for
from deploy.deployment import CONFIGS, load_deployment, materialize
from deploy.launcher import Stack
from deploy.security import make_test_etc, read_passwords

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make test certificates")


@pytest.fixture(scope="module")
def etc(tmp_path_factory) -> Path:
    return make_test_etc(tmp_path_factory.mktemp("etc"))


def _as(etc: Path, endpoint: str, user: str | None, password: str | None = None, tls: bool = False) -> zenoh.Config:
    """A client session configuration for ``user`` (its password from the test dictionary)."""
    c = {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}
    if tls:
        c["transport"] = {"link": {"tls": {"root_ca_certificate": str(etc / "certs" / "ca.pem")}}}
    if user:
        pw = password if password is not None else read_passwords(etc / "passwords.txt")[user]
        c.setdefault("transport", {})["auth"] = {"usrpwd": {"user": user, "password": pw}}
    return zenoh.Config.from_json5(json.dumps(c))


@pytest.fixture
def robot_router(etc, tmp_path):
    tcp, tls = free_port(), free_port()
    with Stack("robot", listen=[f"tcp/127.0.0.1:{tcp}", f"tls/127.0.0.1:{tls}"], etc=etc, services=[],
               run_dir=tmp_path / "robot") as stack:
        yield stack, f"tcp/127.0.0.1:{tcp}", f"tls/localhost:{tls}"


def test_shipped_configs_listen_on_loopback_only():
    for path in CONFIGS.glob("zenoh-*.json5"):
        conf = zenoh.Config.from_file(str(path))
        for e in json.loads(conf.get_json("listen/endpoints")):
            host = e.split("/", 1)[1].rsplit(":", 1)[0]
            assert host in ("127.0.0.1", "localhost", "[::1]"), f"{path.name} listens on {e}"
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, path.name


def test_without_credentials_or_with_a_wrong_password_the_router_refuses(robot_router, etc):
    _stack, tcp, _tls = robot_router
    with pytest.raises(zenoh.ZError):
        zenoh.open(_as(etc, tcp, None))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_as(etc, tcp, "robot", password="not-the-password"))
    with zenoh.open(_as(etc, tcp, "robot")):
        pass  # the right password is let in


def test_only_the_robot_publishes_robot_keys_and_services_only_their_own(robot_router, etc):
    _stack, tcp, _tls = robot_router
    got: list[tuple[str, str]] = []
    with zenoh.open(_as(etc, tcp, "perception")) as listener:
        listener.declare_subscriber("**", lambda s: got.append((str(s.key_expr), s.payload.to_string())))
        time.sleep(0.5)
        for user, key in [("robot", "robot/cloud"), ("robot", "hsr1/robot/utterance"), ("perception", "robot/cloud"),
                          ("client", "robot/utterance"), ("actions", "features/object"), ("robot", "features/object"),
                          ("actions", "features/action"), ("client", "grounding/updates")]:
            with zenoh.open(_as(etc, tcp, user)) as s:
                s.put(key, user)
                time.sleep(0.2)
        time.sleep(0.5)
    assert sorted(got) == sorted([("robot/cloud", "robot"), ("hsr1/robot/utterance", "robot"),
                                  ("features/action", "actions")])


def test_clients_may_query_grounding_but_not_answer_for_it(robot_router, etc):
    _stack, tcp, _tls = robot_router
    with zenoh.open(_as(etc, tcp, "client")) as impostor, zenoh.open(_as(etc, tcp, "client")) as asker:
        q = impostor.declare_queryable("grounding/mappings", lambda query: query.reply(query.key_expr, b"forged"))
        time.sleep(0.5)
        answers = [r for r in asker.get("grounding/mappings", timeout=1.5) if r.ok is not None]
        q.undeclare()
    assert answers == []


def test_two_routers_over_mutual_tls_carry_the_pipeline_keys_with_recovery(robot_router, etc, tmp_path):
    """Workstation router dials the robot's over mTLS; delivery helpers cross it, and a
    workstation-side subscriber that starts late still gets the history."""
    _robot, robot_tcp, robot_tls = robot_router
    ws_tcp = f"tcp/127.0.0.1:{free_port()}"
    with Stack("workstation", listen=[ws_tcp], connect=[robot_tls], etc=etc, services=[],
               run_dir=tmp_path / "ws") as ws:
        log = (tmp_path / "ws" / "router.log")
        with zenoh.open(_as(etc, robot_tcp, "perception")) as perception:
            pub = declare_publisher(perception, "features/object")
            got: list[str] = []
            for i in range(3):
                pub.put(f"s{i}")
            back: list[str] = []
            perception.declare_subscriber("**", lambda s: back.append(str(s.key_expr)))
            with zenoh.open(_as(etc, ws_tcp, "clustering")) as clustering:
                sub = declare_subscriber(clustering, "features/object", lambda s: got.append(s.payload.to_string()))
                assert wait_for(lambda: got[:3] == ["s0", "s1", "s2"], 10), (got, log.read_text())
                pub.put("s3")
                assert wait_for(lambda: "s3" in got, 5), got
                # What clustering may publish reaches the robot: its router recognized the
                # workstation's link (password and certificate CN) ...
                clustering.put("percepts/clusters", b"ok")
                assert wait_for(lambda: "percepts/clusters" in back, 5), back
                # ... and what it may not, does not, on either router.
                clustering.put("robot/cloud", b"forged")
                clustering.put("features/action", b"forged")
                time.sleep(0.5)
                sub.undeclare()
            pub.undeclare()
        assert "robot/cloud" not in back and "features/action" not in back, back
        assert ws.is_ready("router")


def test_a_router_without_the_workstation_certificate_is_refused(robot_router, etc, tmp_path):
    _robot, robot_tcp, robot_tls = robot_router
    dep = load_deployment("workstation")
    conf_path = materialize(dep.router_config, tmp_path / "no-cert.json5", mode="client", etc=etc, user="workstation",
                            listen=[], connect=[robot_tls])
    conf = zenoh.Config.from_file(str(conf_path))
    # Same CA and password, but no client certificate: mutual TLS must refuse the link.
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")
    conf.insert_json5("access_control/enabled", "false")
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)


def test_the_robot_driver_side_publishes_with_the_configuration_up_writes(etc, tmp_path):
    """`groundling simulate --zenoh-config <run>/zenoh/driver.json5` feeds the robot's perception."""
    import subprocess
    import sys

    from conftest import REPO

    tcp = free_port()
    with Stack("robot", listen=[f"tcp/127.0.0.1:{tcp}", f"tls/127.0.0.1:{free_port()}"], etc=etc,
               services=["perception"], run_dir=tmp_path / "robot") as stack:
        driver_conf = stack.run_dir / "zenoh" / "driver.json5"
        assert driver_conf.is_file()
        got: list[str] = []
        with zenoh.open(_as(etc, f"tcp/127.0.0.1:{tcp}", "actions")) as listener:
            listener.declare_subscriber("features/object", lambda s: got.append(str(s.key_expr)))
            r = subprocess.run([sys.executable, "-m", "deploy.cli", "simulate", "--zenoh-config", str(driver_conf),
                                "--count", "1", "--wait-for", "perception", "--wait-timeout", "30"],
                               cwd=REPO, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr
            assert wait_for(lambda: got, 20), stack.log_tail("perception")


def test_say_tells_a_put_the_router_drops_from_one_it_passes(robot_router, etc):
    """Behind the shipped ACL only the user robot may publish robot/utterance; `say` as the user client
    sees a matching subscriber but no pass through the router, and says so with exit 1."""
    import subprocess
    import sys

    from common.messages import Utterance, decode
    from conftest import REPO

    _stack, tcp, _tls = robot_router
    got: list[tuple[str, str]] = []
    with zenoh.open(_as(etc, tcp, "perception")) as listener:
        listener.declare_subscriber("robot/utterance",
                                    lambda s: got.append(decode(Utterance, s.payload.to_bytes()).situation))
        time.sleep(0.5)
        runs = {}
        for user in ("client", "robot"):
            runs[user] = subprocess.run(
                [sys.executable, "-m", "deploy.cli", "say", "lift the red cup", "--situation", f"by-{user}",
                 "--connect", tcp, "--user", user, "--passwords", str(etc / "passwords.txt"), "--timeout", "2"],
                cwd=REPO, capture_output=True, text=True, timeout=60)
        time.sleep(0.3)
    assert runs["client"].returncode == 1 and "did not pass the utterance" in runs["client"].stderr, runs["client"]
    assert runs["robot"].returncode == 0 and "published on robot/utterance" in runs["robot"].stderr, runs["robot"]
    assert set(got) == {"by-robot"}
