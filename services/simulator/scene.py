"""Random tabletop scenes: one object of the paper's scenario (or several side by side) on a table, a
wall behind, a head camera.

A :class:`Scene` is a plain description (numbers only); :mod:`services.simulator.render` turns it
into a point cloud. The world frame is the robot's base frame: x forward, y left, z up, metres,
origin on the floor under the robot.

Defaults and why
----------------
- Camera: the Toyota HSR's head carries an Xtion-class RGB-D sensor, 640 x 480, fx = fy = 537 px
  (the Xtion/Kinect VGA calibration), its optical centre 1.0–1.2 m above the floor as the head
  lift varies, tilted down so that the optical axis meets the table about 0.7 m ahead (±2°), panned
  by up to ±5° — an operator never points the head exactly the same way twice.
- Table: a 0.70–0.74 m high top (kitchen and office tables), its front edge 0.25 m ahead of the
  robot, pushed against a wall 1.25 m ahead, wide enough to fill the view.
- Object: anywhere 0.55–0.85 m ahead and ±0.20 m to the side, turned at random about the vertical.
- Several objects (:func:`place_side_by_side`): side by side across the table, 0.62–0.78 m ahead,
  within ±0.30 m of the middle (what the camera sees whole at that range, with the pan), at least
  5 cm apart so that they never touch (perception tells touching objects apart by creases, not
  what these scenes test).
- Colours: the paper's five, each a base in HSV varied per object in hue (a few degrees), saturation
  and brightness (±12 %), as real yellow or pink objects differ from one another.
- Lighting: one directional light from above at a random azimuth and elevation, an ambient term,
  and a global gain 0.75–1.15 with a slight colour cast (auto exposure and white balance).
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass, field, replace

import numpy as np

from services.simulator import models

COLORS = ("yellow", "pink", "brown", "red", "white")
"""The five colour concepts, in the scenario's canonical order."""

# Base colour (hue in degrees, saturation, value) and the spread (hue degrees, relative s, relative v).
_COLOR_HSV = {
    "yellow": ((52.0, 0.85, 0.92), (5.0, 0.10, 0.12)),
    "pink": ((328.0, 0.42, 0.95), (7.0, 0.12, 0.08)),
    "brown": ((26.0, 0.72, 0.42), (5.0, 0.10, 0.15)),
    "red": ((358.0, 0.88, 0.78), (4.0, 0.08, 0.12)),
    "white": ((40.0, 0.05, 0.93), (60.0, 0.5, 0.06)),
}

WIDTH, HEIGHT = 640, 480
FX = FY = 537.0
CX, CY = 319.5, 239.5

TABLE_FRONT = 0.25
WALL_X = 1.25
TABLE_WIDTH = 2.6


@dataclass(frozen=True)
class Camera:
    """A pinhole RGB-D camera on the robot's head.

    Attributes
    ----------
    position : ndarray of shape (3,)
        Optical centre in the world frame, metres.
    tilt, pan : float
        Downward tilt and leftward pan, radians.
    width, height : int
        Image size in pixels.
    fx, fy, cx, cy : float
        Intrinsics in pixels.
    """

    position: np.ndarray
    tilt: float
    pan: float
    width: int = WIDTH
    height: int = HEIGHT
    fx: float = FX
    fy: float = FY
    cx: float = CX
    cy: float = CY

    @property
    def intrinsic(self) -> np.ndarray:
        """The 3 x 3 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def rotation(self) -> np.ndarray:
        """R, 3 x 3, turning optical-frame vectors (x right, y down, z forward) into world vectors."""
        # Optical axes of an untilted camera looking along world +x.
        base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        ct, st = np.cos(self.tilt), np.sin(self.tilt)
        cp, sp = np.cos(self.pan), np.sin(self.pan)
        tilt = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])  # about world y: forward dips down
        pan = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
        return pan @ tilt @ base

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the world frame -> the optical frame."""
        return (np.asarray(points) - self.position) @ self.rotation

    def camera_to_world(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the optical frame -> the world frame."""
        return np.asarray(points) @ self.rotation.T + self.position


@dataclass(frozen=True)
class SceneObject:
    """One more object on the table beside the scene's own.

    Attributes
    ----------
    shape, color : str
    albedo : ndarray of shape (3,)
    position : ndarray of shape (3,)
        Base centre in the world frame (on the table top), metres.
    yaw : float
        Turn about the vertical, radians.
    """

    shape: str
    color: str
    albedo: np.ndarray
    position: np.ndarray
    yaw: float


@dataclass(frozen=True)
class Scene:
    """Everything needed to render one situation's frame.

    Attributes
    ----------
    shape, color : str
        The object's concepts (one of :data:`models.SHAPES`, :data:`COLORS`).
    albedo : ndarray of shape (3,)
        The object's RGB reflectance, 0–1, after the per-object variation.
    position : ndarray of shape (3,)
        Object base centre in the world frame (on the table top), metres.
    yaw : float
        Object turn about the vertical, radians.
    table_height : float
        Table top above the floor, metres.
    camera : Camera
    light : ndarray of shape (3,)
        Unit vector towards the light, world frame.
    ambient, gain : float
        Ambient share of the lighting, and the global exposure gain.
    tint : ndarray of shape (3,)
        Per-channel white-balance factors (about 1).
    table_albedo, wall_albedo : ndarray of shape (3,)
    noise_seed : int
        Seed of the sensor noise drawn at render time.
    others : tuple of SceneObject
        The other objects on the table (none in the paper's scenario); the scene's own object
        (``shape``, ``color``, ...) is the one the instruction names.
    """

    shape: str
    color: str
    albedo: np.ndarray
    position: np.ndarray
    yaw: float
    table_height: float
    camera: Camera
    light: np.ndarray
    ambient: float
    gain: float
    tint: np.ndarray
    table_albedo: np.ndarray = field(default_factory=lambda: np.array([0.60, 0.60, 0.57]))
    wall_albedo: np.ndarray = field(default_factory=lambda: np.array([0.86, 0.85, 0.81]))
    noise_seed: int = 0
    others: tuple[SceneObject, ...] = ()

    @property
    def objects(self) -> tuple[SceneObject, ...]:
        """Every object on the table, the scene's own first."""
        return (SceneObject(self.shape, self.color, self.albedo, self.position, self.yaw),) + tuple(self.others)


def sample_albedo(color: str, rng: np.random.Generator) -> np.ndarray:
    """One object's reflectance for a colour concept, varied in hue, saturation and brightness.

    Returns
    -------
    rgb : ndarray of shape (3,)
        Values in [0, 1].
    """
    try:
        (hue, sat, val), (dh, ds, dv) = _COLOR_HSV[color]
    except KeyError:
        raise ValueError(f"unknown colour {color!r}; expected one of {COLORS}") from None
    h = ((hue + rng.uniform(-dh, dh)) % 360.0) / 360.0
    s = float(np.clip(sat * (1 + rng.uniform(-ds, ds)), 0, 1))
    v = float(np.clip(val * (1 + rng.uniform(-dv, dv)), 0, 1))
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def sample_scene(shape: str, color: str, rng: np.random.Generator) -> Scene:
    """A random scene with one object of the given shape and colour (see the module defaults).

    Parameters
    ----------
    shape, color : str
    rng : numpy.random.Generator
        The only source of randomness: the same generator state gives the same scene.
    """
    if shape not in models.SHAPES:
        raise ValueError(f"unknown shape {shape!r}; expected one of {models.SHAPES}")
    table_height = rng.uniform(0.70, 0.74)
    cam_height = rng.uniform(1.0, 1.2)
    cam_x = 0.05
    look_ahead = 0.72
    tilt = np.arctan2(cam_height - table_height, look_ahead - cam_x) + np.radians(rng.uniform(-2, 2))
    camera = Camera(np.array([cam_x, 0.0, cam_height]), float(tilt), float(np.radians(rng.uniform(-5, 5))))
    position = np.array([rng.uniform(0.55, 0.85), rng.uniform(-0.20, 0.20), table_height])
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = np.radians(rng.uniform(45, 80))
    light = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return Scene(
        shape=shape,
        color=color,
        albedo=sample_albedo(color, rng),
        position=position,
        yaw=float(rng.uniform(0, 2 * np.pi)),
        table_height=float(table_height),
        camera=camera,
        light=light,
        ambient=float(rng.uniform(0.30, 0.45)),
        gain=float(rng.uniform(0.75, 1.15)),
        tint=1 + rng.uniform(-0.03, 0.03, size=3),
        table_albedo=np.array([0.60, 0.60, 0.57]) * rng.uniform(0.9, 1.1),
        noise_seed=int(rng.integers(2**31)),
    )


LAYOUT_AHEAD = (0.62, 0.78)
LAYOUT_HALF_WIDTH = 0.30
LAYOUT_GAP = 0.05


def _lateral_extent(shape: str, yaw: float) -> tuple[float, float]:
    xy = models.footprint(shape)
    y = xy[:, 0] * np.sin(yaw) + xy[:, 1] * np.cos(yaw)
    return float(y.min()), float(y.max())


def place_side_by_side(scene: Scene, others: list[tuple[str, str]], rng: np.random.Generator) -> Scene:
    """The scene with ``others`` (shape, colour) beside its own object, every object moved and
    turned so that all stand side by side across the table, never touching.

    The objects' order across the table is random; each keeps at least :data:`LAYOUT_GAP` from its
    neighbours' footprints (their vertices at their turn), the free width is shared out at random,
    and each stands at its own random distance ahead. When random turns leave no room, each object
    is turned to its narrowest across the table.

    Parameters
    ----------
    scene : Scene
        From :func:`sample_scene` (its camera, lighting and own object's colour are kept).
    others : list of (shape, colour)
    rng : numpy.random.Generator

    Returns
    -------
    scene : Scene
        The same scene when ``others`` is empty.
    """
    if not others:
        return scene
    for shape, _ in others:
        if shape not in models.SHAPES:
            raise ValueError(f"unknown shape {shape!r}; expected one of {models.SHAPES}")
    shapes = [scene.shape] + [sh for sh, _ in others]
    width = 2 * LAYOUT_HALF_WIDTH
    free = -1.0
    for _ in range(50):
        yaws = rng.uniform(0, 2 * np.pi, len(shapes))
        spans = [_lateral_extent(sh, y) for sh, y in zip(shapes, yaws)]
        free = width - sum(hi - lo for lo, hi in spans) - LAYOUT_GAP * (len(shapes) - 1)
        if free >= 0:
            break
    if free < 0:
        grid = np.linspace(0, np.pi, 37)
        yaws = np.array([min(grid, key=lambda y, sh=sh: np.diff(_lateral_extent(sh, y))[0]) for sh in shapes])
        spans = [_lateral_extent(sh, y) for sh, y in zip(shapes, yaws)]
        free = width - sum(hi - lo for lo, hi in spans) - LAYOUT_GAP * (len(shapes) - 1)
        if free < 0:
            raise ValueError(f"{len(shapes)} objects ({', '.join(shapes)}) do not fit side by side on the table")
    shares = rng.dirichlet(np.ones(len(shapes) + 1)) * free
    order = rng.permutation(len(shapes))
    ahead = rng.uniform(*LAYOUT_AHEAD, len(shapes))
    y_left = LAYOUT_HALF_WIDTH  # world y grows to the left; objects are laid out from the left edge
    lateral = np.zeros(len(shapes))
    for rank, k in enumerate(order):
        lo, hi = spans[k]
        y_left -= shares[rank] + (LAYOUT_GAP if rank else 0.0)
        lateral[k] = y_left - hi
        y_left -= hi - lo
    z = scene.table_height
    placed = [np.array([ahead[k], lateral[k], z]) for k in range(len(shapes))]
    extra = tuple(SceneObject(sh, c, sample_albedo(c, rng), placed[k + 1], float(yaws[k + 1]))
                  for k, (sh, c) in enumerate(others))
    return replace(scene, position=placed[0], yaw=float(yaws[0]), others=extra)


def table_plane(scene: Scene) -> np.ndarray:
    """The table top as a plane ``[a, b, c, d]`` (unit normal up towards the camera) in the optical frame."""
    cam = scene.camera
    normal = np.array([0.0, 0.0, 1.0]) @ cam.rotation  # a world direction in optical coordinates
    point = cam.world_to_camera(np.array([[0.0, 0.0, scene.table_height]]))[0]
    return np.append(normal, -normal @ point)
