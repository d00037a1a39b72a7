"""A situation's features checked against the clustering stage's stores, before anything is stored.

The lengths are the wire contract's: a VFH ``shape`` of 308 bins, an ``extent`` of 3 values (the
object's size in the table's frame, metres), an action ``vector`` of 30; a colour histogram's
length is fixed by the first colour stored, and so is whether the shapes carry their extent.
"""

from __future__ import annotations

import numpy as np

SHAPE_LENGTH = 308
EXTENT_LENGTH = 3
ACTION_LENGTH = 30


def validate_situation(objects, action, color_dim: int | None = None,
                       shape_dim: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Check a situation's features without storing anything.

    Parameters
    ----------
    objects : list of (shape, color) or (shape, color, extent) or None
        ``shape`` of length 308, ``color`` of length K (``color_dim``, or the first object's when
        nothing is stored yet), ``extent`` of length 3 (metres, >= 0): all objects with an extent
        or none, as the shape store holds (``shape_dim`` 311 or 308; when nothing is stored yet,
        as the first object).
    action : array of length 30 or None
    color_dim, shape_dim : int or None
        The lengths the colour and shape stores hold (None or 0: nothing stored yet).

    Returns
    -------
    shapes : ndarray (k, 308) or (k, 311) (VFH then extent), colors : ndarray (k, K),
    action : ndarray (1, 30) or None

    Raises
    ------
    ValueError
        Naming the bad field: wrong length, non-finite or negative histogram values.
    """
    objects = [tuple(o) for o in (objects or [])]
    shapes = [np.asarray(o[0], dtype=np.float32).ravel() for o in objects]
    colors = [np.asarray(o[1], dtype=np.float32).ravel() for o in objects]
    extents = [np.asarray(o[2], dtype=np.float32).ravel() if len(o) > 2 and o[2] is not None else None
               for o in objects]
    for i, s in enumerate(shapes):
        if len(s) != SHAPE_LENGTH:
            raise ValueError(f"objects[{i}].shape: length {len(s)}, expected {SHAPE_LENGTH}")
    k = color_dim or (len(colors[0]) if colors else None)
    for i, c in enumerate(colors):
        if len(c) != k or len(c) == 0:
            raise ValueError(f"objects[{i}].color: length {len(c)}, expected {k}")
    for name, arrs in (("shape", shapes), ("color", colors)):
        for i, a in enumerate(arrs):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"objects[{i}].{name}: non-finite values")
            if np.any(a < 0) or not a.sum() > 0:
                raise ValueError(f"objects[{i}].{name}: not a histogram (negative or all zero)")
    sized = (shape_dim > SHAPE_LENGTH) if shape_dim else (extents[0] is not None if extents else False)
    for i, e in enumerate(extents):
        if (e is not None) != sized:
            raise ValueError(f"objects[{i}].extent: " + ("missing (the shape store holds VFH + size)" if sized
                                                       else "given, but the shape store holds the VFH alone"))
        if e is None:
            continue
        if len(e) != EXTENT_LENGTH:
            raise ValueError(f"objects[{i}].extent: length {len(e)}, expected {EXTENT_LENGTH}")
        if not np.all(np.isfinite(e)) or np.any(e < 0):
            raise ValueError(f"objects[{i}].extent: must be finite and non-negative")
    if sized:
        shapes = [np.concatenate([s, e]) for s, e in zip(shapes, extents)]
    width = SHAPE_LENGTH + (EXTENT_LENGTH if sized else 0)
    shapes_a = np.stack(shapes) if shapes else np.empty((0, width), np.float32)
    colors_a = np.stack(colors) if colors else np.empty((0, k or 0), np.float32)
    act = None
    if action is not None:
        act = np.asarray(action, dtype=np.float32).ravel()
        if len(act) != ACTION_LENGTH:
            raise ValueError(f"vector: length {len(act)}, expected {ACTION_LENGTH}")
        if not np.all(np.isfinite(act)):
            raise ValueError("vector: non-finite values")
        act = act[None, :]
    return shapes_a, colors_a, act

