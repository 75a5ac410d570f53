"""The modular compact agent's labels from the world's geometry, its words data, and one tiny
training run end to end (render, fit, export, load with onnxruntime, act in the world)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

pytest.importorskip("torch")

from agrivln.agents import CompactAgent, EpisodeStart
from agrivln.train._labels import (
    COLOUR_NAMES,
    COLUMNS,
    FREE_LIMIT,
    KINDS,
    SECTOR_TURNS,
    column_bearings_rad,
    column_of,
    pose_labels,
    sample_poses,
)
from agrivln.world import DEFAULT_CONSTANTS, WorldEnv, free_steps, plan_layout
from agrivln.world._layout import blocked
from agrivln.world._sight import Sight


@pytest.fixture(scope="module")
def plans():
    return plan_layout("farm", 1, seed=5150, goals_per_layout=2)


def test_strips_and_bearings_are_inverse():
    for j, bearing in enumerate(column_bearings_rad()):
        assert column_of(float(bearing)) == pytest.approx(j + 0.5)
    assert column_of(math.radians(80)) < 0 and column_of(math.radians(-80)) > COLUMNS


def test_at_the_experts_stop_the_goal_fills_the_middle_close_and_blocks_the_way(plans):
    for plan in plans:
        layout, sight = plan.layout, Sight(plan.layout)
        goal = layout.landmark(plan.route.landmark_id)
        labels = pose_labels(layout, sight, plan.route.poses[-1])
        middle = [COLUMNS // 2 - 1, COLUMNS // 2]
        assert all(labels.landmark[j] == goal.id for j in middle)
        assert all(labels.kind[j] == KINDS.index(goal.kind) for j in middle)
        assert all(labels.colour[j] == COLOUR_NAMES.index(goal.colour) for j in middle)
        assert labels.distance_m[middle[0]] == pytest.approx(
            DEFAULT_CONSTANTS.stop_distance_m, abs=DEFAULT_CONSTANTS.stop_tolerance_m + 0.01
        )
        assert labels.free[SECTOR_TURNS.index(0)] == 0  # one more step hits the goal
        # turned round, the goal is in no strip
        x, y, yaw = plan.route.poses[-1]
        behind = pose_labels(layout, sight, (x, y, yaw + math.pi))
        assert goal.id not in behind.landmark


def test_strips_without_a_landmark_are_none_and_free_ground_is_the_worlds(plans):
    layout, sight = plans[0].layout, Sight(plans[0].layout)
    rng = np.random.default_rng(1)
    for pose in sample_poses(layout, [p.route for p in plans], rng, 30):
        labels = pose_labels(layout, sight, pose)
        empty = np.array([owner == "" for owner in labels.landmark])
        assert (labels.kind[empty] == len(KINDS)).all()
        assert (labels.colour[empty] == len(COLOUR_NAMES)).all()
        assert (
            np.isnan(labels.distance_m[empty]).all()
            and not np.isnan(labels.distance_m[~empty]).any()
        )
        for k, free in zip(SECTOR_TURNS, labels.free, strict=True):
            turned = (pose[0], pose[1], pose[2] + k * DEFAULT_CONSTANTS.turn_step_rad)
            assert free == free_steps(layout, turned, FREE_LIMIT)


def test_sampled_poses_stand_free_and_some_face_a_landmark_up_close(plans):
    layout = plans[0].layout
    poses = sample_poses(layout, [p.route for p in plans], np.random.default_rng(2), 80)
    assert len(poses) == 80
    assert not any(blocked(layout, x, y, DEFAULT_CONSTANTS.robot_radius_m) for x, y, _ in poses)
    sight = Sight(layout)
    close = [
        p for p in poses if np.nanmin(pose_labels(layout, sight, p).distance_m, initial=99) < 1.0
    ]
    assert len(close) >= 3
    blocked_ahead = [p for p in poses if free_steps(layout, p, 2) < 2]
    assert len(blocked_ahead) >= 5


def test_words_examples_rename_the_goal_and_mark_its_words(plans):
    from agrivln.train._percept import build_vocab, encode_texts, text_examples

    examples = text_examples([plans])
    own = [e for e in examples if e[0] == plans[0].instruction.text]
    assert len(own) == 1
    goal = plans[0].layout.landmark(plans[0].route.landmark_id)
    assert own[0][1:3] == (goal.kind, goal.colour)
    others = [lm for lm in plans[0].layout.landmarks if lm.id != goal.id]
    renamed = [
        e for e in examples if any(lm.name in e[0] for lm in others) and e[1:3] != own[0][1:3]
    ]
    assert renamed
    vocab = build_vocab([e[0] for e in examples])
    data = encode_texts(examples, vocab)
    assert data.mask.any(axis=1).all()  # every example marks the goal's words
    words = [vocab[i] for i in data.tokens[0][data.mask[0]]]
    assert goal.colour in words


def test_a_tiny_training_run_exports_a_network_the_agent_runs_in_the_world(tmp_path):
    """Render and label a few frames, fit one epoch, export with and without words; both load
    with onnxruntime, answer every step of a closed-loop episode, and the language-free one
    takes no words."""
    from agrivln.train._percept import run_recipe

    paths = run_recipe(tmp_path / "run", tmp_path / "data", [5151], 5152, layouts=1,
                       per_layout=6, val_layouts=1, epochs=1, text_epochs=1,
                       log=lambda m: None)  # fmt: skip
    plan = plan_layout("garden", 1, seed=5153)[0]
    for name, path in paths.items():
        agent = CompactAgent(checkpoint=path, language_free=name == "compact-nolang",
                             method="compact-nolang" if name == "compact-nolang" else "compact")  # fmt: skip
        assert agent.policy.modular
        inputs = sorted(i.name for i in agent.policy._session.get_inputs())
        assert inputs == (["frame"] if name == "compact-nolang" else ["frame", "tokens"])
        with WorldEnv(size=(160, 90)) as env:
            obs = env.reset(plan)

            async def go(obs=obs, env=env, agent=agent):
                await agent.start(
                    EpisodeStart(plan.instruction.text, plan.episode_id, "garden", obs)
                )
                actions = []
                for _ in range(8):
                    d = await agent.act(obs)
                    assert d.action is not None and d.thought, d.notes
                    actions.append(d.action)
                    step = env.step(d.action)
                    obs = step.observation
                    if step.done:
                        break
                return actions

            assert asyncio.run(go())
        record = agent.episode_record()
        assert record["checkpoint"]["version"] == 3
        assert record["checkpoint"]["trained"]["dataset_seeds"] == [5151]


def test_the_recipe_refuses_a_held_out_seed_before_rendering(tmp_path, capsys):
    """Training or choosing on a held-out seed of the grounding benchmark is refused with a
    sentence and exit 2, and nothing is rendered."""
    from agrivln.train._percept import main

    for seeds, val in (("111,303", "112"), ("111", "9292")):
        with pytest.raises(SystemExit) as stopped:
            main(["--out", str(tmp_path / "run"), "--data", str(tmp_path / "data"),
                  "--train-seeds", seeds, "--val-seed", val])  # fmt: skip
        assert stopped.value.code == 2 and "held-out seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "run"), "--data", str(tmp_path / "data"),
              "--train-seeds", "1x"])  # fmt: skip
    assert "give whole numbers" in capsys.readouterr().err
    assert not (tmp_path / "data").exists()
