"""The per-frame point budget: an oversized cloud is strided down with a warning, so it delays the
next situations by a fraction of a second, and their objects still reach clustering in time."""

from __future__ import annotations

import numpy as np
import zenoh

from common.keys import Keys
from common.messages import ActionFeatures, ObjectFeatures, PerceptClusters, PointCloud, decode, encode
from conftest import wait_for
from services.perception.node import MAX_POINTS, MAX_UNORGANIZED_POINTS, within_point_budget

K = Keys()


def test_an_organized_cloud_over_budget_keeps_every_kth_row_and_column():
    h, w = 1920, 2560
    pts = np.arange(h * w * 3, dtype=np.float32).reshape(-1, 3)
    cols = (np.arange(h * w * 3) % 256).astype(np.uint8).reshape(-1, 3)
    small, k = within_point_budget(PointCloud("s", pts, width=w, height=h, colors=cols))
    assert k == 4 and (small.height, small.width) == (480, 640) and small.points.shape[0] <= MAX_POINTS
    grid = pts.reshape(h, w, 3)
    np.testing.assert_array_equal(small.points.reshape(480, 640, 3), grid[::4, ::4])
    np.testing.assert_array_equal(small.colors.reshape(480, 640, 3), cols.reshape(h, w, 3)[::4, ::4])
    assert small.points.base is None or small.points.base is not pts  # a copy, not a view on the payload


def test_an_unorganized_cloud_over_budget_keeps_every_kth_point_and_small_clouds_pass():
    pts = np.zeros((4_370_000, 3), np.float32)
    small, k = within_point_budget(PointCloud("s", pts, width=len(pts)))
    assert small.points.shape[0] <= MAX_UNORGANIZED_POINTS and small.width == small.points.shape[0] and k == 43
    vga = PointCloud("s", np.zeros((MAX_POINTS, 3), np.float32), width=640, height=480)
    assert within_point_budget(vga) == (vga, 1)


def test_three_real_situations_after_a_50_mb_cloud_keep_their_objects(start_service, zsession, tmp_path):
    from services.simulator.scenario import Scenario

    perception = start_service("perception")
    clustering = start_service("clustering", "--state-dir", str(tmp_path / "clu"), "--wait", "5")
    got: dict[str, PerceptClusters] = {}
    objects: dict[str, int] = {}
    subs = [zsession.declare_subscriber(K.clusters, lambda s: got.setdefault(
                (m := decode(PerceptClusters, s.payload.to_bytes())).situation, m)),
            zsession.declare_subscriber(K.object_features, lambda s: objects.setdefault(
                (m := decode(ObjectFeatures, s.payload.to_bytes())).situation, len(m.objects)))]
    rng = np.random.default_rng(0)
    huge = rng.uniform(-2, 2, (4_370_000, 3)).astype(np.float32)
    payload = encode(PointCloud("huge", huge, width=len(huge)))
    assert len(payload) > 50e6
    zsession.put(K.cloud, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    scenario = Scenario(0)
    real = [scenario[i] for i in range(3)]
    for s in real:
        zsession.put(K.cloud, encode(s.cloud_message()), congestion_control=zenoh.CongestionControl.BLOCK)
        zsession.put(K.action_features, encode(ActionFeatures(s.situation, rng.normal(0, 1, 30).astype(np.float32), 3)))
    assert wait_for(lambda: all(s.situation in got for s in real), 90), (perception.log(), clustering.log())
    for sub in subs:
        sub.undeclare()
    log = clustering.log()
    for s in real:
        # perception found the object and clustering had it when it clustered the situation
        assert objects.get(s.situation, 0) >= 1, perception.log()
        assert f"situation {s.situation}: no objects after" not in log and f"late objects of situation {s.situation}" \
            not in log, f"{perception.log()}\n{log}"
    assert "situation huge: 4370000 points" in perception.log() and "over the per-frame budget" in perception.log()
