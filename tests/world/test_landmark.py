"""The goal landmark takes more of the last frame than of the first (the expert walks to it)."""

from __future__ import annotations

import pytest

from agrivln.data import SCENES
from agrivln.world import plan_episode


@pytest.mark.parametrize("scene", SCENES)
def test_goal_landmark_grows_towards_the_end(scene):
    from agrivln.world._render import SceneRenderer

    plan = plan_episode(scene, 1, seed=3)
    group = plan.route.landmark_id
    with SceneRenderer(plan.layout, (160, 90)) as renderer:
        first = renderer.group_pixels(*plan.route.poses[0], group)
        last = renderer.group_pixels(*plan.route.poses[-1], group)
        other = next(lm.id for lm in plan.layout.landmarks if lm.id != group)
        assert renderer.group_pixels(*plan.route.poses[-1], "nothing") == 0
        del other
    assert last > first
    assert last > 0.015 * 160 * 90, f"{scene}: the goal fills only {last} pixels of the last frame"
