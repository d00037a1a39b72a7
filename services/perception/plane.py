"""The supporting plane (the tabletop), tracked across frames, and the walls beside it.

The table is the major plane of the scene, found by RANSAC on a random subsample of the valid
points (:func:`ransac_plane`: numpy, every draw from a seeded generator, so the same points give the
same plane in every process), then refit by least squares on all its inliers. From the second frame
on, the previous plane is the starting point: its inliers are collected in the new frame and the
plane is refit on them; only when the previous plane no longer explains enough of the frame (the
camera or the table moved) does the tracker fall back to a full RANSAC.

Walls are planes orthogonal to the table (within ``wall_angle_deg``) that touch at least one border
of the image of an organized cloud; they are found among the points above the table and removed
with it, so that they never become "objects".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception import segmentation_kernels


@dataclass
class PlaneConfig:
    """Parameters of the table and wall search.

    Attributes
    ----------
    distance : float, metres
        Inlier distance of the table plane. 1 cm tolerates the Kinect/Xtion depth noise at 1-1.5 m
        (about 3-6 mm) while staying below the height of any household object.
    ransac_iterations : int
        RANSAC iterations of a full search. 200 finds a plane holding 30 % of the points with
        probability 1 - (1 - 0.3**3)**200 > 0.99.
    ransac_sample : int
        Points drawn at random for a full search: the hypotheses are planes through three of them
        and are scored on them; the best one is then refit on all its inliers, so the subsample only
        costs accuracy of the hypothesis, not of the result. 1000 points give a table holding 30 %
        of the frame some 300 +- 15 inliers, enough to tell it from any other plane.
    min_points : int
        A plane with fewer inliers is no table ("no table" gives an empty object list).
    track_keep : float
        The previous plane is kept (refit) while it holds at least this fraction of the inliers it
        had in the frame where it was found.
    wall_angle_deg : float, degrees
        A plane whose normal is within this angle of orthogonal to the table normal is a wall
        candidate.
    wall_min_points : int
        Smallest wall (in points); smaller vertical planes are object faces, not walls.
    wall_min_extent : float, metres
        A wall must span at least this length along the table; box faces do not.
    seed : int
        Seed of the RANSAC subsample, so that runs are repeatable.
    """

    distance: float = 0.01
    ransac_iterations: int = 200
    ransac_sample: int = 1000
    min_points: int = 500
    track_keep: float = 0.7
    wall_angle_deg: float = 10.0
    wall_min_points: int = 3000
    wall_min_extent: float = 0.5
    seed: int = 0


def _orient(plane: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """Scale ``plane`` [a,b,c,d] to a unit normal pointing to the viewpoint's side."""
    plane = np.asarray(plane, dtype=np.float64)
    plane = plane / np.linalg.norm(plane[:3])
    if plane[:3] @ viewpoint + plane[3] < 0:
        plane = -plane
    return plane


def signed_distance(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distance (metres, float32) of ``points`` [..., 3] to ``plane`` [a, b, c, d] (unit normal).

    Written per column: a BLAS matrix-vector product on an (N, 3) array is slower, and its
    threads spin on a busy machine.
    """
    a, b, c, d = (np.float32(x) for x in plane)
    return points[..., 0] * a + points[..., 1] * b + points[..., 2] * c + d


def fit_plane_lsq(points: np.ndarray) -> np.ndarray:
    """Least-squares plane through ``points`` [N,3] (total least squares).

    Returns
    -------
    plane : ndarray of shape (4,)
        ``[a, b, c, d]`` with unit normal, ``a x + b y + c z + d = 0``.
    """
    points = np.asarray(points)
    return _fit_plane_columns(*(points[:, i] for i in range(3)))


def _fit_plane_columns(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """:func:`fit_plane_lsq` of the points with coordinates ``x``, ``y``, ``z`` (each (N,)).

    Column arithmetic in float64: numpy reduces a contiguous (N,) column many times faster than
    the axis of length 3 of an (N, 3) array, and the sums are numpy's own (pairwise, one thread),
    so the plane is the same bits whatever BLAS threads the process has.
    """
    x, y, z = (np.asarray(c, dtype=np.float64) for c in (x, y, z))
    centroid = np.array([x.mean(), y.mean(), z.mean()])
    x, y, z = x - centroid[0], y - centroid[1], z - centroid[2]
    xy, xz, yz = (x * y).sum(), (x * z).sum(), (y * z).sum()
    scatter = np.array([[(x * x).sum(), xy, xz], [xy, (y * y).sum(), yz], [xz, yz, (z * z).sum()]])
    # The eigenvector of the smallest eigenvalue of the scatter matrix is the normal of the best
    # plane (same as the SVD of the centred points, at a fraction of the cost for large N).
    _, vectors = np.linalg.eigh(scatter)
    normal = vectors[:, 0]
    return np.array([*normal, -normal @ centroid])


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, z columns of ``points`` [N,3] as contiguous float32 arrays."""
    cols = np.ascontiguousarray(np.asarray(points, dtype=np.float32).T)
    return cols[0], cols[1], cols[2]


def ransac_plane(points: np.ndarray, distance: float, iterations: int, sample: int,
                 rng: np.random.Generator) -> np.ndarray | None:
    """RANSAC plane hypothesis on a random subsample of ``points`` [N,3]; None if too few.

    ``iterations`` planes through three random points of a subsample of ``sample`` points are
    scored by their inliers within ``distance`` in that subsample; the best one (the first of
    equals) is returned, to be refit by least squares on all the points (:class:`PlaneTracker`).
    Every draw comes from ``rng`` and the arithmetic is elementwise numpy, so the same points and
    generator give the same plane in every process.

    Returns
    -------
    plane : ndarray of shape (4,) or None
        ``[a, b, c, d]``, unit normal.
    """
    return _ransac_columns(*_columns(points), distance, iterations, sample, rng)


def _ransac_columns(x, y, z, distance: float, iterations: int, sample: int, rng: np.random.Generator):
    """:func:`ransac_plane` of the points with coordinates ``x``, ``y``, ``z`` (each (N,))."""
    if len(x) < 3:
        return None
    if len(x) > sample:
        pick = rng.choice(len(x), sample, replace=False)
        x, y, z = x[pick], y[pick], z[pick]
    p = np.stack([x, y, z], axis=1).astype(np.float64)
    a, b, c = (p[i] for i in rng.integers(0, len(p), size=(3, iterations)))
    normal = np.cross(b - a, c - a)
    length = np.sqrt((normal * normal).sum(axis=1))
    ok = length > 1e-12  # three collinear (or repeated) points make no plane
    if not ok.any():
        return None
    normal[ok] /= length[ok, None]
    offset = -(normal * a).sum(axis=1)
    # All hypotheses against all subsample points, in float32 (one compiled loop).
    x, y, z = (np.ascontiguousarray(v, dtype=np.float32) for v in (x, y, z))
    counts = segmentation_kernels.plane_inlier_counts(np.ascontiguousarray(normal, dtype=np.float32),
                                                      offset.astype(np.float32), x, y, z, np.float32(distance))
    counts[~ok] = -1
    best = int(np.argmax(counts))
    if counts[best] < 3:
        return None
    return np.array([*normal[best], offset[best]])


class PlaneTracker:
    """Finds the table plane in each frame, starting from the previous frame's plane.

    Parameters
    ----------
    config : PlaneConfig

    Attributes
    ----------
    plane : ndarray of shape (4,) or None
        The last plane found, unit normal towards the viewpoint.
    tracked : bool
        Whether the last frame kept the previous plane (True) or ran a full RANSAC (False).
    """

    def __init__(self, config: PlaneConfig | None = None):
        self.config = config or PlaneConfig()
        self.plane: np.ndarray | None = None
        self.tracked = False
        self._reference_inliers = 0
        self._rng = np.random.default_rng(self.config.seed)

    def reset(self) -> None:
        """Forget the tracked plane (the next frame runs a full RANSAC)."""
        self.plane = None
        self._reference_inliers = 0

    def _refine(self, columns, plane: np.ndarray, viewpoint: np.ndarray, rounds: int = 2):
        """Refit ``plane`` on its inliers ``rounds`` times; returns (plane, inlier mask) or (None, None).

        ``columns`` are the points' x, y, z (:func:`_columns`).
        """
        cfg = self.config
        distance = np.float32(cfg.distance)
        for _ in range(rounds):
            inliers = segmentation_kernels.plane_inliers(*columns, plane.astype(np.float32), distance)
            if np.count_nonzero(inliers) < cfg.min_points:
                return None, None
            plane = _orient(_fit_plane_columns(*(c[inliers] for c in columns)), viewpoint)
        return plane, segmentation_kernels.plane_inliers(*columns, plane.astype(np.float32), distance)

    def update(self, points: np.ndarray, viewpoint=(0.0, 0.0, 0.0)):
        """Find the table in one frame.

        Parameters
        ----------
        points : ndarray of shape (N, 3), metres
            Valid (finite) points only.
        viewpoint : array-like of shape (3,)
            Sensor origin; the plane normal is turned towards it, so that "above the table" is a
            positive signed distance.

        Returns
        -------
        plane : ndarray of shape (4,) or None
            None when no plane with ``min_points`` inliers exists (no table); the tracker is then
            reset.
        inliers : ndarray of bool, shape (N,) or None
        """
        return self.update_columns(*_columns(points), viewpoint)

    def update_columns(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, viewpoint=(0.0, 0.0, 0.0)):
        """:meth:`update` with the points given as their coordinates ``x``, ``y``, ``z`` (each (N,))."""
        cfg = self.config
        viewpoint = np.asarray(viewpoint, dtype=np.float64)
        columns = tuple(np.ascontiguousarray(c, dtype=np.float32) for c in (x, y, z))
        if self.plane is not None:
            plane, inliers = self._refine(columns, self.plane, viewpoint, rounds=1)
            if plane is not None and np.count_nonzero(inliers) >= cfg.track_keep * self._reference_inliers:
                self.plane, self.tracked = plane, True
                return plane, inliers
        self.tracked = False
        hypothesis = _ransac_columns(*columns, cfg.distance, cfg.ransac_iterations, cfg.ransac_sample, self._rng)
        plane, inliers = (None, None)
        if hypothesis is not None:
            plane, inliers = self._refine(columns, _orient(hypothesis, viewpoint), viewpoint)
        if plane is None:
            self.reset()
            return None, None
        self.plane = plane
        self._reference_inliers = int(np.count_nonzero(inliers))
        return plane, inliers


def find_walls(points: np.ndarray, pixel: np.ndarray | None, width: int, height: int,
               table: np.ndarray, config: PlaneConfig, rng: np.random.Generator,
               max_walls: int = 3) -> np.ndarray:
    """Mark the points lying on walls: planes orthogonal to the table touching an image border.

    Parameters
    ----------
    points : ndarray of shape (M, 3), metres
        Candidate points (above the table).
    pixel : ndarray of int, shape (M,) or None
        Flat pixel index (row * width + col) of each point in the organized image; None for an
        unorganized cloud, where the border test cannot be made and no wall is removed.
    width, height : int
        Image size of the organized cloud.
    table : ndarray of shape (4,)
        The table plane, unit normal.
    config : PlaneConfig
    rng : numpy Generator
    max_walls : int
        At most this many walls are searched (a room corner shows two).

    Returns
    -------
    wall : ndarray of bool, shape (M,)
    """
    wall = np.zeros(len(points), dtype=bool)
    if pixel is None or height <= 1 or len(points) < config.wall_min_points:
        return wall
    rows, cols = pixel // width, pixel % width
    margin = 2
    on_border = (rows < margin) | (rows >= height - margin) | (cols < margin) | (cols >= width - margin)
    if not on_border.any():
        return wall
    max_cos = np.sin(np.deg2rad(config.wall_angle_deg))
    remaining = np.ones(len(points), dtype=bool)
    for _ in range(max_walls):
        candidates = np.flatnonzero(remaining)
        if len(candidates) < config.wall_min_points:
            break
        plane = ransac_plane(points[candidates], config.distance, config.ransac_iterations,
                             config.ransac_sample, rng)
        if plane is None:
            break
        plane = plane / np.linalg.norm(plane[:3])
        inl = candidates[np.abs(signed_distance(points[candidates], plane)) < config.distance]
        if len(inl) < config.wall_min_points:
            break
        orthogonal = abs(plane[:3] @ table[:3]) < max_cos
        spread = points[inl] - points[inl].mean(axis=0)
        # Extent along the wall's horizontal direction (orthogonal to both normals).
        along = np.cross(plane[:3], table[:3])
        along /= max(np.linalg.norm(along), 1e-12)
        extent = np.ptp(spread @ along) if orthogonal else 0.0
        if orthogonal and on_border[inl].any() and extent >= config.wall_min_extent:
            wall[inl] = True
        # A non-wall plane is taken out of the search too, so the next iteration looks elsewhere.
        remaining[inl] = False
    return wall
