"""The live loop for real: the world as robot, a video file, sinks on 127.0.0.1, the watchdog."""

from __future__ import annotations

import itertools
import json
import math
from types import SimpleNamespace

import pytest
from live_kit import (
    CommandServer,
    TimedModel,
    WebSocketServer,
    distinct,
    read_jsonl,
    step_reply,
    write_video,
)

from agrivln.actions import Action
from agrivln.agents import make_agent
from agrivln.data import check_dataset
from agrivln.live import LiveOptions, _world, run_live
from agrivln.live._commands import Command
from agrivln.protocol import ProtocolConfig
from agrivln.world import plan_episode

SMALL = "160x90"


def _straight_start_seed(steps: int) -> int:
    """A farm seed whose expert walks straight ahead for ``steps`` steps from the start."""
    for seed in range(50):
        actions = plan_episode("farm", 1, seed).route.actions
        if all(a is Action.FORWARD for a in actions[:steps]):
            return seed
    raise AssertionError("no farm seed starts with a straight leg")


def test_a_world_robot_driven_into_an_obstacle_counts_one_collision_and_stays_put(monkeypatch):
    """world:'s robot driven FORWARD until it meets a solid or the area's edge: that is one
    collision (the count live.json's closed-loop metrics report), and it stays where it
    touched however many pose updates follow (each camera frame reads one), until a new
    command. A clock of the test's own, so the load cannot decide it."""
    clock = [1000.0]
    monkeypatch.setattr(_world, "time", SimpleNamespace(monotonic=lambda: clock[0]))
    robot = _world.WorldRobot("farm", 0, size=(32, 18), fps=0)
    robot.send(Command(0, 0.0, 0.0, Action.FORWARD, 1.3, 0.0, "decision"))
    poses = []
    for _ in range(200):  # 100 s at 1.3 m/s: far past any solid or edge of a scene
        clock[0] += 0.5
        poses.append(robot.pose)
    assert robot.collisions == 1
    assert poses[-1] == poses[-100]
    robot.send(Command(1, 0.0, 0.0, Action.LEFT_ROTATE, 0.0, 0.5, "decision"))
    clock[0] += 1.0
    assert robot.pose[:2] == poses[-1][:2] and robot.pose[2] != poses[-1][2]
    assert robot.collisions == 1


def test_world_source_moves_the_robot_as_commanded_and_the_record_passes_data_check(tmp_path):
    """With world:, the commands move the robot: the distance it walked equals the forward
    speed times the time FORWARD was commanded, a LEFT ROTATE turns it left by the turn rate
    times its time, and the record is an episode `agrivln data check` accepts (with the
    world's expert label) whose MCAP file holds every frame and command."""
    seed = _straight_start_seed(10)
    replies = [step_reply("[FORWARD]")] * 6 + [step_reply("[LEFT ROTATE]")] * 3
    replies += [step_reply("[STOP]")] * 3
    agent = make_agent("vlm", vlm=TimedModel(replies))
    record = tmp_path / "rec"
    out = tmp_path / "commands.jsonl"
    summary = run_live(
        LiveOptions(
            source=f"world:farm:{seed}",
            method="vlm",
            sink=f"jsonl:{out}",
            record=record,
            frame_size=SMALL,
            budget_ms=5000,  # the world renders slowly on a busy CPU: frames age
            handle_signals=False,
        ),
        agent=agent,
    )
    assert summary.ended_by.startswith("the agent's [STOP]")
    sent = distinct(read_jsonl(out))
    assert [c["seq"] for c in sent] == list(range(len(sent)))
    assert sent[0]["cause"] == "start" and sent[-1]["cause"] == "end"
    decided = [c for c in sent if c["cause"] == "decision"]
    assert [c["action"] for c in decided] == ["[FORWARD]"] * 6 + ["[LEFT ROTATE]"] * 3 + [
        "[STOP]"
    ] * 3
    # How long each command was in force, from the command log.
    forward_s = turn_s = 0.0
    for a, b in itertools.pairwise(sent):
        if a["action"] == "[FORWARD]":
            forward_s += b["time_s"] - a["time_s"]
        elif a["action"] == "[LEFT ROTATE]":
            turn_s += b["time_s"] - a["time_s"]
    plan = plan_episode("farm", 1, seed)
    start = plan.route.start
    final = summary.closed_loop["final_pose"]
    walked = math.dist(start[:2], final[:2])
    assert walked == pytest.approx(1.3 * forward_s, abs=0.05)
    turned = math.atan2(math.sin(final[2] - start[2]), math.cos(final[2] - start[2]))
    assert turned == pytest.approx(math.radians(30) * turn_s, abs=0.03)
    assert turned > 0  # left is counter-clockwise
    dataset = check_dataset(record / "dataset", config=ProtocolConfig())
    assert not dataset.errors, [str(p) for p in dataset.errors]
    episode = dataset.episodes[0]
    assert episode.id == "farm_1" and episode.instruction == plan.instruction.text
    assert episode.labels == plan.labels  # the world's expert label, written at once
    info = json.loads((record / "live.json").read_text())
    assert info["commands"] == len(sent) and info["watchdog_stops"] == []
    assert set(info["latency"]) == {"frame_age", "model", "end_to_end"}
    assert info["latency"]["end_to_end"]["n"] == 12

    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    frames = sorted((record / "dataset" / "farm_1" / "frames").iterdir())
    images, twists, commands = [], [], []
    with (record / "live.mcap").open("rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            if channel.topic == "/camera/image/compressed":
                assert (
                    schema.name == "sensor_msgs/msg/CompressedImage"
                    and schema.encoding == "ros2msg"
                )
                images.append(bytes(store.deserialize_cdr(message.data, schema.name).data))
            elif channel.topic == "/cmd_vel":
                assert (
                    schema.name == "geometry_msgs/msg/Twist" and channel.message_encoding == "cdr"
                )
                twist = store.deserialize_cdr(message.data, schema.name)
                twists.append((twist.linear.x, twist.angular.z))
            elif channel.topic == "/agrivln/command":
                commands.append(json.loads(message.data))
    assert len(images) == len(frames)
    assert sorted(images) == sorted(p.read_bytes() for p in frames)
    assert twists == [(c["linear_m_s"], c["angular_rad_s"]) for c in sent]
    assert [c["seq"] for c in commands] == [c["seq"] for c in sent]


def test_a_model_slower_than_the_budget_is_stopped_within_one_step_every_time(tmp_path):
    """A model whose every other answer takes longer than the budget: each time, the sink
    gets a watchdog stop (cause budget) within one 0.2 s step of the budget running out, the
    late answer is not sent, the robot moves again when answers come back in time, and each
    stop is recorded."""
    video = write_video(tmp_path / "cam.mp4", frames=80, fps=10.0)
    budget_ms = 300
    delays = [0.0, 0.0, 0.7, 0.0, 0.7, 0.0, 0.7, 0.0]
    model = TimedModel([step_reply("[FORWARD]")], delays_s=delays + [0.0] * 50)
    out = tmp_path / "out.jsonl"
    summary = run_live(
        LiveOptions(
            source=str(video),
            method="vlm",
            sink=f"jsonl:{out}",
            record=tmp_path / "rec",
            instruction="walk ahead",
            max_seconds=4.0,
            budget_ms=budget_ms,
            frame_size=SMALL,
            handle_signals=False,
        ),
        agent=make_agent("vlm", vlm=model),
    )
    sent = distinct(read_jsonl(out))
    budget_stops = [c for c in sent if c["cause"] == "budget"]
    assert len(budget_stops) == 3
    for stop in budget_stops:
        # The FORWARD before it expired a budget after its frame's capture: the stop came then.
        before = [c for c in sent if c["seq"] < stop["seq"] and c["cause"] == "decision"]
        assert before[-1]["action"] == "[FORWARD]" and before[-1]["expires_s"] is not None
        assert 0 <= stop["time_s"] - before[-1]["expires_s"] <= 0.2
        after = [c for c in sent if c["seq"] > stop["seq"]]
        assert after and after[0]["action"] == "[FORWARD]"  # it moved again
    assert all(c["stop"] for c in budget_stops)
    record = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert [s["cause"] for s in record["watchdog_stops"]] == ["budget"] * 3
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    late = [s for s in steps if s["status"] == "late"]
    assert len(late) == 3 and all(s["action"] is None for s in late)
    assert summary.watchdog_stops == record["watchdog_stops"]


def test_a_model_error_stops_the_robot_at_once_and_is_recorded(tmp_path):
    """An exception from the model sends a stop with cause model_error right away."""
    video = write_video(tmp_path / "cam.mp4", frames=40, fps=10.0)
    model = TimedModel([step_reply("[FORWARD]")], errors={2})
    out = tmp_path / "out.jsonl"
    run_live(
        LiveOptions(
            source=str(video),
            method="vlm",
            sink=f"jsonl:{out}",
            record=tmp_path / "rec",
            instruction="walk ahead",
            max_seconds=1.6,
            frame_size=SMALL,
            handle_signals=False,
        ),
        agent=make_agent("vlm", vlm=model),
    )
    sent = distinct(read_jsonl(out))
    causes = [c["cause"] for c in sent]
    assert "model_error" in causes
    stop = sent[causes.index("model_error")]
    assert stop["stop"] and "model call 2 failed" in stop["detail"]
    assert sent[causes.index("model_error") + 1]["action"] == "[FORWARD]"
    record = json.loads((tmp_path / "rec" / "live.json").read_text())
    assert record["watchdog_stops"][0]["cause"] == "model_error"


def test_a_video_file_plays_at_its_real_speed_and_its_end_stops_the_robot(tmp_path):
    """A 3 s video file gives about 15 decision steps over about 3 s, then the end of the
    source stops the robot (a recorded watchdog stop) and ends the run."""
    video = write_video(tmp_path / "cam.mp4", frames=30, fps=10.0)
    out = tmp_path / "out.jsonl"
    summary = run_live(
        LiveOptions(
            source=str(video),
            method="vlm",
            sink=f"jsonl:{out}",
            record=tmp_path / "rec",
            instruction="walk ahead",
            frame_size=SMALL,
            handle_signals=False,
        ),
        agent=make_agent("vlm", vlm=TimedModel([step_reply("[FORWARD]")])),
    )
    assert summary.ended_by == "the end of the source"
    assert 12 <= summary.steps <= 17
    sent = distinct(read_jsonl(out))
    assert sent[-2]["cause"] == "source_ended" and sent[-1]["cause"] == "end"
    assert sent[-2]["time_s"] >= 2.5  # real speed, not as fast as it decodes
    frames = sorted((tmp_path / "rec" / "dataset" / "live_1" / "frames").iterdir())
    assert len(frames) == summary.steps
    info = json.loads((tmp_path / "rec" / "dataset" / "live_1" / "info.json").read_text())
    assert info["instruction"] == "walk ahead"
    # 10 frames a second, 5 steps a second: every frame is taken by a step or replaced by the
    # next one untaken (dropped), the last one perhaps neither.
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    taken = len({s["frame_index"] for s in steps})
    assert summary.frames_produced - taken - 1 <= summary.frames_dropped
    assert summary.frames_dropped <= summary.frames_produced - taken
    assert 0 < summary.frames_dropped < summary.frames_produced - 1


@pytest.mark.parametrize("kind", ["http", "websocket"])
def test_a_robot_endpoint_on_localhost_receives_every_command_in_order(tmp_path, kind):
    """The HTTP and WebSocket sinks deliver every command, in order, to a server run here."""
    video = write_video(tmp_path / "cam.mp4", frames=20, fps=10.0)
    replies = [step_reply(a) for a in ("[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]")] * 3
    server_cls = CommandServer if kind == "http" else WebSocketServer
    with server_cls() as server:
        run_live(
            LiveOptions(
                source=str(video),
                method="vlm",
                sink=server.url,
                record=tmp_path / "rec",
                instruction="walk ahead",
                max_seconds=1.6,
                frame_size=SMALL,
                handle_signals=False,
            ),
            agent=make_agent("vlm", vlm=TimedModel(replies)),
        )
    recorded = read_jsonl(tmp_path / "rec" / "commands.jsonl")
    assert distinct(server.received) == recorded
    assert len(server.received) > len(recorded)  # the steady stream repeats them
    assert [c["action"] for c in recorded if c["cause"] == "decision"][:3] == [
        "[FORWARD]",
        "[LEFT ROTATE]",
        "[RIGHT ROTATE]",
    ]


def test_an_mjpeg_stream_that_stalls_stops_the_robot_until_frames_come_back(tmp_path):
    """An MJPEG-over-HTTP camera on 127.0.0.1 feeds the loop; when it stops sending (the
    connection stays open), the robot is stopped with cause source within the budget plus a
    step, no decision is made on the old frame, and decisions resume once frames come back."""
    import threading
    import time

    from live_kit import MjpegServer

    out = tmp_path / "out.jsonl"
    paused_at: list[float] = []
    with MjpegServer() as camera:

        def stall() -> None:
            time.sleep(1.5)
            paused_at.append(time.time())
            camera.paused.set()
            time.sleep(1.2)
            camera.paused.clear()

        threading.Thread(target=stall, daemon=True).start()
        run_live(
            LiveOptions(
                source=camera.url,
                method="vlm",
                sink=f"jsonl:{out}",
                record=tmp_path / "rec",
                instruction="walk ahead",
                max_seconds=4.5,
                budget_ms=400,
                frame_size=SMALL,
                handle_signals=False,
            ),
            agent=make_agent("vlm", vlm=TimedModel([step_reply("[FORWARD]")])),
        )
    sent = read_jsonl(out)
    # The last frame came at the latest when the camera went silent: a stop follows within
    # the budget and one step (staleness is seen at a step), plus slack for a busy machine.
    stops = [c for c in sent if c["cause"] == "source" and c["unix_time_s"] > paused_at[0]]
    assert stops and stops[0]["unix_time_s"] - paused_at[0] <= 0.4 + 0.2 + 0.3
    assert stops[0]["stop"]
    assert any(c["cause"] == "decision" for c in sent if c["seq"] > stops[0]["seq"])  # moved again
    steps = json.loads((tmp_path / "rec" / "episodes" / "live_1.json").read_text())["steps"]
    assert any(s["status"] == "stale_source" for s in steps)
    assert all(s["action"] is None for s in steps if s["status"] == "stale_source")


def test_agrivln_with_its_subtask_list_runs_live_and_rescore_gives_the_record_s_isr(tmp_path):
    """AgriVLN (an LLM's Subtask List, a VLM's decisions) runs live unchanged: its subtask
    list and state records are written in the authors' layout (STL.json, log.json), and
    `rescore` of the official files gives the record's own score, ISR included."""
    from agrivln.agents import ScriptedModel
    from agrivln.evaluation import rescore_official

    stl = (
        "<thought>Two pieces.</thought><subtask_list>["
        '{"step": 1, "subtask": "Walk ahead", "start_condition": "always", "end_condition": "Near the marker"},'
        '{"step": 2, "subtask": "Stop at the marker", "start_condition": "Near the marker", "end_condition": "At the marker"}'
        "]</subtask_list>"
    )

    def reply(action: str, state: str) -> str:
        return f"<thought>ok</thought><action>{action}</action><state>{state}</state>"

    replies = [reply("[FORWARD]", "Subtask NO.1 changes from pending to doing")]
    replies += [reply("[FORWARD]", "Subtask NO.1 keeps state of doing")] * 4
    replies += [reply("[STOP]", "Subtask NO.1 changes from doing to done")]
    replies += [reply("[STOP]", "Subtask NO.2 changes from pending to doing")]
    replies += [reply("[STOP]", "Subtask NO.2 changes from doing to done")]
    agent = make_agent("agrivln", llm=ScriptedModel([stl]), vlm=TimedModel(replies))
    record = tmp_path / "rec"
    summary = run_live(
        LiveOptions(
            source=f"world:farm:{_straight_start_seed(5)}",
            method="agrivln",
            sink=f"jsonl:{tmp_path / 'out.jsonl'}",
            record=record,
            frame_size=SMALL,
            budget_ms=5000,  # the world renders slowly on a busy CPU: frames age
            handle_signals=False,
        ),
        agent=agent,
    )
    assert summary.answered == 8
    official = record / "official" / "farm_1"
    assert len(json.loads((official / "STL.json").read_text())) == 2
    log = json.loads((official / "log.json").read_text())
    assert log[0]["time"] == "0'0" and log[-1]["subtask_list"][-1]["state"] == "done"
    result = rescore_official(record / "official", record / "dataset", ProtocolConfig())
    assert result.ok and len(result.scored) == 1
    recorded = json.loads((record / "episodes" / "farm_1.json").read_text())["score"]
    assert result.rows[0] == {"episode": "farm_1", **recorded}
    assert recorded["isr_total"] == 2
