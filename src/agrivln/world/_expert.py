"""The world's expert from any pose: the right action where a policy has taken the robot.

The planned route (`agrivln.world._route`) is the expert from the start pose only. For
closed-loop corrections (DAgger) the expert must also answer off its route: it follows the
route's corners by pure pursuit (aim at the point a little further along the path than the
robot's nearest point), turning on the spot first when the aim is off by more than half a turn
step, and answers STOP once within `STOP_RADIUS_M` of the goal.

Where a policy has taken the robot up to a solid object, the straight way to the aim is often
through it. The expert then heads for the nearest *open* heading instead: of the headings the
robot can face by whole turn steps, the one closest to the aim along which `OPEN_STEPS`
FORWARD steps are free (the world's collision rule, `agrivln.world.free_steps`), on the side
the robot already faces when two are as close. Facing it, it walks; once the way to the aim
opens it turns back. It never answers a FORWARD that the world would block, and it does not
swing to and fro in front of an obstacle (turning towards the open heading keeps it the
nearest one, since turning does not move the robot).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from agrivln.actions import Action
from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import SceneLayout
from agrivln.world._route import Pose, forward_blocked, free_steps

STOP_RADIUS_M = 0.5
"""The expert answers STOP once the robot is this close to the goal."""
LOOKAHEAD_M = 1.2
"""How far along the path beyond the nearest point the expert aims."""
OPEN_STEPS = 3
"""A heading is open when this many FORWARD steps along it are free (fewer when the aim is
nearer: only the steps that end short of it)."""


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
    if layout is None:
        if abs(error) > constants.turn_step_rad / 2:
            return Action.LEFT_ROTATE if error > 0 else Action.RIGHT_ROTATE
        return Action.FORWARD
    # In whole turn steps from the current heading: the nearest to the aim, then the open one.
    turns = round(error / constants.turn_step_rad)
    reach = int(float(np.linalg.norm(aim - here)) // constants.forward_step_m)  # never past it
    need = max(1, min(OPEN_STEPS, reach))
    turns = _open_turns(layout, pose, turns, need, constants)
    if turns > 0:
        return Action.LEFT_ROTATE
    if turns < 0:
        return Action.RIGHT_ROTATE
    if forward_blocked(layout, pose, constants):  # nothing open at all: look for a way
        return Action.LEFT_ROTATE if error >= 0 else Action.RIGHT_ROTATE
    return Action.FORWARD


def _open_turns(
    layout: SceneLayout, pose: Pose, turns: int, need: int, constants: WorldConstants
) -> int:
    """The turn steps (positive: left) to the open heading nearest to ``turns`` steps away;
    ``turns`` itself when no heading is open."""
    full = math.ceil(math.pi / constants.turn_step_rad)
    for offset in range(full + 1):
        candidates = {turns + offset, turns - offset}
        # As close to the aim either way: the one nearer the current heading first.
        for k in sorted(candidates, key=lambda c: (abs(c), c < 0)):
            yaw = pose[2] + k * constants.turn_step_rad
            if free_steps(layout, (pose[0], pose[1], yaw), need, constants) >= need:
                return k
    return turns
