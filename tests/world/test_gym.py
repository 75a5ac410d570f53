"""The world as a Gymnasium environment: registered, passes check_env, rewards and ends right."""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import agrivln.world
from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.world import ENV_ID, WorldGymEnv, plan_episode


def test_make_registered_env_passes_check_env():
    """gymnasium.make("agrivln/World-v0") works after importing agrivln.world and passes
    gymnasium's own environment checker (spaces, seeding, reset and step contracts)."""
    assert agrivln.world.ENV_ID == "agrivln/World-v0"
    env = gymnasium.make(ENV_ID, size=(48, 27))
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=3)
        assert obs["image"].shape == (27, 48, 3) and obs["image"].dtype == np.uint8
        assert isinstance(obs["instruction"], str) and len(obs["instruction"]) > 20
        assert env.observation_space.contains(obs)
        assert {"episode_id", "scene", "distance_to_goal_m", "expert_steps"} <= set(info)
    finally:
        env.close()


def test_expert_route_is_rewarded_and_terminates_on_stop():
    """Walking the planned expert route gains about the start-goal distance in reward and ends
    with the STOP bonus, terminated (not truncated), with the plan's instruction observed."""
    plan = plan_episode("farm", 1, seed=21)
    env = WorldGymEnv(size=(32, 18), render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=0, options={"episode": plan})
        assert obs["instruction"] == " ".join(plan.instruction.text.split())
        start_distance = info["distance_to_goal_m"]
        total = 0.0
        for action in plan.route.actions:
            obs, reward, terminated, truncated, info = env.step(AGENT_ACTIONS.index(action))
            total += reward
            assert not terminated and not truncated
        obs, reward, terminated, truncated, info = env.step(AGENT_ACTIONS.index(Action.STOP))
        assert terminated and not truncated and info["success"]
        assert reward >= 10.0
        assert abs(total - (start_distance - info["distance_to_goal_m"])) < 1e-6
        assert env.render().shape == (18, 32, 3)
    finally:
        env.close()


def test_step_limit_truncates():
    """Turning on the spot forever is cut at the world's step limit: truncated, not terminated."""
    env = WorldGymEnv(size=(16, 16))
    try:
        env.reset(seed=1)
        steps, truncated, terminated = 0, False, False
        while not (terminated or truncated):
            _, _, terminated, truncated, _ = env.step(1)
            steps += 1
        assert truncated and not terminated and steps == env.world.max_steps
    finally:
        env.close()


def test_expert_from_any_pose_reaches_the_goal_and_recovers():
    """The world's expert, asked at every step from wherever the robot is, walks the planned
    episodes to the goal and stops there; turned away from its route, it turns back first."""
    import math

    from agrivln.world import WorldEnv, expert_action

    env = WorldEnv(render=False)
    for scene, number in (("farm", 1), ("forest", 2), ("village", 3)):
        plan = plan_episode(scene, number, seed=909)
        env.reset(plan)
        while not env.done:
            task = env.task
            env.step(expert_action(env.pose, task.expert_path, task.goal, env.layout))
        assert env.stopped and env.collisions == 0
        assert math.dist(env.pose[:2], plan.route.goal) < 2.0
    plan = next(
        p
        for n in range(1, 20)
        if (p := plan_episode("garden", n, seed=909)).route.actions[:3] == (Action.FORWARD,) * 3
    )
    env.reset(plan)
    x, y, yaw = env.pose
    path, goal = env.task.expert_path, env.task.goal
    assert expert_action((x, y, yaw), path, goal) is Action.FORWARD
    assert expert_action((x, y, yaw + math.pi / 2), path, goal) is Action.RIGHT_ROTATE
    assert expert_action((x, y, yaw - math.pi / 2), path, goal) is Action.LEFT_ROTATE


def test_the_expert_turns_once_its_aim_is_off_by_more_than_half_a_turn_step():
    """On a straight path the expert walks while its heading is within half a turn step of its
    aim (a turn would overshoot more than it corrects) and turns, towards the aim, past it:
    at 0.4 and 0.6 of a step to either side, and in a collision-free layout."""
    import math

    from agrivln.world import DEFAULT_CONSTANTS, expert_action

    step = DEFAULT_CONSTANTS.turn_step_rad
    assert math.isclose(step, math.radians(30) * 0.2)
    path, goal = [(0.0, 0.0), (10.0, 0.0)], (10.0, 0.0)
    for off, expected in [
        (0.0, Action.FORWARD),
        (0.4, Action.FORWARD),
        (-0.4, Action.FORWARD),
        (0.6, Action.RIGHT_ROTATE),  # heading left of the aim: turn right
        (-0.6, Action.LEFT_ROTATE),
        (1.5, Action.RIGHT_ROTATE),
    ]:
        assert expert_action((0.0, 0.0, off * step), path, goal) is expected, off


def _pushed_into_something():
    """``(where, env)`` for non-rendering envs of seed 505 whose robot walked straight on from
    the start until the world blocked it (the state a policy that ignores its eyes reaches);
    starts that never were blocked are left out."""
    from agrivln.data import SCENES
    from agrivln.world import WorldEnv

    for scene in SCENES:
        for number in (1, 2, 3):
            env = WorldEnv(render=False)
            env.reset(plan_episode(scene, number, seed=505))
            while not env.done and env.collisions == 0:
                env.step(Action.FORWARD)
            if not env.done:
                yield f"{scene} {number}", env


def test_the_expert_walks_round_what_a_policy_walked_into():
    """DAgger labels the states a policy reached. Pushed straight on from the start until the
    world blocks it, the expert neither pushes on nor swings to and fro in front of the
    obstacle: it turns to an open heading, walks round, and stops by the goal with no further
    collision, never answering a FORWARD the world would block."""
    import math

    from agrivln.world import expert_action, forward_blocked

    tried = 0
    for where, env in _pushed_into_something():
        tried += 1
        hit = env.collisions
        env.max_steps = env.steps + 400  # walking back from the area's edge takes long
        while not env.done:
            task = env.task
            action = expert_action(env.pose, task.expert_path, task.goal, env.layout)
            assert not (action is Action.FORWARD and forward_blocked(env.layout, env.pose))
            env.step(action)
        assert env.stopped, f"{where}: the expert never reached its goal"
        assert env.collisions == hit, where
        assert math.dist(env.pose[:2], env.task.goal) < 2.0, where
    assert tried >= 10  # most starts face something within the step limit


def test_facing_a_solid_object_the_expert_turns_towards_the_open_side_and_keeps_turning():
    """Right in front of a solid object, with the aim straight through it, the expert turns
    and keeps turning the same way until it faces open ground: no LEFT, RIGHT, LEFT..."""
    from agrivln.world import expert_action, forward_blocked, free_steps

    checked = 0
    for where, env in _pushed_into_something():
        task = env.task
        first = expert_action(env.pose, task.expert_path, task.goal, env.layout)
        if first is Action.STOP:
            continue  # it walked straight to its goal
        assert first in (Action.LEFT_ROTATE, Action.RIGHT_ROTATE), f"{where}: {first}"
        turns = 0
        while (action := expert_action(env.pose, task.expert_path, task.goal, env.layout)) in (
            Action.LEFT_ROTATE,
            Action.RIGHT_ROTATE,
        ):
            assert action is first, f"{where}: swung back after {turns} turn(s)"
            env.step(action)
            turns += 1
            assert turns <= 60
        assert action is Action.FORWARD and not forward_blocked(env.layout, env.pose)
        assert free_steps(env.layout, env.pose, 1) == 1
        checked += 1
    assert checked >= 5
