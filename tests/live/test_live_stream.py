"""The steady command stream, as a robot's receiver sees it: HTTP servers run by the test log
every request with its arrival time, and the figures are measured from that log.

- at the default 10 a second, no gap over 250 ms between two commands while the loop runs;
- a refused stop is sent again within 300 ms, and stops keep coming until one is accepted;
- a motion expires a budget after its frame's capture: no [FORWARD] is sent after its
  ``expires_unix_time_s`` (it arrives at most one delivery later), none at all from a model
  slower than the budget, and a budget stop never comes before the expiry of the command it
  replaces;
- a policy whose network outputs NaN never moves the robot;
- ``--command-hz 0`` sends only on change, and retries a refused send every 0.1 s.
"""

from __future__ import annotations

import itertools
import json
import math

import pytest
from live_kit import (
    CommandServer,
    TimedModel,
    distinct,
    gaps_s,
    refuse_first_budget_stop,
    step_reply,
    write_video,
)

from agrivln.agents import make_agent
from agrivln.live import LiveOptions, run_live

SMALL = "160x90"


def _run(tmp_path, server, model, *, seconds=3.0, budget_ms=400, **options):
    video = write_video(tmp_path / "cam.mp4", frames=int(10 * (seconds + 3)), fps=10.0)
    return run_live(
        LiveOptions(
            source=str(video),
            method="vlm",
            sink=server.url,
            record=tmp_path / "rec",
            instruction="walk ahead",
            max_seconds=seconds,
            budget_ms=budget_ms,
            frame_size=SMALL,
            handle_signals=False,
            **options,
        ),
        agent=make_agent("vlm", vlm=model),
    )


def test_a_model_near_the_budget_gets_a_steady_stream_with_expiring_motion(tmp_path):
    """A model whose answers take from 50 to 600 ms against a 400 ms budget, and a receiver
    that refuses the first budget stop: the receiver hears a command at least every 250 ms,
    the refused stop comes again within 300 ms (a stop, until one is accepted), no [FORWARD]
    arrives after its expiry, every budget stop comes at or after the expiry of the motion it
    replaces, and the late answers are recorded and never sent."""
    delays = [0.05, 0.6, 0.2, 0.6, 0.05, 0.35, 0.6, 0.05, 0.3, 0.6] * 3
    policy, refused = refuse_first_budget_stop()
    with CommandServer(policy) as server:
        _run(tmp_path, server, TimedModel([step_reply("[FORWARD]")], delays_s=delays))
    log = server.log
    # A steady stream: measured at the receiver, from the start stop to the end stop.
    end = next(i for i, a in enumerate(log) if a.command["cause"] == "end")
    gaps = gaps_s([a.monotonic_s for a in log[: end + 1]])
    assert max(gaps) <= 0.25, f"longest gap {max(gaps) * 1000:.0f} ms"
    # The refused stop: another stop within 300 ms, the same stop again until one is
    # accepted (or a fresher decision replaces it).
    assert refused, "no budget stop was sent: the model never ran past the budget"
    i = refused[0]
    assert log[i + 1].monotonic_s - log[i].monotonic_s <= 0.3
    assert log[i + 1].command["stop"]
    j = i + 1
    while log[j].command["seq"] == log[i].command["seq"] and log[j].outcome != "ok":
        j += 1
    assert log[j].command["seq"] > log[i].command["seq"] or log[j].outcome == "ok"
    # Motion expires with its evidence: sent before its expiry, so it arrives at most one
    # delivery (a few milliseconds here; 100 ms allowed on a busy machine) after it.
    forwards = [a for a in log if a.command["action"] == "[FORWARD]"]
    assert forwards
    late = [a.unix_s - a.command["expires_unix_time_s"] for a in forwards]
    assert max(late) < 0.1, f"a [FORWARD] arrived {max(late) * 1000:.0f} ms after its expiry"
    recorded = [json.loads(x) for x in (tmp_path / "rec" / "commands.jsonl").open()]
    # What got through is the issued stream in order, less motions that expired or were
    # superseded before they could go (a stop is never lost: the final one got through).
    accepted = [c["seq"] for c in distinct([a.command for a in log if a.outcome == "ok"])]
    assert accepted == sorted(accepted) and set(accepted) <= {c["seq"] for c in recorded}
    assert accepted[-1] == recorded[-1]["seq"] and recorded[-1]["cause"] == "end"
    for stop in (c for c in recorded if c["cause"] == "budget"):
        before = [c for c in recorded if c["seq"] < stop["seq"] and c["cause"] == "decision"]
        if before:
            assert stop["time_s"] >= before[-1]["expires_s"]
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    assert any(s["status"] == "late" for s in steps)
    assert all(s["action"] is None and s.get("command_seq") is None for s in steps
               if s["status"] == "late")  # fmt: skip


def test_a_model_slower_than_the_budget_never_gets_a_forward_to_the_robot(tmp_path):
    """Every answer takes longer than the budget: the receiver gets stops only, all the time."""
    with CommandServer() as server:
        summary = _run(
            tmp_path,
            server,
            TimedModel([step_reply("[FORWARD]")], delays_s=[0.45]),
            seconds=2.5,
            budget_ms=300,
        )
    assert summary.answered == 0 and summary.steps >= 5
    assert server.log and all(a.command["stop"] for a in server.log)
    assert max(gaps_s([a.monotonic_s for a in server.log])) <= 0.25


def test_a_nan_policy_never_moves_the_robot(tmp_path):
    """A compact checkpoint whose network outputs NaN drives the world robot: every step is
    no answer (a stop, recorded with the reason), every command is a stop, the robot stays at
    its start."""
    from broken_policy import fixed_logits_checkpoint

    nan = fixed_logits_checkpoint(tmp_path / "ckpt", [math.nan] * 4)
    with CommandServer() as server:
        summary = run_live(
            LiveOptions(
                source="world:farm",
                method="compact",
                sink=server.url,
                record=tmp_path / "rec",
                max_seconds=2.0,
                frame_size=SMALL,
                handle_signals=False,
                agent_options={"checkpoint": str(nan)},
            )
        )
    assert summary.steps >= 3 and server.log
    assert all(a.command["stop"] for a in server.log)
    steps = json.loads((tmp_path / "rec" / "episodes" / "farm_1.json").read_text())["steps"]
    answered = [s for s in steps if s["status"] == "unreadable"]
    assert answered and all(s["action"] is None for s in steps)
    assert all("not finite" in s["notes"][0] for s in answered)
    assert summary.closed_loop["path_length_m"] == 0


def test_command_hz_0_sends_only_on_change_and_retries_a_refused_send(tmp_path):
    """With --command-hz 0 each command goes out once when it is accepted; a refused one is
    tried again 0.1 s later (or replaced by a newer command), never left unsent."""
    replies = [step_reply(a) for a in ("[FORWARD]", "[LEFT ROTATE]")] * 20
    with CommandServer(lambda i, c: "refuse" if i % 3 == 0 else "ok") as server:
        _run(tmp_path, server, TimedModel(replies, delays_s=[0.15]), seconds=2.0, command_hz=0)
    log = server.log
    assert sum(a.outcome == "refuse" for a in log) >= 3
    for a, b in itertools.pairwise(log):
        if a.outcome == "refuse":
            assert b.monotonic_s - a.monotonic_s <= 0.3  # tried again, or a newer one
            if b.command["seq"] == a.command["seq"]:
                assert b.monotonic_s - a.monotonic_s >= 0.08  # a retry, after RETRY_S
        else:
            assert b.command["seq"] > a.command["seq"]  # an accepted one is not repeated
    recorded = [json.loads(x) for x in (tmp_path / "rec" / "commands.jsonl").open()]
    assert log[-1].command["seq"] == recorded[-1]["seq"] and log[-1].outcome == "ok"


@pytest.mark.parametrize(
    ("policy", "why"),
    [
        (lambda i, c: "refuse", "delivered none of its"),
        (lambda i, c: "drop" if i % 2 else "ok", "failed"),
    ],
)
def test_a_sink_that_cannot_command_the_robot_fails_the_run(tmp_path, policy, why):
    """A receiver that refuses everything, or hangs up on every other command: the run
    reports, in a sentence, that the robot could not be commanded."""
    with CommandServer(policy) as server:  # the final stop retried for 0.5 s, not 5
        summary = _run(
            tmp_path, server, TimedModel([step_reply("[FORWARD]")]), seconds=1.5, final_stop_s=0.5
        )
    assert len(summary.command_failures) == 1
    assert why in summary.command_failures[0] and server.url in summary.command_failures[0]
    record = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert record["command_failures"] == summary.command_failures
    assert record["sinks"][0]["failed"] > 0


def test_a_decision_fed_while_its_deadline_passes_is_not_followed_by_a_budget_stop():
    """The race of a fresh command and the budget stop: the decision thread holds the command
    lock while the old deadline passes, then feeds the watchdog with fresh evidence. The
    watchdog, which decides under the same lock, sends no stop for the old deadline; with a
    private lock it would have (the stop going out right after the fresh command)."""
    import threading
    import time

    from agrivln.live import Watchdog

    lock = threading.RLock()
    stops = []
    watchdog = Watchdog(0.05, stops.append, time.monotonic(), lock=lock)
    watchdog.start()
    try:
        with lock:
            time.sleep(0.2)  # the old deadline passes while the decision is being issued
            watchdog.fed()  # fresh evidence, in the same locked moment as its command
        time.sleep(0.02)
        assert stops == []
        time.sleep(0.1)  # the fresh evidence runs out in turn
        assert [s.cause for s in stops] == ["budget"]
    finally:
        watchdog.close()
