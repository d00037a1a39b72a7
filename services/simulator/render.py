"""Ray-cast a :class:`~services.simulator.scene.Scene` into an organized, coloured RGB-D point cloud.

The cloud is what an Xtion/Kinect-class sensor delivers: row-major ``height x width`` points in the
camera's optical frame (x right, y down, z forward, metres), NaN where the sensor has no depth, and
an RGB colour per pixel.

The sensor model, and why
-------------------------
- Depth noise along the viewing ray with standard deviation ``DEPTH_NOISE * z**2`` (m), the quadratic
  law measured for structured-light sensors by Khoshelham & Elberink (2012): about 1.4 mm at 1 m.
- Missing depth where a structured-light sensor has none: outside its range (0.45–4 m); in the
  projector's shadow (the projector sits 7.5 cm beside the IR camera, so surfaces just behind an
  edge get no pattern); at grazing incidence (the pattern does not come back); at a share of the
  pixels on depth edges; and at isolated random pixels.
- Colour: Lambertian shading of the albedo under the scene's light, ambient term, exposure gain and
  white-balance tint, plus pixel noise; 8-bit.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from services.simulator import models
from services.simulator.scene import TABLE_FRONT, TABLE_WIDTH, WALL_X, Scene, table_plane

DEPTH_NOISE = 1.43e-3
"""Depth noise coefficient k in sigma = k z^2 (1/m), Khoshelham & Elberink (2012)."""
RANGE = (0.45, 4.0)
PROJECTOR_BASELINE = 0.075
GRAZING_COS = 0.10
EDGE_JUMP = 0.03
EDGE_DROP = 0.4
RANDOM_DROP = 0.004
COLOR_NOISE = 2.5

# Per-pixel labels of :attr:`Frame.labels`.
MISSING, TABLE, WALL, FLOOR, OBJECT = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Frame:
    """One rendered RGB-D frame.

    Attributes
    ----------
    points : ndarray of shape (height * width, 3), float32
        Optical frame, metres; NaN rows where the sensor has no depth.
    colors : ndarray of shape (height * width, 3), uint8
        RGB; zero where ``points`` is NaN.
    width, height : int
    labels : ndarray of shape (height * width,), uint8
        Ground truth per pixel: MISSING, TABLE, WALL, FLOOR or OBJECT (not sent on the wire).
    plane : ndarray of shape (4,)
        The true table plane in the optical frame.
    object_center : ndarray of shape (3,)
        The object's true base centre in the optical frame (the scene's own object).
    object_centers : ndarray of shape (k, 3)
        Every object's true base centre in the optical frame, in :attr:`Scene.objects` order.
    instances : ndarray of shape (height * width,), uint8
        Ground truth per pixel: 0 where no object's depth is, else 1 + the object's position in
        :attr:`Scene.objects`.
    """

    points: np.ndarray
    colors: np.ndarray
    width: int
    height: int
    labels: np.ndarray
    plane: np.ndarray
    object_center: np.ndarray
    object_centers: np.ndarray | None = None
    instances: np.ndarray | None = None


def _placed_parts(scene: Scene, which: int = 0):
    """The parts of object ``which`` of :attr:`Scene.objects` turned and moved onto the table, world frame."""
    obj = scene.objects[which]
    rot = o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, obj.yaw))
    parts = models.build(obj.shape)
    for part in parts:
        part.mesh.rotate(rot, center=(0, 0, 0))
        part.mesh.translate(obj.position)
    return parts


def _environment(scene: Scene):
    """Table top (a slab), wall and floor as (mesh, label, albedo), world frame."""
    top = o3d.geometry.TriangleMesh.create_box(WALL_X - TABLE_FRONT, TABLE_WIDTH, 0.03)
    top.translate((TABLE_FRONT, -TABLE_WIDTH / 2, scene.table_height - 0.03))
    wall = o3d.geometry.TriangleMesh.create_box(0.05, 6.0, 3.0)
    wall.translate((WALL_X, -3.0, 0.0))
    floor = o3d.geometry.TriangleMesh.create_box(8.0, 8.0, 0.01)
    floor.translate((-2.0, -4.0, -0.01))
    return [
        (top, TABLE, scene.table_albedo),
        (wall, WALL, scene.wall_albedo),
        (floor, FLOOR, np.array([0.30, 0.29, 0.28])),
    ]


@lru_cache(maxsize=8)
def _optical_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Per-pixel ray directions in the optical frame with z = 1, row-major (read-only, cached)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    optical = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
    optical.flags.writeable = False
    return optical


def _rays(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Camera rays: optical and world directions whose optical z is 1, so that t_hit is the depth."""
    cam = scene.camera
    optical = _optical_rays(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    rot = cam.rotation.astype(np.float32)
    # Optical z is 1: world direction = x * R[:, 0] + y * R[:, 1] + R[:, 2] (cheaper than a k=3 matmul).
    return optical, optical[:, :1] * rot[:, 0] + optical[:, 1:2] * rot[:, 1] + rot[:, 2]


def render(scene: Scene) -> Frame:
    """Render the scene's frame; the sensor noise is drawn from ``scene.noise_seed``.

    Returns
    -------
    frame : Frame
        Organized ``scene.camera.height x scene.camera.width`` cloud with colours and labels.
    """
    rng = np.random.default_rng(scene.noise_seed)
    cam = scene.camera
    raycaster = o3d.t.geometry.RaycastingScene()
    surfaces = []  # geometry id -> (label, albedo, instance)
    for mesh, label, albedo in _environment(scene):
        raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        surfaces.append((label, albedo, 0))
    for k, obj in enumerate(scene.objects):
        for part in _placed_parts(scene, k):
            raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(part.mesh))
            albedo = obj.albedo if part.material == "body" else np.asarray(models.MATERIALS[part.material])
            surfaces.append((OBJECT, albedo, k + 1))

    optical, directions = _rays(scene)
    n = len(optical)
    origins = np.broadcast_to(cam.position.astype(np.float32), (n, 3))
    hits = raycaster.cast_rays(o3d.core.Tensor(np.hstack([origins, directions])))
    depth = hits["t_hit"].numpy()
    geom = hits["geometry_ids"].numpy().astype(np.int64)
    normals = hits["primitive_normals"].numpy()
    hit = np.isfinite(depth)
    geom[~hit] = 0

    lut_label = np.array([s[0] for s in surfaces], dtype=np.uint8)
    lut_albedo = np.array([s[1] for s in surfaces], dtype=np.float32)
    labels = np.where(hit, lut_label[geom], MISSING).astype(np.uint8)
    instances = np.where(hit, np.array([s[2] for s in surfaces], dtype=np.uint8)[geom], 0).astype(np.uint8)

    # Surfaces are two-sided for the sensor: turn every normal towards the camera.
    cos_view = np.einsum("ij,ij->i", normals, directions) / np.sqrt(np.einsum("ij,ij->i", directions, directions))
    normals[cos_view > 0] *= -1
    cos_view = np.abs(cos_view)

    valid = hit & (depth >= RANGE[0]) & (depth <= RANGE[1]) & (cos_view >= GRAZING_COS)

    # Projector shadow: a point the projector cannot see gets no pattern.
    idx = np.flatnonzero(valid)
    projector = (cam.position + cam.rotation @ np.array([PROJECTOR_BASELINE, 0.0, 0.0])).astype(np.float32)
    to_point = origins[idx] + directions[idx] * depth[idx, None] - projector
    dist = np.sqrt(np.einsum("ij,ij->i", to_point, to_point))
    shadow_rays = np.hstack([np.broadcast_to(projector, (len(idx), 3)), to_point / dist[:, None]])
    t_proj = raycaster.cast_rays(o3d.core.Tensor(shadow_rays))["t_hit"].numpy()
    valid[idx[t_proj < dist - 0.004]] = False

    # Depth edges: structured light loses a share of the pixels where depth jumps.
    img = np.where(hit, depth, np.inf).reshape(cam.height, cam.width)
    jump = np.zeros_like(img, dtype=bool)
    dx = np.abs(np.diff(img, axis=1)) > EDGE_JUMP
    dy = np.abs(np.diff(img, axis=0)) > EDGE_JUMP
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:, :] |= dy
    jump[:-1, :] |= dy
    valid &= ~(jump.ravel() & (rng.random(n) < EDGE_DROP))
    valid &= rng.random(n) >= RANDOM_DROP

    z = np.where(valid, depth, np.float32(np.nan))
    noisy = z + rng.standard_normal(n, dtype=np.float32) * np.float32(DEPTH_NOISE) * z * z
    points = optical * noisy[:, None]  # NaN rows where invalid

    shade = scene.ambient + (1 - scene.ambient) * np.clip(normals @ scene.light.astype(np.float32), 0.0, None)
    gain = (scene.gain * scene.tint * 255.0).astype(np.float32)
    rgb = lut_albedo[geom] * shade[:, None] * gain + rng.standard_normal((n, 3), dtype=np.float32) * np.float32(COLOR_NOISE)
    colors = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    colors[~valid] = 0
    labels[~valid] = MISSING
    instances[~valid] = 0

    return Frame(
        points=points,
        colors=colors,
        width=cam.width,
        height=cam.height,
        labels=labels,
        plane=table_plane(scene),
        object_center=cam.world_to_camera(scene.position[None])[0],
        object_centers=cam.world_to_camera(np.stack([o.position for o in scene.objects])),
        instances=instances,
    )
