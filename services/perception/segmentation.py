"""Objects above the table: points -> grid/voxels -> blobs split at concave creases and steps.

Distance alone (Euclidean clustering) merges objects that touch or stand on one another. Objects
are (mostly) convex, so the surface between two of them folds *inwards*: a concave crease (a box
standing on another box, a can against a box) or a step between two parallel faces (a thin box
lying on a bigger one). The segmentation therefore

1. samples the organized cloud on a grid of ``stride`` pixels (the organized equivalent of a voxel
   grid: neighbouring pixels are neighbouring voxels; an unorganized cloud is voxelized with Open3D
   instead);
2. estimates normals on that grid from the smoothed point image (``smoothing`` pixels wide);
3. marks *boundary* pixels: where the normals ``offset`` pixels either side make a concave angle
   above ``concave_angle_deg`` (the LCCP convexity test of Stein et al. 2014 taken between pixel
   pairs), or are parallel but ``step`` apart along the normal;
4. grows blobs over the remaining pixels (4-neighbours closer than a depth-dependent distance),
   drops tiny ones, and gives the boundary pixels back to the nearest blob within
   ``assign_distance``;
5. joins blobs that are parts of one object cut in two by an occluder in front of it (the image
   line between them crosses only closer points, and their depths there agree), and touching
   blobs of the same colour whose tops are level (a bowl's inside and outside) or whose colours
   are nearly identical;
6. keeps blobs within the size limits (points and metres).

This module holds the parameters (:class:`SegmentationConfig`), the organized cloud's steps in
order (:func:`segment_grid`) and the way back to full resolution (:func:`grid_members`); the steps
live in modules named after them: :mod:`services.perception.creases` (normals, steps 2-3),
:mod:`services.perception.blob_merges` (step 5), :mod:`services.perception.size_limits` (step 6),
and :mod:`services.perception.voxel_segmentation` for unorganized clouds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from services.perception import segmentation_kernels as kernels
from services.perception.blob_merges import merge_occluded_parts, merge_same_colour_neighbours
from services.perception.creases import normals_and_creases, planar, sq_dist


@dataclass
class SegmentationConfig:
    """Parameters of the object segmentation (defaults suit household objects at 0.5-2 m).

    Attributes
    ----------
    min_height : float, metres
        Points closer to the table than this belong to it (the table's own RANSAC tolerance).
    stride : int, pixels
        Grid step on organized clouds. 2 keeps 1 pixel in 4 (about 3 mm apart at 1 m), enough
        for objects of a few centimetres, and makes the frame four times cheaper.
    smoothing : int, grid pixels
        Box filter width applied to the point image before normals are taken (Kinect depth is
        quantized; 4 grid pixels at stride 2 is about 1.5 cm at 1 m).
    normal_step : int, grid pixels
        Half-width of the central differences that give the normals.
    offset : int, grid pixels
        The convexity test compares the normals this far either side of a pixel, so that it sees
        the two faces of a crease rather than the blur between them.
    concave_angle_deg : float, degrees
        A concave fold sharper than this separates objects (25 degrees is above the normal noise
        of a flat face, below the 90 degrees of a box on a table or on another box).
    step : float, metres
        Two parallel faces further apart than this along their normal are different objects (a
        lying box on another one); above the depth noise of the smoothed surface.
    distance_near, distance_quadratic : float, metres and 1/metres
        Neighbouring grid pixels belong to one blob when closer than
        ``distance_near + distance_quadratic * r**2``, r their range to the sensor (the Kinect
        depth resolution falls with r**2).
    assign_distance : float, metres
        Boundary pixels join the nearest blob when they are this close to its nearest pixel.
    assign_pixels : int, grid pixels
        ... and no further away in the image.
    min_core : int, grid points
        Blobs smaller than this before boundary pixels are given back are noise.
    merge_gap_pixels : int, grid pixels
        Largest image gap between two parts of one occluded object.
    merge_depth : float, metres
        The two parts' ranges at the gap must agree within this.
    occluder_margin : float, metres
        A point in the gap occludes when it is at least this much closer than the line between
        the parts.
    occluder_fraction : float
        Fraction of the (valid) gap that must be occluded.
    colour_similarity : float
        Touching blobs whose colour histograms intersect by at least this much are one object
        (above 1 disables the colour merge).
    colour_contact : int, grid pixels
        ... when they touch along at least this many grid pixels,
    part_contact : int, grid pixels
        The two colour-identity rules (``colour_identical`` and :func:`part_of`) need only this
        many touching pixels: a piece of one object of one colour (a mug's handle) may meet it
        along a few pixels only; the level-tops rule keeps ``colour_contact``.
    contact_pixels : int, grid pixels
        ... a pixel touching the other blob when within this many grid pixels of it,
    top_tolerance : float, metres
        ... and when their highest points above the table differ by at most this much,
    colour_identical : float
        ... or, whatever their heights, when their histograms intersect by at least this much (one
        object of one colour, e.g. a toy car's cabin on its body; two printed boxes stacked do
        not come this close).
    min_points, max_points : int, input points
        Object size limits in points of the full cloud. 500 points is a 4 cm object at 1.3 m with
        a 640x480 sensor; 200000 is two thirds of such a frame.
    min_size, max_size : float, metres
        Limits on the largest side of the object's axis-aligned extent: 2 cm (a bottle cap) to
        1 m (a large box; tables and walls are larger).
    voxel : float, metres
        Voxel size for unorganized clouds.
    """

    min_height: float = 0.01
    stride: int = 2
    smoothing: int = 4
    normal_step: int = 1
    offset: int = 2
    concave_angle_deg: float = 25.0
    step: float = 0.008
    distance_near: float = 0.005
    distance_quadratic: float = 0.01
    assign_distance: float = 0.02
    assign_pixels: int = 5
    min_core: int = 50
    merge_gap_pixels: int = 60
    merge_depth: float = 0.05
    occluder_margin: float = 0.02
    occluder_fraction: float = 0.8
    colour_similarity: float = 0.6
    top_tolerance: float = 0.02
    colour_identical: float = 0.8
    colour_contact: int = 10
    part_contact: int = 2
    contact_pixels: int = 3
    min_points: int = 500
    max_points: int = 200000
    min_size: float = 0.02
    max_size: float = 1.0
    voxel: float = 0.005


def _grid_components(grid: np.ndarray, mask: np.ndarray, ranges: np.ndarray,
                     config: SegmentationConfig) -> np.ndarray:
    """Connected components of ``mask`` over 4-neighbours closer than the range-dependent limit.

    ``ranges`` (H, W) is each point's distance to the sensor. Labels are numbered in the raster
    order of each component's first pixel, -1 outside ``mask``.

    One compiled pass (union-find over the pixel pairs, then the labels in raster order), in the
    float32 arithmetic of ``sq_dist`` and of the limit's numpy expression.
    """
    return kernels.grid_components(np.ascontiguousarray(grid, dtype=np.float32), np.ascontiguousarray(mask),
                                   np.ascontiguousarray(ranges, dtype=np.float32),
                                   np.float32(config.distance_near), np.float32(config.distance_quadratic))


def _relabel(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Keep the labels where ``keep[label]``; renumber them 0..K-1, -1 elsewhere."""
    lut = np.full(len(keep) + 1, -1, dtype=np.int64)
    lut[:-1][keep] = np.arange(int(keep.sum()))
    return lut[labels]  # label -1 indexes the extra last entry, which stays -1

def segment_grid(grid: np.ndarray, candidate: np.ndarray, viewpoint, config: SegmentationConfig,
                 colors: np.ndarray | None = None, heights: np.ndarray | None = None):
    """Segment the candidate (above-table) pixels of an organized cloud's grid.

    Parameters
    ----------
    grid : ndarray of float32, shape (gh, gw, 3), metres
        The cloud's points at every ``config.stride``-th row and column, NaN where invalid.
    candidate : ndarray of bool, shape (gh, gw)
        Grid pixels that may belong to objects (valid, above the table).
    viewpoint : array-like of shape (3,)
    config : SegmentationConfig
    colors : ndarray of uint8, shape (gh, gw, 3), or None
        RGB of the grid pixels; when given, touching blobs of the same colour are joined.
    heights : ndarray of float32, shape (gh, gw), or None
        Height of each grid point above the table (metres, NaN where invalid); when given, the
        colour merge only joins blobs whose tops are level (see :func:`merge_same_colour_neighbours`).

    Returns
    -------
    labels : ndarray of int64, shape (gh, gw)
        Object index per grid pixel, -1 for none (size limits not applied yet).
    normals : ndarray of float32, shape (gh, gw, 3)
        Grid normals (towards the viewpoint), NaN outside the candidates' window; used by the
        shape descriptor.
    """
    gh, gw = candidate.shape
    grid_labels = np.full((gh, gw), -1, dtype=np.int64)
    grid_normals_out = np.full((gh, gw, 3), np.nan, dtype=np.float32)
    rows_any, cols_any = np.flatnonzero(candidate.any(axis=1)), np.flatnonzero(candidate.any(axis=0))
    if not len(rows_any):
        return grid_labels, grid_normals_out
    # Work only on the window around the candidates (plus what the filters reach): the objects
    # cover a small part of the image, and every step below is per pixel.
    margin = config.smoothing + config.normal_step + config.offset + 2
    r0, r1 = max(0, rows_any[0] - margin), min(gh, rows_any[-1] + margin + 1)
    c0, c1 = max(0, cols_any[0] - margin), min(gw, cols_any[-1] + margin + 1)
    window = planar(grid[r0:r1, c0:c1])
    cand = candidate[r0:r1, c0:c1]
    normals, boundary = normals_and_creases(window, viewpoint, config)
    core = cand & ~boundary
    # Distances to the sensor: depth noise and occlusion are about range, whatever the frame.
    ranges = np.sqrt(sq_dist(window, np.asarray(viewpoint, dtype=np.float32)))
    labels = _grid_components(window, core, ranges, config)
    counts = np.bincount(labels[labels >= 0], minlength=1)
    labels = _relabel(labels, counts >= config.min_core)
    if labels.max() >= 0:
        # Boundary (and small-blob) pixels go to the nearest kept blob, if close in 3D.
        dist, (ri, ci) = ndimage.distance_transform_edt(labels < 0, return_indices=True)
        nearest = labels[ri, ci]
        with np.errstate(invalid="ignore"):
            give = cand & (labels < 0) & (nearest >= 0) & (dist <= config.assign_pixels)
            give[give] = sq_dist(window[give], window[ri[give], ci[give]]) < config.assign_distance ** 2
        labels[give] = nearest[give]
        labels = merge_occluded_parts(ranges, labels, config)
        if colors is not None:
            window_colors = colors[r0:r1, c0:c1].reshape(-1, 3)
            window_heights = None if heights is None else heights[r0:r1, c0:c1]
            labels = merge_same_colour_neighbours(window, window_colors, labels, config, window_heights)
    grid_labels[r0:r1, c0:c1] = labels
    grid_normals_out[r0:r1, c0:c1] = normals
    return grid_labels, grid_normals_out


def grid_members(points: np.ndarray, width: int, height: int, grid: np.ndarray, labels: np.ndarray,
                 plane: np.ndarray, config: SegmentationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Back to full resolution: the cloud's points in each labelled grid cell.

    A pixel of the cloud takes its grid cell's label when it is a candidate (more than
    ``config.min_height`` above the table) and lies on the same surface as the cell's sampled
    point (within ``config.assign_distance``). Only the pixels of labelled cells are looked at.

    Parameters
    ----------
    points : ndarray of float32, shape (height * width, 3), metres
    width, height : int
    grid : ndarray of float32, shape (gh, gw, 3)
        ``points`` at every ``config.stride``-th row and column.
    labels : ndarray of int, shape (gh, gw)
        Grid labels (-1 none), from :func:`segment_grid`.
    plane : ndarray of shape (4,)
        The table, unit normal towards the sensor.
    config : SegmentationConfig

    Returns
    -------
    index : ndarray of int64, shape (M,)
        The labelled points' indices in ``points``, by label and ascending within a label.
    label : ndarray of int64, shape (M,)
        Their labels.
    """
    s = max(1, int(config.stride))
    # One pass over the labelled cells' pixels (compiled), the same float32 arithmetic as
    # signed_distance and sq_dist: the thresholds are float32, as numpy compares a float32
    # array with a Python float.
    return kernels.grid_members(np.ascontiguousarray(points, dtype=np.float32), int(width), int(height), s,
                                np.ascontiguousarray(grid, dtype=np.float32), np.ascontiguousarray(labels, dtype=np.int64),
                                np.asarray(plane, dtype=np.float32), np.float32(config.min_height),
                                np.float32(config.assign_distance ** 2))
