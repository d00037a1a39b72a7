"""The segments of ``scene/cloud`` in the view: which points are the table and which each
object, computed from a cloud with the perception core the perception service runs
(:class:`services.perception.pipeline.PerceptionPipeline`), and the colour of each segment.
Arrays in, arrays out: no Zenoh, no Rerun."""

from __future__ import annotations

import copy

import numpy as np

#: Segment classes of ``scene/cloud`` before the objects (object k is ``FIRST_OBJECT + k``).
REST, TABLE, FIRST_OBJECT = 0, 1, 2
#: Metres from the plane within which a point counts as the table in the view.
TABLE_DISTANCE = 0.015
#: RGB of the table and of object k (``OBJECT_COLORS[k % len]``) in ``scene/cloud``; the rest of
#: the scene keeps the camera's colours, so that the segments stand out against what was seen.
TABLE_COLOR = (100, 150, 220)
OBJECT_COLORS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (245, 130, 48), (145, 30, 180),
                 (70, 240, 240), (240, 50, 230), (210, 245, 60))
REST_COLOR = (120, 120, 120)  # where the cloud has no colours


def object_color(k: int) -> tuple[int, int, int]:
    """RGB of object k's segment (the colours repeat after ``len(OBJECT_COLORS)`` objects)."""
    return OBJECT_COLORS[k % len(OBJECT_COLORS)]


def segment_colors(labels: np.ndarray, colors: np.ndarray | None) -> np.ndarray:
    """RGB per point of ``scene/cloud``: the camera's colour for the rest of the scene (grey
    without one), the table's colour, each object's own.

    Parameters
    ----------
    labels : array (n,) of int
        Segment class per point (``REST``, ``TABLE``, ``FIRST_OBJECT + k``).
    colors : array (n, 3) of uint8, or None
        The cloud's colours.

    Returns
    -------
    array (n, 3) of uint8
    """
    out = np.empty((len(labels), 3), np.uint8)
    out[:] = REST_COLOR if colors is None else colors
    out[labels == TABLE] = TABLE_COLOR
    for label in np.unique(labels[labels >= FIRST_OBJECT]):
        out[labels == label] = object_color(int(label) - FIRST_OBJECT)
    return out


def segment_cloud(pipeline, points: np.ndarray, colors: np.ndarray | None, width: int, height: int,
                  viewpoint) -> tuple[np.ndarray, list[np.ndarray]]:
    """Segment a cloud as a cold frame (a copy of ``pipeline`` in its initial state, as the
    perception service starts every situation).

    Parameters
    ----------
    pipeline : services.perception.pipeline.PerceptionPipeline
        Not changed (a deep copy processes the frame).
    points : array (n, 3) of float32
        Metres, NaN rows where the camera saw nothing.
    colors : array (n, 3) of uint8, or None
    width, height : int
        The organised cloud's size.
    viewpoint : array-like (3,) or None
        Where the camera is, as PointCloud carries it.

    Returns
    -------
    labels : array (n,) of uint16
        ``REST``, ``TABLE`` (finite points within ``TABLE_DISTANCE`` m of the plane found),
        ``FIRST_OBJECT + k`` for object k.
    members : list of arrays of int
        Point indices of each object, in perception's order (object k is ``members[k]``).
    """
    labels = np.full(len(points), REST, dtype=np.uint16)
    frame = copy.deepcopy(pipeline).process(points, colors, width=width, height=height, viewpoint=viewpoint)
    if frame.plane is not None:
        valid = np.isfinite(points).all(axis=1)
        with np.errstate(invalid="ignore"):
            near = np.abs(points.astype(np.float64) @ frame.plane[:3] + frame.plane[3]) < TABLE_DISTANCE
        labels[near & valid] = TABLE
    members = []
    for k, obj in enumerate(frame.objects):
        labels[obj.indices] = FIRST_OBJECT + k
        members.append(np.asarray(obj.indices))
    return labels, members
