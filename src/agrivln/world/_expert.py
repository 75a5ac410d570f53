"""The world's expert from any pose: the right action where a policy has taken the robot.

The planned route (`agrivln.world._route`) is the expert from the start pose only. For
closed-loop corrections (DAgger) the expert must also answer off its route: it follows the
route's corners by pure pursuit (aim at the point a little further along the path than the
robot's nearest point), turning on the spot first when the aim is off by more than half a turn
step, and answers STOP once within ``stop_radius_m`` of the goal.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from agrivln.actions import Action
from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import SceneLayout, blocked
from agrivln.world._route import Pose, step_pose

STOP_RADIUS_M = 0.5
"""The expert answers STOP once the robot is this close to the goal."""
LOOKAHEAD_M = 1.2
"""How far along the path beyond the nearest point the expert aims."""


def _nearest_along(path: np.ndarray, point: np.ndarray) -> float:
    """Arc length of the point of polyline ``path`` nearest to ``point``."""
    best, best_s, s = math.inf, 0.0, 0.0
    for a, b in itertools.pairwise(path):
        seg = b - a
        length = float(np.linalg.norm(seg))
        u = 0.0 if length == 0 else float(np.clip(np.dot(point - a, seg) / length**2, 0, 1))
        d = float(np.linalg.norm(a + u * seg - point))
        if d < best:
            best, best_s = d, s + u * length
        s += length
    return best_s


def _point_at(path: np.ndarray, arc: float) -> np.ndarray:
    s = 0.0
    for a, b in itertools.pairwise(path):
        length = float(np.linalg.norm(b - a))
        if s + length >= arc and length > 0:
            return a + (arc - s) / length * (b - a)
        s += length
    return path[-1]


def expert_action(
    pose: Pose,
    path: Sequence[tuple[float, float]],
    goal: tuple[float, float],
    layout: SceneLayout | None = None,
    constants: WorldConstants = DEFAULT_CONSTANTS,
) -> Action:
    """The expert's action at ``pose`` for the route through ``path`` to ``goal``.

    Args:
        pose: the robot's ``(x, y, yaw)``.
        path: the expert route's corners (``WorldTask.expert_path``), start to goal.
        goal: where the route ends.
        layout: the scene, to turn rather than walk into a solid object.
        constants: motion constants.
    """
    here = np.array(pose[:2], dtype=float)
    target_goal = np.array(goal, dtype=float)
    if float(np.linalg.norm(target_goal - here)) < STOP_RADIUS_M:
        return Action.STOP
    points = np.array([*path, goal] if tuple(path[-1]) != tuple(goal) else path, dtype=float)
    if len(points) < 2:
        points = np.stack([here, target_goal])
    aim = _point_at(points, _nearest_along(points, here) + LOOKAHEAD_M)
    if float(np.linalg.norm(target_goal - here)) < LOOKAHEAD_M:
        aim = target_goal
    heading = math.atan2(aim[1] - here[1], aim[0] - here[0])
    error = math.atan2(math.sin(heading - pose[2]), math.cos(heading - pose[2]))
    if abs(error) > constants.turn_step_rad / 2:
        return Action.LEFT_ROTATE if error > 0 else Action.RIGHT_ROTATE
    if layout is not None:
        new = step_pose(pose, Action.FORWARD, constants)
        if blocked(layout, new[0], new[1], constants.robot_radius_m):
            return Action.LEFT_ROTATE if error >= 0 else Action.RIGHT_ROTATE
    return Action.FORWARD
