"""Segmentation of an unorganized cloud: voxels, kNN normals, the crease and step tests on their edges.

Without the image grid the candidate points are voxelized (Open3D, ``voxel`` metres), get kNN
normals (k = 20) towards the sensor, and the edges between voxels closer than two voxels are cut
by the same concave-crease and step tests as on the grid (:mod:`services.perception.creases`);
the remaining edges grow blobs, and the boundary voxels join the nearest blob.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from services.perception.creases import row_dot

if TYPE_CHECKING:
    from services.perception.segmentation import SegmentationConfig


def segment_unorganized(points: np.ndarray, candidate: np.ndarray, viewpoint, config: SegmentationConfig):
    """Segment the candidate points of an unorganized cloud (voxel grid, kNN normals).

    Same contract as :func:`services.perception.segmentation.segment_grid`; ``sampled`` marks one point per voxel.
    """
    n_all = len(points)
    labels_full = np.full(n_all, -1, dtype=np.int64)
    normals_full = np.full((n_all, 3), np.nan, dtype=np.float32)
    sampled = np.zeros(n_all, dtype=bool)
    idx = np.flatnonzero(candidate)
    if len(idx) < 3:
        return labels_full, normals_full, sampled
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[idx].astype(np.float64)))
    lo, hi = cloud.get_min_bound(), cloud.get_max_bound()
    down, _, traces = cloud.voxel_down_sample_and_trace(config.voxel, lo, hi, False)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    down.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64))
    vp = np.asarray(down.points)
    vn = np.asarray(down.normals)
    tree = cKDTree(vp)
    pairs = tree.query_pairs(2.0 * config.voxel, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    cos = row_dot(vn[a], vn[b])
    d = vp[a] - vp[b]
    da, db = row_dot(vn[a], d), row_dot(vn[b], d)
    concave = da - db < 0
    cos_limit = np.cos(np.deg2rad(config.concave_angle_deg))
    along = np.abs(da) + np.abs(db)
    cut = ((cos < cos_limit) & concave) | ((cos >= cos_limit) & (along > 2 * config.step))
    # As on the grid: both ends of a cut edge are boundary, the rest grows blobs, and the
    # boundary voxels then join the nearest blob.
    m = len(vp)
    boundary = np.zeros(m, dtype=bool)
    boundary[a[cut]] = True
    boundary[b[cut]] = True
    keep = ~boundary[a] & ~boundary[b]
    graph = coo_matrix((np.ones(int(keep.sum()), dtype=np.int8), (a[keep], b[keep])), shape=(m, m))
    _, vlabels = connected_components(graph, directed=False)
    vlabels[boundary] = -1
    core = np.flatnonzero(~boundary)
    if len(core) and boundary.any():
        dist, j = cKDTree(vp[core]).query(vp[boundary], distance_upper_bound=config.assign_distance)
        found = np.isfinite(dist)
        vlabels[np.flatnonzero(boundary)[found]] = vlabels[core[j[found]]]
    for v, members in enumerate(traces):
        members = np.asarray(members)
        labels_full[idx[members]] = vlabels[v]
        sampled[idx[members[0]]] = True
        normals_full[idx[members[0]]] = vn[v]
    return labels_full, normals_full, sampled
