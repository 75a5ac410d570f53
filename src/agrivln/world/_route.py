"""The expert's route: a start pose and a goal by a landmark, joined by obstacle-free legs.

A route is planned backwards from the goal so the last leg walks straight at the landmark (it
grows in the frame), then replayed forwards on the exact 0.2 s grid of the robot's motion:
headings are whole turn steps (6 degrees) and legs whole FORWARD steps (0.26 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrivln.actions import Action
from agrivln.data import LabelInterval
from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import Landmark, SceneLayout, blocked, clearances, segment_free

Pose = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Leg:
    """Turn ``turn_steps`` (positive: left) then walk ``forward_steps``; ``wait_steps`` pause first."""

    turn_steps: int
    forward_steps: int
    wait_steps: int = 0


@dataclass(frozen=True)
class Route:
    """A planned expert route and its step-by-step replay.

    Attributes:
        landmark_id: the goal landmark.
        start: the start pose ``(x, y, yaw_rad)``.
        legs: the legs, first to last.
        actions: the expert's action at every step before STOP.
        poses: the pose at every step time, ``len(actions) + 1`` of them (the last one is the goal).
    """

    landmark_id: str
    start: Pose
    legs: tuple[Leg, ...]
    actions: tuple[Action, ...]
    poses: tuple[Pose, ...]

    @property
    def goal(self) -> tuple[float, float]:
        """Where the expert stops."""
        return self.poses[-1][0], self.poses[-1][1]

    @property
    def length_m(self) -> float:
        """Metres walked."""
        return sum(
            math.dist(a[:2], b[:2]) for a, b in zip(self.poses, self.poses[1:], strict=False)
        )

    def waypoints(self) -> list[tuple[float, float]]:
        """The corners of the walked path (start, every turn, goal)."""
        points = [self.poses[0][:2]]
        for i, action in enumerate(self.actions):
            if action is not Action.FORWARD and i > 0 and self.actions[i - 1] is Action.FORWARD:
                points.append(self.poses[i][:2])
        points.append(self.poses[-1][:2])
        out: list[tuple[float, float]] = []
        for p in points:
            if not out or math.dist(out[-1], p) > 1e-6:
                out.append((p[0], p[1]))
        return out


def step_pose(
    pose: Pose, action: Action | None, constants: WorldConstants = DEFAULT_CONSTANTS
) -> Pose:
    """The pose after one step of ``action`` with nothing in the way."""
    x, y, yaw = pose
    if action is Action.FORWARD:
        d = constants.forward_step_m
        return x + d * math.cos(yaw), y + d * math.sin(yaw), yaw
    if action is Action.LEFT_ROTATE:
        return x, y, _wrap(yaw + constants.turn_step_rad)
    if action is Action.RIGHT_ROTATE:
        return x, y, _wrap(yaw - constants.turn_step_rad)
    return pose


def forward_blocked(
    layout: SceneLayout, pose: Pose, constants: WorldConstants = DEFAULT_CONSTANTS
) -> bool:
    """Whether a FORWARD step from ``pose`` is blocked: the robot's disc would touch a solid
    object (or leave the area) at the middle or at the end of the step. The world's one rule
    of a collision ([`WorldEnv.step`][agrivln.world.WorldEnv.step])."""
    r = constants.robot_radius_m
    new = step_pose(pose, Action.FORWARD, constants)
    mid = ((pose[0] + new[0]) / 2, (pose[1] + new[1]) / 2)
    return blocked(layout, *mid, r) or blocked(layout, new[0], new[1], r)


def free_steps(
    layout: SceneLayout, pose: Pose, limit: int, constants: WorldConstants = DEFAULT_CONSTANTS
) -> int:
    """How many FORWARD steps the robot could take straight on from ``pose`` before one is
    blocked ([`forward_blocked`][]), up to ``limit``."""
    here = pose
    for k in range(limit):
        if forward_blocked(layout, here, constants):
            return k
        here = step_pose(here, Action.FORWARD, constants)
    return limit


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def replay(
    start: Pose, legs: tuple[Leg, ...], constants: WorldConstants = DEFAULT_CONSTANTS
) -> tuple[tuple[Action, ...], tuple[Pose, ...]]:
    """The actions and poses of walking ``legs`` from ``start``."""
    actions: list[Action] = []
    for leg in legs:
        actions += [Action.WAIT] * leg.wait_steps
        turn = Action.LEFT_ROTATE if leg.turn_steps > 0 else Action.RIGHT_ROTATE
        actions += [turn] * abs(leg.turn_steps)
        actions += [Action.FORWARD] * leg.forward_steps
    poses = [start]
    for action in actions:
        poses.append(step_pose(poses[-1], action, constants))
    return tuple(actions), tuple(poses)


@dataclass(frozen=True, slots=True)
class Shape:
    """What a route should look like: how many legs, about how long."""

    legs: int
    length_m: float


LEG_COUNTS = (1, 2, 3, 4, 5, 6, 7)
LEG_WEIGHTS = (0.53, 0.33, 0.09, 0.03, 0.014, 0.004, 0.002)
"""How many legs a route has (subtasks = legs + 1, the stop): about 2.6 subtasks on average,
2 the most common, 8 at most, as in A2A."""
STRAIGHT_START = 0.25
"""How often the start pose faces a route's first leg (no turn on the spot first)."""
_MIN_LEG_STEPS = 5
"""The shortest leg: 5 FORWARD steps (1.3 m)."""
_MIN_ROUTE_M = 2.5
"""The shortest route."""
_LATERAL_TOL_M = 0.06
"""How far off the line to its stopping point a route planned forwards may end."""


def sample_shape(rng: np.random.Generator, scale: float = 1.0) -> Shape:
    """A route's number of legs and target length: lengths average about 7 m with a wide
    spread (about 2.5 to 25 m), longer with more legs, as in A2A. ``scale`` multiplies the
    drawn length (what is planned comes out shorter or longer than aimed at: see
    `plan_routes`)."""
    legs = int(rng.choice(LEG_COUNTS, p=np.array(LEG_WEIGHTS) / sum(LEG_WEIGHTS)))
    length = float(np.clip(scale * rng.lognormal(math.log(6.8), 0.55), 2.5, 22.0))
    return Shape(legs, min(length * (1 + 0.15 * (legs - 1)), 25.0))


def _unit(k: int, step_rad: float) -> np.ndarray:
    return np.array([math.cos(k * step_rad), math.sin(k * step_rad)])


def _wrap_steps(k: int, turn: int) -> int:
    """A heading difference in turn steps, in ``(-turn/2, turn/2]`` (``turn`` steps a circle)."""
    k = k % turn
    return k - turn if k > turn // 2 else k


class _Planner:
    """Plans the routes of one layout: shared start, one goal each (see `plan_routes`)."""

    def __init__(
        self, layout: SceneLayout, rng: np.random.Generator, constants: WorldConstants
    ) -> None:
        from agrivln.world._sight import Sight

        self.layout, self.rng, self.c = layout, rng, constants
        self.sight = Sight(layout, constants)
        self.step = constants.turn_step_rad
        self.turn = round(2 * math.pi / self.step)
        self.f = constants.forward_step_m
        self.safe = constants.robot_radius_m + constants.expert_clearance_m
        self._stops: dict[str, list[tuple[int, tuple[float, float]]]] = {}

    def stops(self, lm: Landmark) -> list[tuple[int, tuple[float, float]]]:
        if lm.id not in self._stops:
            self._stops[lm.id] = self.sight.stops(lm)
        return self._stops[lm.id]

    def corner_turn(self) -> int:
        """A turn between legs, in steps (about 90 degrees in scenes with aisles and streets)."""
        if self.layout.axes_rad and self.rng.random() < 0.7:
            delta = 15 + int(self.rng.integers(-1, 2))
        else:
            delta = int(self.rng.integers(8, 23))
        return delta * (1 if self.rng.random() < 0.5 else -1)

    def free(self, a: np.ndarray, b: np.ndarray) -> bool:
        return segment_free(self.layout, (a[0], a[1]), (b[0], b[1]), self.safe)

    def approach_free(self, lm: Landmark, a: np.ndarray, b: np.ndarray) -> bool:
        """`free` for the last leg, to a stop by ``lm`` (closer to it than the clearance)."""
        return self.sight.approach_free(lm, (a[0], a[1]), (b[0], b[1]))

    def backwards(
        self, lm: Landmark, shape: Shape
    ) -> tuple[np.ndarray, list[int], list[int]] | None:
        """A route planned backwards from a stopping pose by ``lm``: ``(start, headings,
        steps)``, ending exactly at the stop."""
        stops = self.stops(lm)
        if not stops:
            return None
        k, goal = stops[int(self.rng.integers(len(stops)))]
        shares = self.rng.dirichlet([3.0] * shape.legs) if shape.legs > 1 else np.array([1.0])
        steps = [max(_MIN_LEG_STEPS, round(shape.length_m * s / self.f)) for s in shares]
        headings = [k]
        for _ in range(shape.legs - 1):
            headings.insert(0, headings[0] - self.corner_turn())
        pos = np.array(goal)
        for i, (heading, n) in enumerate(zip(reversed(headings), reversed(steps), strict=True)):
            prev = pos - n * self.f * _unit(heading, self.step)
            if not (self.approach_free(lm, prev, pos) if i == 0 else self.free(prev, pos)):
                return None
            pos = prev
        if (
            math.dist(pos, goal) < 2.0
            or math.dist(pos, (lm.x, lm.y)) < math.dist(goal, (lm.x, lm.y)) + 1.5
        ):
            return None
        return np.round(pos, 3), headings, steps

    def crossing(
        self, first: Landmark, second: Landmark, shapes: tuple[Shape, Shape]
    ) -> tuple[np.ndarray, list[int], list[int]] | None:
        """A start from which both landmarks are one straight leg away: where a line back
        from a stop of one crosses a line back from a stop of the other (the first route
        exact, the second within the lateral tolerance); ``(start, [heading], [steps])`` of
        the first."""
        found = []
        for k1, g1 in self.stops(first):
            u1 = _unit(k1, self.step)
            for k2, g2 in self.stops(second):
                u2 = _unit(k2, self.step)
                det = u1[0] * u2[1] - u1[1] * u2[0]
                if abs(det) < 0.3:  # nearly parallel lines: no clear crossing
                    continue
                d = np.array(g2) - np.array(g1)
                # g1 - t1 u1 = g2 - t2 u2
                t1 = (d[0] * u2[1] - d[1] * u2[0]) / -det
                n1 = round(t1 / self.f)
                start = np.array(g1) - n1 * self.f * u1
                rest = np.array(g2) - start
                t2 = float(rest @ u2)
                lateral = float(u2[0] * rest[1] - u2[1] * rest[0])
                n2 = round(t2 / self.f)
                if min(n1, n2) * self.f < _MIN_ROUTE_M or abs(lateral) > _LATERAL_TOL_M:
                    continue
                miss = abs(n1 * self.f - shapes[0].length_m) + abs(n2 * self.f - shapes[1].length_m)
                found.append((miss, k1, n1, start))
        found.sort(key=lambda f: f[0])
        for _miss, k1, n1, start in found[:3]:
            if self.approach_free(first, start, start + n1 * self.f * _unit(k1, self.step)):
                return np.round(start, 3), [k1], [n1]
        return None

    def forwards(
        self, start: np.ndarray, lm: Landmark, shape: Shape
    ) -> tuple[list[int], list[int]] | None:
        """A route from ``start`` to a stopping pose by ``lm`` with ``shape.legs`` legs:
        ``(headings, steps)``; the legs before the last two are drawn, those two solved for."""
        stops = self.stops(lm)
        if not stops:
            return None
        if shape.legs == 1:
            found = []
            for k, goal in stops:
                u = _unit(k, self.step)
                d = np.array(goal) - start
                along, lateral = float(d @ u), float(u[0] * d[1] - u[1] * d[0])
                n = round(along / self.f)
                on_line = n * self.f >= _MIN_ROUTE_M and abs(lateral) <= _LATERAL_TOL_M
                if on_line and self.approach_free(lm, start, start + n * self.f * u):
                    found.append(([k], [n]))
            return found[int(self.rng.integers(len(found)))] if found else None
        prefix_h: list[int] = []
        prefix_n: list[int] = []
        pos = start.copy()
        goal_dir = math.atan2(lm.y - start[1], lm.x - start[0])
        for i in range(shape.legs - 2):
            if i == 0:
                k = round(goal_dir / self.step) + int(self.rng.integers(-12, 13))
            else:
                k = prefix_h[-1] + self.corner_turn()
            n = max(
                _MIN_LEG_STEPS,
                round(shape.length_m / shape.legs / self.f * self.rng.uniform(0.6, 1.4)),
            )
            nxt = pos + n * self.f * _unit(k, self.step)
            if not self.free(pos, nxt):
                return None
            prefix_h.append(k)
            prefix_n.append(n)
            pos = nxt
        candidates = []
        for k_last, goal in stops:
            u2 = _unit(k_last, self.step)
            for k1 in range(k_last - self.turn // 2, k_last + self.turn // 2):
                corner = abs(_wrap_steps(k_last - k1, self.turn))
                if not 6 <= corner <= 24:
                    continue
                if prefix_h and not 8 <= abs(_wrap_steps(k1 - prefix_h[-1], self.turn)) <= 24:
                    continue
                u1 = _unit(k1, self.step)
                d = (np.array(goal) - pos) / self.f
                det = u1[0] * u2[1] - u1[1] * u2[0]
                a = (d[0] * u2[1] - d[1] * u2[0]) / det
                b = (u1[0] * d[1] - u1[1] * d[0]) / det
                if a < _MIN_LEG_STEPS - 0.5 or b < _MIN_LEG_STEPS - 0.5:
                    continue
                a_n = round(a)
                rest = np.array(goal) - pos - a_n * self.f * u1
                b_n = round(float(rest @ u2) / self.f)
                lateral = float(u2[0] * rest[1] - u2[1] * rest[0])
                if min(a_n, b_n) < _MIN_LEG_STEPS or abs(lateral) > _LATERAL_TOL_M:
                    continue
                length = (sum(prefix_n) + a_n + b_n) * self.f
                if length < _MIN_ROUTE_M:
                    continue
                mid = pos + a_n * self.f * u1
                end = mid + b_n * self.f * u2
                candidates.append((abs(length - shape.length_m), k1, k_last, a_n, b_n, mid, end))
        candidates.sort(key=lambda c: c[0])
        free = []
        for _miss, k1, k_last, a_n, b_n, mid, end in candidates:  # nearest the length first
            if self.free(pos, mid) and self.approach_free(lm, mid, end):
                free.append(([*prefix_h, k1, k_last], [*prefix_n, a_n, b_n]))
                if len(free) == 3:
                    break
        return free[int(self.rng.integers(len(free)))] if free else None

    def route(
        self, lm: Landmark, start: np.ndarray, start_k: int, headings: list[int], steps: list[int]
    ) -> Route | None:
        """The route walked from ``start`` facing ``start_k``, checked: obstacle-free, stopping
        by ``lm`` facing it, its look-alike in view on the way."""
        legs = []
        previous = start_k
        for i, (heading, n) in enumerate(zip(headings, steps, strict=True)):
            wait = int(self.rng.integers(2, 5)) if i > 0 and self.rng.random() < 0.2 else 0
            legs.append(Leg(_wrap_steps(heading - previous, self.turn), n, wait))
            previous = heading
        pose = (float(start[0]), float(start[1]), round(_wrap(start_k * self.step), 6))
        actions, poses = replay(pose, tuple(legs), self.c)
        distance, off_deg = self.sight.facing(lm, poses[-1])
        if abs(distance - self.c.stop_distance_m) > self.c.stop_tolerance_m or off_deg > 8.0:
            return None
        xy = np.array([p[:2] for p in poses])
        half = self.layout.half_size_m - self.c.robot_radius_m
        if np.any(np.abs(xy) > half) or np.any(
            clearances(self.layout.footprints, xy) < self.c.robot_radius_m
        ):
            return None
        route = Route(lm.id, pose, tuple(legs), actions, poses)
        if not self.lookalike_seen(lm, route):
            return None
        return route

    def lookalike_seen(self, lm: Landmark, route: Route) -> bool:
        """Whether a landmark of the goal's kind or colour is in view somewhere on the route."""
        alike = lookalikes(self.layout, lm)
        return any(self.sight.in_view(o, p) for o in alike for p in route.poses[::2])


def lookalikes(layout: SceneLayout, landmark: Landmark) -> list[Landmark]:
    """The other landmarks of the layout that share the landmark's kind or its colour."""
    return [
        o
        for o in layout.landmarks
        if o.id != landmark.id and (o.kind == landmark.kind or o.colour == landmark.colour)
    ]


def plan_routes(
    layout: SceneLayout,
    rng: np.random.Generator,
    goals: int = 1,
    constants: WorldConstants = DEFAULT_CONSTANTS,
) -> tuple[Route, ...]:
    """Plan ``goals`` expert routes in ``layout`` from one start pose, each to its own goal
    landmark (deterministic for the generator's state).

    Each goal has a look-alike (a landmark of its kind or its colour) that is in view on its
    route, and each route stops right by its goal, facing it
    (`agrivln.world._sight`). One route is planned backwards from its stop (so it ends
    exactly there); the others forwards from the shared start, their last two legs solved for.

    Raises:
        ValueError: fewer landmarks with a look-alike than ``goals``.
        RuntimeError: when no routes can be found (a scene builder bug).
    """
    planner = _Planner(layout, rng, constants)
    eligible = [lm for lm in layout.landmarks if lookalikes(layout, lm)]
    if len(eligible) < goals:
        raise ValueError(
            f"{layout.scene} seed {layout.seed}: {goals} goal(s) per layout asked for, but only "
            f"{len(eligible)} of its {len(layout.landmarks)} landmarks have a look-alike"
        )
    for _attempt in range(300):
        first = eligible[int(rng.integers(len(eligible)))]
        rest = [lm for lm in eligible if lm.id != first.id]
        chosen = [first]
        for _ in range(goals - 1):
            near = np.array([math.dist((lm.x, lm.y), (first.x, first.y)) for lm in rest])
            weights = np.exp(-near / 4.0)
            pick = rest.pop(int(rng.choice(len(rest), p=weights / weights.sum())))
            chosen.append(pick)
        # long targets fail more often (a blocked leg), so what is planned comes out shorter
        # than aimed at; routes from a shared start come out longer (the start is where it is)
        shapes = [sample_shape(rng, 1.15 if goals == 1 else 0.85) for _ in chosen]
        # the one-leg routes first: the first is planned backwards (exactly), and two of them
        # start where their lines cross; routes with corners are easy to plan forwards
        order = sorted(range(len(chosen)), key=lambda i: shapes[i].legs != 1)
        chosen, shapes = [chosen[i] for i in order], [shapes[i] for i in order]
        first = chosen[0]
        back = None
        if shapes[0].legs == 1 and len(chosen) > 1 and shapes[1].legs == 1:
            back = planner.crossing(first, chosen[1], (shapes[0], shapes[1]))
        if back is None:
            back = planner.backwards(first, shapes[0])
        if back is None:
            continue
        start, h0, n0 = back
        if blocked(layout, float(start[0]), float(start[1]), planner.safe):
            continue
        if any(  # a start much further from another goal than its route should be long
            math.dist(start, (lm.x, lm.y)) > max(1.2 * shape.length_m, 6.0)
            for lm, shape in zip(chosen[1:], shapes[1:], strict=True)
        ):
            continue
        plans = [(h0, n0)]
        for lm, shape in zip(chosen[1:], shapes[1:], strict=True):
            found = None
            for legs in dict.fromkeys((shape.legs, 2, 3)):
                found = planner.forwards(start, lm, Shape(legs, shape.length_m))
                if found is not None:
                    break
            if found is None or sum(found[1]) * planner.f > max(1.6 * shape.length_m, 8.0):
                plans = []
                break
            plans.append(found)
        if not plans:
            continue
        firsts = [h[0] for h, _ in plans]
        if rng.random() < STRAIGHT_START:
            start_k = firsts[int(rng.integers(len(firsts)))]
        else:
            start_k = firsts[0] + int(rng.integers(4, planner.turn - 3))
            if any(abs(_wrap_steps(start_k - k, planner.turn)) < 4 for k in firsts):
                continue
        routes = [
            planner.route(lm, start, start_k, h, n)
            for lm, (h, n) in zip(chosen, plans, strict=True)
        ]
        if all(r is not None for r in routes):
            done = [r for r in routes if r is not None]
            return tuple(done[int(i)] for i in rng.permutation(len(done)))
    raise RuntimeError(
        f"no obstacle-free routes to {goals} goal(s) found in {layout.scene} seed {layout.seed}"
    )


def route_labels(
    route: Route, constants: WorldConstants = DEFAULT_CONSTANTS
) -> tuple[LabelInterval, ...]:
    """The A2A label intervals of a route: runs of equal actions, then ``[STOP]`` held."""
    intervals: list[LabelInterval] = []
    step = constants.step_ms
    for i, action in enumerate(route.actions):
        if intervals and intervals[-1].action is action:
            last = intervals[-1]
            intervals[-1] = LabelInterval(action, last.start_ms, (i + 1) * step)
        else:
            intervals.append(LabelInterval(action, i * step, (i + 1) * step))
    t_stop = len(route.actions) * step
    intervals.append(LabelInterval(Action.STOP, t_stop, t_stop + constants.stop_hold_ms))
    return tuple(intervals)
