"""The live loop off its happy path: a watchdog started late, a stop of a second cause while
the robot is already stopped, a receiver that refuses a command and then recovers, and the
subtask states' times in the record. Each test reads what a robot or a user sees: the
commands a receiver gets, the run's files."""

from __future__ import annotations

import json
import time

from live_kit import (
    CommandServer,
    TimedModel,
    distinct,
    read_jsonl,
    step_reply,
    video_options,
    write_video,
)

from agrivln.agents import make_agent
from agrivln.live import Watchdog, WatchdogStop, run_live

STL = (
    "<thought>Two pieces.</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk ahead", "start_condition": "always", "end_condition": "Near the marker"},'
    '{"step": 2, "subtask": "Stop at the marker", "start_condition": "Near the marker", "end_condition": "At the marker"}'
    "]</subtask_list>"
)
STL_S = 1.0
"""How long the slow Subtask List takes (s): longer than the 0.4 s budget."""


def _state_reply(action: str, state: str) -> str:
    return f"<thought>ok</thought><action>{action}</action><state>{state}</state>"


# ------------------------------------------------------------------ the watchdog started late
def test_a_watchdog_started_late_counts_its_budget_from_start():
    """Built, then started 0.3 s later with a 0.2 s budget: no stop at start (the time before
    start() is not a decision's delay), and the one budget stop comes a budget after start().
    The stop's own times say so, however late this thread or the watchdog's ran."""
    stops: list[WatchdogStop] = []
    origin = time.monotonic()
    watchdog = Watchdog(0.2, stops.append, origin)
    time.sleep(0.3)
    started = time.monotonic()
    watchdog.start()
    try:
        deadline = time.monotonic() + 60.0
        while not stops and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        watchdog.close()
    (stop,) = stops
    assert stop.cause == "budget"
    assert stop.time_s >= started - origin + 0.2 - 0.005
    assert stop.since_decision_s >= 0.2 - 0.005


def test_a_slow_subtask_list_sends_no_budget_stop_and_states_are_stamped_after_each_step(tmp_path):
    """AgriVLN's Subtask List takes 1 s, longer than the 0.4 s budget, before the loop's first
    step (the budget is between decisions, not for the start): the robot gets no budget stop
    for that second. Every budget stop in the record counts from the start or from a later
    decision, never from before the Subtask List was asked (a stop's ``time_s`` minus its
    ``since_decision_s`` is when the watchdog was last armed).

    The record's subtask states are those after each step, at the step's time plus one step
    (spec: a state record at t is made after the step at t - 0.2 s), as in a replay run:
    predict.json's state of a step is what that step's reply made of it.

    Nothing here depends on how fast the machine is: which steps were answered in time, and
    whether a loaded machine let a budget run out between two decisions, are read from the
    record, and each claim is checked on the steps that were."""
    llm = TimedModel([STL], delays_s=[STL_S])
    replies = [
        _state_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing"),
        _state_reply("[FORWARD]", "Subtask NO.1 changes from doing to done"),
        _state_reply("[FORWARD]", "Subtask NO.2 changes from pending to doing"),
        _state_reply("[FORWARD]", "Subtask NO.2 keeps state of doing"),
    ]
    vlm = TimedModel(replies, delays_s=[0.15, 0.0])
    run_live(
        video_options(tmp_path, method="agrivln", budget_ms=400, max_seconds=2.0),
        agent=make_agent("agrivln", llm=llm, vlm=vlm),
    )
    sent = read_jsonl(tmp_path / "out.jsonl")
    causes = [c["cause"] for c in sent]
    assert causes[0] == "start" and causes[-1] == "end" and "decision" in causes, causes
    record = json.loads((tmp_path / "rec" / "live.json").read_text())
    for stop in record["watchdog_stops"]:
        armed_s = stop["time_s"] - stop["since_decision_s"]
        assert armed_s >= STL_S - 0.001, (
            f"a {stop['cause']} stop counted from {armed_s:.3f} s, before the Subtask List "
            f"({STL_S} s) was over: {record['watchdog_stops']}"
        )
    # The robot got a budget stop only if the record shows one (each is counted above).
    budget_sent = {c["seq"] for c in sent if c["cause"] == "budget"}  # repeated at each tick
    assert len(budget_sent) == sum(1 for s in record["watchdog_stops"] if s["cause"] == "budget")

    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    answered = [s for s in steps if s["status"] == "answered"]
    assert len(answered) >= 2, [s["status"] for s in steps]
    # The replies' states, in the order the decisions were made (a step answered too late to
    # be sent still moved the list on: a later step's states may skip one).
    order = ["doing, pending", "done, pending", "done, doing"]
    shown = [", ".join(s["subtask_states"]) for s in answered]
    assert all(state in order for state in shown), shown
    assert [order.index(state) for state in shown] == sorted(order.index(s) for s in shown)
    if answered[0]["step"] == 0:
        assert shown[0] == "doing, pending"  # the first decision: NO.1 starts
    official = tmp_path / "rec" / "official" / "live_1"
    log = json.loads((official / "log.json").read_text())
    tenths = [round((s["time_ms"] + 200) / 100) for s in answered]
    assert [e["time"] for e in log] == ["0'0"] + [f"{t // 10}'{t % 10}" for t in tenths]
    predict = json.loads((official / "predict.json").read_text())
    assert len(predict) == len(steps)
    by_step = {s["step"]: state for s, state in zip(answered, shown, strict=True)}
    assert [p["state"] for p in predict] == [by_step.get(s["step"], "") for s in steps]


# ------------------------------------------------------------------ a second cause while tripped
def test_a_stop_of_another_cause_goes_out_while_the_watchdog_is_tripped():
    """Tripped by the budget, the watchdog still sends a stop for a model error (and again for
    a stale source): each cause is its own stop; only the same cause again is held back."""
    stops: list[WatchdogStop] = []
    watchdog = Watchdog(0.05, stops.append, time.monotonic())
    watchdog.start()
    try:
        deadline = time.monotonic() + 5.0
        while not stops and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [s.cause for s in stops] == ["budget"]
        assert watchdog.trip("model_error", "model call 1 failed") is True
        assert watchdog.trip("model_error", "again") is False  # the same cause: held back
        assert watchdog.trip("source", "newest frame 900 ms old") is True
    finally:
        watchdog.close()
    assert [s.cause for s in stops] == ["budget", "model_error", "source"]
    assert stops[1].detail == "model call 1 failed"


def test_a_model_error_after_a_budget_stop_is_sent_and_recorded(tmp_path):
    """A model call that takes 0.9 s (budget 0.4 s) and then fails: the robot gets the budget
    stop, then a model_error stop naming the error, and both are in the run's record."""
    model = TimedModel([step_reply("[FORWARD]")], delays_s=[0.0, 0.9, 0.0], errors={1})
    run_live(
        video_options(tmp_path, budget_ms=400, max_seconds=2.0),
        agent=make_agent("vlm", vlm=model),
    )
    sent = read_jsonl(tmp_path / "out.jsonl")
    causes = [c["cause"] for c in sent]
    assert "budget" in causes and "model_error" in causes, causes
    assert causes.index("budget") < causes.index("model_error")
    error_stop = sent[causes.index("model_error")]
    assert error_stop["stop"] and "model call 1 failed" in error_stop["detail"]
    record = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert [s["cause"] for s in record["watchdog_stops"]][:2] == ["budget", "model_error"]


# ------------------------------------------------------------------ a receiver that recovers
def test_after_a_refused_delivery_later_commands_reach_the_robot(tmp_path):
    """The robot's controller answers HTTP 503 to the first command (the start stop) and
    accepts the rest: the sink connects again, and the decisions and the end stop arrive."""
    with CommandServer(refuse=1) as server:
        replies = [step_reply("[FORWARD]"), step_reply("[LEFT ROTATE]")]
        run_live(
            video_options(tmp_path, sink=server.url, max_seconds=1.2),
            agent=make_agent("vlm", vlm=TimedModel(replies)),
        )
        refused, received = list(server.refused), distinct(list(server.received))
    assert [c["cause"] for c in refused] == ["start"]
    decisions = [c["action"] for c in received if c["cause"] == "decision"]
    assert decisions[:2] == ["[FORWARD]", "[LEFT ROTATE]"]
    assert received[-1]["cause"] == "end" and received[-1]["stop"]


# ------------------------------------------------------------------ motion expires with its frame
def test_no_decision_is_sent_on_a_frame_older_than_the_budget(tmp_path):
    """A 2 fps camera (frames up to 0.5 s old at a step) and a model that takes 0.38 s and
    0.05 s in turn, budget 0.4 s: a decision whose frame was captured more than the budget
    before it was made is not sent (the step is late), although the model took less than the
    budget. Every decision the robot got was made on a frame at most a budget old."""
    video = write_video(tmp_path / "slow.mp4", frames=8, fps=2.0)  # not video_options' cam.mp4
    model = TimedModel([step_reply("[FORWARD]")], delays_s=[0.38, 0.05] * 20)
    run_live(
        video_options(tmp_path, source=str(video), budget_ms=400, max_seconds=3.0),
        agent=make_agent("vlm", vlm=model),
    )
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    late = [s for s in steps if s["status"] == "late"]
    sent = [s for s in steps if s["status"] == "answered"]
    assert late, [s["status"] for s in steps]  # the case arose
    for s in late:
        assert s["latency"]["frame_age_s"] + s["latency"]["model_s"] > 0.4 - 0.001
    for s in sent:
        assert s["latency"]["frame_age_s"] + s["latency"]["model_s"] <= 0.4 + 0.001  # rounding
    # The sink repeats the current command at --command-hz: each decision is one seq.
    decided = {c["seq"] for c in read_jsonl(tmp_path / "out.jsonl") if c["cause"] == "decision"}
    assert decided == {s["command_seq"] for s in sent}


def test_an_unreadable_answer_stops_the_robot_and_counts_as_answered(tmp_path):
    """Every other reply is garbage: each of those steps is `unreadable` and sends a stop with
    that cause (no motion on an answer that could not be read); the summary counts them among
    the answered steps (the agent did answer in time), beside the readable ones."""
    replies = [step_reply("[FORWARD]"), "I am not sure what to do here."] * 10
    summary = run_live(
        video_options(tmp_path, max_seconds=1.6), agent=make_agent("vlm", vlm=TimedModel(replies))
    )
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    unreadable = [s for s in steps if s["status"] == "unreadable"]
    readable = [s for s in steps if s["status"] == "answered"]
    assert unreadable and readable
    assert all(s["action"] is None for s in unreadable)
    assert summary.answered == len(unreadable) + len(readable)
    sent = {c["seq"]: c for c in read_jsonl(tmp_path / "out.jsonl")}
    for s in unreadable:
        command = sent[s["command_seq"]]
        assert command["cause"] == "unreadable" and command["stop"]
    assert f"{summary.answered} answered" in summary.text()
