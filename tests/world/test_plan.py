"""Episode plans: labels per the spec, instructions consistent with the route, A2A statistics."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agrivln.actions import Action
from agrivln.data import SCENES
from agrivln.world import DEFAULT_CONSTANTS, episode_names, plan_dataset, plan_episode
from agrivln.world._route import replay


@pytest.fixture(scope="module")
def plans():
    return plan_dataset(60, seed=11)


def test_round_robin_names():
    assert episode_names(7) == [(s, 1) for s in SCENES] + [("farm", 2)]
    assert episode_names(3, ["garden", "forest"]) == [("garden", 1), ("forest", 1), ("garden", 2)]
    with pytest.raises(ValueError, match="unknown scene 'moon'"):
        episode_names(2, ["moon"])
    # two goals per layout: a layout's episodes come one after the other
    assert episode_names(5, ["farm", "garden"], 2) == [
        ("farm", 1),
        ("farm", 2),
        ("garden", 1),
        ("garden", 2),
        ("farm", 3),
    ]


def test_json_is_deterministic_for_a_seed():
    a, b = plan_episode("village", 3, seed=9), plan_episode("village", 3, seed=9)
    assert a.info_json() == b.info_json() and a.label_json() == b.label_json()
    assert plan_episode("village", 3, seed=10).info_json() != a.info_json()


def test_labels_satisfy_the_spec(plans):
    for plan in plans:
        labels = plan.labels
        assert labels[0].start_ms == 0
        for prev, nxt in itertools.pairwise(labels):
            assert prev.end_ms == nxt.start_ms and prev.action is not nxt.action
        for iv in labels:
            assert iv.start_ms % 200 == 0 and iv.end_ms % 200 == 0 and iv.end_ms > iv.start_ms
        assert [iv.action for iv in labels].count(Action.STOP) == 1
        assert labels[-1].action is Action.STOP and labels[-1].duration_ms == 1000
        assert labels[0].action is not Action.WAIT
        forward_ms = sum(iv.duration_ms for iv in labels if iv.action is Action.FORWARD)
        assert plan.length_m == pytest.approx(forward_ms / 1000 * 1.3, abs=0.01)
        info = plan.info()
        for key in (
            "instruction",
            "length",
            "episode_id",
            "subtask_quantity",
            "scene",
            "seed",
            "generator",
            "world",
        ):
            assert key in info
        world = info["world"]
        assert len(world["start_pose"]) == 3 and len(world["goal"]) == 2
        assert world["expert_path"][0] == [round(v, 3) for v in world["start_pose"][:2]]


def test_instruction_names_the_goal_and_tells_the_turns(plans):
    for plan in plans:
        text = plan.instruction.text
        goal = plan.layout.landmark(plan.route.landmark_id).name
        assert goal in text, (plan.episode_id, text)
        for leg in plan.route.legs[1:]:
            side = "left" if leg.turn_steps > 0 else "right"
            assert side in text


def test_expert_route_is_obstacle_free_and_ends_by_the_landmark(plans):
    from agrivln.world._layout import blocked

    for plan in plans:
        for x, y, _ in plan.route.poses:
            assert not blocked(plan.layout, x, y, DEFAULT_CONSTANTS.robot_radius_m)
        goal = plan.layout.landmark(plan.route.landmark_id)
        x, y, yaw = plan.route.poses[-1]
        distance = math.hypot(goal.x - x, goal.y - y)
        assert distance < goal.radius_m + 1.7
        bearing = math.atan2(goal.y - y, goal.x - x)
        assert abs(math.remainder(bearing - yaw, 2 * math.pi)) < math.radians(20)
        _actions, poses = replay(plan.route.start, plan.route.legs)
        assert poses == plan.route.poses


def test_statistics_fall_in_the_a2a_ranges(plans):
    lengths = np.array([p.length_m for p in plans])
    words = np.array([p.instruction.words for p in plans])
    subtasks = np.array([len(p.instruction.subtasks) for p in plans])
    assert {p.scene for p in plans} == set(SCENES)
    assert 5.0 <= lengths.mean() <= 9.5 and lengths.min() >= 2.5 and lengths.max() <= 40
    assert 35 <= words.mean() <= 55 and words.min() >= 10 and words.max() <= 99
    assert 2.2 <= subtasks.mean() <= 3.0 and subtasks.min() >= 2 and subtasks.max() <= 8
    assert np.bincount(subtasks).argmax() == 2


def test_frames_cover_both_presets_and_the_stop_interval(plans):
    from agrivln.protocol import ProtocolConfig

    for plan in plans[:12]:
        times = plan.frame_times_ms()
        assert times == list(range(0, times[-1] + 1, 200))
        for preset in ("a2a", "a2a-tara"):
            assert set(ProtocolConfig.preset(preset).decision_times_ms(plan.t_stop_ms)) <= set(
                times
            )
        assert times[-1] >= plan.labels[-1].end_ms
        assert plan.pose_at(times[-1]) == plan.route.poses[-1]
