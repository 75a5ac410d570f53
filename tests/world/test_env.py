"""WorldEnv and ClosedLoopSession: expert replay reaches the goal, collisions stop the robot."""

from __future__ import annotations

import math

import pytest

from agrivln.actions import Action
from agrivln.data import SCENES, load_dataset
from agrivln.world import (
    GENERATOR_VERSION,
    ClosedLoopSession,
    WorldEnv,
    generate_dataset,
    plan_episode,
)


def _expert_actions(plan):
    return [a for a in plan.route.actions]


@pytest.mark.parametrize("scene", SCENES)
def test_expert_actions_replayed_reach_the_goal(scene):
    env = WorldEnv(render=False)
    for number in (1, 2, 3):
        plan = plan_episode(scene, number, seed=21)
        env.reset(plan)
        for action in _expert_actions(plan):
            result = env.step(action)
            assert not result.done and not result.info["collision"]
        result = env.step(Action.STOP)
        assert result.done and result.info["stopped"] and not result.info["truncated"]
        assert math.dist(env.pose[:2], plan.route.goal) < 2.0
        assert env.collisions == 0


@pytest.mark.parametrize("goals", [1, 2])
def test_the_expert_stops_so_close_that_one_more_step_hits_its_goal(goals):
    """The stop is right by the goal: the expert's route never touches it (nor anything), and
    a FORWARD step past the stop collides (closed loop's rule, the goal included)."""
    env = WorldEnv(render=False)
    for scene in SCENES:
        for number in (1, 2):
            plan = plan_episode(scene, number, seed=5, goals_per_layout=goals)
            env.reset(plan)
            for action in _expert_actions(plan):
                assert not env.step(action).info["collision"], plan.episode_id
            result = env.step(Action.FORWARD)
            assert result.info["collision"], plan.episode_id


def test_collisions_stop_the_robot():
    from agrivln.world import SceneParams

    plan = plan_episode("greenhouse", 1, seed=0, params=SceneParams(clutter=0.0))
    env = WorldEnv(render=False)
    env.reset(plan)
    # in the aisle south of the middle-right bench (y in [-0.6, 0.6]), facing it
    env.pose = (4.6, -2.0, math.pi / 2)
    ys = []
    for _ in range(12):
        result = env.step(Action.FORWARD)
        ys.append(env.pose[1])
    assert env.collisions > 0 and result.info["collision"]
    assert max(ys) <= -0.6 - env.constants.robot_radius_m + 1e-9
    assert len(set(ys[-5:])) == 1  # once blocked, the robot stays where it was
    for _ in range(30):  # turn round (30 x 6 degrees) and it walks away again
        env.step(Action.LEFT_ROTATE)
    before = env.pose
    result = env.step(Action.FORWARD)
    assert not result.info["collision"] and env.pose[1] < before[1]


def test_solid_objects_block_and_wait_stands_still():
    plan = plan_episode("village", 1, seed=0)
    env = WorldEnv(render=False)
    env.reset(plan)
    door = next(lm for lm in plan.layout.landmarks if lm.kind == "door")
    env.pose = (door.x, door.y - 1.2, math.pi / 2)  # in front of the house, facing it
    for _ in range(10):
        env.step(Action.FORWARD)
    assert env.pose[1] < door.y  # never inside the house
    assert env.collisions >= 1
    pose = env.pose
    env.step(None)
    env.step(Action.WAIT)
    assert env.pose == pose


def test_step_limit_and_terrain():
    plan = plan_episode("mountain", 1, seed=5)
    env = WorldEnv(render=False)
    env.reset(plan)
    assert env.max_steps == math.ceil(3 * len(plan.route.actions)) + 10
    heights = set()
    done = False
    while not done:
        done = env.step(Action.RIGHT_ROTATE if env.steps % 7 == 0 else Action.FORWARD).done
        heights.add(round(env.ground_height(*env.pose[:2]), 2))
    assert env.steps == env.max_steps and not env.stopped
    assert len(heights) > 3  # the ground under the robot is not flat
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step(Action.FORWARD)


def test_closed_loop_session_on_a_generated_episode(tmp_path):
    generate_dataset(
        tmp_path, 1, scenes=["forest"], seed=3, size=(96, 54), workers=1, progress=False
    )
    episode = load_dataset(tmp_path).episodes[0]
    plan = plan_episode("forest", 1, seed=3)
    env = WorldEnv(size=(96, 54))
    session = ClosedLoopSession(episode, env)
    first = session.observation()
    assert first.time_ms == 0 and first.image_jpeg[:2] == b"\xff\xd8"
    assert first.extra["frame"] == "frame_0'0.jpg"
    for action in plan.route.actions:
        assert not session.finished
        session.submit(None if action is Action.WAIT else action, ["doing", "pending"])
    # The agent's last states say one subtask is still going; a success scores N of N all the
    # same (the protocol: ISR's done is N on success, the states count only on a failure).
    session.submit(Action.STOP, ["done", "doing"])
    assert session.finished
    with pytest.raises(RuntimeError):
        session.submit(Action.FORWARD)
    score = session.score()
    record = score.to_record()
    assert record["outcome"] == "stop" and record["sr"] == 1 and record["ne_m"] < 0.05
    assert record["isr_done"] == 2 and record["isr_total"] == 2
    assert record["stop_time_s"] == pytest.approx(len(plan.route.actions) * 0.2)
    cl = score.closed_loop
    for key in (
        "success",
        "ne_m",
        "path_length_m",
        "spl",
        "ndtw",
        "collisions",
        "steps",
        "trajectory",
        "expert_path",
        "goal",
    ):
        assert key in cl
    assert cl["spl"] > 0.99 and cl["ndtw"] > 0.95 and cl["collisions"] == 0
    frames = session.frames()
    assert len(frames) == len(plan.route.actions) + 2
    assert frames[1][0] == "frame_0'2.jpg" and all(data[:2] == b"\xff\xd8" for _, data in frames)


def test_closed_loop_session_wrong_turns_fail():
    plan = plan_episode("garden", 1, seed=8)
    session = ClosedLoopSession(plan, WorldEnv(render=False))
    for _ in range(15):
        session.submit(Action.LEFT_ROTATE)
    for _ in range(10):
        session.submit(Action.FORWARD)
    session.submit(Action.STOP)
    score = session.score()
    assert score.outcome == "stop" and score.sr == 0 and score.ne_m > 2.0
    assert score.isr_done is None and score.closed_loop["spl"] == 0.0


def test_reset_accepts_a_seed_and_rejects_replay_episodes(episode_factory):
    env = WorldEnv(render=False)
    obs = env.reset(4)
    assert obs.step == 0 and env.task is not None
    from agrivln.data import load_episode

    episode = load_episode(episode_factory("farm_1"))
    with pytest.raises(ValueError, match="no 'world' object"):
        env.reset(episode)


def test_closed_loop_refuses_an_episode_of_another_generator_version(tmp_path):
    import json

    generate_dataset(tmp_path, 1, scenes=["farm"], seed=2, size=(48, 27), workers=1, progress=False)
    info_path = tmp_path / "farm_1" / "info.json"
    info = json.loads(info_path.read_text())
    assert info["generator"]["version"] == GENERATOR_VERSION
    WorldEnv(size=(48, 27)).reset(load_dataset(tmp_path).episodes[0])  # the same version: fine
    info["generator"]["version"] = "0.0.1"
    info_path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"farm_1: written by agrivln.world 0.0.1.*generate"):
        WorldEnv(size=(48, 27)).reset(load_dataset(tmp_path).episodes[0])
    with pytest.raises(ValueError, match=r"0\.0\.1"):
        WorldEnv(size=(48, 27)).reset(info)


def test_a_step_that_would_brush_a_thin_post_halfway_is_a_collision():
    """A 2 cm post 25.5 cm to the side of the middle of a 26 cm step: the robot's 25 cm disc is
    clear of it where the step starts and ends, but not halfway. The step is a collision (the
    robot stays), as in the world's rule that the disc keeps clear along the whole step; a
    post 30 cm to the side lets it pass."""
    import dataclasses

    from agrivln.world import SceneParams

    plan = plan_episode("farm", 1, seed=0, params=SceneParams(clutter=0.0))
    env = WorldEnv(render=False)
    env.reset(plan)
    step_m = env.constants.forward_step_m
    assert math.isclose(step_m, 0.26) and env.constants.robot_radius_m == 0.25
    for side_m, collides in ((0.255, True), (0.30, False)):
        env.reset(plan)
        post = (0.0, step_m / 2, side_m, 0.02)  # a disc footprint: kind 0, x, y, radius
        env.layout = dataclasses.replace(env.layout, footprints=(post,))
        env.pose = (0.0, 0.0, 0.0)
        result = env.step(Action.FORWARD)
        assert result.info["collision"] is collides, side_m
        assert env.collisions == int(collides)
        assert env.pose[0] == (0.0 if collides else round(step_m, 6))


def _walk_ahead(env: WorldEnv, world: dict) -> tuple[list, int]:
    """Reset ``env`` to the episode of ``world`` (its info.json object, so the layout is built
    from the scene, seed and params), walk FORWARD until the step limit: what each step said
    (pose, collision, distance to the goal...), and the collisions counted."""
    env.reset(world)
    infos = []
    while not env.done:
        infos.append(env.step(Action.FORWARD).info)
    return infos, env.collisions


def test_a_reused_env_builds_the_layout_of_each_episode_s_own_settings():
    """One WorldEnv reused (as the Gym wrapper and DAgger do) for two episodes of the same
    scene and seed written with other layout settings (a 28 m and a 16 m square): the second
    walks exactly as in a fresh WorldEnv, inside its own 8 m bound, not through the first
    episode's layout."""
    from agrivln.world import SceneParams

    small = SceneParams(clutter=0.0, half_size_m=8.0)
    for scene in SCENES:
        large_world = plan_episode(scene, 1, seed=0, params=SceneParams(clutter=0.0)).world()
        small_world = plan_episode(scene, 1, seed=0, params=small).world()
        assert large_world["scene_seed"] == small_world["scene_seed"]
        alone = _walk_ahead(WorldEnv(render=False), small_world)
        reused = WorldEnv(render=False)
        _walk_ahead(reused, large_world)
        assert _walk_ahead(reused, small_world) == alone, scene
        assert all(max(abs(x), abs(y)) <= 8.0 for x, y, _ in (i["pose"] for i in alone[0]))
