"""The simulated scenario as a ROS 2 recording, replayed into the whole stack: situations cut and
mappings learned, scored as ``groundling demo`` scores them.

    python benchmarks/ros2_replay_scenario.py out/scenario.mcap [--rate 20] [--seed 0]

The bag comes from ``groundling simulate --bag out/scenario.mcap`` (the same seed). The stack is
``groundling up``'s one-host layout on a free loopback port, from empty state; ``groundling
replay-bag`` plays the bag into it. The k-th utterance heard on ``robot/utterance`` is scenario
situation k (the cutter's IDs are times, not indices). Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.keys import Keys  # noqa: E402
from common.messages import Mappings, PerceptClusters, Utterance, decode  # noqa: E402
from common.wire import unpackb  # noqa: E402
from common.zenoh_config import build_config  # noqa: E402


def replay_scenario(bag: str, rate: float = 20.0, seed: int = 0, settle: float = 120.0) -> dict:
    """Replay ``bag`` into a fresh one-host stack; what was cut, grounded and learned (module doc).

    ``tests/test_ros2_bag.py`` runs this on a few situations; this script on the whole scenario.
    """
    from deploy.demo import query_mappings
    from deploy.launcher import Stack
    from experiments.scoring import majority_concepts, score_mappings
    from services.simulator.scenario import Scenario

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = Path(tempfile.mkdtemp(prefix="ros2-replay-"))
    keys = Keys()
    order: list[str] = []
    texts: list[str] = []
    percepts: dict[str, list[str]] = {}
    grounded = [0]
    lock = threading.Lock()

    def on_utterance(sample):
        u = decode(Utterance, sample.payload.to_bytes())
        with lock:
            if u.situation not in order:
                order.append(u.situation)
                texts.append(u.text)

    def on_clusters(sample):
        c = decode(PerceptClusters, sample.payload.to_bytes())
        with lock:
            percepts[c.situation] = list(c.percepts)
            for sid, plist in c.relabeled.items():
                percepts[sid] = list(plist)

    def on_update(sample):
        m = Mappings.from_wire(unpackb(sample.payload.to_bytes()))
        with lock:
            grounded[0] = max(grounded[0], m.situations)

    t0 = time.monotonic()
    with Stack("one-host", listen=[endpoint], run_dir=run_dir / "run", state_dir=run_dir / "state") as _stack, \
            zenoh.open(build_config("client", connect=[endpoint])) as session:
        subs = [session.declare_subscriber(keys.utterance, on_utterance),
                session.declare_subscriber(keys.clusters, on_clusters),
                session.declare_subscriber(keys.updates, on_update)]
        res = subprocess.run([sys.executable, "-m", "deploy.cli", "replay-bag", str(bag), "--connect", endpoint,
                              "--rate", str(rate), "--log-level", "WARNING"], cwd=REPO,
                             capture_output=True, text=True)
        replay_seconds = time.monotonic() - t0
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline:
            with lock:
                if order and grounded[0] >= len(order):
                    break
            time.sleep(0.5)
        time.sleep(3.0)  # late relabels
        mappings = query_mappings(session, keys)
        for s in subs:
            s.undeclare()
    scenario = Scenario(seed)
    truth = {sid: scenario[k].truth for k, sid in enumerate(order)}
    majority = majority_concepts({sid: p for sid, p in percepts.items() if sid in truth}, truth)
    lexicon: dict[str, str] = {}
    for k in range(len(order)):
        for unit, concept in zip(scenario[k].units, scenario[k].concepts):
            lexicon.setdefault(unit, concept)
    correct, false = score_mappings(mappings, majority, lexicon)
    texts_match = texts == [scenario[k].text for k in range(len(texts))]
    shutil.rmtree(run_dir, ignore_errors=True)
    return {"replay_exit": res.returncode, "replay_stderr_tail": res.stderr.splitlines()[-3:],
            "situations_cut": len(order), "situations_grounded": mappings["situations"],
            "situations_with_percepts": sum(1 for sid in order if percepts.get(sid)),
            "vocabulary": len(lexicon), "correct_mappings": correct, "false_mappings": false,
            "texts_match": texts_match, "seconds": round(time.monotonic() - t0, 1),
            "replay_seconds": round(replay_seconds, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--settle", type=float, default=120.0, help="seconds to wait for grounding after the replay")
    args = ap.parse_args()
    print(json.dumps(replay_scenario(args.bag, args.rate, args.seed, args.settle), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
