"""The auxiliary targets the world labels for training: poses, where the goal is in the frame,
the free ground ahead; and how a batch carries them (mirroring, unknown targets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("torch")

from agrivln.actions import Action
from agrivln.train._truth import (
    FREE_STEPS,
    free_ahead_m,
    goal_columns,
    goal_of,
    label_poses,
    pose_truth,
    world_layout,
)
from agrivln.world import SceneRenderer, WorldEnv, plan_episode


@pytest.mark.parametrize("scene,number", [("farm", 1), ("garden", 2), ("village", 3)])
def test_poses_replayed_from_the_labels_are_the_experts(scene, number):
    """Replaying an episode's label actions from its start pose gives the pose the generator
    rendered at every time, up to and past T_stop."""
    plan = plan_episode(scene, number, seed=5)
    times = list(range(0, plan.t_stop_ms + 800, 200))
    poses = label_poses(plan.route.start, plan.labels, times)
    for t, pose in zip(times, poses, strict=True):
        expected = plan.pose_at(t)
        assert math.dist(pose[:2], expected[:2]) < 1e-9 and abs(pose[2] - expected[2]) < 1e-9


def test_goal_columns_follow_the_camera():
    """Straight ahead is the middle column, left of the axis the left half; a goal not in
    view, or outside the field of view, is "not in view" (the extra column)."""
    from agrivln.train._truth import StepTruth

    bearing = np.radians([0.0, 40.0, -40.0, 20.0, 70.0, -120.0], dtype=np.float32)
    visible = np.array([True, True, True, False, True, True])
    n = len(bearing)
    steps = StepTruth(bearing, np.full(n, 5.0, np.float32), np.zeros(n, np.float32), visible)
    columns = goal_columns(steps, 16)
    assert columns[0] in (7, 8)
    assert columns[1] == 4 and columns[2] == 11  # 0.5 -+ tan(40 deg) / (2 tan(60 deg))
    assert list(columns[3:]) == [16, 16, 16]
    assert StepTruth.from_array(steps.to_array()).visible.tolist() == visible.tolist()


def test_the_goal_column_is_where_the_camera_sees_the_goal():
    """At a pose looking past the goal landmark, the pixels the segmentation render gives the
    landmark lie around the column `goal_columns` names."""
    plan = plan_episode("garden", 1, seed=5)
    layout = plan.layout
    lm = layout.landmark(plan.route.landmark_id)
    for turn_deg in (-35.0, 0.0, 30.0):
        # 6 m from the landmark, facing it, then turned: the landmark moves across the frame
        away = lm.approach_rad
        x, y = lm.x + 6 * math.cos(away), lm.y + 6 * math.sin(away)
        yaw = away + math.pi + math.radians(turn_deg)
        truth = pose_truth(layout, lm, [(x, y, yaw)])
        assert truth.visible[0], f"landmark {lm.id} not in view at turn {turn_deg}"
        column = int(goal_columns(truth, 16)[0])
        with SceneRenderer(layout, (160, 90)) as renderer:
            ids = renderer.object_ids(x, y, yaw)
            label = next(o.id for o in renderer.objects() if o.name == lm.id)
        cols = np.nonzero((ids == label).any(axis=0))[0]
        assert len(cols), f"landmark {lm.id} not rendered at turn {turn_deg}"
        seen = int(np.median(cols)) * 16 // 160
        assert abs(seen - column) <= 1, (turn_deg, seen, column)
        assert (column < 8) == (turn_deg < 0) or turn_deg == 0


def test_free_ground_ahead_is_where_the_world_blocks_the_robot():
    """Walking FORWARD in the world from a pose is blocked after exactly the free steps the
    label says (when that is within reach)."""
    plan = plan_episode("garden", 1, seed=5)
    lm = plan.layout.landmark(plan.route.landmark_id)
    checked = 0
    for d in (1.0, 1.6, 2.2, 2.9, 5.0):
        away = lm.approach_rad
        pose = (
            lm.x + (lm.radius_m + d) * math.cos(away),
            lm.y + (lm.radius_m + d) * math.sin(away),
            away + math.pi,
        )
        free = free_ahead_m(plan.layout, pose)
        steps = round(free / 0.26)
        env = WorldEnv(render=False)
        env.reset(plan)
        env.pose = pose
        walked = 0
        for _ in range(FREE_STEPS):
            result = env.step(Action.FORWARD)
            if result.info["collision"]:
                break
            walked += 1
        assert walked == steps, (d, walked, steps)
        checked += steps < FREE_STEPS
    assert checked >= 2  # some poses really were blocked within reach


def test_episode_goal_is_the_named_landmark():
    """The goal's colour and kind come from the landmark the episode's world object names."""
    plan = plan_episode("farm", 1, seed=5)
    layout = world_layout(plan.world())
    goal = goal_of(layout, plan.world())
    lm = plan.layout.landmark(plan.route.landmark_id)
    assert (goal.colour, goal.kind, goal.x, goal.y) == (lm.colour, lm.kind, lm.x, lm.y)
    assert lm.colour in lm.name


def _example(plan, truth: bool):
    from agrivln.train._data import ACTION_INDEX, EpisodeExample, target_actions
    from agrivln.train._truth import EpisodeTruth

    times = list(range(0, plan.t_stop_ms + 400, 200))
    actions = np.array([ACTION_INDEX[a] for a in target_actions(plan.labels, times)], np.int64)
    frames = np.random.default_rng(0).integers(0, 255, (len(times), 3, 18, 32), dtype=np.uint8)
    poses = label_poses(plan.route.start, plan.labels, times)
    lm = plan.layout.landmark(plan.route.landmark_id)
    steps = pose_truth(plan.layout, lm, poses)
    return EpisodeExample(
        None, frames, actions, plan.instruction.text,  # type: ignore[arg-type]
        EpisodeTruth(lm.colour, lm.kind, steps) if truth else None,
    )  # fmt: skip


def test_a_mirrored_batch_mirrors_frames_actions_words_and_the_goal_column():
    """Mirroring flips the frame, swaps LEFT and RIGHT in the targets and the words, and moves
    the goal to the mirrored column (out of view stays out of view)."""
    from agrivln.train._batch import NO_AUGMENT, Augment, make_batch
    from agrivln.train._data import MIRRORED

    plan = plan_episode("garden", 2, seed=5)
    ex = _example(plan, truth=True)
    tokens = np.array([[0, 0, 5, 6, 7]], np.int64)
    table = np.arange(8)
    table[5], table[6] = 6, 5
    classes = ((ex.truth.colour,), (ex.truth.kind,))
    plain = make_batch([ex], tokens, [0], [NO_AUGMENT], table, 16, classes)
    flipped = make_batch([ex], tokens, [0], [Augment(mirror=True)], table, 16, classes)
    assert np.array_equal(flipped.frames[0].numpy(), plain.frames[0].numpy()[..., ::-1])
    assert flipped.targets[0].tolist() == [MIRRORED[a] for a in plain.targets[0].tolist()]
    assert flipped.tokens[0].tolist() == [0, 0, 6, 5, 7]
    a, b = plain.column[0].numpy(), flipped.column[0].numpy()
    assert ((a == 16) == (b == 16)).all() and (a < 16).any() and (a != 15 - a).any()
    assert (b[a < 16] == 15 - a[a < 16]).all()
    assert plain.colour.tolist() == [0] and plain.kind.tolist() == [0]


def test_episodes_without_world_truth_train_the_actions_only():
    """An episode without a world object (real A2A) gets no auxiliary target: every one is
    marked unknown and the auxiliary terms of the loss are zero, the action term is not."""
    import torch

    from agrivln.train._batch import NO_AUGMENT, batch_loss, make_batch
    from agrivln.train._model import CompactNet

    plan = plan_episode("farm", 1, seed=5)
    ex = _example(plan, truth=False)
    batch = make_batch(
        [ex], np.array([[0, 3, 4]]), [0], [NO_AUGMENT], np.arange(5), 4, (("red",), ("cart",))
    )
    assert (batch.column == -1).all() and (batch.colour == -1).all()
    assert torch.isnan(batch.distance).all() and torch.isnan(batch.free).all()
    net = CompactNet(5, 32, 18, 16, colours=1, kinds=1)
    logits, aux = net.rollout(batch.frames, batch.tokens)
    parts = batch_loss(logits, aux, batch, 1.0, words=True)
    assert parts.action.item() > 0
    assert (
        float(parts.column) == float(parts.words) == float(parts.distance) == float(parts.free) == 0
    )


def test_word_dropout_replaces_words_never_padding():
    """Dropped words become <unk>; padding stays padding."""
    from agrivln.train._batch import NO_AUGMENT, make_batch
    from agrivln.train._data import UNK_ID

    plan = plan_episode("farm", 1, seed=5)
    ex = _example(plan, truth=False)
    tokens = np.array([[0] * 10 + list(range(2, 200))], np.int64)
    batch = make_batch(
        [ex], tokens, [0], [NO_AUGMENT], np.arange(200), 4, ((), ()),
        (np.random.default_rng(1), 0.3),
    )  # fmt: skip
    out = batch.tokens[0].numpy()
    assert (out[:10] == 0).all()
    dropped = out[10:] == UNK_ID
    assert 0.15 < dropped.mean() < 0.45 and (out[10:][~dropped] == tokens[0, 10:][~dropped]).all()


def test_goal_words_are_found_where_the_world_says_they_are():
    """The world's character spans of the goal's colour and noun become the positions of those
    words in the encoded (left-padded, truncated) instruction; other spans are not goal words."""
    from agrivln.train._truth import goal_spans, goal_word_mask

    text = "Ignore the red cart. Walk to the Red barrel, then stop."
    world = {
        "words": {
            "instruction": [
                {"start": 11, "end": 14, "kind": "adjective", "goal": False},
                {"start": 33, "end": 36, "kind": "adjective", "goal": True},
                {"start": 37, "end": 43, "kind": "noun", "goal": True},
                {"start": 0, "end": 6, "kind": "motion"},
            ]
        }
    }
    spans = goal_spans(world)
    assert spans == ((33, 36), (37, 43))
    mask = goal_word_mask(text, spans, 14)
    # 11 words, left-padded to 14: "red" is word 7 and "barrel" word 8 -> positions 10, 11
    assert np.flatnonzero(mask).tolist() == [10, 11]
    assert not goal_word_mask(text, spans, 6).any()  # truncated before the goal's words
    assert goal_spans({"words": "garbage"}) == () and goal_spans({}) == ()


def test_a_renamed_example_keeps_its_episode_and_takes_the_other_goals_words():
    """Within a layout of two goals, each episode gets the other's instruction with the other
    goal's name replaced by its own: frames, actions and truth stay its own, the goal words
    are where its name now stands."""
    from dataclasses import replace
    from types import SimpleNamespace

    from agrivln.train._truth import renamed_examples, renamed_goal
    from agrivln.world import plan_layout

    text, spans = renamed_goal("go to the red cart. the red cart!", "the red cart", "the blue tank")
    assert text == "go to the blue tank. the blue tank!"
    assert [text[a:b] for a, b in spans] == ["blue tank", "blue tank"]
    plans = plan_layout("farm", 1, seed=111, goals_per_layout=2)
    examples = [
        replace(_example(p, truth=True), episode=SimpleNamespace(extra={"world": p.world()}))
        for p in plans
    ]
    renamed = renamed_examples(examples)
    for own, other, new in zip(examples, examples[::-1], renamed, strict=True):
        old_name = other.episode.extra["world"]["goal_landmark"]
        own_name = own.episode.extra["world"]["goal_landmark"]
        if old_name not in other.instruction:
            assert new is None
            continue
        assert new.frames is own.frames and new.actions is own.actions
        assert new.instruction == other.instruction.replace(old_name, own_name)
        assert new.truth.colour == own.truth.colour and new.truth.steps is own.truth.steps
        assert all(new.instruction[a:b] in own_name for a, b in new.truth.goal_spans)
    assert any(r is not None for r in renamed)
