"""A scene as plain data: primitives, landmarks, terrain; and 2-D collision on their footprints.

Scene builders produce a [`SceneLayout`][] (pure numpy, no MuJoCo), so routes, labels and
instructions can be planned without rendering; ``_render.py`` turns a layout into a model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Prim:
    """One MuJoCo geom: ``kind`` is box/cylinder/sphere/capsule/ellipsoid (MuJoCo size rules).

    ``pos`` is the centre (z absolute); the orientation is ``yaw_rad`` about z, then
    ``pitch_rad`` about the new y axis, then ``roll_rad`` about the new x axis. ``solid`` prims block the robot; ``group`` names the
    landmark the prim belongs to (empty for scenery).
    """

    kind: str
    pos: tuple[float, float, float]
    size: tuple[float, ...]
    rgba: RGBA = (0.5, 0.5, 0.5, 1.0)
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    solid: bool = False
    group: str = ""
    material: str = ""


@dataclass(frozen=True, slots=True)
class Landmark:
    """A nameable goal: ``name`` is what an instruction says ("the yellow bench").

    ``approach_rad`` points from the landmark towards the open side where the robot stops.
    ``radius_m`` bounds its footprint.
    """

    id: str
    name: str
    colour: str
    kind: str
    x: float
    y: float
    approach_rad: float
    radius_m: float


@dataclass(frozen=True)
class Terrain:
    """A height field ``height(x, y)`` over ``[-half, half]^2`` (the mountain scene)."""

    half_size_m: float
    height: Callable[[float, float], float]
    resolution: int = 96

    def grid(self) -> np.ndarray:
        """Heights on a ``resolution x resolution`` grid; row index runs along y."""
        axis = np.linspace(-self.half_size_m, self.half_size_m, self.resolution)
        return np.array([[self.height(float(x), float(y)) for x in axis] for y in axis])


@dataclass(frozen=True)
class Look:
    """Colours and light of a scene (all seeded)."""

    ground_rgb1: tuple[float, float, float]
    ground_rgb2: tuple[float, float, float]
    ground_texture: str = "checker"
    ground_repeat: float = 2.0
    """Side of one ground texture tile, in metres."""
    sky_top: tuple[float, float, float] = (0.35, 0.55, 0.85)
    sky_bottom: tuple[float, float, float] = (0.85, 0.9, 0.95)
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    light_diffuse: float = 0.7
    ambient: float = 0.35
    fog_rgb: tuple[float, float, float] | None = None
    fog_start_m: float = 15.0
    fog_end_m: float = 45.0
    ground_size_m: float = 40.0


@dataclass(frozen=True)
class SceneLayout:
    """Everything a scene is, as data: the output of a scene builder."""

    scene: str
    seed: int
    half_size_m: float
    prims: tuple[Prim, ...]
    landmarks: tuple[Landmark, ...]
    look: Look
    terrain: Terrain | None = None
    axes_rad: tuple[float, ...] = ()
    """Preferred walking directions (aisles, rows, streets); empty when free-form."""
    area_word: str = "area"
    """What a speaker calls the place ("field", "greenhouse", ...)."""
    footprints: tuple[tuple[float, ...], ...] = field(default=(), repr=False)

    def ground(self, x: float, y: float) -> float:
        """Ground height at ``(x, y)``."""
        return 0.0 if self.terrain is None else float(self.terrain.height(x, y))

    def landmark(self, landmark_id: str) -> Landmark:
        """The landmark with this id (``KeyError`` names the ids there are)."""
        for lm in self.landmarks:
            if lm.id == landmark_id:
                return lm
        raise KeyError(
            f"scene {self.scene} (seed {self.seed}) has no landmark {landmark_id!r}; "
            f"it has {[lm.id for lm in self.landmarks]}"
        )


def footprint(prim: Prim) -> tuple[float, ...] | None:
    """The 2-D footprint of a solid prim: ``("c", x, y, r)`` or ``("b", x, y, hx, hy, yaw)``.

    Encoded as floats: a circle is ``(0, x, y, r)``, a box ``(1, x, y, hx, hy, yaw)``.
    """
    if not prim.solid:
        return None
    x, y, _ = prim.pos
    if prim.kind == "box":
        return (1.0, x, y, prim.size[0], prim.size[1], prim.yaw_rad)
    if prim.kind in ("cylinder", "sphere"):
        return (0.0, x, y, prim.size[0])
    if prim.kind == "ellipsoid":
        if max(prim.size[:2]) > 1.5 * min(prim.size[:2]):
            return (1.0, x, y, prim.size[0], prim.size[1], prim.yaw_rad)
        return (0.0, x, y, max(prim.size[0], prim.size[1]))
    if prim.kind == "capsule":
        half = prim.size[1] * abs(math.sin(prim.pitch_rad))
        return (1.0, x, y, half + prim.size[0], prim.size[0], prim.yaw_rad)
    return None


def with_footprints(layout: SceneLayout) -> SceneLayout:
    """The layout with its footprint table filled in (done once by every builder)."""
    feet = tuple(f for f in (footprint(p) for p in layout.prims) if f is not None)
    return SceneLayout(
        scene=layout.scene,
        seed=layout.seed,
        half_size_m=layout.half_size_m,
        prims=layout.prims,
        landmarks=layout.landmarks,
        look=layout.look,
        terrain=layout.terrain,
        axes_rad=layout.axes_rad,
        area_word=layout.area_word,
        footprints=feet,
    )


_ARRAYS: dict[int, tuple[tuple[tuple[float, ...], ...], np.ndarray, np.ndarray]] = {}
"""Footprint arrays by the id of their tuple (which each entry keeps alive); a tuple of
hundreds of footprints is not hashed at every query."""


def _feet_arrays(feet: tuple[tuple[float, ...], ...]) -> tuple[np.ndarray, np.ndarray]:
    """The footprints as arrays: circles ``(n, 3)`` (x, y, r) and boxes ``(m, 6)``
    (x, y, hx, hy, cos yaw, sin yaw)."""
    entry = _ARRAYS.get(id(feet))
    if entry is not None and entry[0] is feet:
        return entry[1], entry[2]
    circles = np.array([f[1:4] for f in feet if f[0] == 0.0], dtype=float).reshape(-1, 3)
    boxes = np.array(
        [(f[1], f[2], f[3], f[4], math.cos(f[5]), math.sin(f[5])) for f in feet if f[0] != 0.0],
        dtype=float,
    ).reshape(-1, 6)
    if len(_ARRAYS) >= 256:
        _ARRAYS.pop(next(iter(_ARRAYS)))
    _ARRAYS[id(feet)] = (feet, circles, boxes)
    return circles, boxes


def clearances(feet: tuple[tuple[float, ...], ...], points: np.ndarray) -> np.ndarray:
    """Distance from each point (``(k, 2)``) to the nearest footprint (negative inside one)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    best = np.full(len(points), math.inf)
    if not feet:
        return best
    circles, boxes = _feet_arrays(feet)
    px, py = points[:, :1], points[:, 1:]
    if len(circles):
        d = np.hypot(px - circles[:, 0], py - circles[:, 1]) - circles[:, 2]
        best = np.minimum(best, d.min(axis=1))
    if len(boxes):
        dx, dy = px - boxes[:, 0], py - boxes[:, 1]
        c, s = boxes[:, 4], boxes[:, 5]
        lx = np.abs(c * dx + s * dy) - boxes[:, 2]
        ly = np.abs(-s * dx + c * dy) - boxes[:, 3]
        outside = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
        d = np.where(outside > 0, outside, np.maximum(lx, ly))
        best = np.minimum(best, d.min(axis=1))
    return best


def clearance(feet: tuple[tuple[float, ...], ...], x: float, y: float) -> float:
    """Distance from ``(x, y)`` to the nearest footprint (negative inside one)."""
    return float(clearances(feet, np.array([[x, y]]))[0])


def blocked(layout: SceneLayout, x: float, y: float, radius_m: float) -> bool:
    """Whether a robot disc of ``radius_m`` at ``(x, y)`` overlaps a solid or leaves the area."""
    h = layout.half_size_m
    if abs(x) > h - radius_m or abs(y) > h - radius_m:
        return True
    return clearance(layout.footprints, x, y) < radius_m


def segment_points(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    """Points from ``a`` to ``b``, both ends included, at most 0.1 m apart (``(k, 2)``)."""
    n = max(1, math.ceil(math.dist(a, b) / 0.1))
    t = np.arange(n + 1)[:, None] / n
    return np.asarray(a, dtype=float) + t * (
        np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    )


def segment_free(
    layout: SceneLayout, a: tuple[float, float], b: tuple[float, float], radius_m: float
) -> bool:
    """Whether the disc can slide from ``a`` to ``b`` (sampled every 0.1 m)."""
    points = segment_points(a, b)
    h = layout.half_size_m - radius_m
    if np.any(np.abs(points) > h):
        return False
    return bool(np.all(clearances(layout.footprints, points) >= radius_m))


class Placer:
    """Seeded placement of objects that keep away from each other and from reserved discs."""

    def __init__(self, rng: np.random.Generator, half_size_m: float) -> None:
        self.rng = rng
        self.half = half_size_m
        self.taken: list[tuple[float, float, float]] = []

    def reserve(self, x: float, y: float, r: float) -> None:
        """Keep the disc ``(x, y, r)`` free of later placements."""
        self.taken.append((x, y, r))

    def free(self, x: float, y: float, r: float) -> bool:
        """Whether a disc of radius ``r`` at ``(x, y)`` touches nothing placed or reserved."""
        return all(math.hypot(x - tx, y - ty) >= r + tr for tx, ty, tr in self.taken)

    def spot(
        self,
        r: float,
        region: tuple[float, float, float, float] | None = None,
        tries: int = 60,
        feet: tuple[tuple[float, ...], ...] = (),
    ) -> tuple[float, float] | None:
        """A free spot for a disc of radius ``r`` in ``region`` (x0, x1, y0, y1), reserved.

        ``feet`` are footprints (see [`footprint`][]) the disc must also keep clear of.
        """
        x0, x1, y0, y1 = region or (
            -self.half + 0.5,
            self.half - 0.5,
            -self.half + 0.5,
            self.half - 0.5,
        )
        for _ in range(tries):
            x = round(float(self.rng.uniform(x0, x1)), 3)
            y = round(float(self.rng.uniform(y0, y1)), 3)
            if self.free(x, y, r) and (not feet or clearance(feet, x, y) >= r):
                self.reserve(x, y, r)
                return x, y
        return None


def jitter(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float = 0.08) -> RGBA:
    """A colour near ``rgb`` (seeded), opaque."""
    r, g, b = (float(np.clip(c + rng.uniform(-amount, amount), 0.0, 1.0)) for c in rgb)
    return (round(r, 3), round(g, 3), round(b, 3), 1.0)
