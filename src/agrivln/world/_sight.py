"""What the robot's camera has in front of it: where the expert stops by a landmark, and
whether a landmark is in view from a pose (plain geometry on the layout, no rendering).

**The stopping pose.** The expert stops right by its goal landmark, facing it: its heading
points at the landmark's centre (a whole turn step, within 4 steps of straight at the
landmark's open side), and the nearest part of the landmark's base (its visible prims whose
bottom is at most `BASE_BELOW_M` above the ground, solid or not: what stands on the
ground) is `WorldConstants.stop_distance_m` (0.32 m) in front of the camera, which sits
over the robot's centre. A landmark with no base, or no clear stop by it, measures from its
body instead (every prim that reaches below `BODY_BELOW_M`). The camera's bottom rows
look at the ground 0.32 to 0.40 m ahead, so at a correct stop the goal fills the middle of the
frame down to its bottom edge (TEA's trapezoid), not open ground in front of it.

**The final approach.** The expert's route keeps ``robot_radius_m + expert_clearance_m`` from
every solid prim, except on its last leg, where the goal's own prims need only keep clear of the
robot's radius (`Sight.approach_free`): a stop 0.32 m from the goal is closer than the
clearance. Every other prim keeps its clearance there too.

**In view.** A landmark is in view from a pose when its centre lies within the horizontal field
of view less `VIEW_MARGIN_DEG` on each side, at most `VIEW_RANGE_M` away, and the
sight line from the camera to it crosses no prim that stands across the camera's height (a
wall, a trunk, a hedge, a house, a tall plant).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import (
    Landmark,
    Prim,
    SceneLayout,
    clearance,
    clearances,
    footprint,
    segment_points,
)

BODY_BELOW_M = 1.2
"""A landmark's prims whose bottom is below this height above the ground are its body (what
the camera sees straight ahead at the stop; a parasol's canopy is not)."""
BASE_BELOW_M = 0.05
"""A landmark's prims whose bottom is at most this high above the ground are its base (the
camera's bottom rows meet them before the ground behind)."""
APPROACH_STEPS = 4
"""The expert's final heading is within this many turn steps of straight at the open side."""
VIEW_RANGE_M = 10.0
"""A landmark further away than this is not counted as in view."""
VIEW_MARGIN_DEG = 8.0
"""A landmark's centre must be this far inside the edge of the field of view."""
_SIGHT_BAND_M = (0.3, 0.6)
"""A prim occludes when it spans this band of heights above the ground (the camera is at 0.38 m)."""

Feet = tuple[tuple[float, ...], ...]


def _axis(prim: Prim) -> tuple[float, float, float]:
    """The direction of a prim's local z axis (a cylinder's or capsule's axis) in the world."""
    p, r = prim.pitch_rad, prim.roll_rad
    lx, ly, lz = math.sin(p) * math.cos(r), -math.sin(r), math.cos(p) * math.cos(r)
    c, s = math.cos(prim.yaw_rad), math.sin(prim.yaw_rad)
    return c * lx - s * ly, s * lx + c * ly, lz


def _extent_z(prim: Prim) -> tuple[float, float]:
    """Bottom and top of a prim (MuJoCo size rules; boxes and ellipsoids untilted)."""
    z = prim.pos[2]
    if prim.kind in ("box", "ellipsoid"):
        half = prim.size[2]
    elif prim.kind in ("cylinder", "capsule"):
        az = abs(_axis(prim)[2])
        across = math.sqrt(max(0.0, 1 - az * az)) if prim.kind == "cylinder" else 1.0
        half = prim.size[1] * az + prim.size[0] * across
    else:
        half = prim.size[0]
    return z - half, z + half


def _as_footprint(prim: Prim) -> tuple[float, ...] | None:
    """The prim's footprint, solid or not; a cylinder lying on its side covers a box."""
    ax, ay, az = _axis(prim)
    if prim.kind == "cylinder" and abs(az) < 0.5:
        along = prim.size[1] * math.hypot(ax, ay) + prim.size[0] * abs(az)
        x, y, _ = prim.pos
        return (1.0, x, y, along, prim.size[0], math.atan2(ay, ax))
    return footprint(prim if prim.solid else replace(prim, solid=True))


class Sight:
    """The stopping poses and the views of one layout (footprints worked out once)."""

    def __init__(self, layout: SceneLayout, constants: WorldConstants = DEFAULT_CONSTANTS) -> None:
        self.layout = layout
        self.constants = constants
        bodies: dict[str, list[tuple[float, ...]]] = {lm.id: [] for lm in layout.landmarks}
        bases: dict[str, list[tuple[float, ...]]] = {lm.id: [] for lm in layout.landmarks}
        occluders: dict[str, list[tuple[float, ...]]] = {"": []}
        for prim in layout.prims:
            ground = layout.ground(prim.pos[0], prim.pos[1])
            bottom, top = (v - ground for v in _extent_z(prim))
            foot = _as_footprint(prim)
            if foot is None or prim.rgba[3] < 0.5:
                continue
            if prim.group in bodies and bottom < BODY_BELOW_M:
                bodies[prim.group].append(foot)
            if prim.group in bases and bottom <= BASE_BELOW_M:
                bases[prim.group].append(foot)
            if bottom < _SIGHT_BAND_M[0] and top > _SIGHT_BAND_M[1]:
                occluders.setdefault(prim.group, []).append(foot)
        self._bodies = {k: tuple(v) for k, v in bodies.items()}
        self._stands = {k: tuple(bases[k] or v) for k, v in bodies.items()}
        """What the stop is measured from: each landmark's base, or its body when it has no
        base or no stop by its base is clear (a tractor's base is its wheels, at its sides)."""
        solid = [(p.group, footprint(p)) for p in layout.prims if p.solid]
        self._own = {
            lm.id: tuple(f for group, f in solid if f is not None and group == lm.id)
            for lm in layout.landmarks
        }
        self._others = {
            lm.id: tuple(f for group, f in solid if f is not None and group != lm.id)
            for lm in layout.landmarks
        }
        for lm in layout.landmarks:
            if self._stands[lm.id] != self._bodies[lm.id] and not self.stops(lm):
                self._stands[lm.id] = self._bodies[lm.id]
        self._occluders = {
            lm.id: tuple(f for group, feet in occluders.items() if group != lm.id for f in feet)
            for lm in layout.landmarks
        }

    def body_distance_m(self, landmark: Landmark, x: float, y: float) -> float:
        """Distance from ``(x, y)`` to the nearest part of the landmark's body."""
        return clearance(self._bodies[landmark.id], x, y)

    def stand_distance_m(self, landmark: Landmark, x: float, y: float) -> float:
        """Distance from ``(x, y)`` to the nearest part of the landmark's base (its body
        when it has none): what ``stop_distance_m`` measures."""
        return clearance(self._stands[landmark.id], x, y)

    def stop_point(self, landmark: Landmark, heading_rad: float) -> tuple[float, float] | None:
        """Where the robot stands when, facing ``heading_rad`` at the landmark's centre, its
        base's nearest part is ``stop_distance_m`` away; ``None`` when that spot is blocked."""
        ux, uy = math.cos(heading_rad), math.sin(heading_rad)
        want = self.constants.stop_distance_m
        d = np.arange(0.0, 6.0, 0.004)
        points = np.stack([landmark.x - d * ux, landmark.y - d * uy], axis=1)
        far = clearances(self._stands[landmark.id], points) >= want
        if not far.any():
            return None
        # the first distance out from the centre past which the body stays at least `want` away
        near = np.flatnonzero(~far)
        first = 0 if not len(near) else int(near[-1]) + 1
        if first >= len(d):
            return None
        x, y = float(points[first, 0]), float(points[first, 1])
        if not self.approach_clear(landmark, np.array([[x, y]])):
            return None
        return x, y

    def approach_clear(self, landmark: Landmark, points: np.ndarray) -> bool:
        """Whether the robot may stand at every point (``(k, 2)``) on its final approach to
        ``landmark``: inside the area and ``robot_radius_m + expert_clearance_m`` from every
        solid prim but the landmark's own, which need only keep clear of ``robot_radius_m``."""
        c = self.constants
        safe = c.robot_radius_m + c.expert_clearance_m
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if np.any(np.abs(points) > self.layout.half_size_m - safe):
            return False
        others, own = self._others[landmark.id], self._own[landmark.id]
        if others and bool((clearances(others, points) < safe).any()):
            return False
        return not (own and bool((clearances(own, points) < c.robot_radius_m).any()))

    def approach_free(
        self, landmark: Landmark, a: tuple[float, float], b: tuple[float, float]
    ) -> bool:
        """Whether the robot can walk from ``a`` to ``b`` as the last leg of a route to
        ``landmark`` (`approach_clear` every 0.1 m)."""
        return self.approach_clear(landmark, segment_points(a, b))

    def stops(self, landmark: Landmark) -> list[tuple[int, tuple[float, float]]]:
        """``(heading in turn steps, stop point)`` of every stopping pose by the landmark."""
        step = self.constants.turn_step_rad
        centre = round(_wrap(landmark.approach_rad + math.pi) / step)
        out = []
        for k in range(centre - APPROACH_STEPS, centre + APPROACH_STEPS + 1):
            point = self.stop_point(landmark, k * step)
            if point is not None:
                out.append((k, point))
        return out

    def front_stop(self, landmark: Landmark) -> tuple[float, float] | None:
        """The stop point whose heading is nearest to straight at the landmark's open side."""
        stops = self.stops(landmark)
        if not stops:
            return None
        step, straight = self.constants.turn_step_rad, landmark.approach_rad + math.pi
        return min(stops, key=lambda s: abs(_wrap(s[0] * step - straight)))[1]

    def facing(self, landmark: Landmark, pose: tuple[float, float, float]) -> tuple[float, float]:
        """``(distance to its base in m, bearing of its centre off the heading in degrees)``."""
        x, y, yaw = pose
        bearing = math.atan2(landmark.y - y, landmark.x - x)
        off = math.degrees(abs(_wrap(bearing - yaw)))
        return self.stand_distance_m(landmark, x, y), off

    def in_view(self, landmark: Landmark, pose: tuple[float, float, float]) -> bool:
        """Whether the landmark is in view from ``pose`` (module docstring)."""
        x, y, yaw = pose
        dx, dy = landmark.x - x, landmark.y - y
        distance = math.hypot(dx, dy)
        if distance > VIEW_RANGE_M:
            return False
        half = self.constants.camera_hfov_deg / 2 - VIEW_MARGIN_DEG
        if math.degrees(abs(_wrap(math.atan2(dy, dx) - yaw))) > half:
            return False
        n = max(2, math.ceil(distance / 0.1))
        t = np.arange(1, n)[:, None] / n
        points = np.array([x, y]) + t * np.array([dx, dy])
        reached = clearances(self._bodies[landmark.id], points) <= 0.0
        if reached.any():  # the sight line ends where it meets the landmark itself
            points = points[: int(np.argmax(reached))]
        occluders = self._occluders[landmark.id]
        return not (occluders and len(points) and bool((clearances(occluders, points) < 0.0).any()))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
