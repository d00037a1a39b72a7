"""From one point cloud to the tabletop objects and their descriptors (pure: no Zenoh).

``PerceptionPipeline.process`` drops invalid points, finds (tracks) the table plane, keeps the
points above it, segments them into objects (:mod:`services.perception.segmentation`), removes
walls, and describes every object by its centroid, its size in the table's frame
(:func:`services.perception.table_size.table_size`), point count, VFH shape descriptor
(:func:`services.perception.vfh.compute_vfh`, on the grid points with their grid normals) and
colour histogram (:func:`services.perception.color.color_histogram`). The only state kept between
frames is the tracked plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from services.perception.color import N_BINS as COLOR_BINS
from services.perception.color import color_histogram
from services.perception.plane import PlaneConfig, PlaneTracker, find_walls, signed_distance
from services.perception.creases import planar
from services.perception.segmentation import SegmentationConfig, grid_members, segment_grid
from services.perception.size_limits import size_filter, sized_blobs, within_limits
from services.perception.table_size import table_size
from services.perception.vfh import VFH_SIZE, compute_vfh
from services.perception.voxel_segmentation import segment_unorganized


@dataclass
class PipelineConfig:
    """All parameters of the perception pipeline; see the two parts for their meaning.

    Attributes
    ----------
    plane : PlaneConfig
    segmentation : SegmentationConfig
    plane_subsample : int
        The table of an unorganized cloud is searched and refit on every ``plane_subsample``-th
        valid point; the height of every point above it is then computed on all points. An
        organized cloud uses the valid points of the segmentation's grid instead (every
        ``segmentation.stride``-th row and column: a quarter of a 640x480 frame at stride 2, some
        45000 points, far more than a plane needs).
    vfh_max_points : int
        The VFH of a large object is computed on an evenly strided subset of this many grid
        points; the histogram barely changes and the cost stays bounded.
    """

    plane: PlaneConfig = field(default_factory=PlaneConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    plane_subsample: int = 4
    vfh_max_points: int = 2000


@dataclass
class DetectedObject:
    """One object found in a frame.

    Attributes
    ----------
    indices : ndarray of int64, shape (n_points,)
        Indices of the object's points in the input cloud.
    centroid : ndarray of float64, shape (3,), metres
    extent : ndarray of float64, shape (3,), metres
        Size in the table's frame, ``[long, short, height]``: the horizontal sides of the
        minimum-area rectangle around the object seen from above, longest first, and its top
        above the table. Unlike an axis-aligned box in the camera frame it does not change when
        the object is turned about the vertical or the head tilts.
    n_points : int
    shape : ndarray of float32, shape (308,)
        VFH (published definition; each block sums to 1).
    color : ndarray of float32, shape (28,)
        Normalized colour histogram (zeros when the cloud has no colours).
    """

    indices: np.ndarray
    centroid: np.ndarray
    extent: np.ndarray
    n_points: int
    shape: np.ndarray
    color: np.ndarray


@dataclass
class FrameResult:
    """Output of one frame: the table plane (None when there is no table) and the objects."""

    plane: np.ndarray | None
    objects: list[DetectedObject]
    tracked: bool = False


class PerceptionPipeline:
    """Stateful (plane tracking only) perception core.

    Parameters
    ----------
    config : PipelineConfig or None
    """

    def __init__(self, config: PipelineConfig | None = None):
        self.config = config or PipelineConfig()
        self.tracker = PlaneTracker(self.config.plane)
        self._rng = np.random.default_rng(self.config.plane.seed + 1)

    def reset(self) -> None:
        """Forget the tracked plane."""
        self.tracker.reset()

    def process(self, points, colors=None, width: int | None = None, height: int = 1,
                viewpoint=(0.0, 0.0, 0.0)) -> FrameResult:
        """Find the table and the objects on it in one cloud.

        Parameters
        ----------
        points : ndarray of shape (N, 3), metres
            NaN rows for invalid pixels.
        colors : ndarray of uint8, shape (N, 3), or None
        width, height : int
            ``height > 1``: organized, row-major ``height x width`` (N must equal their product);
            ``height == 1``: unorganized.
        viewpoint : array-like of shape (3,)
            Sensor origin in the cloud's frame.

        Returns
        -------
        FrameResult
            ``plane`` None and no objects when there are too few valid points or no table.

        Raises
        ------
        ValueError
            When the shapes disagree (points not (N, 3), colours not (N, 3), N != width * height).
        """
        points = np.asarray(points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        n = len(points)
        width = n if width is None else int(width)
        height = int(height)
        if width * height != n:
            raise ValueError(f"width x height = {width} x {height} != {n} points")
        if colors is not None:
            colors = np.asarray(colors)
            if colors.shape != (n, 3):
                raise ValueError(f"colors must be ({n}, 3), got {colors.shape}")
        viewpoint = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        if height > 1:
            return self._process_organized(points, colors, width, height, viewpoint)
        cfg = self.config
        valid = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])
        valid_idx = np.flatnonzero(valid)
        if len(valid_idx) < cfg.plane.min_points * max(1, cfg.plane_subsample):
            self.tracker.reset()
            return FrameResult(None, [])
        subsample = np.take(points, valid_idx[::max(1, cfg.plane_subsample)], axis=0)
        plane, _ = self.tracker.update(subsample, viewpoint)
        if plane is None:
            return FrameResult(None, [])
        with np.errstate(invalid="ignore"):
            candidate = (signed_distance(points, plane) > cfg.segmentation.min_height) & valid
        labels, normals, sampled = segment_unorganized(points, candidate, viewpoint, cfg.segmentation)
        grid_index = np.flatnonzero(sampled)
        grid_row = np.full(n, -1, dtype=np.int64)
        grid_row[grid_index] = np.arange(len(grid_index))
        blobs = size_filter(points, labels, cfg.segmentation)
        objects = [self._describe(points, colors, normals[grid_index], grid_row, members, viewpoint, plane)
                   for members in blobs]
        return FrameResult(plane, objects, self.tracker.tracked)

    def _process_organized(self, points, colors, width, height, viewpoint) -> FrameResult:
        """:meth:`process` of an organized cloud: the table and the segmentation on the grid.

        The table is searched on the valid grid points (every ``stride``-th row and column: a
        quarter of the points at stride 2, the organized counterpart of ``plane_subsample``), and
        only the pixels of the labelled grid cells are looked at in full resolution.
        """
        cfg = self.config
        s = max(1, int(cfg.segmentation.stride))
        grid = planar(points.reshape(height, width, 3)[::s, ::s])
        gx, gy, gz = grid[..., 0], grid[..., 1], grid[..., 2]
        valid = np.isfinite(gx) & np.isfinite(gy) & np.isfinite(gz)
        if np.count_nonzero(valid) < cfg.plane.min_points:
            self.tracker.reset()
            return FrameResult(None, [])
        plane, _ = self.tracker.update_columns(gx[valid], gy[valid], gz[valid], viewpoint)
        if plane is None:
            return FrameResult(None, [])
        heights = signed_distance(grid, plane)
        with np.errstate(invalid="ignore"):
            candidate = heights > cfg.segmentation.min_height
        grid_colors = None if colors is None else colors.reshape(height, width, 3)[::s, ::s]
        grid_labels, normals = segment_grid(grid, candidate, viewpoint, cfg.segmentation, grid_colors, heights)
        index, label = grid_members(points, width, height, grid, grid_labels, plane, cfg.segmentation)
        # Walls first, so that an object merged with a wall piece keeps its own points; then
        # the size limits (a whole wall would fail them anyway, a cropped one may not).
        unbounded = replace(cfg.segmentation, max_points=np.iinfo(np.int64).max, max_size=np.inf)
        blobs = self._remove_walls(points, sized_blobs(points, index, label, unbounded), width, height, plane)
        blobs = within_limits(points, blobs, cfg.segmentation)
        flat_normals = normals.reshape(-1, 3)
        objects = []
        for members in blobs:
            # The object's grid points (every s-th row and column) and their rows of the grid.
            r, c = np.divmod(members, width)
            on = (r % s == 0) & (c % s == 0)
            row = (r[on] // s) * grid.shape[1] + c[on] // s
            objects.append(self._descriptors(points, colors, members, members[on], flat_normals[row],
                                             viewpoint, plane))
        return FrameResult(plane, objects, self.tracker.tracked)

    def _remove_walls(self, points, blobs, width, height, plane):
        """Drop the wall points of blobs that touch the image border; keep what is left."""
        pc = self.config.plane
        kept = []
        for members in blobs:
            if len(members) >= pc.wall_min_points:
                wall = find_walls(points[members], members, width, height, plane, pc, self._rng, max_walls=1)
                if wall.any():
                    members = members[~wall]
                    if len(members) < self.config.segmentation.min_points:
                        continue
            kept.append(members)
        return kept

    def _describe(self, points, colors, grid_normals, grid_row, members, viewpoint, plane) -> DetectedObject:
        """Descriptors of one object; ``grid_row`` maps a point to its row of ``grid_normals`` (-1: none)."""
        row = grid_row[members]
        on = row >= 0
        return self._descriptors(points, colors, members, members[on], grid_normals[row[on]], viewpoint, plane)

    def _descriptors(self, points, colors, members, on_grid, normals, viewpoint, plane) -> DetectedObject:
        """The object of ``members`` (point indices); ``on_grid`` its grid points, ``normals`` theirs."""
        p = np.take(points, members, axis=0).T.copy()  # (3, n): fast reductions per coordinate
        ok = np.isfinite(normals[:, 0]) & np.isfinite(normals[:, 1]) & np.isfinite(normals[:, 2])
        grid_members, grid_normals = on_grid[ok], normals[ok]
        stride = max(1, len(grid_members) // self.config.vfh_max_points)
        grid_members, grid_normals = grid_members[::stride], grid_normals[::stride]
        if len(grid_members) >= 3:
            shape = compute_vfh(points[grid_members], grid_normals, viewpoint).astype(np.float32)
        else:
            shape = np.zeros(VFH_SIZE, dtype=np.float32)
        # The colour and the size of the grid points are those of the object (a quarter of the
        # points at stride 2, the same distribution and outline; the hull is four times cheaper).
        colored = on_grid if len(on_grid) >= 50 else members
        color = color_histogram(colors[colored]) if colors is not None else np.zeros(COLOR_BINS, np.float32)
        return DetectedObject(indices=members, centroid=p.mean(axis=1, dtype=np.float64),
                              extent=table_size(points[colored], plane),
                              n_points=int(len(members)), shape=shape, color=color)
