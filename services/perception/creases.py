"""Normals and creases of an organized point image: where one object's surface meets another's.

Objects are (mostly) convex, so the surface between two of them folds *inwards*: a concave crease
(a box standing on another box, a can against a box) or a step between two parallel faces (a thin
box lying on a bigger one). :func:`normals_and_creases` gives the normals of the smoothed point
image (``smoothing`` pixels wide, central differences) and the pixels where the normals ``offset``
pixels either side make a concave angle above ``concave_angle_deg`` (the LCCP
convexity test of Stein et al. 2014 taken between pixel pairs), or are parallel but ``step``
apart along the normal. The per-channel helpers (:func:`row_dot`, :func:`sq_dist`,
:func:`planar`) are the column arithmetic every grid step of the segmentation uses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from services.perception import segmentation_kernels as kernels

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


def normals_and_creases(grid: np.ndarray, viewpoint, config: SegmentationConfig):
    """Normals of an organized point image and the pixels on its creases.

    The point image is smoothed by a ``config.smoothing`` box filter over its valid points (the
    mean of the valid neighbours, scipy's ``uniform_filter`` of the points and of the validity,
    divided); the normals are the cross products of its central differences ``normal_step``
    pixels either side, turned towards the viewpoint. A pixel is on a crease when the normals
    ``offset`` pixels either side (along the rows or the columns) make a concave angle above
    ``concave_angle_deg``, or are parallel but more than twice ``step`` apart along them; the
    crease pixels are dilated by one (a cross), since a one-pixel band can leak through diagonal
    gaps. One compiled pass per step (:mod:`services.perception.segmentation_kernels`), in the
    float32 arithmetic of the numpy steps it replaced.

    Parameters
    ----------
    grid : ndarray of shape (H, W, 3), metres
        NaN where invalid.
    viewpoint : array-like of shape (3,)
    config : SegmentationConfig

    Returns
    -------
    normals : ndarray of float32, shape (H, W, 3)
        Unit normals towards the viewpoint, NaN where undefined (channels stored apart, see
        :func:`planar`).
    boundary : ndarray of bool, shape (H, W)
    """
    normals, boundary = kernels.normals_and_creases(
        np.ascontiguousarray(grid, dtype=np.float32), np.asarray(viewpoint, dtype=np.float32).reshape(3),
        int(config.smoothing), int(config.normal_step), int(config.offset),
        float(np.cos(np.deg2rad(config.concave_angle_deg))), np.float32(2 * config.step))
    return np.moveaxis(normals, 0, -1), boundary
