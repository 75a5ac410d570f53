"""Counterfactual layouts: several goals from one start pose, a look-alike of every goal in
view on its route (seen by the camera, not asserted by a flag), stops right by the goal,
facing it, A2A's shape, and the words of each instruction where info.json says they are."""

from __future__ import annotations

import collections
import math

import numpy as np
import pytest

from agrivln.actions import Action
from agrivln.data import check_mistake
from agrivln.world import DEFAULT_CONSTANTS, plan_dataset, plan_episode
from agrivln.world._layout import clearances
from agrivln.world._route import lookalikes


@pytest.fixture(scope="module")
def pairs():
    return plan_dataset(48, seed=21, goals_per_layout=2)


def test_the_episodes_of_a_layout_share_it_and_its_start_but_not_their_goal(pairs):
    layouts = collections.defaultdict(list)
    for plan in pairs:
        layouts[plan.world()["layout_id"]].append(plan)
    assert len(layouts) == 24 and all(len(group) == 2 for group in layouts.values())
    for layout_id, (a, b) in layouts.items():
        wa, wb = a.world(), b.world()
        assert layout_id.startswith(a.scene + "_L") and wa["goals_per_layout"] == 2
        assert wa["scene_seed"] == wb["scene_seed"] and wa["start_pose"] == wb["start_pose"]
        assert wa["landmarks"] == wb["landmarks"]
        assert wa["goal_landmark_id"] != wb["goal_landmark_id"]
        assert a.instruction.text != b.instruction.text
        assert wa["goal_landmark"] in a.instruction.text
    # ids stay scene_K: the two goals of layout L are episodes 2L-1 and 2L
    assert [p.episode_id for p in pairs[:4]] == ["farm_1", "farm_2", "greenhouse_1", "greenhouse_2"]
    assert pairs[2].world()["layout_id"] == pairs[3].world()["layout_id"] == "greenhouse_L1"
    # the same seed writes the same JSON, and an episode does not depend on the dataset size
    again = plan_episode("garden", 3, seed=21, goals_per_layout=2)
    assert again.info_json() == next(p for p in pairs if p.episode_id == "garden_3").info_json()


def test_one_goal_per_layout_is_the_default_and_each_layout_its_own():
    plans = plan_dataset(12, seed=21)
    assert len({p.world()["layout_id"] for p in plans}) == 12
    assert {p.world()["goals_per_layout"] for p in plans} == {1}


def test_too_many_goals_per_layout_is_refused():
    from agrivln.world import SceneParams, generate_dataset

    with pytest.raises(ValueError, match="goals per layout 5: choose 1 to 4"):
        generate_dataset("/nonexistent-never-written", 2, goals_per_layout=5, progress=False)
    with pytest.raises(ValueError, match=r"choose 1 to 2"):
        generate_dataset(
            "/nonexistent-never-written", 2, goals_per_layout=3, params=SceneParams(landmarks=2)
        )


def test_names_are_unique_and_every_goal_has_a_lookalike(pairs):
    for plan in pairs:
        goal = plan.layout.landmark(plan.route.landmark_id)
        assert len({lm.name for lm in plan.layout.landmarks}) == len(plan.layout.landmarks)
        alike = lookalikes(plan.layout, goal)
        assert alike and all(o.kind == goal.kind or o.colour == goal.colour for o in alike)


def test_a_lookalike_of_the_goal_is_seen_by_the_camera_on_every_route(pairs):
    """Rendered object ids along the route (every fourth pose, tiny frames): some landmark of
    the goal's kind or colour covers pixels of at least one frame. One layout per scene."""
    from agrivln.world._render import SceneRenderer

    for a, b in zip(pairs[0:12:2], pairs[1:12:2], strict=True):
        with SceneRenderer(a.layout, (128, 72)) as renderer:
            for plan in (a, b):
                goal = plan.layout.landmark(plan.route.landmark_id)
                groups = [o.id for o in lookalikes(plan.layout, goal)]
                seen = any(
                    renderer.group_pixels(*pose, group) >= 6
                    for pose in plan.route.poses[::4]
                    for group in groups
                )
                assert seen, f"{plan.episode_id}: no look-alike of {goal.name} in view"


def test_the_expert_stops_right_by_its_goal_facing_it(pairs):
    from agrivln.world._sight import Sight

    c = DEFAULT_CONSTANTS
    assert c.stop_distance_m + c.stop_tolerance_m < 0.5  # its base in the bottom rows
    assert c.stop_distance_m - c.stop_tolerance_m > c.robot_radius_m
    for plan in pairs:
        goal = plan.layout.landmark(plan.route.landmark_id)
        x, y, yaw = plan.route.poses[-1]
        distance, off_deg = Sight(plan.layout).facing(goal, (x, y, yaw))
        assert abs(distance - c.stop_distance_m) <= c.stop_tolerance_m, plan.episode_id
        assert off_deg <= 8.0, plan.episode_id


def test_only_the_goal_comes_closer_than_the_experts_clearance_and_nothing_touches(pairs):
    """The final approach exempts the goal's own prims from the expert's clearance, no other
    prim; and the robot's disc touches nothing, the goal included, at any step or half step
    (what closed loop counts as a collision)."""
    from agrivln.world._layout import footprint

    c = DEFAULT_CONSTANTS
    safe = c.robot_radius_m + c.expert_clearance_m
    near_goal = 0
    for plan in pairs:
        goal = plan.route.landmark_id
        others = tuple(
            f
            for p in plan.layout.prims
            if p.solid and p.group != goal
            for f in [footprint(p)]
            if f is not None
        )
        own = tuple(
            f
            for p in plan.layout.prims
            if p.solid and p.group == goal
            for f in [footprint(p)]
            if f is not None
        )
        poses = np.array([p[:2] for p in plan.route.poses])
        halves = (poses[1:] + poses[:-1]) / 2
        points = np.concatenate([poses, halves])
        assert clearances(others, points).min() >= safe - 0.01, plan.episode_id  # 0.1 m samples
        assert clearances(own, points).min() >= c.robot_radius_m, plan.episode_id
        near_goal += bool(clearances(own, poses[-1:]).min() < safe)
    assert near_goal >= len(pairs) // 2  # the exemption is what lets most stops be that close


@pytest.mark.parametrize("index", [0, 5, 9])
def test_at_the_stop_the_goal_is_what_fills_the_middle_of_the_frame(pairs, index):
    from agrivln.world._render import SceneRenderer

    plan = pairs[index]
    with SceneRenderer(plan.layout, (96, 54)) as renderer:
        ids = renderer.object_ids(*plan.route.poses[-1])
        table = {o.id: o for o in renderer.objects()}
    middle = ids[:, 32:64]
    counts = collections.Counter(
        int(i) for i in middle.ravel() if i and table[int(i)].kind == "landmark"
    )
    goal_id = next(o.id for o in table.values() if o.name == plan.route.landmark_id)
    # of the landmarks, the goal fills the middle third most (a flag's pole and cloth, a sign's
    # post and board: the trees behind may show more)
    assert counts and counts.most_common(1)[0][0] == goal_id, (plan.episode_id, counts)
    assert counts[goal_id] >= 0.05 * middle.size


def test_at_the_stop_the_bottom_rows_of_the_frame_see_the_goal_not_open_ground(pairs):
    """The bottom tenth of the frame looks at the ground 0.32-0.40 m ahead: at a correct stop
    the goal's base is there (what TEA's trapezoid judges a stop by), in all but the rare
    stop on a slope that rises towards the goal."""
    from agrivln.world._render import SceneRenderer

    seen = 0
    for plan in pairs[:12]:
        with SceneRenderer(plan.layout, (96, 54)) as renderer:
            ids = renderer.object_ids(*plan.route.poses[-1])
            table = {o.id: o for o in renderer.objects()}
        goal_id = next(o.id for o in table.values() if o.name == plan.route.landmark_id)
        bottom = ids[-5:, 29:67]  # the bottom tenth, the middle 40 %
        seen += float((bottom == goal_id).mean()) >= 0.1
    assert seen >= 10, seen


def _rotates(plan) -> bool:
    return any(a in (Action.LEFT_ROTATE, Action.RIGHT_ROTATE) for a in plan.route.actions)


def test_routes_have_a2a_shape_with_two_goals_per_layout(pairs):
    plans = pairs
    lengths = np.array([p.length_m for p in plans])
    subtasks = np.array([len(p.instruction.subtasks) for p in plans])
    words = np.array([p.instruction.words for p in plans])
    assert 5.5 <= lengths.mean() <= 9.5 and lengths.min() >= 2.5 and lengths.std() > 2.0
    assert 2.3 <= subtasks.mean() <= 2.9 and subtasks.min() >= 2 and subtasks.max() <= 8
    assert 38 <= words.mean() <= 55 and words.max() <= 99
    assert np.mean([_rotates(p) for p in plans]) >= 0.75  # rotations in most routes
    assert np.mean([not _rotates(p) for p in plans]) <= 0.2  # few "walk forward, then stop"


def test_subtasks_name_each_leg_its_turn_and_the_stop(pairs):
    for plan in pairs:
        subtasks = plan.instruction.subtasks
        assert len(subtasks) == len(plan.route.legs) + 1
        goal = plan.layout.landmark(plan.route.landmark_id).name
        assert subtasks[-1] == f"stop facing {goal}" and subtasks[-2].endswith(f"to {goal}")
        for leg, text in zip(plan.route.legs, subtasks, strict=False):
            side = "left" if leg.turn_steps > 0 else "right"
            assert text.startswith(f"turn {side}, then ") == bool(leg.turn_steps), text


def test_info_json_says_where_the_words_are(pairs):
    kinds = set()
    for plan in pairs:
        text = plan.instruction.text
        assert text.isascii()
        words = plan.info()["world"]["words"]["instruction"]
        goal = plan.layout.landmark(plan.route.landmark_id)
        landmarks = {lm.id: lm for lm in plan.layout.landmarks}
        for span in words:
            assert text[span["start"] : span["end"]] == span["text"], span
            assert span["alternatives"] and span["text"].lower() not in span["alternatives"]
            kinds.add(span["kind"])
            if span["kind"] == "adjective":
                lm = landmarks[span["landmark"]]
                assert span["text"] == lm.colour and span["goal"] == (lm.id == goal.id)
                assert span["distinguishes"] == any(
                    o.kind == lm.kind for o in landmarks.values() if o.id != lm.id
                )
            if span["kind"] in ("turn", "motion", "adjective", "noun"):
                # one word of the right kind away: the A2A-MI check accepts every alternative
                for other in span["alternatives"]:
                    changed = text[: span["start"]] + other + text[span["end"] :]
                    assert check_mistake(text, changed) is None, (span, other)
        turns = [s for s in words if s["kind"] == "turn"]
        assert len(turns) == sum(1 for leg in plan.route.legs if leg.turn_steps)
        for span in turns:
            assert span["text"].lower() in ("left", "right")
        goal_words = [s for s in words if s.get("goal")]
        assert {"adjective", "noun"} <= {s["kind"] for s in goal_words}
        assert any(s["kind"] in ("turn", "motion") for s in words), plan.episode_id
    assert kinds == {"turn", "motion", "adjective", "noun"}


def test_the_turn_words_say_the_true_side(pairs):
    for plan in pairs:
        words = plan.info()["world"]["words"]["instruction"]
        sides = [s["text"].lower() for s in words if s["kind"] == "turn"]
        legs = [leg for leg in plan.route.legs if leg.turn_steps]
        assert sides == ["left" if leg.turn_steps > 0 else "right" for leg in legs]


def test_every_landmark_record_has_its_stop(pairs):
    from agrivln.world._sight import Sight

    for plan in pairs[:12]:
        sight = Sight(plan.layout)
        for record in plan.world()["landmarks"]:
            lm = plan.layout.landmark(record["id"])
            assert record["kind"] == lm.kind and record["colour"] == lm.colour
            if record["stop"] is not None:
                x, y = record["stop"]
                distance = sight.stand_distance_m(lm, x, y)
                assert abs(distance - DEFAULT_CONSTANTS.stop_distance_m) < 0.01
                assert math.dist((x, y), (lm.x, lm.y)) < lm.radius_m + 2.5


def test_in_view_does_not_depend_on_which_way_round_the_heading_is_written(pairs):
    """A robot 2 m east of a landmark, heading west a little off it, once as yaw pi - 0.05 and
    once as -pi + 0.05 (the same 0.05 rad off the bearing, on either side of the angle's
    seam): the landmark is in view in both or in neither, and some landmarks are in view."""
    from agrivln.world._sight import Sight

    seen = 0
    for plan in pairs[:6]:
        sight = Sight(plan.layout)
        for record in plan.world()["landmarks"]:
            lm = plan.layout.landmark(record["id"])
            x, y = lm.x + lm.radius_m + 2.0, lm.y
            above = sight.in_view(lm, (x, y, math.pi - 0.05))
            below = sight.in_view(lm, (x, y, -math.pi + 0.05))
            assert above == below, f"{record['id']}: in view {above} and {below}"
            seen += above
    assert seen > 0
