"""Compiled kernels of the organized segmentation's per-pixel steps (numba, ``cache=True``).

Each kernel does what the numpy code it replaced did, in the same float32 arithmetic and order
(every threshold handed in as float32, as numpy compares a float32 array with a Python float),
so that the labels and points are the same to the last pixel: one pass over the pixels instead of
a dozen numpy calls each making a frame-sized temporary.
"""
from __future__ import annotations

import numba
import numpy as np

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@numba.njit(**_JIT)
def grid_members(points, width, height, stride, grid, labels, plane, min_height, assign_distance2):
    """The cloud's points in each labelled grid cell (see ``segmentation.grid_members``).

    ``points`` (height * width, 3) float32, ``grid`` (gh, gw, 3) float32 (the points of every
    ``stride``-th row and column), ``labels`` (gh, gw) int64, ``plane`` (4,) float32;
    ``min_height`` and ``assign_distance2`` float32. A pixel of a labelled cell is kept when it is
    more than ``min_height`` above the plane and closer than ``sqrt(assign_distance2)`` to its
    cell's point. Returns the kept pixels' indices (M,) by label and ascending within a label, and
    their labels (M,).
    """
    gh, gw = labels.shape
    a, b, c, d = plane[0], plane[1], plane[2], plane[3]
    n_labels = 0
    for r in range(gh):
        for col in range(gw):
            if labels[r, col] + 1 > n_labels:
                n_labels = labels[r, col] + 1
    count = np.zeros(n_labels + 1, dtype=np.int64)
    kept = np.empty(gh * gw * stride * stride, dtype=np.int64)
    kept_label = np.empty(gh * gw * stride * stride, dtype=np.int64)
    n = 0
    # Image row by image row: the kept pixels come in ascending index order.
    for r in range(gh):
        for dr in range(stride):
            row = r * stride + dr
            if row >= height:
                break
            for col in range(gw):
                label = labels[r, col]
                if label < 0:
                    continue
                qx, qy, qz = grid[r, col, 0], grid[r, col, 1], grid[r, col, 2]
                for dc in range(stride):
                    column = col * stride + dc
                    if column >= width:
                        break
                    index = row * width + column
                    px, py, pz = points[index, 0], points[index, 1], points[index, 2]
                    gx, gy, gz = px - qx, py - qy, pz - qz
                    if px * a + py * b + pz * c + d > min_height and gx * gx + gy * gy + gz * gz < assign_distance2:
                        kept[n] = index
                        kept_label[n] = label
                        count[label + 1] += 1
                        n += 1
    for k in range(n_labels):
        count[k + 1] += count[k]
    index_out = np.empty(n, dtype=np.int64)
    label_out = np.empty(n, dtype=np.int64)
    for t in range(n):
        label = kept_label[t]
        index_out[count[label]] = kept[t]
        label_out[count[label]] = label
        count[label] += 1
    return index_out, label_out
