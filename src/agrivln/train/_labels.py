"""The modular compact agent's training labels, read off the world's own geometry (no expert
rollouts, no rendering): for a camera pose in a layout, which landmark each column of the frame
shows (its kind, its colour, how far its base is) and how many FORWARD steps are free along a few
headings around the current one.

- **Columns.** The frame is cut into `COLUMNS` vertical strips of equal width (a pinhole
  camera with the world's horizontal field of view, so the strips are not equal in angle). A
  landmark in view (the world's rule, `agrivln.world._sight.Sight.in_view`) covers the strips
  its footprint spans as seen from the camera (its centre's bearing plus or minus the angle its
  radius subtends); where two overlap, the nearer one wins. A strip that shows no landmark in
  view is "none" (the last class of kind and of colour).
- **Distance.** A strip's distance is that of the landmark's base from the robot's centre
  (`Sight.stand_distance_m`), what the expert's stop is measured by
  (`agrivln.world.WorldConstants.stop_distance_m`).
- **Free ground.** For each heading offset of `SECTOR_TURNS` (whole turn steps, positive to
  the left), `agrivln.world.free_steps` up to `FREE_LIMIT`: the world's one collision rule.

Poses: along the expert's routes, jittered off them, facing each landmark from its open side at
every distance from the stop out, anywhere in the area, and right in front of obstacles
(`sample_poses`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agrivln.actions import Action
from agrivln.agents._modular import column_bearings_deg
from agrivln.world import DEFAULT_CONSTANTS, SceneLayout, free_steps
from agrivln.world._layout import blocked
from agrivln.world._objects import COLOURS, LANDMARK_KINDS
from agrivln.world._route import Pose, Route, step_pose
from agrivln.world._sight import Sight

COLUMNS = 12
"""Vertical strips of the frame the network labels (its feature map's width)."""
SECTOR_TURNS = (-6, -3, 0, 3, 6)
"""Heading offsets, in turn steps (6 degrees each; positive: left), whose free ground is labelled."""
FREE_LIMIT = 8
"""Free ground is counted in FORWARD steps up to this many (about 2.1 m)."""
KINDS = tuple(LANDMARK_KINDS)
"""Landmark kinds, in the world's order; class ``len(KINDS)`` is "no landmark"."""
COLOUR_NAMES = tuple(COLOURS)
"""Landmark colours, in the world's order; class ``len(COLOUR_NAMES)`` is "no landmark"."""


@dataclass(frozen=True)
class PoseLabels:
    """The labels of one camera pose.

    Attributes:
        kind: int64 ``[COLUMNS]``, the kind index of the landmark each strip shows, or
            ``len(KINDS)``.
        colour: int64 ``[COLUMNS]``, its colour index, or ``len(COLOUR_NAMES)``.
        distance_m: float32 ``[COLUMNS]``, its base's distance (NaN where none).
        landmark: the landmark id each strip shows (``""`` where none).
        free: int64 ``[len(SECTOR_TURNS)]``, free FORWARD steps along each sector.
    """

    kind: np.ndarray
    colour: np.ndarray
    distance_m: np.ndarray
    landmark: tuple[str, ...]
    free: np.ndarray


def column_of(bearing_rad: float, columns: int = COLUMNS) -> float:
    """Where a bearing (positive: left of the camera's axis) falls across the frame, in strips
    from the left edge (``0 .. columns``; outside that range: out of the frame)."""
    half = math.radians(DEFAULT_CONSTANTS.camera_hfov_deg) / 2
    if abs(bearing_rad) >= math.pi / 2:
        return -1.0 if bearing_rad > 0 else columns + 1.0
    return (0.5 - math.tan(bearing_rad) / (2 * math.tan(half))) * columns


def column_bearings_rad(columns: int = COLUMNS) -> np.ndarray:
    """The bearing of each strip's middle (positive: left), the inverse of `column_of`: the
    runtime's own (`agrivln.agents._modular.column_bearings_deg`)."""
    return np.radians(column_bearings_deg(columns, DEFAULT_CONSTANTS.camera_hfov_deg))


def pose_labels(layout: SceneLayout, sight: Sight, pose: Pose) -> PoseLabels:
    """The labels of ``pose`` in ``layout`` (module docstring)."""
    x, y, yaw = pose
    kind = np.full(COLUMNS, len(KINDS), np.int64)
    colour = np.full(COLUMNS, len(COLOUR_NAMES), np.int64)
    distance = np.full(COLUMNS, np.nan, np.float32)
    owner = [""] * COLUMNS
    nearest = np.full(COLUMNS, np.inf)
    for lm in layout.landmarks:
        if not sight.in_view(lm, pose):
            continue
        dx, dy = lm.x - x, lm.y - y
        centre = math.hypot(dx, dy)
        bearing = math.atan2(math.sin(math.atan2(dy, dx) - yaw), math.cos(math.atan2(dy, dx) - yaw))
        spread = math.asin(min(1.0, 0.8 * lm.radius_m / max(centre, 1e-6)))
        left, right = column_of(bearing + spread), column_of(bearing - spread)
        first = max(0, math.floor(left))
        last = min(COLUMNS - 1, max(first, math.ceil(right) - 1))
        base = sight.stand_distance_m(lm, x, y)
        for j in range(first, last + 1):
            if centre < nearest[j]:
                nearest[j] = centre
                kind[j] = KINDS.index(lm.kind)
                colour[j] = COLOUR_NAMES.index(lm.colour)
                distance[j] = base
                owner[j] = lm.id
    free = np.array(
        [
            free_steps(layout, (x, y, yaw + k * DEFAULT_CONSTANTS.turn_step_rad), FREE_LIMIT)
            for k in SECTOR_TURNS
        ],
        np.int64,
    )
    return PoseLabels(kind, colour, distance, tuple(owner), free)


def _free_spot(layout: SceneLayout, x: float, y: float) -> bool:
    r = DEFAULT_CONSTANTS.robot_radius_m
    return (
        abs(x) < layout.half_size_m - r
        and abs(y) < layout.half_size_m - r
        and not blocked(layout, x, y, r)
    )


def sample_poses(
    layout: SceneLayout, routes: Sequence[Route], rng: np.random.Generator, count: int
) -> list[Pose]:
    """About ``count`` free camera poses in ``layout``: a third on and jittered off the expert's
    routes, a third facing a landmark from its open side (from right by it out to 5 m), a sixth
    anywhere, a sixth walked straight up to whatever blocks the way."""
    c = DEFAULT_CONSTANTS
    out: list[Pose] = []
    route_poses = [p for route in routes for p in route.poses]
    tries = 0
    while len(out) < count and tries < 20 * count:
        tries += 1
        pick = rng.random()
        if pick < 0.34 and route_poses:
            x, y, yaw = route_poses[int(rng.integers(len(route_poses)))]
            if rng.random() < 0.6:
                x += float(rng.normal(0, 0.35))
                y += float(rng.normal(0, 0.35))
                yaw += float(rng.normal(0, math.radians(25)))
        elif pick < 0.67:
            lm = layout.landmarks[int(rng.integers(len(layout.landmarks)))]
            side = lm.approach_rad + float(rng.normal(0, math.radians(45)))
            gap = c.stop_distance_m + float(rng.exponential(1.3))
            reach = lm.radius_m * 0.6 + gap
            x, y = lm.x + reach * math.cos(side), lm.y + reach * math.sin(side)
            yaw = side + math.pi + float(rng.normal(0, math.radians(20)))
        elif pick < 0.84:
            x, y = (float(v) for v in rng.uniform(-layout.half_size_m, layout.half_size_m, 2))
            yaw = float(rng.uniform(-math.pi, math.pi))
        else:
            x, y = (float(v) for v in rng.uniform(-layout.half_size_m, layout.half_size_m, 2))
            yaw = float(rng.uniform(-math.pi, math.pi))
            if not _free_spot(layout, x, y):
                continue
            n = free_steps(layout, (x, y, yaw), 40)
            walked: Pose = (x, y, yaw)
            for _ in range(max(0, n - int(rng.integers(0, 3)))):
                walked = step_pose(walked, Action.FORWARD, c)
            x, y, yaw = walked
        if not _free_spot(layout, x, y):
            continue
        out.append((x, y, math.atan2(math.sin(yaw), math.cos(yaw))))
    return out
