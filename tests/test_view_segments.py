"""The view's segments of a cloud (``deploy.view_segments``) on a rendered tabletop: the objects
perception finds on the same frame, the table near its plane, every frame a cold one, and the
colour of each segment."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("open3d", reason="the perception core needs Open3D")

import test_perception_pipeline as rendered  # noqa: E402  (its scenes; a module import collects no tests)

from deploy.view_segments import (FIRST_OBJECT, OBJECT_COLORS, REST, TABLE, TABLE_COLOR,  # noqa: E402
                                  TABLE_DISTANCE, segment_cloud, segment_colors)
from services.perception.pipeline import PerceptionPipeline  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return rendered.render(rendered.tabletop())


def test_segments_are_perceptions_objects_and_the_table_near_its_plane(scene) -> None:
    pts, rgb, _ = scene
    pipeline = PerceptionPipeline()
    labels, members = segment_cloud(pipeline, pts, rgb, rendered.WIDTH, rendered.HEIGHT, rendered.EYE)
    frame = PerceptionPipeline().process(pts, rgb, rendered.WIDTH, rendered.HEIGHT, rendered.EYE)
    assert labels.shape == (len(pts),) and len(members) == len(frame.objects) == 5
    for k, obj in enumerate(frame.objects):
        np.testing.assert_array_equal(members[k], obj.indices)
        np.testing.assert_array_equal(np.flatnonzero(labels == FIRST_OBJECT + k), np.sort(obj.indices))
    finite = np.isfinite(pts).all(axis=1)
    distance = np.abs(pts[finite].astype(np.float64) @ frame.plane[:3] + frame.plane[3])
    table = labels[finite] == TABLE
    assert table.sum() > 0.3 * finite.sum()  # the table fills most of the frame
    assert np.all(distance[table] < TABLE_DISTANCE)
    # what is neither an object nor near the plane is the rest of the scene (the wall, the NaN rows)
    rest = (labels == REST)
    assert rest[~finite].all() and rest.sum() + table.sum() + sum(map(len, members)) == len(pts)


def test_every_frame_is_a_cold_one(scene) -> None:
    """The pipeline passed in is not advanced: its plane tracker has seen no frame after two."""
    pts, rgb, _ = scene
    pipeline = PerceptionPipeline()
    first, _ = segment_cloud(pipeline, pts, rgb, rendered.WIDTH, rendered.HEIGHT, rendered.EYE)
    second, _ = segment_cloud(pipeline, pts, rgb, rendered.WIDTH, rendered.HEIGHT, rendered.EYE)
    assert pipeline.tracker.plane is None and not pipeline.tracker.tracked
    np.testing.assert_array_equal(first, second)


def test_segment_colours() -> None:
    labels = np.array([REST, TABLE, FIRST_OBJECT, FIRST_OBJECT + 1, REST, FIRST_OBJECT + len(OBJECT_COLORS)])
    camera = np.arange(18, dtype=np.uint8).reshape(6, 3)
    out = segment_colors(labels, camera)
    np.testing.assert_array_equal(out[[0, 4]], camera[[0, 4]])  # the rest keeps the camera's colours
    assert tuple(out[1]) == TABLE_COLOR
    assert tuple(out[2]) == OBJECT_COLORS[0] and tuple(out[3]) == OBJECT_COLORS[1]
    assert tuple(out[5]) == OBJECT_COLORS[0]  # the colours repeat
    grey = segment_colors(labels, None)
    assert (grey[0] == grey[4]).all() and tuple(grey[1]) == TABLE_COLOR
