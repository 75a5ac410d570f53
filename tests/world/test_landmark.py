"""The goal landmark takes more of the last frame than of the first (the expert walks to it)."""

from __future__ import annotations

import pytest

from agrivln.data import SCENES
from agrivln.world import plan_episode


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("number", [1, 2])
def test_goal_landmark_grows_towards_the_end(scene, number):
    from agrivln.world._render import SceneRenderer

    plan = plan_episode(scene, number, seed=3)
    group = plan.route.landmark_id
    with SceneRenderer(plan.layout, (160, 90)) as renderer:
        first = renderer.group_pixels(*plan.route.poses[0], group)
        last = renderer.group_pixels(*plan.route.poses[-1], group)
        assert renderer.group_pixels(*plan.route.poses[-1], "nothing") == 0
    assert last > first
    assert last > 0.015 * 160 * 90, f"{scene}: the goal fills only {last} pixels of the last frame"
