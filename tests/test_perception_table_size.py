"""The object's size in the table's frame (``extent``): yaw- and tilt-invariant; and the colour merge
that joins a single-coloured piece to the object whose main colour it has."""
from __future__ import annotations

import numpy as np
import pytest

from services.perception.blob_merges import part_of
from services.perception.segmentation import SegmentationConfig
from services.perception.table_size import min_area_rectangle, plane_basis, table_size


def _box_surface(size, yaw, rng, n=4000):
    """Points on the top and two side faces of a box (what a camera above and in front sees)."""
    l, w, h = size
    top = np.c_[rng.uniform(-l / 2, l / 2, n), rng.uniform(-w / 2, w / 2, n), np.full(n, h)]
    front = np.c_[np.full(n, -l / 2), rng.uniform(-w / 2, w / 2, n), rng.uniform(0.01, h, n)]
    side = np.c_[rng.uniform(-l / 2, l / 2, n), np.full(n, -w / 2), rng.uniform(0.01, h, n)]
    p = np.vstack([top, front, side])
    c, s = np.cos(yaw), np.sin(yaw)
    return p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0])
def test_the_size_does_not_change_with_yaw_or_the_table_tilt(tilt_deg) -> None:
    rng = np.random.default_rng(0)
    t = np.deg2rad(tilt_deg)
    # The table's frame seen from a tilted camera: rotate the world about x, shift it away.
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    offset = np.array([0.1, -0.2, 0.9])
    normal = rot @ [0, 0, 1.0]
    plane = np.r_[normal, -normal @ offset]
    sizes = []
    for yaw in np.deg2rad([0, 17, 45, 90, 133, 250]):
        p = _box_surface((0.21, 0.148, 0.032), yaw, rng) @ rot.T + offset
        sizes.append(table_size(p, plane))
    sizes = np.array(sizes)
    np.testing.assert_allclose(sizes, np.tile([0.21, 0.148, 0.032], (len(sizes), 1)), atol=2e-3)
    # The camera-frame axis-aligned box of the same points does change with yaw.
    p0 = _box_surface((0.21, 0.148, 0.032), 0.0, rng) @ rot.T
    p1 = _box_surface((0.21, 0.148, 0.032), np.deg2rad(45), rng) @ rot.T
    assert abs(np.ptp(p0, axis=0) - np.ptp(p1, axis=0)).max() > 0.03


def test_degenerate_footprints_and_empty_input() -> None:
    line = np.c_[np.linspace(0, 0.1, 50), np.zeros(50)]
    np.testing.assert_allclose(min_area_rectangle(line), [0.1, 0.0], atol=1e-9)
    assert table_size(np.zeros((0, 3)), np.array([0, 0, 1.0, 0])).tolist() == [0.0, 0.0, 0.0]
    basis = plane_basis(np.array([0.0, 0.6, 0.8]))
    np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(basis @ [0.0, 0.6, 0.8], [0, 0], atol=1e-12)


def test_a_piece_of_the_main_colour_joins_but_a_part_of_another_colour_does_not() -> None:
    cfg = SegmentationConfig()
    red, black, blue = np.zeros(28), np.zeros(28), np.zeros(28)
    red[2], black[24], blue[17] = 1.0, 1.0, 1.0
    body = 0.79 * red + 0.21 * black          # a red car body with its black tyres
    assert part_of(red, body, 900, 1500, cfg)          # the cabin: red, the body's main colour
    assert part_of(body, red, 1500, 900, cfg)          # order does not matter
    assert not part_of(black, body, 300, 1500, cfg)    # a tyre: the body's minor colour
    assert not part_of(blue, body, 900, 1500, cfg)     # another object
    mixed = 0.5 * red + 0.5 * blue                     # a two-coloured box: red is not its main part
    assert not part_of(red, 0.4 * red + 0.6 * blue, 900, 1500, cfg)
    assert part_of(red, mixed, 900, 1500, cfg) == (0.5 >= cfg.colour_similarity)


def _visible_surface(mesh, camera, n, rng_seed=0):
    """Points of ``mesh`` whose normal faces ``camera`` (self-occlusion is ignored)."""
    import open3d as o3d

    mesh.compute_vertex_normals()
    o3d.utility.random.seed(rng_seed)
    cloud = mesh.sample_points_uniformly(n, use_triangle_normal=True)
    p, nrm = np.asarray(cloud.points), np.asarray(cloud.normals)
    return p[np.einsum("ij,ij->i", camera - p, nrm) > 0]


def test_a_mug_handle_does_not_count_in_the_sides_but_a_thin_object_keeps_its_length() -> None:
    import open3d as o3d

    camera = np.array([-0.6, -0.6, 0.8])
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    # The simulator's mug: a cylinder 8.2 cm wide, 9.5 cm tall, a ring handle (tube 1.6 cm) on +x.
    body = o3d.geometry.TriangleMesh.create_cylinder(0.041, 0.095, 60, 8).translate((0, 0, 0.0475))
    handle = o3d.geometry.TriangleMesh.create_torus(0.03, 0.008, 40, 16)
    handle.rotate(handle.get_rotation_matrix_from_xyz((np.pi / 2, 0.0, 0.0)), center=(0, 0, 0))
    handle.translate((0.041 + 0.012, 0.0, 0.095 * 0.52))
    handle_facing = 0.0
    for yaw in np.deg2rad([0.0, 60.0, 120.0]):   # the handle to the side, half-turned, away
        rot = body.get_rotation_matrix_from_xyz((0.0, 0.0, yaw))
        mug = (o3d.geometry.TriangleMesh(body) + o3d.geometry.TriangleMesh(handle)).rotate(rot, center=(0, 0, 0))
        p = _visible_surface(mug, camera, 20000)
        with_handle = table_size(p, plane, ignore_thin_parts=False)
        size = table_size(p, plane)
        handle_facing = max(handle_facing, with_handle[0])
        assert size[0] == pytest.approx(0.082, abs=0.01), (np.rad2deg(yaw), size, with_handle)
        assert size[2] == pytest.approx(0.095, abs=2e-3)
    assert handle_facing > 0.11   # the handle counted, the mug would be 12 cm long
    # A pen lying on the table is all thin: it keeps its length.
    pen = o3d.geometry.TriangleMesh.create_cylinder(0.004, 0.14, 20, 20)
    pen.rotate(pen.get_rotation_matrix_from_xyz((0.0, np.pi / 2, 0.0)), center=(0, 0, 0)).translate((0, 0, 0.004))
    assert table_size(_visible_surface(pen, camera, 5000), plane)[0] == pytest.approx(0.14, abs=5e-3)


def _perceived(seed: int, index: int):
    """The extent (with and without the footprint rule) of the largest object of a simulated frame."""
    from common.messages import PointCloud, decode, encode
    from experiments.features import perceive
    from services.perception.pipeline import PerceptionPipeline
    from services.simulator.scenario import Scenario

    sit = Scenario(seed)[index]
    pipeline = PerceptionPipeline()
    frame = sit.frame()
    cloud = decode(PointCloud, encode(sit.cloud_message(frame)))
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    obj = max(result.objects, key=lambda o: o.n_points)
    s = pipeline.config.segmentation.stride
    # The size is measured on the object's grid points (as the pipeline does).
    grid = np.zeros((cloud.height, cloud.width), dtype=bool)
    grid[::s, ::s] = True
    points = cloud.points[obj.indices[grid.ravel()[obj.indices]]]
    assert perceive(PerceptionPipeline(), sit, frame)[0][2] == pytest.approx(obj.extent, abs=1e-6)
    return sit.shape, obj.extent, table_size(points, result.plane, ignore_thin_parts=False)


@pytest.mark.parametrize("seed, index", [(0, 94), (3, 90)])
def test_a_toy_car_seen_end_on_keeps_the_strip_of_its_far_end(seed, index) -> None:
    # The car's far end, hidden behind the cabin, shows as a narrow strip along the body's side:
    # thin, but an edge of the body. Dropped as a thin part, the car measured 14.4 and 11.4 cm.
    shape, extent, with_all = _perceived(seed, index)
    assert shape == "toy car"
    assert with_all[0] > 0.17
    assert extent[0] == pytest.approx(0.18, abs=0.006), extent


@pytest.mark.parametrize("seed, index", [(1, 116), (2, 109)])
def test_a_simulated_mugs_handle_is_dropped_with_the_outer_arc_of_its_ring(seed, index) -> None:
    # The outer arc of the handle's ring, seen from above, is a small curved patch, no line; it
    # hangs on the thin tube, not on the mug, and goes with it (kept, the mugs measured 11.3 and
    # 10.9 cm).
    shape, extent, with_all = _perceived(seed, index)
    assert shape == "cup"
    assert with_all[0] > 0.11
    assert extent[0] == pytest.approx(0.082, abs=0.006), extent


def test_an_edge_along_the_body_counts_but_a_rising_appendage_does_not() -> None:
    # A box's top (10 x 8 cm, 6 cm high) with a 1 cm strip continuing one long side by 6 cm at the
    # top's height; and the same box with a ring handle in a vertical plane on a short side.
    from services.perception.table_size import footprint_mask

    rng = np.random.default_rng(3)
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    top = np.c_[rng.uniform(0, 0.10, 3000), rng.uniform(0, 0.08, 3000), np.full(3000, 0.06)]
    strip = np.c_[rng.uniform(0.10, 0.16, 300), rng.uniform(0.0, 0.006, 300), np.full(300, 0.06)]
    p = np.vstack([top, strip])
    assert table_size(p, plane)[0] == pytest.approx(0.16, abs=3e-3)
    t = rng.uniform(-np.pi / 2, np.pi / 2, 600)
    ring = np.c_[0.10 + 0.03 * np.cos(t), np.full(600, 0.04) + rng.normal(0, 0.002, 600), 0.03 + 0.03 * np.sin(t)]
    q = np.vstack([top, ring])
    counts = footprint_mask(q, plane)
    # The handle's root, where it meets the top, is surface and stays (about 1 cm); the ring does not.
    assert not counts[len(top):][ring[:, 0] > 0.115].any()
    assert table_size(q, plane, ignore_thin_parts=False)[0] > 0.125
    assert 0.10 <= table_size(q, plane)[0] < 0.115
