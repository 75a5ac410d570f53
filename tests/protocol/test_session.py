"""The online replay session: loop length (§2), third STOP, early termination (§8)."""

from __future__ import annotations

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from protocol_cases import DEFAULT, F, L, R, S, W, episode, expert, labels

from agrivln.actions import AGENT_ACTIONS
from agrivln.data import Episode
from agrivln.protocol import (
    ProtocolConfig,
    ReplaySession,
    SessionFinishedError,
    StateRecord,
    score_episode,
)

TARA = ProtocolConfig.preset("a2a-tara")


def drive(session: ReplaySession, policy, states=None) -> ReplaySession:
    """Run the session to its end; ``policy(step, time_ms)`` gives the action."""
    while not session.finished:
        t = session.peek_time_ms
        session.submit(
            policy(session.steps_taken, t), states(session.steps_taken) if states else None
        )
    return session


def test_full_loop_asks_every_time_of_section_two():
    s = drive(ReplaySession(episode(DEFAULT), early_stop=False), lambda i, t: F)
    assert (
        [a.time_ms for a in s.answers]
        == ProtocolConfig().decision_times_ms(6000)
        == list(range(0, 6801, 200))
    )


def test_third_stop_ends_the_loop_even_when_not_consecutive():
    stops_at = {0, 2, 5}
    s = drive(
        ReplaySession(episode(DEFAULT), early_stop=False),
        lambda i, t: S if i in stops_at else F,
    )
    assert s.steps_taken == 6
    with pytest.raises(SessionFinishedError):
        s.submit(F)


def test_early_stop_after_settled_stop():
    ans = {a.time_ms: a.action for a in expert(DEFAULT, 6.8)}
    full = drive(ReplaySession(episode(DEFAULT), early_stop=False), lambda i, t: ans[t])
    early = drive(ReplaySession(episode(DEFAULT)), lambda i, t: ans[t])
    assert early.steps_taken == 31 < full.steps_taken  # stops right after the answer at 6.0
    assert early.score().to_record() == full.score().to_record()


def test_early_stop_after_deviation():
    early = drive(ReplaySession(episode(DEFAULT)), lambda i, t: R)
    assert early.steps_taken == 11  # the deviation found at c = 2.0 settles everything
    assert early.score().outcome == "deviation"


def test_no_step_needed_when_t_stop_before_first_scan():
    short = episode(labels((F, 0, 1.8), (S, 1.8, 3)))
    s = ReplaySession(short, subtask_count=2)
    assert s.finished and s.steps_taken == 0
    score = s.score()
    assert (score.outcome, score.isr_done, score.isr_total) == ("no_stop", 1, 2)


def test_state_records_carry_time_plus_one_step_and_start_pending():
    s = ReplaySession(episode(DEFAULT))
    s.submit(F, ["doing", "pending"])
    s.submit(F, ["done", "doing"])
    assert s.state_records == [
        StateRecord(0, ("pending", "pending")),
        StateRecord(200, ("doing", "pending")),
        StateRecord(400, ("done", "doing")),
    ]
    assert s.subtask_count == 2


def test_wait_is_not_an_agent_answer():
    with pytest.raises(ValueError, match="not an agent action"):
        ReplaySession(episode(DEFAULT)).submit(W)


def test_observation_needs_frames():
    with pytest.raises(ValueError, match="no frames"):
        ReplaySession(episode(DEFAULT)).observation()


def test_observation_reads_the_frame_of_the_step(episode_factory):
    from agrivln.data import load_episode

    ep = load_episode(episode_factory("farm_3"))
    s = ReplaySession(ep)
    obs = s.observation()
    assert (obs.episode_id, obs.time_ms, obs.step) == ("farm_3", 0, 0)
    assert obs.image_jpeg[:2] == b"\xff\xd8"
    s.submit(F)
    assert s.observation().time_ms == 200


# ---- property: early termination never changes a score (§8) --------------------------

ACTIONS = [*AGENT_ACTIONS, None]


@st.composite
def label_lists(draw):
    """Touching intervals on a 0.1 s grid, ending with STOP (sometimes WAIT, sometimes a later
    interval after the STOP)."""
    n = draw(st.integers(1, 6))
    t = 0
    out = []
    for i in range(n):
        action = draw(st.sampled_from([F, F, L, R, W] if i else [F, L, R, W]))
        dur = draw(st.integers(1, 40)) * 100
        out.append((action, t, t + dur))
        t += dur
    stop_dur = draw(st.integers(2, 15)) * 100
    out.append((S, t, t + stop_dur))
    if draw(st.booleans()):
        out.append((F, t + stop_dur, t + stop_dur + 500))
    return labels(*[(a, s / 1000, e / 1000) for a, s, e in out])


@st.composite
def cases(draw):
    lab = draw(label_lists())
    n_times = len(ProtocolConfig().decision_times_ms(lab[-1].end_ms + 2000))
    acts = draw(st.lists(st.sampled_from(ACTIONS), min_size=n_times, max_size=n_times))
    states = draw(st.lists(st.sampled_from(["pending", "doing", "done"]), min_size=3, max_size=3))
    length = draw(st.sampled_from([None, 0.0, -1.0, 0.5, 4.0, 7.3, 25.0]))
    config = draw(st.sampled_from([ProtocolConfig(), TARA]))
    # A policy that mostly follows the expert, to reach stops and deviations alike.
    follow = draw(st.floats(0, 1))
    return lab, acts, states, length, config, follow


@settings(max_examples=300, deadline=None)
@given(cases())
def test_early_termination_scores_exactly_as_the_full_loop(case):
    lab, acts, states, length, config, follow = case
    ep = Episode(id="garden_1", scene="garden", instruction="x", labels=lab, length_m=length)
    expert_answers = {a.time_ms: a.action for a in expert(lab, lab[-1].end_ms / 1000 + 2)}

    def policy(i, t):
        if (i * 7919 % 100) / 100 < follow and expert_answers.get(t) is not None:
            return expert_answers[t]
        return acts[i]

    def state_of(i):
        k = min(i // 4, 3)
        return tuple(states[:k]) + ("pending",) * (3 - k)

    full = drive(ReplaySession(ep, config, early_stop=False, subtask_count=3), policy, state_of)
    early = drive(ReplaySession(ep, config, subtask_count=3), policy, state_of)
    assert early.steps_taken <= full.steps_taken
    event(f"{full.score().outcome}, early {'<' if early.steps_taken < full.steps_taken else '='}")
    assert early.score().to_record() == full.score().to_record()
    # and the full loop's session score is the pure scoring of its answers
    direct = score_episode(lab, length, full.answers, full.state_records, 3, config)
    assert full.score() == direct


class _Frames:
    """Frames in memory; ``ready``: the times whose frame can be had at once."""

    def __init__(self, ready: set[int]) -> None:
        self.ready = ready

    def jpeg(self, time_ms: int) -> bytes:
        return f"frame {time_ms}".encode()

    def jpeg_cached(self, time_ms: int) -> bytes | None:
        return self.jpeg(time_ms) if time_ms in self.ready else None

    def has(self, time_ms: int) -> bool:
        return True


def test_an_observation_at_once_is_the_observation_or_nothing():
    """``observation_now`` is ``observation`` when the frame is there at once, ``None`` when
    it is not (the runner then reads it in a thread), and ``None`` where ``observation``
    raises (a finished session, an episode without frames), so that one says why."""
    import dataclasses

    frames = _Frames({0, 400})
    ep = dataclasses.replace(episode(DEFAULT), frames=frames)
    s = ReplaySession(ep)
    assert s.observation_now() == s.observation()
    s.submit(F)
    assert s.observation_now() is None and s.observation().time_ms == 200
    s.submit(F)
    assert s.observation_now() == s.observation() and s.observation().image_jpeg == b"frame 400"
    drive(s, lambda i, t: S)
    assert s.finished and s.observation_now() is None
    with pytest.raises(SessionFinishedError):
        s.observation()
    bare = ReplaySession(episode(DEFAULT))
    assert bare.observation_now() is None
    with pytest.raises(ValueError, match="no frames"):
        bare.observation()


def test_a_session_settled_from_the_start_still_shows_frame_0():
    """T_stop before the first scan time settles the outcome before any answer, yet the
    agent's start still gets the frame at 0.0 s (and only that one)."""
    import dataclasses

    short = dataclasses.replace(episode(labels((F, 0, 1.8), (S, 1.8, 3))), frames=_Frames({0}))
    s = ReplaySession(short)
    assert s.finished and s.steps_taken == 0
    obs = s.observation()
    assert (obs.time_ms, obs.step, obs.image_jpeg) == (0, 0, b"frame 0")
    assert s.observation_now() == obs


def test_a_second_begin_keeps_the_one_record_at_0_and_its_n():
    """``begin`` makes the all-pending record at 0.0 once: called again, or after N came
    with the session, it neither adds a record nor changes N."""
    s = ReplaySession(episode(DEFAULT))
    s.begin(2)
    s.begin(3)
    assert s.state_records == [StateRecord(0, ("pending", "pending"))]
    assert s.subtask_count == 2
    known = ReplaySession(episode(DEFAULT), subtask_count=2)
    known.begin(2)
    assert known.state_records == [StateRecord(0, ("pending", "pending"))]
    known.begin(None)
    assert known.subtask_count == 2
