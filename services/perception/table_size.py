"""Size of an object in the table's frame: yaw-invariant, tilt-invariant.

An axis-aligned box in the camera frame changes with the object's turn about the vertical and
with the head's tilt; a robot learning "book" and "box" from sizes needs a size that does not.
The table plane gives the vertical; in it:

* **height** is the highest point of the object above the table (an object stands on the table,
  so its base is the table: the points within ``min_height`` of it are cut away by the
  segmentation, and the top is what the camera sees best from above);
* the two **horizontal sides** are those of the minimum-area rectangle around the object's
  points projected onto the table, longest first. The rectangle has a side on an edge of the
  convex hull (Freeman & Shapira 1975), so the hull's edges (Andrew's monotone chain, compiled)
  are the only candidate orientations (pooled in quarter-degree steps). Only what the camera sees
  is measured: the side of an object turned face-on may come out shorter than it is (its top face
  seen at a grazing angle), the long side and the height are the reliable ones.

**Thin parts** — a mug's handle, a strap, a cable — do not count in the two horizontal sides: a
handle is seen in some views and hidden behind its mug in others, and with it the mug's long side
jumps from 8 to 12 cm (two size clusters for one shape, measured on the simulator's 125 frames). A
point is in a thin part when its neighbourhood of ``THIN_RADIUS`` is a line rather than a surface:
the linearity ``(l1 - l2) / l1`` of the neighbourhood's covariance eigenvalues ``l1 >= l2 >= l3``
(Demantké et al. 2011) is above ``THIN_LINEARITY``. The height counts every point (a bottle's neck
is thin too, and its top is the bottle's height). An object that is mostly thin (a pen) keeps all
its points.

Not every thin part is an appendage. A toy car seen end-on shows its far end, hidden behind the
cabin, only as a narrow strip along the body's side: thin, but the body's own edge. Which thin
parts count (:func:`footprint_mask`): the **body** is the surface (not thin) in pieces of at least
``BODY_PIECE`` of the largest piece, connected within ``LINK``; everything else falls into
**appendages** (connected within ``LINK``), and an appendage counts when it touches the body and
is a straight edge of it: it runs along the body's outline (the body reaches at most ``ON_OUTLINE``
past the appendage's line, seen from above) and lies at one height (within ``LEVEL``). A mug's
handle is a ring in a vertical plane: it rises and falls by several centimetres, and it sticks out
of the side of a round body, so that the body lies on both sides of its line; the piece of the ring
that looks like a surface (its outer arc, seen from above a small curved patch) hangs on the thin
tube, not on the body, and goes with it. The car's strip is the horizontal top edge of its body's
side, on the outline of the body it continues.
"""
from __future__ import annotations

import numpy as np

from services.perception import footprint_kernels as kernels

ORIENTATION_STEP = np.deg2rad(0.25)
"""Radians between the rectangle orientations tried."""

THIN_RADIUS = 0.025
"""Metres: the neighbourhood whose shape tells a thin part from a surface (a mug handle's tube is
1.6 cm across; a neighbourhood must be wider than it to see the line)."""

THIN_LINEARITY = 0.65
"""Linearity above which a neighbourhood is a line. Measured on the simulator's 125 frames:
0.8 leaves 11 of 25 mugs with part of the handle (9.6-12.2 cm); 0.65 all 25 at 7.5-9.1 cm; 0.5
starts to eat the edges of every object (boxes 7 % shorter)."""

THIN_VOXEL = 0.008
"""Metres: the linearity is computed on voxel centroids of this size, each point taking its
voxel's value; at the Kinect's 2-3 mm point spacing this is 4-8 times fewer neighbourhoods for
the same answer (measured: the same 25 mug sizes within 0.3 cm as with every point)."""

MOSTLY_THIN = 0.5
"""An object with more than this share of its points in thin parts keeps them all."""

LINK = 0.016
"""Metres: voxels closer than this (two voxels) are connected, for the body's pieces and the
appendages. Wider than the point spacing of a top face seen at a grazing angle (about 1 cm at the
simulator's ranges), narrower than the gap a mug's tube spans between its wall and the outer arc
of its ring (3-5 cm)."""

BODY_PIECE = 0.2
"""A surface piece with fewer voxels than this share of the largest piece is no part of the body:
it hangs on thin parts (the outer arc of a mug's handle: 2-10 % of the mug), or is an isolated
voxel; it is judged as (part of) an appendage."""

ON_OUTLINE = 0.008
"""Metres (one voxel): how far the body may reach past an appendage's line for the appendage to
be on the body's outline."""

LEVEL = 0.016
"""Metres (two voxels): the height range (5-95 % quantiles) of an appendage that lies at one
height, an edge of a box; the visible part of a mug's handle ring spans up to 6 cm."""

MIN_APPENDAGE = 3
"""Voxels: a smaller appendage has no direction to judge; it does not count."""


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """Two unit vectors spanning the plane of unit ``normal`` (3,), shape (2, 3)."""
    n = np.asarray(normal, dtype=np.float64)
    seed = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = _cross(n, seed)
    a /= np.linalg.norm(a)
    return np.stack([a, _cross(n, a)])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors, the same products and differences without its overhead."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def min_area_rectangle(xy: np.ndarray) -> np.ndarray:
    """Sides (long, short) of the minimum-area rectangle around 2-D points ``xy`` (n, 2), metres."""
    xy = np.asarray(xy, dtype=np.float64)
    outer = xy[_outside_octagon(xy)] if len(xy) else xy
    # The hull (counter-clockwise, no collinear points) and its edges' orientations, compiled
    # (:func:`footprint_kernels.hull_orientations`). A rectangle's orientation repeats every 90
    # degrees; the hull of a noisy, dense object has hundreds of edges, so their directions are
    # pooled in steps of ORIENTATION_STEP (a side error below 0.2 %) to keep the search linear in
    # the hull size.
    vertices, angle = kernels.hull_orientations(np.ascontiguousarray(outer[:, 0]), np.ascontiguousarray(outer[:, 1]),
                                                ORIENTATION_STEP)
    if len(vertices) < 3:
        # Collinear or too few points: the extent along the principal axis, no width.
        centred = xy - xy.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0] if len(xy) > 1 else np.array([1.0, 0.0])
        along = centred @ axis
        return np.array([float(np.ptp(along)) if len(xy) else 0.0, 0.0])
    hull = outer[vertices]
    c, s = np.cos(angle), np.sin(angle)
    u = hull @ np.stack([c, s])       # (hull vertices, orientations)
    v = hull @ np.stack([-s, c])
    w, l = np.ptp(u, axis=0), np.ptp(v, axis=0)
    k = int(np.argmin(w * l))
    return np.array([max(w[k], l[k]), min(w[k], l[k])])


def _outside_octagon(xy: np.ndarray) -> np.ndarray:
    """The points of ``xy`` (n, 2) that may be vertices of their convex hull (Akl & Toussaint 1978).

    The points extreme in eight directions (every 45 degrees) span a convex polygon inside the
    hull; a point strictly inside it is no hull vertex. The hull of the rest is the same, found
    on a fraction of the points (one compiled pass, :func:`footprint_kernels.outside_octagon`).
    """
    return kernels.outside_octagon(np.ascontiguousarray(xy[:, 0], dtype=np.float64),
                                   np.ascontiguousarray(xy[:, 1], dtype=np.float64))


def thin_part_mask(points: np.ndarray, radius: float = THIN_RADIUS, linearity: float = THIN_LINEARITY,
                   voxel: float = THIN_VOXEL) -> np.ndarray:
    """Which points lie on a thin part of the object (a handle, a strap), not on a surface.

    Parameters
    ----------
    points : ndarray of shape (n, 3), metres
    radius : float
        Metres, the neighbourhood (of voxel centroids) whose covariance is taken.
    linearity : float
        A neighbourhood with ``(l1 - l2) / l1`` above this is a line.
    voxel : float
        Metres, the voxel size the neighbourhoods are computed on.

    Returns
    -------
    thin : ndarray of bool, shape (n,)
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    if len(p) < 3:
        return np.zeros(len(p), dtype=bool)
    centroid, voxel_of, _ = kernels.voxel_centroids(p, voxel)
    return kernels.thin_voxels(centroid, *kernels.neighbour_balls(centroid, radius), linearity)[voxel_of]


def footprint_mask(points: np.ndarray, plane: np.ndarray, link: float = LINK, body_piece: float = BODY_PIECE,
                   on_outline: float = ON_OUTLINE, level: float = LEVEL) -> np.ndarray:
    """Which points count in the object's footprint: its body and the thin edges along it, no handles.

    The rule is the module's (thin voxels, the body's pieces, the appendages that run level along
    the body's outline and touch it), computed by the compiled kernels of
    :mod:`services.perception.footprint_kernels`.

    Parameters
    ----------
    points : ndarray of shape (n, 3), metres
    plane : ndarray of shape (4,)
        The table ``[a, b, c, d]``, unit normal pointing up.
    link : float
        Metres, voxels closer than this are connected.
    body_piece : float
        Surface pieces smaller than this share of the largest are not the body.
    on_outline : float
        Metres, how far the body may reach past an appendage's line (seen from above) for the
        appendage to run along the body's outline.
    level : float
        Metres, the largest height range of an appendage that counts.

    Returns
    -------
    counts : ndarray of bool, shape (n,)
        All True when the object has no thin part, or is more than ``MOSTLY_THIN`` thin.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    if len(p) < 3:
        return np.ones(len(p), dtype=bool)
    centroid, voxel_of, count = kernels.voxel_centroids(p, THIN_VOXEL)
    normal = np.ascontiguousarray(plane[:3], dtype=np.float64)
    counts = kernels.footprint_voxels(centroid, count, normal, plane_basis(normal), THIN_RADIUS, THIN_LINEARITY,
                                      MOSTLY_THIN, link, body_piece, on_outline, level, MIN_APPENDAGE)
    return counts[voxel_of]


def table_size(points: np.ndarray, plane: np.ndarray, ignore_thin_parts: bool = True) -> np.ndarray:
    """Extent of an object in the table's frame.

    Parameters
    ----------
    points : ndarray of shape (n, 3), metres
        The object's points (finite).
    plane : ndarray of shape (4,)
        The table ``[a, b, c, d]``, unit normal pointing up (to the sensor's side).
    ignore_thin_parts : bool
        Measure the horizontal sides on the footprint only (:func:`footprint_mask`): without
        handles and other thin appendages, with the thin edges along the body.

    Returns
    -------
    size : ndarray of float64, shape (3,), metres
        ``[long, short, height]``: the horizontal sides of the minimum-area rectangle around the
        points seen from above (long >= short), without thin appendages, and the highest point above
        the table.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(3)
    plane = np.asarray(plane, dtype=np.float64)
    height = float(np.max(p @ plane[:3] + plane[3]))
    if ignore_thin_parts:
        p = p[footprint_mask(p, plane)]
    long, short = min_area_rectangle(p @ plane_basis(plane[:3]).T)
    return np.array([long, short, max(height, 0.0)])
