"""``groundling demo --objects K``: scenes of several objects through the whole stack as processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import free_port
from deploy.demo_scenes import MATCH_RADIUS, object_truth
from services.simulator.scenario import Scenario
from services.simulator.scene import table_plane

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_perceived_objects_are_told_apart_by_their_place_on_the_table():
    sit = Scenario(0, objects=3, count=125)[4]
    plane = table_plane(sit.scene)
    centres = sit.scene.camera.world_to_camera(np.stack([o.position for o in sit.scene.objects]))
    up = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
    # perception's centroids sit above the base centres (and a little off): listed in another order
    centroids = {7: centres[2] + 0.06 * up + [0.02, 0, 0], 3: centres[0] + 0.09 * up, 5: centres[1] + 0.03 * up}
    assert object_truth(sit, plane, centroids) == {7: 2, 3: 0, 5: 1}
    far = {0: centres[0] + [MATCH_RADIUS + 0.3, 0, 0]}
    assert object_truth(sit, plane, far) == {0: -1}


@pytest.mark.slow
def test_demo_with_two_objects_learns_and_resolves_instructions(tmp_path):
    out = tmp_path / "demo"
    n, new = 6, 2
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "demo", "--objects", "2", "--situations", str(n), "--new-scenes",
         str(new), "--json", "--listen", f"tcp/127.0.0.1:{free_port()}", "--out", str(out), "--timeout", "20"],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    assert result == json.loads((out / "demo.json").read_text())
    # every situation learned, each scene's two objects published by clustering and told apart
    assert result["situations_played"] == result["situations_grounded"] == n
    assert result["objects"] == 2 and result["scenes_with_every_object"] == n
    assert result["objects_matched"] == 2 * n
    assert result["correct_mappings"] > 0 and result["failed"] == []
    # grounding/interpret?situation= answered for every played and new scene, most played ones right
    played, unseen = result["referents"]["played"], result["referents"]["new"]
    assert played["asked"] == n and unseen["scenes"] == unseen["asked"] == new
    assert played["referent_right"] >= n // 2, played
