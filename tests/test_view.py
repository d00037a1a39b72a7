"""``groundling demo --view-save``: the demo's first situations recorded to an .rrd, read back with
Rerun's own reader (``rerun.chunk.RrdReader``)."""

from __future__ import annotations

import json
import time
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest

from conftest import REPO, free_port

rerun = pytest.importorskip("rerun", reason="the view is the optional extra groundling[view] (rerun-sdk)")

N = 10


def _columns(chunk, *names: str) -> dict:
    """The named columns of a chunk that has them, as Python lists."""
    batch = chunk.to_record_batch()
    return {name: batch.column(name).to_pylist() for name in names if name in batch.schema.names}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-view")
    rrd = out / "demo.rrd"
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "demo", "--situations", str(N), "--out", str(out),
                        "--listen", f"tcp/127.0.0.1:{free_port()}", "--view-save", str(rrd), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    from rerun.chunk import RrdReader

    chunks = [c for c in RrdReader(rrd).stream() if not c.is_empty]
    return chunks, json.loads(r.stdout)


def test_the_recording_has_every_entity_of_the_view(recording):
    chunks, result = recording
    paths = {c.entity_path for c in chunks}
    for entity in ("/scene/cloud", "/scene/boxes", "/scene/objects/shape", "/scene/objects/color",
                   "/action/arm_flex", "/action/torso_lift", "/action/subaction", "/situation/utterance",
                   "/situation/percepts", "/stats/words", "/stats/grounded", "/stats/correct", "/stats/false",
                   "/lexicon"):
        assert entity in paths, (entity, sorted(paths))
    assert result["situations_grounded"] == N


def test_one_cloud_per_situation_and_segments_that_are_the_published_objects(recording):
    chunks, _ = recording
    from deploy.view import OBJECT_COLORS, TABLE_COLOR

    clouds, colors, boxes = {}, {}, {}
    for c in chunks:
        if c.is_static:
            continue
        cols = _columns(c, "situation", "Points3D:class_ids", "Points3D:colors", "Boxes3D:labels")
        if c.entity_path == "/scene/cloud" and "Points3D:class_ids" in cols:
            for k, ids, rgba in zip(cols["situation"], cols["Points3D:class_ids"], cols["Points3D:colors"]):
                clouds.setdefault(k, []).append(np.asarray(ids))
                colors[k] = np.asarray(rgba, dtype=np.uint64) >> 8  # 0xRRGGBBAA -> 0xRRGGBB
        elif c.entity_path == "/scene/boxes" and "Boxes3D:labels" in cols:
            for k, labels in zip(cols["situation"], cols["Boxes3D:labels"]):
                boxes[k] = labels
    assert sorted(clouds) == list(range(N)) and all(len(v) == 1 for v in clouds.values())
    assert sorted(boxes) == list(range(N))
    for k in range(N):
        ids = clouds[k][0]
        segments = defaultdict(int)
        for i in ids[ids >= 2]:  # FIRST_OBJECT
            segments[int(i) - 2] += 1
        published = {int(lab.split()[1]): int(lab.split("(")[1].split()[0]) for lab in boxes[k]}
        assert dict(segments) == published, (k, dict(segments), published)
        # The table and each object in a colour of its own (the rest keeps the camera's).
        packed = [(r << 16) | (g << 8) | b for r, g, b in (TABLE_COLOR, *OBJECT_COLORS)]
        assert set(colors[k][ids == 1]) == {packed[0]}
        for j in segments:
            assert set(colors[k][ids == 2 + j]) == {packed[1 + j % len(OBJECT_COLORS)]}, (k, j)


def test_the_percept_entities_name_the_grounded_words(recording):
    chunks, _ = recording
    names = []
    for c in chunks:
        if c.entity_path == "/scene/objects/shape":
            cols = _columns(c, "AnnotationContext:context")
            for infos in cols.get("AnnotationContext:context", []) or []:
                names += [str(x) for x in (infos or [])]
    assert any("shape:" in n for n in names), names[:5]


def test_replay_bag_with_the_view_records_what_the_stack_learns_from_the_bag(tmp_path):
    """``groundling replay-bag BAG --view-save FILE.rrd`` into a running one-host stack: one cloud
    per situation of the bag, its utterances, the lexicon after the last one; no truth, so no
    correct/false series."""
    from deploy.launcher import Stack
    from services.simulator import bag as simbag
    from services.simulator.scenario import Scenario

    n = 3
    bag, rrd = tmp_path / "s.mcap", tmp_path / "replay.rrd"
    simbag.write_bag(bag, Scenario(0), 0, n, t0=1.8e9)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Stack("one-host", listen=[endpoint], run_dir=tmp_path / "run", state_dir=tmp_path / "state"):
        r = subprocess.run([sys.executable, "-m", "deploy.cli", "replay-bag", str(bag), "--connect", endpoint,
                            "--rate", "0", "--linger", "0", "--view-save", str(rrd), "--view-wait", "240"],
                           cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "had not clustered" not in r.stderr, r.stderr[-3000:]
    from rerun.chunk import RrdReader

    chunks = [c for c in RrdReader(rrd).stream() if not c.is_empty]
    paths = {c.entity_path for c in chunks}
    for entity in ("/scene/cloud", "/scene/boxes", "/scene/objects/shape", "/action/arm_flex",
                   "/situation/utterance", "/situation/percepts", "/stats/words", "/lexicon"):
        assert entity in paths, (entity, sorted(paths))
    assert "/stats/correct" not in paths
    clouds = [k for c in chunks if c.entity_path == "/scene/cloud" and not c.is_static
              for k in _columns(c, "situation").get("situation", [])]
    assert sorted(clouds) == list(range(n))
    texts = [str(t) for c in chunks if c.entity_path == "/situation/utterance"
             for batch in _columns(c, "TextLog:text").get("TextLog:text", []) for t in batch]
    scenario = Scenario(0)
    assert [t.split(": ", 1)[1] for t in texts] == [scenario[k].text for k in range(n)], texts


def test_each_object_is_coloured_by_its_own_percepts_from_contract_v2_objects(shared_data, tmp_path):
    """A PerceptClusters carrying contract v2's ``objects`` (read off the wire map where
    ``common.messages`` lacks the field): on a three-object mOSD scene each object's points get its
    own shape and colour percept, an object without a percept stays uncoloured, and
    ``relabeled_objects`` draws an earlier situation's objects again at its place."""
    from common.messages import PerceptClusters, PointCloud, Utterance, decode
    from common.wire import ContractError, packb, unpackb
    from deploy.view import StackView, cluster_objects
    from services.perception.pcd import read_pcd

    def clusters(d):  # as the view's subscriber takes it off the wire
        payload = packb(d)
        msg = decode(PerceptClusters, payload)
        return msg, *cluster_objects(msg, unpackb(payload))

    cloud = read_pcd(shared_data / "mosd-learn" / "learn0.pcd")
    rrd = tmp_path / "objects.rrd"
    rec = rerun.RecordingStream("objects-test")
    rec.save(rrd)
    view = StackView(rec)
    view.on_utterance(Utterance(situation="s1", text="the red mug and the blue can"))
    view.on_cloud(PointCloud(situation="s1", points=cloud.points, width=cloud.width, height=cloud.height,
                             colors=cloud.colors, stamp=1.0, viewpoint=[float(x) for x in cloud.origin]))
    objects = [{"index": 0, "percepts": ["shape:3", "color:1"]}, {"index": 1, "percepts": ["shape:5", "color:1"]},
               {"index": 2, "percepts": []}]
    view.on_clusters(*clusters({"situation": "s1", "revision": 1, "percepts": ["shape:3", "color:1", "shape:5"],
                                "relabeled": {}, "objects": objects, "action": None}))
    for bad in ("not a list", [{"index": -1, "percepts": []}], [{"index": 0, "percepts": ["red"]}]):
        with pytest.raises(ContractError, match="objects"):
            clusters({"situation": "s1", "revision": 1, "percepts": [], "relabeled": {}, "objects": bad})
    view.on_utterance(Utterance(situation="s2", text="again"))
    relabeled = [{"index": 0, "percepts": ["shape:7", "color:1"]}, {"index": 1, "percepts": ["shape:5", "color:2"]},
                 {"index": 2, "percepts": []}]
    view.on_clusters(*clusters({"situation": "s2", "revision": 2, "percepts": [], "action": None,
                                "relabeled": {"s1": ["shape:7", "color:1", "shape:5", "color:2"]},
                                "objects": [], "relabeled_objects": {"s1": relabeled}}))
    rec.flush()
    from rerun.chunk import RrdReader

    rows: dict[str, list] = defaultdict(list)  # entity -> [(situation, class ids)]
    for c in RrdReader(rrd).stream():
        if c.is_empty or c.is_static:
            continue
        cols = _columns(c, "situation", "Points3D:class_ids")
        for k, ids in zip(cols.get("situation", []), cols.get("Points3D:class_ids", [])):
            if ids is not None:
                rows[c.entity_path].append((k, np.asarray(ids)))
    (seg,) = [ids for k, ids in rows["/scene/cloud"] if k == 0]
    sizes = [int((seg == 2 + k).sum()) for k in range(3)]
    assert min(sizes) > 100, sizes  # three objects segmented
    shape = [ids for k, ids in rows["/scene/objects/shape"] if k == 0]
    color = [ids for k, ids in rows["/scene/objects/color"] if k == 0]
    assert len(shape) == 2 and len(color) == 2, (len(shape), len(color))  # drawn, then drawn again relabeled
    count = lambda ids: {int(i): int((ids == i).sum()) for i in np.unique(ids)}  # noqa: E731
    assert count(shape[0]) == {3: sizes[0], 5: sizes[1]} and count(color[0]) == {1: sizes[0] + sizes[1]}
    assert count(shape[1]) == {7: sizes[0], 5: sizes[1]} and count(color[1]) == {1: sizes[0], 2: sizes[1]}


def test_the_view_is_caught_up_by_what_it_has_drawn_not_by_the_order_of_arrival(tmp_path):
    """Zenoh orders samples per publisher only: a lexicon may reach the view before the clusters it
    was learned from. The view waits for every part a player published, the clusters of each
    situation and a lexicon that counts them all, in whatever order they come."""
    from common.messages import JointSamples, Mappings, PerceptClusters, PointCloud, Utterance
    from deploy.view import StackView

    rec = rerun.RecordingStream("caught-up-test")
    rec.save(tmp_path / "c.rrd")
    view = StackView(rec, segment=False)
    assert not view.caught_up()  # nothing expected yet
    pts = np.zeros((4, 3), np.float32)
    cloud = PointCloud(situation="s1", points=pts, width=2, height=2, colors=np.zeros((4, 3), np.uint8), stamp=1.0,
                       viewpoint=[0.0, 0.0, 0.0])

    def chunk(seq):
        return JointSamples(situation="s1", t=np.array([seq, seq + 0.5]), channels={"arm": np.zeros(2)}, seq=seq)

    view.expect("s1", cloud=True, chunks=2)
    view.expect_learned(5)  # four learned before the player started
    view.on_utterance(Utterance(situation="s1", text="lift the can"))
    view.on_mappings(Mappings(situations=5))  # before the clusters it was learned from
    assert view.missing() == ["s1: cloud, clusters, 0 of 2 joint chunks"]
    view.on_joints(chunk(0))
    view.on_joints(chunk(0))  # a repeat is not a second chunk
    view.on_clusters(PerceptClusters(situation="s1", revision=1, percepts=["shape:0"]))
    assert view.missing() == ["s1: cloud, 1 of 2 joint chunks"]
    view.on_joints(chunk(1))
    view.on_cloud(cloud)
    assert view.missing() == [] and view.caught_up()
    view.expect_learned(6)
    view.on_mappings(Mappings(situations=4))  # an older lexicon arriving late does not count down
    assert view.missing() == ["lexicon: a lexicon of 5 situations, 6 due"] and not view.caught_up()
