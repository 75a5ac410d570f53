"""Hand-computed checks of the loop (§2), judging (§3) and NE (§5) rules, one rule a test."""

from __future__ import annotations

import itertools
from fractions import Fraction

import pytest
from protocol_cases import DEFAULT, F, L, R, S, W, labels

from agrivln.data import t_stop_ms
from agrivln.protocol import PRESETS, ProtocolConfig, judge_answer
from agrivln.protocol._rules import forward_overlap_ms, navigation_error_m, scan_times_ms

A2A = ProtocolConfig()
TARA = ProtocolConfig.preset("a2a-tara")


def test_constants_have_the_spec_defaults():
    c = ProtocolConfig()
    assert (c.step_ms, c.first_scan_ms, c.window_ms, c.min_correct_fraction) == (
        200,
        2000,
        4000,
        0.5,
    )
    assert (c.deviation_backoff_ms, c.extra_after_stop_ms, c.stop_answers_to_end) == (2000, 400, 3)
    assert (c.walking_speed_mps, c.success_distance_m, c.name) == (1.3, 2.0, "a2a")


def test_presets_differ_only_in_scan_start_and_loop_rule():
    a, t = PRESETS["a2a"].to_dict(), PRESETS["a2a-tara"].to_dict()
    diff = {k for k in a if a[k] != t[k]}
    assert diff == {"name", "first_scan_ms", "loop_rule"}
    assert t["first_scan_ms"] == 4000


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(ValueError, match="a2a-tara"):
        ProtocolConfig.preset("a2b")


def test_t_stop_is_start_of_first_stop():
    assert t_stop_ms(DEFAULT) == 6000
    assert t_stop_ms(labels((F, 0, 1), (S, 1, 2), (F, 2, 3), (S, 3, 4))) == 1000
    with pytest.raises(ValueError, match="no \\[STOP\\]"):
        t_stop_ms(labels((F, 0, 1)))


@pytest.mark.parametrize(
    ("t_stop_s", "last_a2a_s", "last_tara_s"),
    [
        (6.0, 6.8, 6.8),  # floor(t) < 6.4 -> t <= 6.8 ; floor(t) < 7
        (6.5, 6.8, 6.8),  # floor(t) < 6.9
        (6.6, 6.8, 6.8),  # floor(t) < 7.0 -> floor(t) <= 6
        (6.7, 7.8, 6.8),  # floor(t) < 7.1 -> floor(t) <= 7 ; tara still floor(t) < 7
        (0.0, 0.8, 0.8),
    ],
)
def test_loop_length(t_stop_s, last_a2a_s, last_tara_s):
    t_stop = round(t_stop_s * 1000)
    a2a_times = A2A.decision_times_ms(t_stop)
    tara_times = TARA.decision_times_ms(t_stop)
    assert a2a_times[0] == 0 and a2a_times[-1] == round(last_a2a_s * 1000)
    assert tara_times[-1] == round(last_tara_s * 1000)
    assert all(b - a == 200 for a, b in itertools.pairwise(a2a_times))
    assert not A2A.loop_continues(a2a_times[-1] + 200, t_stop)


def test_judging_plain_interval_is_start_inclusive_end_exclusive():
    assert judge_answer(DEFAULT, 0, F)
    assert judge_answer(DEFAULT, 2800, F)
    assert not judge_answer(DEFAULT, 3000, F)  # t = 3.0 belongs to LEFT 3-4
    assert judge_answer(DEFAULT, 3000, L)
    assert judge_answer(DEFAULT, 6000, S)
    assert not judge_answer(DEFAULT, 6000, F)


def test_missing_answer_is_wrong():
    assert not judge_answer(DEFAULT, 1000, None)


def test_time_no_interval_covers_is_wrong():
    assert not judge_answer(DEFAULT, 7000, S)  # labels end at 7.0 (exclusive)
    assert not judge_answer(DEFAULT, 7200, S)


WAITY = labels((F, 0, 2), (W, 2, 3), (L, 3, 4), (S, 4, 5))


@pytest.mark.parametrize(
    ("action", "correct"), [(F, True), (L, True), (R, False), (S, False), (None, False)]
)
def test_wait_accepts_neighbours_and_rejects_missing(action, correct):
    assert judge_answer(WAITY, 2400, action) is correct


FIRST_WAIT = labels((W, 0, 1), (F, 1, 3), (S, 3, 4))


@pytest.mark.parametrize(("action", "correct"), [(None, True), (F, True), (L, False), (S, False)])
def test_first_interval_wait_oddity(action, correct):
    # §9: a missing answer inside a first-interval WAIT counts as correct.
    assert judge_answer(FIRST_WAIT, 400, action) is correct


@pytest.mark.parametrize(("action", "correct"), [(F, True), (S, False), (L, False)])
def test_a_wait_as_the_last_interval_has_only_its_neighbour_before(action, correct):
    """No interval after a final WAIT: only the action before it is correct there."""
    assert judge_answer(labels((F, 0, 1), (W, 1, 2)), 1400, action) is correct


@pytest.mark.parametrize(("action", "correct"), [(S, True), (F, True), (R, False)])
def test_a_wait_just_before_the_last_interval_sees_it(action, correct):
    """A WAIT second to last accepts the last interval's action as its neighbour after."""
    assert judge_answer(labels((F, 0, 1), (W, 1, 2), (S, 2, 3)), 1400, action) is correct


def test_scan_times_run_from_first_scan_to_t_stop_inclusive():
    assert list(scan_times_ms(6000, A2A)) == list(range(2000, 6001, 200))
    # A T_stop one millisecond short of a step ends the scan a whole step earlier.
    assert list(scan_times_ms(2199, A2A)) == [2000]
    assert list(scan_times_ms(2200, A2A)) == [2000, 2200]
    assert list(scan_times_ms(6300, A2A))[-1] == 6200
    assert list(scan_times_ms(1800, A2A)) == []
    assert list(scan_times_ms(6000, TARA))[0] == 4000


def test_forward_overlap():
    assert forward_overlap_ms(DEFAULT, 0, 6000) == 5000
    assert forward_overlap_ms(DEFAULT, 2000, 6000) == 3000
    assert forward_overlap_ms(DEFAULT, 3500, 6000) == 2000


def test_ne_scales_forward_time_left_by_length():
    assert float(navigation_error_m(DEFAULT, 2000, 7.0, A2A)) == pytest.approx(4.2)
    # Any positive length scales, a path shorter than a metre too (3/5 of 0.5 m).
    assert navigation_error_m(DEFAULT, 2000, 0.5, A2A) == Fraction(3, 10)


@pytest.mark.parametrize("length", [0.0, -3.0, None])
def test_ne_without_positive_length_uses_walking_speed(length):
    assert float(navigation_error_m(DEFAULT, 2000, length, A2A)) == pytest.approx(3 * 1.3)


def test_ne_is_zero_when_expert_never_walks():
    no_walk = labels((L, 0, 3), (S, 3, 4))
    assert navigation_error_m(no_walk, 2000, 5.0, A2A) == 0


def test_the_deviation_bound_is_the_fraction_the_decimal_says_not_the_float():
    """With ``min_correct_fraction`` 0.28 and 25 answers in the window, 7 correct are
    exactly 28 %: no deviation. The binary float says 0.28 x 25 = 7.000000000000001, and a
    comparison in floats would call 7 correct answers too few."""
    from agrivln.actions import Action
    from agrivln.protocol._rules import scan_at

    assert 0.28 * 25 > 7  # the float's product, past the exact bound
    config = ProtocolConfig(min_correct_fraction=0.28, window_ms=4800)
    times = list(range(0, 5000, 200))
    actions = [Action.FORWARD] * len(times)
    assert len(times) == 25
    for n_correct, deviation in ((7, False), (6, True), (8, False)):
        correct = [i < n_correct for i in range(len(times))]
        found = scan_at(4800, times, actions, correct, config)
        assert (found is not None and found.outcome == "deviation") is deviation, n_correct
        if deviation:
            assert found is not None
            assert found.stop_time_ms == 4800 - config.deviation_backoff_ms
