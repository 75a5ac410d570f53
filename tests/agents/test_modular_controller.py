"""The modular compact agent's controller, rule by rule, on synthetic network outputs; and the
check every network output passes before the controller sees it."""

from __future__ import annotations

import numpy as np
import pytest

from agrivln.actions import Action
from agrivln.agents._modular import (
    Controller,
    ControllerSettings,
    Perception,
    column_bearings_deg,
    modular_problem,
    read_perception,
)

COLUMNS, SECTORS = 12, (-6, -3, 0, 3, 6)
BEARINGS = column_bearings_deg(COLUMNS, 120.0)


def seen(column: int | None, distance: float = 5.0, free=(8, 8, 8, 8, 8), p: float = 0.9,
         turn=(0.6, 0.3, 0.1)):  # fmt: skip
    """A perception with the goal in ``column`` (None: not in view) and ``free`` steps."""
    goal = np.zeros(COLUMNS)
    if column is not None:
        goal[column] = p
    return Perception(goal, np.full(COLUMNS, distance), np.array(free, float), np.ones(18) / 18,
                      np.ones(6) / 6, np.array(turn, float))  # fmt: skip


def controller(**kw) -> Controller:
    return Controller(ControllerSettings(**kw), BEARINGS, SECTORS)


def test_strip_bearings_are_symmetric_and_left_is_positive():
    assert BEARINGS[0] > 50 and BEARINGS[-1] < -50
    assert np.allclose(BEARINGS, -BEARINGS[::-1])


def test_walks_to_a_goal_ahead_and_stops_by_it():
    c = controller()
    assert c.decide(seen(5, distance=4.0))[0] is Action.FORWARD  # 8 degrees left: ahead
    assert c.decide(seen(6, distance=2.0))[0] is Action.FORWARD
    action, why = c.decide(seen(6, distance=0.5))
    assert action is Action.STOP and "stop" in why


def test_a_close_goal_that_blocks_the_way_is_a_stop_not_a_side_step():
    c = controller()
    assert c.decide(seen(6, distance=1.0, free=(8, 8, 0, 8, 8)))[0] is Action.STOP
    # the same blocked way with the goal far: an obstacle, side-stepped
    assert controller().decide(seen(6, distance=4.0, free=(8, 8, 0, 8, 8)))[0] in (
        Action.LEFT_ROTATE, Action.RIGHT_ROTATE,
    )  # fmt: skip


def test_turns_towards_a_goal_off_to_one_side():
    assert controller().decide(seen(1))[0] is Action.LEFT_ROTATE
    assert controller().decide(seen(10))[0] is Action.RIGHT_ROTATE
    # a far-off goal is never a stop, even close
    assert controller().decide(seen(0, distance=0.3))[0] is Action.LEFT_ROTATE


def test_never_walks_into_what_it_sees_blocked():
    """Whatever the goal does, a FORWARD is never answered with the way ahead blocked."""
    rng = np.random.default_rng(0)
    c = controller()
    for _ in range(2000):
        column = None if rng.random() < 0.3 else int(rng.integers(COLUMNS))
        free = rng.integers(0, 3, size=5)
        p = seen(column, distance=float(rng.uniform(0.2, 8)), free=tuple(free))
        action, _ = c.decide(p)
        if free[2] < 1:
            assert action is not Action.FORWARD


def test_side_steps_round_an_obstacle_on_the_freer_side_then_turns_back():
    c = controller(detour_steps=2)
    blocked_left_free = (0, 0, 0, 8, 8)  # right sectors blocked, left free
    actions = [c.decide(seen(6, distance=4.0, free=blocked_left_free))[0]]
    for _ in range(5):  # turning left to the wider free sector (36 degrees), the way free
        actions.append(c.decide(seen(6, distance=4.0, free=(8, 8, 8, 8, 8)))[0])
    assert actions == [Action.LEFT_ROTATE] * 6
    # after the three turns of the side sector, the side-step walks
    assert c.decide(seen(8, distance=4.0))[0] is Action.FORWARD
    assert c.decide(seen(8, distance=3.9))[0] is Action.FORWARD  # it moved: a new frame
    # then, side-step done, it turns back to the goal on its right
    assert c.decide(seen(9, distance=4.0))[0] is Action.RIGHT_ROTATE


def test_searches_by_turning_towards_where_it_last_saw_the_goal():
    c = controller()
    c.decide(seen(2))  # seen at the left
    assert c.decide(seen(None))[0] is Action.LEFT_ROTATE
    c = controller()
    c.decide(seen(10))
    assert c.decide(seen(None))[0] is Action.RIGHT_ROTATE


def test_after_a_full_turn_without_the_goal_it_explores_then_searches_again():
    c = controller(search_turns=10, explore_steps=3)
    actions = [c.decide(seen(None))[0] for _ in range(10)]
    assert set(actions) == {Action.LEFT_ROTATE}
    rest = [c.decide(seen(None, free=(8, 8, 8, 0, 0)))[0] for _ in range(10)]
    assert Action.FORWARD in rest and Action.STOP not in rest
    assert rest[0] is Action.RIGHT_ROTATE  # to the freest side first


def test_a_weak_goal_is_not_in_view():
    c = controller(see=0.5)
    assert c.goal_in_view(seen(6, p=0.4)) is None
    bearing, distance = c.goal_in_view(seen(6, p=0.6, distance=3.0))
    assert bearing == pytest.approx(BEARINGS[6]) and distance == 3.0


def test_reset_forgets_the_last_bearing():
    c = controller()
    c.decide(seen(0))
    c.reset()
    assert c.last_bearing_deg is None and c.plan == []


def _outputs(**change):
    out = {
        "goal": np.zeros((1, COLUMNS), np.float32), "distance_m": np.ones((1, COLUMNS), np.float32),
        "free_steps": np.full((1, 5), 3, np.float32), "words_kind": np.ones((1, 18)) / 18,
        "words_colour": np.ones((1, 6)) / 6, "words_turn": np.array([[0.2, 0.7, 0.1]]),
    }  # fmt: skip
    out.update(change)
    return list(out.values())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"goal": np.full((1, COLUMNS), np.nan)}, "goal is not finite"),
        ({"goal": np.full((1, COLUMNS), 1.5)}, "goal is not a probability"),
        ({"goal": np.zeros((1, 7))}, "goal has 7 values, not 12"),
        ({"distance_m": -np.ones((1, COLUMNS))}, "distance_m is negative"),
        ({"free_steps": np.full((1, 5), 9.0)}, "free_steps is outside 0 to 8"),
        ({"free_steps": np.full((1, 5), np.inf)}, "free_steps is not finite"),
        ({"words_kind": np.full((1, 18), -0.5)}, "words_kind is not a probability"),
    ],
)
def test_network_outputs_are_checked_before_use(change, message):
    problem = read_perception(_outputs(**change), COLUMNS, 5, 8, 18, 6)
    assert isinstance(problem, str) and message in problem


def test_good_outputs_read_as_a_perception():
    p = read_perception(_outputs(), COLUMNS, 5, 8, 18, 6)
    assert isinstance(p, Perception) and p.free_steps.tolist() == [3.0] * 5
    assert isinstance(read_perception(_outputs()[:4], COLUMNS, 5, 8, 18, 6), str)
    bad_turn = read_perception(_outputs(words_turn=np.ones((1, 2))), COLUMNS, 5, 8, 18, 6)
    assert "words_turn has 2 values, not 3" in bad_turn


def test_the_search_starts_on_the_side_the_words_say_to_turn():
    c = controller()
    assert c.decide(seen(None, turn=(0.1, 0.8, 0.1)))[0] is Action.RIGHT_ROTATE
    assert c.decide(seen(None, turn=(0.8, 0.1, 0.1)))[0] is Action.RIGHT_ROTATE  # read once
    c.reset()
    assert c.decide(seen(None, turn=(0.8, 0.1, 0.1)))[0] is Action.LEFT_ROTATE


def test_words_that_say_straight_on_first_walk_before_searching():
    c = controller(straight_steps=3)
    straight = (0.1, 0.2, 0.7)
    frames = [seen(None, turn=straight, free=(8, 8, 8 - i / 10, 8, 8)) for i in range(5)]
    actions = [c.decide(f)[0] for f in frames]  # each a new frame: the robot moves
    assert actions == [Action.FORWARD] * 3 + [Action.RIGHT_ROTATE] * 2
    c.reset()  # blocked: no walk, the search starts at once
    assert c.decide(seen(None, turn=straight, free=(8, 8, 0, 8, 8)))[0] is Action.RIGHT_ROTATE


def test_controller_settings_are_checked():
    assert ControllerSettings.from_record({"see": 0.5}).see == 0.5
    for bad, message in (
        ({"sea": 1}, "unknown key 'sea'"),
        ({"see": "high"}, "must be a number"),
        ({"search_turns": 2.5}, "whole number"),
        ({"stop_m": -1}, "0 or more"),
        ({"stop_m": float("nan")}, "finite"),
        ([], "must be an object"),
    ):
        with pytest.raises(ValueError, match=message):
            ControllerSettings.from_record(bad)


def test_modular_metadata_problems_name_the_field():
    good = {"columns": 12, "hfov_deg": 120.0, "sector_turns": [-3, 0, 3], "free_limit": 8,
            "kinds": ["tank"], "colours": ["red"], "controller": {}}  # fmt: skip
    assert modular_problem(good) is None
    assert "columns" in modular_problem({k: v for k, v in good.items() if k != "columns"})
    assert "sector_turns" in modular_problem({**good, "sector_turns": [-3, 3]})
    assert "unknown key" in modular_problem({**good, "controller": {"x": 1}})


def test_a_forward_that_did_not_move_counts_as_blocked():
    """The same outputs again right after a FORWARD: the robot did not move, so the way is
    blocked whatever the network says: a close goal is a stop, a far one a side-step."""
    c = controller()
    same = seen(6, distance=1.2)
    assert c.decide(same)[0] is Action.FORWARD
    assert c.decide(same)[0] is Action.STOP  # within near_m, and the step did not move
    c = controller()
    far = seen(6, distance=4.0)
    assert c.decide(far)[0] is Action.FORWARD
    assert c.decide(far)[0] is not Action.FORWARD
    # a turn in between: a repeated frame after a turn is no sign of a collision
    c = controller()
    c.decide(seen(1))
    assert c.decide(seen(6, distance=4.0))[0] is Action.FORWARD


def test_a_lost_goal_once_faced_is_searched_for_steadily():
    """Lost on the right, the controller turns right to where it was; once it faces that
    bearing without seeing it, it searches on in one direction (no turning back and forth)."""
    c = controller()
    c.decide(seen(7, distance=4.0))  # about -16 degrees: turns right
    actions = [c.decide(seen(None))[0] for _ in range(12)]
    assert Action.LEFT_ROTATE not in actions and actions[0] is Action.RIGHT_ROTATE
    assert actions[-8:] == [Action.RIGHT_ROTATE] * 8
