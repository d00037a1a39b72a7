"""Compile the perception core's kernels, or load them from numba's cache, before the first frame.

The kernels (:mod:`services.perception.footprint_kernels`, :mod:`services.perception.segmentation_kernels`
and the loops of :mod:`services.perception.vfh` and :mod:`services.perception.color`) are compiled by numba on their first call and kept in the source tree's ``__pycache__`` (or, where
that is read-only, in numba's user cache, ``NUMBA_CACHE_DIR``). Compiling all of them takes some
10-20 s of CPU on a 2-core machine; loading them from the cache a fraction of a second. Run once
after an install (``make`` does), and by the perception service before it subscribes, so that no
cloud waits for a compiler:

    python -m services.perception.warmup
"""
from __future__ import annotations

import sys
import time

import numpy as np


def compile_kernels() -> float:
    """Call every kernel once, through the functions the pipeline calls them with (the same
    argument types, so the same compiled signatures); returns the seconds it took."""
    from services.perception.blob_merges import merge_occluded_parts, merge_same_colour_neighbours
    from services.perception.color import color_bins, color_histogram
    from services.perception.creases import normals_and_creases, planar
    from services.perception.plane import PlaneTracker
    from services.perception.segmentation import SegmentationConfig, _grid_components, grid_members
    from services.perception.table_size import table_size, thin_part_mask
    from services.perception.vfh import compute_vfh

    start = time.perf_counter()
    rng = np.random.default_rng(0)
    # A box with a handle-like strip: every branch of the footprint rule's kernel is compiled
    # whatever the data (numba compiles a function whole), these points only have to be valid.
    box = rng.uniform([0, 0, 0], [0.1, 0.06, 0.08], size=(600, 3))
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    table_size(box, plane)
    compute_vfh(box, rng.normal(size=box.shape), np.zeros(3))
    table = np.concatenate([rng.uniform(-0.5, 0.5, size=(3000, 2)), np.full((3000, 1), 0.8)], axis=1)
    PlaneTracker().update(table, np.zeros(3))  # the RANSAC's scoring and the refits' inliers
    colours = rng.integers(0, 256, size=(100, 3)).astype(np.uint8)
    color_histogram(colours)
    color_bins(colours)  # the merges' bins: rgb_to_hsv's loop
    thin_part_mask(box)
    config = SegmentationConfig()
    h, w, s = 24, 32, config.stride
    points = np.concatenate([rng.uniform(-0.2, 0.2, size=(h * w, 2)), rng.uniform(0.7, 0.8, size=(h * w, 1))],
                            axis=1).astype(np.float32)
    grid = points.reshape(h, w, 3)[::s, ::s]
    normals, _ = normals_and_creases(grid, np.zeros(3), config)
    labels = np.where(np.isfinite(normals[..., 0]), 0, -1).astype(np.int64)
    ranges = np.sqrt((grid * grid).sum(axis=2)).astype(np.float32)
    grid_members(points, w, h, grid, labels, np.array([0.0, 0.0, -1.0, 0.9]), config)
    decoded = points.copy()
    decoded.setflags(write=False)  # a decoded cloud's points are a read-only view of the payload
    grid_members(decoded, w, h, grid, labels, np.array([0.0, 0.0, -1.0, 0.9]), config)
    window = planar(grid)
    _grid_components(window, labels >= 0, ranges, config)
    # Blobs of four columns each, side by side: both merges reach their kernels.
    blobs = np.where(labels >= 0, np.arange(labels.shape[1]) // 4, -1)
    merge_occluded_parts(ranges, blobs, config)
    merge_same_colour_neighbours(window, rng.integers(0, 256, size=(blobs.size, 3)).astype(np.uint8), blobs, config)
    return time.perf_counter() - start


def main() -> int:
    seconds = compile_kernels()
    print(f"perception kernels ready in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
