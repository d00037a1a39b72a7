"""``groundling replay``: recorded PCD scenes published as PointCloud messages on robot/cloud."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import PointCloud, decode
from services.perception.cli import situation_names
from services.perception.pcd import read_pcd
from conftest import wait_for

REPO = Path(__file__).resolve().parents[1]


def test_situation_names_are_stable_and_distinct(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    names = situation_names(["x/learn0.pcd", "x/learn0.pcd", str(tmp_path / "a" / "learn0.pcd"), "milk.pcd"],
                            "replay:")
    assert names == ["replay:learn0", "replay:learn0", "replay:learn0-2", "replay:milk"]


def test_replay_publishes_real_scenes(shared_data: Path, router: str, zsession: zenoh.Session) -> None:
    files = [shared_data / "mosd-learn" / "learn3.pcd", shared_data / "pcl" / "milk.pcd",
             shared_data / "pcl" / "table_scene_mug_stereo_textured.pcd"]
    keys = Keys("bench7")
    got: list[PointCloud] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        msg = decode(PointCloud, sample.payload.to_bytes())
        with lock:
            got.append(msg)

    sub = zsession.declare_subscriber(keys.cloud, on_sample)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "replay", *map(str, files), "--connect", router,
             "--namespace", "bench7", "--rate", "20", "--situation-prefix", "t:", "--json"],
            cwd=REPO, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        report = json.loads(res.stdout)
        assert report == {"published": 3, "failed": 0,
                          "situations": ["t:learn3", "t:milk", "t:table_scene_mug_stereo_textured"]}
        assert wait_for(lambda: len(got) == 3, timeout=20)
    finally:
        sub.undeclare()
    by_situation = {m.situation: m for m in got}
    for path, situation in zip(files, report["situations"]):
        msg, cloud = by_situation[situation], read_pcd(path)
        assert (msg.width, msg.height) == (cloud.width, cloud.height)
        np.testing.assert_array_equal(msg.points, cloud.points)
        if cloud.colors is None:
            assert msg.colors is None
        else:
            np.testing.assert_array_equal(msg.colors, cloud.colors)
        np.testing.assert_array_equal(msg.viewpoint, cloud.origin)
        assert msg.frame == "camera" and msg.stamp > 0


def test_replay_reports_unreadable_files(router: str, tmp_path: Path) -> None:
    bad = tmp_path / "bad.pcd"
    bad.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n")
    res = subprocess.run([sys.executable, "-m", "deploy.cli", "replay", str(bad), "--connect", router,
                          "--rate", "0", "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    assert json.loads(res.stdout) == {"published": 0, "failed": 1, "situations": []}
    assert "bad.pcd" in res.stderr
    res = subprocess.run([sys.executable, "-m", "deploy.cli", "replay", str(tmp_path / "missing.pcd"),
                          "--connect", router], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "missing.pcd" in res.stderr
