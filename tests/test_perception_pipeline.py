"""The perception core on rendered scenes (Open3D raycasting: a table, a wall, touching and stacked
boxes, a can) with known truth, and on real mOSD scenes: table tracking, wall removal, objects that
touch, unorganized clouds, colour histograms, descriptors, bad shapes."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from services.perception.color import (MERGE_BINS, MERGE_HUES, N_BINS, color_bins, color_histogram,
                                       histogram_intersection, label_histograms)
from services.perception.evaluation import ground_truth, match_segments
from services.perception.pcd import read_pcd
from services.perception.pipeline import PerceptionPipeline

WIDTH, HEIGHT = 640, 480
EYE = np.array([0.0, -0.75, 0.65])


def _box(size, corner, color):
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(corner)
    return mesh, color


def _cylinder(radius, height, base, color):
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=48)
    mesh.translate(np.add(base, [0, 0, height / 2]))
    return mesh, color


def render(parts, eye=EYE, center=(0.0, 0.15, 0.0), noise=0.0005, seed=0):
    """Organized cloud (H*W, 3), colours (H*W, 3) and geometry id per pixel (-1 none)."""
    scene = o3d.t.geometry.RaycastingScene()
    colors = []
    for mesh, color in parts:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        colors.append(color)
    rays = scene.create_rays_pinhole(fov_deg=58.0, center=list(center), eye=list(eye), up=[0, 0, 1],
                                     width_px=WIDTH, height_px=HEIGHT)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().reshape(-1)
    r = rays.numpy().reshape(-1, 6)
    ids = hit["geometry_ids"].numpy().reshape(-1).astype(np.int64)
    ok = np.isfinite(t)
    rng = np.random.default_rng(seed)
    direction = r[:, 3:] / np.linalg.norm(r[:, 3:], axis=1, keepdims=True)
    depth = t * np.linalg.norm(r[:, 3:], axis=1) + rng.normal(0, noise, len(t))
    pts = np.full((len(t), 3), np.nan, dtype=np.float32)
    pts[ok] = (r[ok, :3] + direction[ok] * depth[ok, None]).astype(np.float32)
    ids[~ok] = -1
    rgb = np.zeros((len(t), 3), dtype=np.uint8)
    rgb[ok] = np.asarray(colors, dtype=np.uint8)[ids[ok]]
    return pts, rgb, ids


TABLE, WALL = 0, 1
RED, BLUE, GREEN, YELLOW, WHITE, BROWN = (200, 30, 30), (30, 40, 200), (30, 160, 40), (220, 200, 30), (235, 235, 235), (150, 110, 70)


def tabletop():
    """Table (top at z=0), a wall at its far end, and five objects (geometry ids 2-6):
    2 and 3 touching side by side, 5 standing on the flat box 4, 6 a can on its own."""
    return [
        _box((2.0, 1.6, 0.05), (-1.0, -0.3, -0.05), BROWN),          # 0 table
        _box((2.0, 0.05, 1.5), (-1.0, 1.3, -0.05), WHITE),           # 1 wall behind the table
        _box((0.10, 0.10, 0.16), (-0.32, 0.10, 0.0), RED),           # 2
        _box((0.10, 0.12, 0.10), (-0.22, 0.09, 0.0), BLUE),          # 3 touches 2
        _box((0.22, 0.16, 0.05), (0.02, 0.05, 0.0), GREEN),          # 4 flat box
        _box((0.08, 0.08, 0.12), (0.09, 0.09, 0.05), YELLOW),        # 5 stands on 4
        _cylinder(0.04, 0.12, (0.05, 0.42, 0.0), RED),               # 6 can
    ]


@pytest.fixture(scope="module")
def scene():
    return render(tabletop())


def _truth(ids):
    return [np.flatnonzero(ids == k) for k in range(2, 7)]


def test_rendered_scene_objects_found_walls_and_table_removed(scene) -> None:
    pts, rgb, ids = scene
    result = PerceptionPipeline().process(pts, rgb, WIDTH, HEIGHT, EYE)
    np.testing.assert_allclose(result.plane[:3], [0, 0, 1], atol=2e-3)
    assert abs(result.plane[3]) < 2e-3
    truth = _truth(ids)
    segments = [o.indices for o in result.objects]
    assert len(segments) == 5
    assert match_segments(truth, segments, len(pts), threshold=0.8) == 5
    for o in result.objects:
        assert not np.isin(ids[o.indices], [TABLE, WALL]).any(), "table or wall points in an object"
        np.testing.assert_allclose(o.centroid, pts[o.indices].mean(axis=0), rtol=1e-5)
        assert o.n_points == len(o.indices)
        assert o.shape.shape == (308,) and np.isfinite(o.shape).all() and abs(o.shape.sum() - 5) < 1e-4
        assert o.color.shape == (N_BINS,) and abs(o.color.sum() - 1) < 1e-5
    # Extents in the table's frame, [long, short, height]: the can is 8 cm wide and 12 cm tall
    # (its far half is hidden: the short side is what the camera sees of its depth).
    can = next(o for o in result.objects if np.bincount(ids[o.indices]).argmax() == 6)
    assert 0.07 < can.extent[0] < 0.09 and 0.03 < can.extent[1] <= can.extent[0] and 0.11 < can.extent[2] < 0.125
    # The flat green box is 22 x 16 x 5 cm (its top is in full view).
    flat = next(o for o in result.objects if np.bincount(ids[o.indices]).argmax() == 4)
    np.testing.assert_allclose(flat.extent, [0.22, 0.16, 0.05], atol=0.012)


def test_the_wall_test_removes_the_wall(scene) -> None:
    """With the size limits lifted, the wall is only dropped by the wall test: it shows up as an
    object when the test is disabled (no plane is within 0 degrees of orthogonal)."""
    pts, rgb, ids = scene
    for wall_angle, expect_wall in ((10.0, False), (0.0, True)):
        pipeline = PerceptionPipeline()
        pipeline.config.plane.wall_angle_deg = wall_angle
        pipeline.config.segmentation.max_size = 10.0
        pipeline.config.segmentation.max_points = 10 ** 6
        objects = pipeline.process(pts, rgb, WIDTH, HEIGHT, EYE).objects
        walls = [o for o in objects if np.bincount(ids[o.indices]).argmax() == WALL]
        assert bool(walls) == expect_wall, wall_angle
        assert len(objects) == 5 + expect_wall


def test_touching_objects_need_the_crease_test(scene) -> None:
    """Distance alone merges the touching and the stacked boxes; the crease test parts them."""
    pts, rgb, ids = scene
    pipeline = PerceptionPipeline()
    pipeline.config.segmentation.concave_angle_deg = 180.0
    pipeline.config.segmentation.step = 10.0
    segments = [o.indices for o in pipeline.process(pts, rgb, WIDTH, HEIGHT, EYE).objects]
    assert len(segments) == 3
    assert match_segments(_truth(ids), segments, len(pts), threshold=0.8) == 1  # only the can


def test_one_colour_joins_a_part_standing_on_another() -> None:
    """A box on a box of exactly its colour is taken for one object (like a toy car's cabin on its
    body); with the colour merge off they stay apart, as with different colours (see above)."""
    parts = tabletop()
    parts[5] = (parts[5][0], GREEN)  # the standing box now has the colour of the box under it
    pts, rgb, ids = render(parts)
    truth = _truth(ids)
    joined = [o.indices for o in PerceptionPipeline().process(pts, rgb, WIDTH, HEIGHT, EYE).objects]
    assert len(joined) == 4
    stack = np.concatenate([truth[2], truth[3]])
    assert match_segments([truth[0], truth[1], stack, truth[4]], joined, len(pts), threshold=0.8) == 4
    pipeline = PerceptionPipeline()
    pipeline.config.segmentation.colour_similarity = 2.0
    pipeline.config.segmentation.colour_identical = 2.0
    apart = [o.indices for o in pipeline.process(pts, rgb, WIDTH, HEIGHT, EYE).objects]
    assert match_segments(truth, apart, len(pts), threshold=0.8) == 5


def test_plane_is_tracked_and_refound_when_the_table_moves(scene) -> None:
    pts, rgb, ids = scene
    pipeline = PerceptionPipeline()
    first = pipeline.process(pts, rgb, WIDTH, HEIGHT, EYE)
    assert not first.tracked
    second = pipeline.process(pts, rgb, WIDTH, HEIGHT, EYE)
    assert second.tracked
    np.testing.assert_allclose(second.plane, first.plane, atol=1e-4)
    # The same frame seen from a sensor that moved (rotated 20 degrees, shifted 10 cm): in the
    # cloud's frame the table is elsewhere, the old plane explains nothing any more.
    a = np.deg2rad(20.0)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    shift = np.array([0.0, 0.05, 0.10])
    moved = (pts.astype(np.float64) @ rot.T + shift).astype(np.float32)
    eye = rot @ EYE + shift
    third = pipeline.process(moved, rgb, WIDTH, HEIGHT, eye)
    assert not third.tracked
    np.testing.assert_allclose(third.plane[:3], rot @ [0, 0, 1], atol=2e-3)
    assert abs(third.plane[3] + (rot @ [0, 0, 1]) @ shift) < 2e-3
    assert match_segments(_truth(ids), [o.indices for o in third.objects], len(pts), 0.8) == 5


def test_unorganized_cloud_is_voxelized_and_segmented(scene) -> None:
    pts, rgb, ids = scene
    ok = np.isfinite(pts).all(axis=1) & (ids != WALL)
    order = np.random.default_rng(3).permutation(np.flatnonzero(ok))
    result = PerceptionPipeline().process(pts[order], rgb[order], len(order), 1, EYE)
    truth = [np.flatnonzero(ids[order] == k) for k in range(2, 7)]
    segments = [o.indices for o in result.objects]
    assert match_segments(truth, segments, len(order), threshold=0.7) >= 4
    assert len(segments) <= 6


def test_no_table_and_no_points_give_no_objects() -> None:
    pipeline = PerceptionPipeline()
    nan = np.full((WIDTH * HEIGHT, 3), np.nan, np.float32)
    assert pipeline.process(nan, None, WIDTH, HEIGHT).plane is None
    assert pipeline.process(np.zeros((0, 3), np.float32), None, 0, 1).objects == []
    scattered = np.random.default_rng(0).uniform(-1, 1, (20000, 3)).astype(np.float32)
    result = pipeline.process(scattered, None, 20000, 1)
    assert result.plane is None and result.objects == []


def test_bad_shapes_raise_value_error() -> None:
    pipeline = PerceptionPipeline()
    with pytest.raises(ValueError, match="width x height"):
        pipeline.process(np.zeros((100, 3), np.float32), None, 10, 11)
    with pytest.raises(ValueError, match="points"):
        pipeline.process(np.zeros((100, 2), np.float32), None, 100, 1)
    with pytest.raises(ValueError, match="colors"):
        pipeline.process(np.zeros((100, 3), np.float32), np.zeros((99, 3), np.uint8), 100, 1)


def test_color_histogram_bins_and_lighting() -> None:
    def one(rgb):
        return color_histogram(np.array([rgb] * 10, dtype=np.uint8))

    assert one((255, 0, 0)).argmax() == 0 * 3 + 2          # red, fully saturated
    assert one((0, 255, 0)).argmax() == 4 * 3 + 2          # green, hue 120 -> bin 4
    assert one((0, 0, 255)).argmax() == 8 * 3 + 2          # blue, hue 240 -> bin 8
    assert one((255, 255, 0)).argmax() == 2 * 3 + 2        # yellow, hue 60 -> bin 2
    assert one((250, 250, 250)).argmax() == 39             # white
    assert one((10, 10, 10)).argmax() == 36                # black
    assert one((120, 120, 120)).argmax() == 37             # dark grey
    # Brown is a dark orange: its own hue bin, apart from yellow's, in bright or dim light.
    for gain in (1.0, 0.6):
        brown, yellow = (np.array(c) * gain for c in ((110, 62, 30), (235, 205, 35)))
        assert one(brown).argmax() // 3 == 1 and one(yellow).argmax() // 3 == 2  # hue bins: orange, yellow
    # The segmentation's merge keeps 45-degree hues (MERGE_BINS bins).
    assert color_bins(np.array([[255, 255, 0]], np.uint8), MERGE_HUES)[0] == 1 * 3 + 2
    assert color_bins(np.array([[10, 10, 10]], np.uint8), MERGE_HUES)[0] == MERGE_BINS - 4
    assert color_histogram(np.zeros((0, 3), np.uint8)).sum() == 0
    many = np.random.default_rng(5).integers(0, 256, (3000, 3)).astype(np.uint8)
    sets = np.random.default_rng(6).integers(-1, 4, 3000)
    together = label_histograms(color_bins(many), sets, 5)
    for k in range(4):
        hard = np.bincount(color_bins(many[sets == k]), minlength=N_BINS)
        np.testing.assert_allclose(together[k], hard / hard.sum(), atol=1e-6)
    assert together[4].sum() == 0
    # The descriptor shares a grey pixel between the brightness bins around it: the same grey
    # just below and just above a bin edge (0.75) gives nearly the same histogram.
    below, above = one((189, 189, 189)), one((194, 194, 194))
    assert histogram_intersection(below, above) > 0.9  # hard bins: 0
    assert np.count_nonzero(np.bincount(color_bins(np.array([[189] * 3, [194] * 3], np.uint8)), minlength=N_BINS)) == 2
    assert one((160, 160, 160))[38:].sum() == pytest.approx(1.0)  # value 0.63: light grey and white
    assert one((160, 160, 160))[38] > 0.9
    # Hues are shared the same way: hues 14 and 17 degrees straddle the red/orange sector edge (15).
    assert histogram_intersection(one((255, 60, 0)), one((255, 72, 0))) > 0.85
    # A saturated colour in deep shade (value 0.14, below MIN_VALUE) keeps its hue when its chroma
    # is above the 8-bit noise; a near-black with a little noise goes to the grey bins.
    assert one((35, 20, 10))[:36].sum() == pytest.approx(1.0)
    assert one((20, 18, 22))[36:].sum() == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    rgb = rgb[(rgb.max(axis=1) > 80) & (rgb.max(axis=1) - rgb.min(axis=1) > 0.4 * rgb.max(axis=1))]
    dim = (rgb.astype(np.float32) * 0.6).astype(np.uint8)  # the same objects in dimmer light
    h, hd = color_histogram(rgb), color_histogram(dim)
    assert abs(h.sum() - 1) < 1e-6
    assert histogram_intersection(h, hd) > 0.9
    # rg chromaticity of the same pixels would also hold; plain RGB bins would not:
    rgb_bins = lambda c: np.bincount((c // 64).astype(int) @ [16, 4, 1], minlength=64) / len(c)
    assert np.minimum(rgb_bins(rgb), rgb_bins(dim)).sum() < 0.6


def test_real_scenes_count_and_locate_objects(shared_data: Path) -> None:
    pipeline = PerceptionPipeline()
    for i in (1, 13, 21, 41):
        cloud = read_pcd(shared_data / "mosd-learn" / f"learn{i}.pcd")
        pipeline.reset()
        result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.origin)
        truth = ground_truth(cloud.fields["label"])
        segments = [o.indices for o in result.objects]
        assert len(segments) == len(truth), i
        assert match_segments(truth, segments, len(cloud)) == len(truth), i
        table = np.flatnonzero((cloud.fields["label"] >= 1) & (cloud.fields["label"] <= 9))
        d = cloud.points[table] @ result.plane[:3] + result.plane[3]
        assert np.median(np.abs(d)) < 0.005, i



def _digest(directory) -> str:
    """Digest of every bit perceived in two mOSD scenes (``directory`` mosd-learn), each from a fresh
    pipeline: the plane and each object's points and descriptors."""
    digest = hashlib.sha256()
    for scene in (0, 36):
        cloud = read_pcd(Path(directory) / f"learn{scene}.pcd")
        result = PerceptionPipeline().process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.origin)
        digest.update(np.asarray(result.plane).tobytes())
        for o in result.objects:
            for part in (o.indices, o.centroid, o.extent, o.shape, o.color):
                digest.update(np.ascontiguousarray(part).tobytes())
    return digest.hexdigest()


def test_the_same_cloud_gives_the_same_bits_in_every_process(shared_data: Path) -> None:
    """The table's RANSAC draws from a seeded generator and the arithmetic does not depend on the
    threads a process has: processes with one and with two BLAS/OpenMP threads and this one agree
    to the last bit (a restarted service and the offline experiment see the same objects)."""
    repo = Path(__file__).resolve().parents[1]
    directory = str(shared_data / "mosd-learn")
    digests = {_digest(directory)}
    for threads in ("1", "2"):
        env = dict(os.environ, PYTHONPATH=str(repo), OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
        out = subprocess.run([sys.executable, "-c", "import sys; from tests.test_perception_pipeline import _digest; "
                              "print(_digest(sys.argv[1]))", directory],
                             capture_output=True, text=True, env=env, cwd=repo, timeout=300)
        assert out.returncode == 0, out.stderr
        digests.add(out.stdout.strip())
    assert len(digests) == 1, digests
