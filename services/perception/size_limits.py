"""The size limits of an object: blobs of too few or too many points, or too small or too large, dropped."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.perception.segmentation import SegmentationConfig


def size_filter(points: np.ndarray, labels: np.ndarray, config: SegmentationConfig) -> list[np.ndarray]:
    """Point indices of each blob within the size limits, largest first.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    labels : ndarray of int, shape (N,)
        -1 for no blob.
    config : SegmentationConfig

    Returns
    -------
    objects : list of ndarray of int64
    """
    labelled = np.flatnonzero(labels >= 0)
    order = labelled[np.argsort(labels[labelled], kind="stable")]
    return sized_blobs(points, order, labels[order], config)


def sized_blobs(points: np.ndarray, index: np.ndarray, label: np.ndarray,
                config: SegmentationConfig) -> list[np.ndarray]:
    """:func:`size_filter` of labelled points given as ``index`` (M,) and ``label`` (M,), sorted by label.

    Returns
    -------
    objects : list of ndarray of int64
        The ``index`` entries of each label within the size limits, largest first.
    """
    if len(index) == 0:
        return []
    starts = np.flatnonzero(np.r_[True, label[1:] != label[:-1]])
    return within_limits(points, [index[a:b] for a, b in zip(starts, np.r_[starts[1:], len(index)])], config)


def within_limits(points: np.ndarray, blobs: list[np.ndarray], config: SegmentationConfig) -> list[np.ndarray]:
    """The ``blobs`` (point index arrays) within the size limits, largest first (stable)."""
    if not blobs:
        return []
    sizes = np.array([len(b) for b in blobs])
    order = np.concatenate(blobs)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    # Per-blob extents in one pass: columns made contiguous, then max/min by segment.
    cols = np.take(points, order, axis=0).T.copy()
    side = np.max(np.maximum.reduceat(cols, starts, axis=1) - np.minimum.reduceat(cols, starts, axis=1), axis=0)
    objects = [b for b, size, extent in zip(blobs, sizes, side)
               if config.min_points <= size <= config.max_points and config.min_size <= extent <= config.max_size]
    objects.sort(key=len, reverse=True)
    return objects
