"""The perception service as its own process behind an in-process router: real scenes published on
robot/cloud give features/object with the labelled objects; bad clouds are logged or give no
objects, and the service goes on with the next cloud."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from common.keys import Keys
from common.messages import ObjectFeatures, PointCloud, decode, encode
from common.wire import pack_array
from services.perception.color import N_BINS as COLOR_BINS
from services.perception.evaluation import ground_truth
from services.perception.pcd import read_pcd
from conftest import wait_for

K = Keys()


def _cloud(path: Path, situation: str) -> tuple[PointCloud, list[np.ndarray]]:
    c = read_pcd(path)
    msg = PointCloud(situation=situation, points=c.points, width=c.width, height=c.height, colors=c.colors,
                     stamp=time.time(), viewpoint=list(c.origin))
    return msg, ground_truth(c.fields["label"])


def _collect(zsession: zenoh.Session):
    got: dict[str, ObjectFeatures] = {}
    lock = threading.Lock()

    def on_features(sample: zenoh.Sample) -> None:
        msg = decode(ObjectFeatures, sample.payload.to_bytes())
        with lock:
            got[msg.situation] = msg

    return got, zsession.declare_subscriber(K.object_features, on_features)


def test_real_scenes_become_object_features(shared_data: Path, start_service, zsession: zenoh.Session) -> None:
    svc = start_service("perception")
    got, sub = _collect(zsession)
    scenes = {f"scene-{i}": _cloud(shared_data / "mosd-learn" / f"learn{i}.pcd", f"scene-{i}") for i in (3, 14, 20)}
    pub = zsession.declare_publisher(K.cloud, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        for msg, _ in scenes.values():
            pub.put(encode(msg))
        assert wait_for(lambda: len(got) == len(scenes), timeout=60), svc.log()
    finally:
        sub.undeclare()
        pub.undeclare()
    for situation, (cloud, objects) in scenes.items():
        feat = got[situation]
        assert len(feat.objects) == len(objects), (situation, len(feat.objects), len(objects))
        normal = np.array(feat.plane[:3])
        assert abs(np.linalg.norm(normal) - 1) < 1e-6
        # The sensor (origin) is above the table: positive side of the plane.
        assert feat.plane[3] > 0.3
        truth = sorted(cloud.points[o].mean(axis=0).tolist() for o in objects)
        found = sorted(o.centroid for o in feat.objects)
        for t, f in zip(truth, found):
            assert np.linalg.norm(np.subtract(t, f)) < 0.03, (situation, t, f)
        for i, o in enumerate(feat.objects):
            assert o.index == i
            assert o.shape.shape == (308,) and abs(o.shape.sum() - 5.0) < 1e-3
            assert o.color.shape == (COLOR_BINS,) and abs(o.color.sum() - 1.0) < 1e-4
            assert 500 <= o.n_points <= 60000
            assert all(0.01 < e < 0.5 for e in o.extent)


def _raw(d: dict) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def test_bad_clouds_are_logged_and_the_service_goes_on(shared_data: Path, start_service,
                                                       zsession: zenoh.Session) -> None:
    svc = start_service("perception", "--max-cloud-mb", "8")
    got, sub = _collect(zsession)
    good, objects = _cloud(shared_data / "mosd-learn" / "learn5.pcd", "good-after")
    rng = np.random.default_rng(1)
    base = {"stamp": 1.0, "frame": "camera", "viewpoint": [0.0, 0.0, 0.0]}
    nan = np.full((640 * 480, 3), np.nan, dtype=np.float32)
    # No table: points scattered in a 2 m cube have no plane of 500 inliers at 1 cm.
    scattered = rng.uniform(-1.0, 1.0, (20000, 3)).astype(np.float32) + [0, 0, 2]
    empty_results = {
        "empty": PointCloud(situation="empty", points=np.zeros((0, 3), np.float32), width=0, height=1),
        "all-nan": PointCloud(situation="all-nan", points=nan, width=640, height=480),
        "no-table": PointCloud(situation="no-table", points=scattered, width=20000, height=1),
    }
    refused = [
        _raw({**base, "situation": "mismatched", "width": 640, "height": 479,
              "points": pack_array(np.zeros((640 * 480, 3), np.float32))}),
        _raw({**base, "situation": "float64", "width": 100, "height": 1,
              "points": pack_array(np.zeros((100, 3), np.float64))}),
        _raw({**base, "situation": "int-colors", "width": 100, "height": 1,
              "points": pack_array(np.zeros((100, 3), np.float32)),
              "colors": pack_array(np.zeros((100, 3), np.int32))}),
        # 1280 x 960 points with colours: 18 MB, over the 8 MiB limit given above.
        encode(PointCloud(situation="too-big", points=np.zeros((1280 * 960, 3), np.float32), width=1280,
                          height=960, colors=np.zeros((1280 * 960, 3), np.uint8))),
        b"\x93\x01\x02",
        b"not msgpack at all \xc1",
    ]
    pub = zsession.declare_publisher(K.cloud, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        for payload in refused:
            pub.put(payload)
        for msg in empty_results.values():
            pub.put(encode(msg))
        pub.put(encode(good))
        assert wait_for(lambda: "good-after" in got and len(got) == 4, timeout=60), (sorted(got), svc.log())
        time.sleep(0.5)
    finally:
        sub.undeclare()
        pub.undeclare()
    assert svc.proc.poll() is None, svc.log()
    assert set(got) == {"empty", "all-nan", "no-table", "good-after"}
    for name in empty_results:
        assert got[name].objects == [] and got[name].plane == [0.0, 0.0, 0.0, 0.0]
    assert len(got["good-after"].objects) == len(objects)
    log = svc.log()
    for field in ("points", "colors", "payload"):
        assert f"dropped PointCloud on robot/cloud: {field}" in log or f"{field}:" in log, log
    assert log.count("dropped PointCloud") == len(refused), log
    assert svc.stop() == 0


def test_a_burst_beyond_the_queue_drops_the_oldest_clouds(shared_data: Path, start_service,
                                                          zsession: zenoh.Session) -> None:
    svc = start_service("perception", "--queue-size", "2")
    got, sub = _collect(zsession)
    cloud, _ = _cloud(shared_data / "mosd-learn" / "learn7.pcd", "burst")
    names = [f"burst-{k:02d}" for k in range(16)]
    pub = zsession.declare_publisher(K.cloud, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        for name in names:
            cloud.situation = name
            pub.put(encode(cloud))
        # The newest cloud is never the one dropped.
        assert wait_for(lambda: names[-1] in got, timeout=60), svc.log()
        time.sleep(1.0)
    finally:
        sub.undeclare()
        pub.undeclare()
    log = svc.log()
    dropped = log.count("dropped the oldest waiting cloud")
    assert dropped >= 1, log
    # Published with congestion control BLOCK: every cloud reached the service, and each one was
    # either processed or dropped from its queue.
    assert len(got) == len(names) - dropped, (sorted(got), dropped)
    assert svc.proc.poll() is None
