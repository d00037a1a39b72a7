"""Normals and creases of an organized point image: where one object's surface meets another's.

Objects are (mostly) convex, so the surface between two of them folds *inwards*: a concave crease
(a box standing on another box, a can against a box) or a step between two parallel faces (a thin
box lying on a bigger one). :func:`grid_normals` gives the normals of the smoothed point image
(``smoothing`` pixels wide, central differences), :func:`crease_boundary` the pixels where the
normals ``offset`` pixels either side make a concave angle above ``concave_angle_deg`` (the LCCP
convexity test of Stein et al. 2014 taken between pixel pairs), or are parallel but ``step``
apart along the normal. The per-channel helpers (:func:`row_dot`, :func:`sq_dist`,
:func:`planar`) are the column arithmetic every grid step of the segmentation uses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

if TYPE_CHECKING:
    from services.perception.segmentation import SegmentationConfig


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over the last axis of length 3 (column arithmetic: numpy's
    reductions over a length-3 axis, norms and einsum, are several times slower)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distance between corresponding points [..., 3]."""
    d = a - b
    return row_dot(d, d)


def planar(image: np.ndarray) -> np.ndarray:
    """``image`` (..., 3) with each channel stored contiguously (the same shape, a view).

    numpy works on the whole array in memory order and keeps that order in its results, so the
    elementwise steps cost the same, while every per-channel access (``row_dot``, the filters, a
    coordinate's column) reads contiguous memory instead of every third value.
    """
    return np.moveaxis(np.ascontiguousarray(np.moveaxis(image, -1, 0)), 0, -1)


def isfinite3(image: np.ndarray) -> np.ndarray:
    """Where all three channels of ``image`` (..., 3) are finite."""
    return np.isfinite(image[..., 0]) & np.isfinite(image[..., 1]) & np.isfinite(image[..., 2])


def _nan_box_filter(image: np.ndarray, valid: np.ndarray, width: int) -> np.ndarray:
    """Mean of the valid neighbours in a ``width`` box, per channel; NaN where invalid."""
    weight = ndimage.uniform_filter(valid.astype(np.float32), width, mode="constant")
    out = np.empty((3, *valid.shape), dtype=np.float32)
    for ch in range(3):
        filled = np.where(valid, image[..., ch], np.float32(0.0)).astype(np.float32, copy=False)
        ndimage.uniform_filter(filled, width, mode="constant", output=out[ch])
    with np.errstate(invalid="ignore", divide="ignore"):
        out /= weight
    np.copyto(out, np.float32(np.nan), where=~valid)
    return np.moveaxis(out, 0, -1)


def grid_normals(grid: np.ndarray, viewpoint, smoothing: int, step: int):
    """Normals of an organized point image from central differences of its smoothed points.

    Parameters
    ----------
    grid : ndarray of shape (H, W, 3), metres
        NaN where invalid.
    viewpoint : array-like of shape (3,)
    smoothing : int
        Box filter width (pixels); 1 disables smoothing.
    step : int
        Half-width of the central differences (pixels).

    Returns
    -------
    normals : ndarray of float32, shape (H, W, 3)
        Unit normals towards the viewpoint, NaN where undefined (channels stored apart, see
        :func:`planar`).
    smoothed : ndarray of float32, shape (H, W, 3)
        The smoothed points.
    """
    valid = isfinite3(grid)
    smoothed = _nan_box_filter(grid, valid, smoothing) if smoothing > 1 else planar(grid.astype(np.float32))
    dx = np.full_like(smoothed, np.nan)
    dy = np.full_like(smoothed, np.nan)
    dx[:, step:-step] = smoothed[:, 2 * step:] - smoothed[:, :-2 * step]
    dy[step:-step, :] = smoothed[2 * step:, :] - smoothed[:-2 * step, :]
    # dx x dy, written out per channel (the products and differences of np.cross).
    normals = np.empty((3, *valid.shape), dtype=np.float32)
    normals[0] = dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1]
    normals[1] = dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2]
    normals[2] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    normals = np.moveaxis(normals, 0, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals /= np.sqrt(row_dot(normals, normals))[..., None]
    to_view = np.asarray(viewpoint, dtype=np.float32) - smoothed
    flip = row_dot(normals, to_view) < 0
    np.negative(normals, out=normals, where=flip[..., None])
    return normals, smoothed


def crease_boundary(normals: np.ndarray, smoothed: np.ndarray, config: SegmentationConfig) -> np.ndarray:
    """Pixels on a concave crease or a step between parallel faces, shape (H, W) bool."""
    h, w, _ = normals.shape
    s = config.offset
    boundary = np.zeros((h, w), dtype=bool)
    cos_limit = np.cos(np.deg2rad(config.concave_angle_deg))
    for axis in (0, 1):
        if axis == 1:
            na, nb, xa, xb = normals[:, :-2 * s], normals[:, 2 * s:], smoothed[:, :-2 * s], smoothed[:, 2 * s:]
        else:
            na, nb, xa, xb = normals[:-2 * s], normals[2 * s:], smoothed[:-2 * s], smoothed[2 * s:]
        cos = row_dot(na, nb)
        d = xa - xb
        # LCCP: the fold is convex when the normals open away from each other, (na - nb).d > 0.
        da, db = row_dot(na, d), row_dot(nb, d)
        concave = da - db < 0
        along = np.abs(da) + np.abs(db)
        with np.errstate(invalid="ignore"):
            cut = ((cos < cos_limit) & concave) | ((cos >= cos_limit) & (along > 2 * config.step))
        if axis == 1:
            boundary[:, s:-s] |= cut
        else:
            boundary[s:-s] |= cut
    # A one-pixel band can leak through diagonal gaps; two pixels do not.
    return ndimage.binary_dilation(boundary)
