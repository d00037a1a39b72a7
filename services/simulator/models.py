"""Object models of the paper's scenario: five shapes built from Open3D mesh primitives.

Every model is returned in its own frame: metres, z up, resting on the plane z = 0 and
centred on the z axis, so that the scene only has to turn it about z and translate it onto
the table. A model is a list of :class:`Part`; a part carries a *material* that tells the
renderer whether it takes the object's colour (``"body"``) or a fixed one (``"rubber"`` for
the car's tyres).

Sizes are those of ordinary household objects (a 0.5 l bottle, a mug, a small carton, a toy
car, a paperback) so that the perception defaults, tuned for household objects, apply.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

SHAPES = ("bottle", "cup", "box", "toy car", "book")
"""The five shape concepts, named as in :mod:`services.simulator.vocabulary`."""

MATERIALS = {"rubber": (0.08, 0.08, 0.09)}
"""Fixed linear RGB (0–1) of parts that do not take the object's colour."""

# Enough facets that the flat-shaded facets of a cylinder do not show as bands.
_RESOLUTION = 48


@dataclass(frozen=True)
class Part:
    """One piece of a model.

    Attributes
    ----------
    mesh : open3d.geometry.TriangleMesh
        Vertices in metres, model frame.
    material : str
        ``"body"`` (the object's colour) or a key of :data:`MATERIALS`.
    """

    mesh: o3d.geometry.TriangleMesh
    material: str = "body"


def _box(width: float, depth: float, height: float, center_xy=(0.0, 0.0), base: float = 0.0):
    """A box of size (width along x, depth along y, height along z), its bottom at ``base``."""
    mesh = o3d.geometry.TriangleMesh.create_box(width, depth, height)
    mesh.translate((center_xy[0] - width / 2, center_xy[1] - depth / 2, base))
    return mesh


def _cylinder(radius: float, height: float, base: float = 0.0, center_xy=(0.0, 0.0)):
    """A closed vertical cylinder whose bottom cap lies at ``base``."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, height, _RESOLUTION, 2)
    # Open3D centres its cylinder on the origin.
    mesh.translate((center_xy[0], center_xy[1], base + height / 2))
    return mesh


def bottle() -> list[Part]:
    """A 0.5 l bottle: body, conical shoulder, neck and cap (0.22 m tall, 68 mm wide)."""
    radius, body_h = 0.034, 0.15
    shoulder = o3d.geometry.TriangleMesh.create_cone(radius, 0.04, _RESOLUTION, 2)
    shoulder.translate((0, 0, body_h))
    return [
        Part(_cylinder(radius, body_h)),
        Part(shoulder),
        Part(_cylinder(0.014, 0.035, base=body_h + 0.02)),
        Part(_cylinder(0.016, 0.015, base=body_h + 0.055)),
    ]


def cup() -> list[Part]:
    """A mug (95 mm tall, 82 mm wide) with a ring handle on its +x side."""
    radius, height = 0.041, 0.095
    handle = o3d.geometry.TriangleMesh.create_torus(0.03, 0.008, 40, 16)
    # The torus lies in the xy plane; stand it up in the xz plane, half buried in the wall.
    rot = handle.get_rotation_matrix_from_xyz((np.pi / 2, 0.0, 0.0))
    handle.rotate(rot, center=(0, 0, 0))
    handle.translate((radius + 0.012, 0.0, height * 0.52))
    return [Part(_cylinder(radius, height)), Part(handle)]


def box() -> list[Part]:
    """A carton standing upright (100 x 75 x 140 mm)."""
    return [Part(_box(0.10, 0.075, 0.14))]


def car() -> list[Part]:
    """A toy car (180 mm long): body and cabin on four tyres."""
    length, width = 0.18, 0.08
    wheel_r, wheel_w = 0.022, 0.016
    parts = [
        Part(_box(length, width, 0.045, base=0.014)),
        Part(_box(0.085, 0.07, 0.04, center_xy=(-0.012, 0.0), base=0.059)),
    ]
    rot = o3d.geometry.get_rotation_matrix_from_xyz((np.pi / 2, 0.0, 0.0))
    for sx in (-1, 1):
        for sy in (-1, 1):
            wheel = o3d.geometry.TriangleMesh.create_cylinder(wheel_r, wheel_w, _RESOLUTION, 1)
            wheel.rotate(rot, center=(0, 0, 0))
            wheel.translate((sx * length * 0.31, sy * (width / 2 - wheel_w / 2 + 0.004), wheel_r))
            parts.append(Part(wheel, "rubber"))
    return parts


def book() -> list[Part]:
    """A paperback lying flat (210 x 148 x 32 mm)."""
    return [Part(_box(0.21, 0.148, 0.032))]


_BUILDERS = {"bottle": bottle, "cup": cup, "box": box, "toy car": car, "book": book}


def build(shape: str) -> list[Part]:
    """The parts of one of :data:`SHAPES`, in the model frame.

    Parameters
    ----------
    shape : str
        One of :data:`SHAPES`.

    Returns
    -------
    parts : list of Part
        Fresh meshes (the caller may transform them in place).
    """
    try:
        builder = _BUILDERS[shape]
    except KeyError:
        raise ValueError(f"unknown shape {shape!r}; expected one of {SHAPES}") from None
    parts = builder()
    for part in parts:
        part.mesh.compute_triangle_normals()
    return parts


def footprint_radius(shape: str) -> float:
    """Radius (m) of the smallest vertical cylinder around the model: keeps it on the table."""
    vertices = np.concatenate([np.asarray(p.mesh.vertices) for p in build(shape)])
    return float(np.hypot(vertices[:, 0], vertices[:, 1]).max())


def footprint(shape: str) -> np.ndarray:
    """The model's vertices projected on the table, shape (n, 2), metres, model frame: how much of
    the table it covers at any turn (:func:`services.simulator.scene.place_side_by_side`)."""
    return np.concatenate([np.asarray(p.mesh.vertices)[:, :2] for p in build(shape)])
