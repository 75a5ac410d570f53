"""``agrivln live`` as a library call: a camera in, commands out, a watchdog, a record.

One decision every 0.2 s (the protocol's step) on the newest frame. A decision that is still
being made when the next step comes is not queued behind: that step goes unanswered and the
next decision starts on the newest frame once the model is free. Every step is recorded,
answered or not, so the record is an A2A episode whose decision loop ran in real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from agrivln.actions import Action
from agrivln.evaluation import (
    EvalOptions,
    ModelFlags,
    option,
    option_problems,
    options_model,
    positive_seconds,
)
from agrivln.live._commands import STOP_CAUSES, WATCHDOG_CAUSES, Command, Speeds, command_for
from agrivln.live._latency import summarize
from agrivln.live._record import LiveRecorder
from agrivln.live._sinks import CommandSink, HttpSink, JsonlSink, SinkError, WebSocketSink
from agrivln.live._sources import Frame, FrameSource, OpenCVSource, SourceError
from agrivln.live._watchdog import Watchdog, WatchdogStop
from agrivln.live._world import WorldRobot, parse_world_source

__all__ = [
    "DEFAULT_BUDGET_MS",
    "DEFAULT_ZENOH_CONNECT",
    "LiveOptions",
    "LiveSetupError",
    "LiveSummary",
    "make_sink",
    "make_source",
    "run_live",
]

DEFAULT_BUDGET_MS = 1000
"""``--budget-ms``: the longest a robot keeps moving on one decision (1.3 m at 1.3 m/s).

A decision must arrive within this of the previous one, and be made on a frame no older
than this when its command goes out; otherwise the robot is stopped."""


DEFAULT_ZENOH_CONNECT: tuple[str, ...] = ("tcp/localhost:7447",)
"""``--zenoh-connect``: the Zenoh router ``rmw_zenohd`` listens here on a ROS 2 machine."""


class LiveSetupError(RuntimeError):
    """A live run that cannot start (bad source, sink, flags); the message says what to do."""


def _positive(unit: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if value is not None and not (isinstance(value, int | float) and value > 0):
            return f"must be a positive number of {unit} (got {value})"
        return None

    return check


def _frame_size_problem(value: str) -> str | None:
    from agrivln.data import parse_size

    try:
        parse_size(value)
    except ValueError as exc:
        return f"is refused: {exc}"
    return None


def _eval_option(name: str) -> Any:
    """The declaration of an ``agrivln eval`` setting that means the same here (one home)."""
    (f,) = [f for f in dataclasses.fields(EvalOptions) if f.name == name]
    if f.default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=f.default_factory, metadata=f.metadata)
    return dataclasses.field(default=f.default, metadata=f.metadata)


@options_model
class LiveOptions(ModelFlags):
    """The settings of one ``agrivln live`` run: one field per flag, each declared once with
    its flag, help and check (the CLI is derived from them); the model settings, the method,
    the protocol preset and the agent options are declared as in ``agrivln eval``."""

    source: str = option(
        flag="--source",
        help="camera:N, rtsp://..., an MJPEG http:// URL, a video file, or world:SCENE[:SEED].",
    )
    method: str = _eval_option("method")
    sink: str = option(
        default="jsonl",
        flag="--sink",
        help="jsonl (stdout), jsonl:PATH, http://HOST:PORT/PATH, ws://HOST:PORT/PATH, ros2 or "
        "ros2:/TOPIC.",
    )
    record: Path | None = option(
        default=None,
        flag="--record",
        help="New folder for the record (default: live-runs/<time>-<episode>).",
    )
    instruction: str | None = option(
        default=None,
        flag="--instruction",
        help="The instruction (world: has its own when none is given).",
    )
    instruction_file: Path | None = option(
        default=None,
        flag="--instruction-file",
        help="Read the instruction from this UTF-8 text file.",
    )
    max_seconds: float | None = option(
        default=None,
        flag="--max-seconds",
        help="End after this many SECONDS of the decision loop.",
        check=positive_seconds,
    )
    budget_ms: int = option(
        default=DEFAULT_BUDGET_MS,
        flag="--budget-ms",
        help="Watchdog budget in MILLISECONDS: the robot is stopped when no decision arrives "
        f"within it, or a decision's frame is older (default {DEFAULT_BUDGET_MS}).",
        check=_positive("milliseconds"),
    )
    forward_speed_m_s: float = option(
        default=Speeds().forward_m_s,
        flag="--forward-speed",
        help="[FORWARD] speed in m/s (default: the world's walking speed).",
        check=_positive("m/s"),
    )
    turn_rate_deg_s: float = option(
        default=Speeds().turn_rate_deg_s,
        flag="--turn-rate",
        help="Rotation speed in deg/s (default: the world's turn rate).",
        check=_positive("deg/s"),
    )
    frame_size: str = option(
        default="640x360",
        flag="--frame-size",
        help="WIDTHxHEIGHT of the frames the agent gets and the record keeps.",
        check=_frame_size_problem,
    )
    seed: int = option(default=0, flag="--seed", help="Seed of the agent (random).")
    protocol: str = _eval_option("protocol")
    ros_domain_id: int | None = option(
        default=None,
        flag="--ros-domain-id",
        help="ROS domain of --sink ros2 (default: ROS_DOMAIN_ID or 0).",
    )
    zenoh_connect: tuple[str, ...] = option(
        default=DEFAULT_ZENOH_CONNECT,
        flag="--zenoh-connect",
        help="Zenoh endpoint of --sink ros2, repeatable (default tcp/localhost:7447, rmw_zenohd).",
        form="many",
    )
    agent_options: Mapping[str, Any] = _eval_option("agent_options")
    handle_signals: bool = dataclasses.field(default=True)
    """Stop the robot on Ctrl-C and SIGTERM (main thread only; not a flag)."""

    def __post_init__(self) -> None:
        if not self.zenoh_connect:  # the flag not given
            object.__setattr__(self, "zenoh_connect", DEFAULT_ZENOH_CONNECT)

    @property
    def speeds(self) -> Speeds:
        """The speeds of the actions."""
        return Speeds(self.forward_speed_m_s, self.turn_rate_deg_s)

    @property
    def frame_size_px(self) -> tuple[int, int]:
        """``(width, height)`` of ``frame_size``."""
        from agrivln.data import parse_size

        return parse_size(self.frame_size)

    def problems(self) -> list[str]:
        """Every setting that fails its check (``"<flag> <problem>"``), and contradictions."""
        problems = option_problems(self)
        if self.instruction is not None and self.instruction_file is not None:
            problems.append("--instruction and --instruction-file contradict each other: give one")
        return problems

    def resolved_instruction(self) -> str | None:
        """The instruction, read from ``instruction_file`` when that is given.

        Raises:
            LiveSetupError: a file that cannot be read or is empty.
        """
        if self.instruction_file is None:
            return self.instruction
        try:
            text = Path(self.instruction_file).read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise LiveSetupError(
                f"--instruction-file {self.instruction_file}: cannot be read ({exc})"
            ) from None
        if not text:
            raise LiveSetupError(f"--instruction-file {self.instruction_file}: the file is empty")
        return text


@dataclass
class LiveSummary:
    """What a live run did (also written to ``live.json`` and the episode record)."""

    record: Path
    episode_id: str
    steps: int
    answered: int
    commands: int
    watchdog_stops: list[dict[str, Any]]
    latency: dict[str, dict[str, Any]]
    frames_produced: int
    frames_dropped: int
    ended_by: str
    sinks: list[dict[str, Any]]
    score: dict[str, Any] | None = None
    closed_loop: dict[str, Any] | None = None
    error: str | None = None

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "episode": self.episode_id,
            "steps": self.steps,
            "answered": self.answered,
            "commands": self.commands,
            "watchdog_stops": self.watchdog_stops,
            "latency": self.latency,
            "frames_produced": self.frames_produced,
            "frames_dropped": self.frames_dropped,
            "ended_by": self.ended_by,
            "sinks": self.sinks,
            "error": self.error,
        }

    def text(self) -> str:
        """The figures printed at the end of a run."""
        names = {
            "frame_age": "frame age at decision",
            "model": "model latency",
            "end_to_end": "end to end (frame to command)",
        }
        lines = [
            f"live: {self.steps} step(s), {self.answered} answered, {self.commands} command(s); "
            f"ended by {self.ended_by}",
        ]
        for key, label in names.items():
            figure = self.latency[key]
            if figure["n"]:
                lines.append(
                    f"  {label}: p50 {figure['p50_ms']:.0f} ms, p95 {figure['p95_ms']:.0f} ms, "
                    f"max {figure['max_ms']:.0f} ms (n={figure['n']})"
                )
            else:
                lines.append(f"  {label}: none measured")
        lines.append(
            f"  frames: {self.frames_produced} produced, {self.frames_dropped} dropped (stale)"
        )
        causes: dict[str, int] = {}
        for stop in self.watchdog_stops:
            causes[stop["cause"]] = causes.get(stop["cause"], 0) + 1
        shown = ", ".join(f"{n} {c}" for c, n in causes.items()) or "none"
        lines.append(f"  watchdog stops: {len(self.watchdog_stops)} ({shown})")
        if self.score is not None:
            lines.append(
                f"  score against the world's expert label: SR {self.score.get('sr')}, "
                f"NE {self.score.get('ne_m')} m ({self.score.get('outcome')})"
            )
        if self.error:
            lines.append(f"  error: {self.error}")
        lines.append(f"  record: {self.record}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- parsing
def make_source(text: str, frame_size: tuple[int, int]) -> FrameSource | WorldRobot:
    """The source ``--source`` names (see :mod:`agrivln.live._sources`).

    Raises:
        SourceError: an unknown spelling, a missing file, a device OpenCV cannot open.
    """
    if text.startswith("world:"):
        scene, seed = parse_world_source(text)
        return WorldRobot(scene, seed, size=frame_size)
    if text.startswith("camera:"):
        index = text.partition(":")[2]
        if not index.isdigit():
            raise SourceError(f"--source {text!r}: write camera:N with N the camera's index")
        return OpenCVSource(int(index), size=frame_size)
    if "://" in text:
        scheme = text.split("://", 1)[0].lower()
        if scheme not in ("rtsp", "rtsps", "http", "https", "rtmp", "udp", "tcp"):
            raise SourceError(f"--source {text!r}: unknown stream scheme {scheme!r}")
        return OpenCVSource(text, size=frame_size)
    return OpenCVSource(text, size=frame_size)


def make_sink(text: str, options: LiveOptions, log: IO[str]) -> CommandSink:
    """The sink ``--sink`` names (see :mod:`agrivln.live._sinks`).

    Raises:
        SinkError: an unknown spelling, or a missing optional package.
    """
    if text == "jsonl":
        return JsonlSink(None, log)
    if text.startswith("jsonl:"):
        path = text.partition(":")[2]
        if not path:
            raise SinkError("--sink jsonl:PATH needs a file path after the colon")
        return JsonlSink(path, log)
    if text.startswith(("http://", "https://")):
        return HttpSink(text, log=log)
    if text.startswith(("ws://", "wss://")):
        return WebSocketSink(text, log=log)
    if text == "ros2" or text.startswith("ros2:"):
        from agrivln.live._ros2 import DEFAULT_TOPIC, ZenohTwistSink

        topic = text.partition(":")[2] or DEFAULT_TOPIC
        return ZenohTwistSink(
            topic, domain_id=options.ros_domain_id, connect=options.zenoh_connect, log=log
        )
    raise SinkError(
        f"--sink {text!r}: use jsonl, jsonl:PATH, http://HOST:PORT/PATH, ws://HOST:PORT/PATH, "
        "ros2 or ros2:/TOPIC"
    )


# --------------------------------------------------------------------------- the loop
class _Loop:
    """One live run: the decision thread, the watchdog and the command path."""

    def __init__(
        self,
        options: LiveOptions,
        agent: Any,
        source: FrameSource | WorldRobot,
        sinks: list[CommandSink],
        recorder: LiveRecorder,
        instruction: str,
        episode_id: str,
        scene: str,
        step_ms: int,
        stop_answers_to_end: int,
        log: IO[str],
    ) -> None:
        self.options = options
        self.agent = agent
        self.source = source
        self.sinks = sinks
        self.recorder = recorder
        self.instruction = instruction
        self.episode_id = episode_id
        self.scene = scene
        self.step_ms = step_ms
        self.step_s = step_ms / 1000
        self.budget_s = options.budget_ms / 1000
        self.stop_answers_to_end = stop_answers_to_end
        self.log = log
        self._send_lock = threading.Lock()
        self.commands: list[Command] = []
        self.origin_s = time.monotonic()
        self.unix_origin_s = time.time()
        self.tick0_s = self.origin_s
        self.watchdog = Watchdog(self.budget_s, self._watchdog_stop, self.origin_s)
        self.steps: list[dict[str, Any]] = []
        self.stop_requested = threading.Event()
        self.ended_by = "?"
        self.stop_answers = 0
        self.frame_age_s: list[float] = []
        self.model_s: list[float] = []
        self.end_to_end_s: list[float] = []
        self.trajectory: list[list[float]] = []
        self.error: str | None = None

    # ------------------------------------------------------------------ commands
    def unix(self, monotonic_s: float) -> float:
        """The Unix time of a ``time.monotonic()`` reading."""
        return self.unix_origin_s + (monotonic_s - self.origin_s)

    def send(
        self, action: Action, cause: str, step: int | None = None, detail: str = ""
    ) -> Command:
        """Issue one command to every sink (thread-safe; commands keep their order)."""
        with self._send_lock:
            now = time.monotonic()
            command = command_for(
                action,
                self.options.speeds,
                seq=len(self.commands),
                time_s=now - self.origin_s,
                unix_time_s=self.unix(now),
                cause=cause,
                step=step,
                detail=detail,
            )
            self.commands.append(command)
            for sink in self.sinks:
                sink.send(command)
            self.recorder.command(command)
        return command

    def _watchdog_stop(self, stop: WatchdogStop) -> None:
        self.send(Action.STOP, stop.cause, detail=stop.detail)
        print(
            f"live: watchdog stop ({stop.cause}: {STOP_CAUSES.get(stop.cause, '')}"
            f"{'; ' + stop.detail if stop.detail else ''}) at {stop.time_s:.2f} s",
            file=self.log,
        )

    def emergency_stop(self, cause: str = "signal") -> None:
        """Stop the robot now and end the loop (a signal handler calls this)."""
        self.send(Action.STOP, cause)
        self.ended_by = cause if self.ended_by == "?" else self.ended_by
        self.stop_requested.set()

    # ------------------------------------------------------------------ decisions
    def _observation(self, step: int, frame: Frame):
        from agrivln.data import Observation

        return Observation(
            episode_id=self.episode_id,
            time_ms=step * self.step_ms,
            step=step,
            image_jpeg=frame.jpeg,
            extra={"live": True, "frame_index": frame.index},
        )

    async def _decide(self, record: dict[str, Any], frame: Frame) -> None:
        step = record["step"]
        observation = self._observation(step, frame)
        began = time.monotonic()
        try:
            decision = await self.agent.act(observation)
        except asyncio.CancelledError:
            record["status"] = "cancelled"
            raise
        except Exception as exc:
            text = f"{type(exc).__name__}: {exc}"[:500]
            record.update(status="error", error=text)
            self.watchdog.trip("model_error", text)
            return
        done = time.monotonic()
        age_s, model_s = began - frame.captured_s, done - began
        record.update(
            raw_reply=decision.raw_text,
            thought=decision.thought,
            agent_action=None if decision.action is None else decision.action.value,
            subtask_states=None
            if decision.subtask_states is None
            else list(decision.subtask_states),
            prompt_hash=decision.prompt_hash,
            notes=list(decision.notes),
            usage={
                "input_tokens": decision.usage.input_tokens,
                "output_tokens": decision.usage.output_tokens,
                "latency_s": round(decision.usage.latency_s, 4),
                "cost_usd": decision.usage.cost_usd,
            },
            latency={"frame_age_s": round(age_s, 4), "model_s": round(model_s, 4)},
            decided_at_s=round(done - self.origin_s, 4),
        )
        self.frame_age_s.append(age_s)
        self.model_s.append(model_s)
        if done - frame.captured_s > self.budget_s:
            # Too old to act on: the robot stays stopped (the watchdog has stopped it).
            record["status"] = "late"
            record["notes"].append(
                f"decision made on a frame {1000 * (done - frame.captured_s):.0f} ms old, over "
                f"the budget of {self.options.budget_ms} ms: not sent"
            )
            return
        action = decision.action
        if action is None or action is Action.WAIT:
            command = self.send(Action.STOP, "unreadable", step)
            record["status"] = "unreadable"
        else:
            command = self.send(action, "decision", step)
            record["status"] = "answered"
            record["action"] = action.value
        self.watchdog.fed()
        end_to_end = command.time_s - (frame.captured_s - self.origin_s)
        self.end_to_end_s.append(end_to_end)
        record["latency"]["end_to_end_s"] = round(end_to_end, 4)
        record["command_seq"] = command.seq
        self.recorder.decision(record, command.unix_time_s)
        if action is Action.STOP:
            self.stop_answers += 1
            if self.stop_answers >= self.stop_answers_to_end:
                self.ended_by = f"the agent's [STOP] number {self.stop_answers}"
                self.stop_requested.set()

    async def _sleep_until(self, deadline_s: float) -> None:
        while not self.stop_requested.is_set():
            left = deadline_s - time.monotonic()
            if left <= 0:
                return
            await asyncio.sleep(min(left, 0.02))

    async def run(self) -> None:
        """The decision loop (runs in the decision thread's event loop)."""
        in_flight: asyncio.Task | None = None
        step = 0
        try:
            while True:
                await self._sleep_until(self.tick0_s + step * self.step_s)
                if self.stop_requested.is_set():
                    break
                if (
                    self.options.max_seconds is not None
                    and step * self.step_s >= self.options.max_seconds
                ):
                    self.ended_by = f"--max-seconds {self.options.max_seconds:g}"
                    break
                if self.source.ended:
                    self.watchdog.trip("source_ended", self.source.description)
                    self.ended_by = "the end of the source"
                    break
                frame = self.source.frames.take()
                now = time.monotonic()
                assert frame is not None  # the loop starts after the first frame
                time_ms = step * self.step_ms
                record: dict[str, Any] = {
                    "step": step,
                    "time_ms": time_ms,
                    "time_s": time_ms / 1000,
                    "tick_s": round(now - self.origin_s, 4),
                    "frame": self.recorder.frame(time_ms, frame.jpeg, self.unix(frame.captured_s)),
                    "frame_index": frame.index,
                    "action": None,
                    "status": "pending",
                    "notes": [],
                }
                if isinstance(self.source, WorldRobot):
                    record["pose"] = [round(v, 4) for v in self.source.pose]
                    self.trajectory.append(record["pose"])
                self.steps.append(record)
                if now - frame.captured_s > self.budget_s:
                    record["status"] = "stale_source"
                    record["notes"].append(
                        f"newest frame {1000 * (now - frame.captured_s):.0f} ms old: no decision"
                    )
                    self.watchdog.trip(
                        "source", f"newest frame {1000 * (now - frame.captured_s):.0f} ms old"
                    )
                elif in_flight is not None and not in_flight.done():
                    record["status"] = "busy"
                    record["notes"].append("the previous decision was still being made")
                else:
                    in_flight = asyncio.create_task(self._decide(record, frame))
                step += 1
        finally:
            if in_flight is not None and not in_flight.done():
                in_flight.cancel()
                with contextlib.suppress(asyncio.CancelledError, asyncio.TimeoutError, Exception):
                    await asyncio.wait_for(asyncio.shield(in_flight), timeout=self.budget_s)


# --------------------------------------------------------------------------- set-up
def _now_stamp() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


def _world_info(
    robot: WorldRobot, instruction: str | None
) -> tuple[str, dict[str, Any], list | None]:
    plan = robot.plan
    info = plan.info()
    if instruction is None or instruction == plan.instruction.text:
        return plan.instruction.text, info, plan.label_list()
    info["instruction"] = instruction
    info.pop("length", None)
    info.pop("subtask_quantity", None)
    info["live_note"] = (
        "the instruction was given by --instruction, so the world's expert label (for the "
        "world's own instruction) is not written"
    )
    return instruction, info, None


def run_live(
    options: LiveOptions,
    *,
    agent: Any = None,
    models: Mapping[str, Any] | None = None,
    model_specs: Mapping[str, str | None] | None = None,
    log: IO[str] | None = None,
    extra_sinks: list[CommandSink] | None = None,
) -> LiveSummary:
    """Run the live loop until the time limit, the agent's last ``[STOP]``, the end of the
    source, or Ctrl-C / SIGTERM; record it; return its figures.

    Args:
        options: the run's settings.
        agent: the agent to use; made with :func:`agrivln.agents.make_agent` from
            ``options.method`` and ``models`` when ``None``.
        models: ``{"llm": ..., "vlm": ...}`` chat models for ``make_agent``.
        model_specs: the specs of those models, for the manifest.
        log: where progress and the figures go (standard error by default; never stdout,
            which belongs to ``--sink jsonl``).
        extra_sinks: more sinks to send every command to (tests, tools).

    Raises:
        LiveSetupError: a source, sink, record folder or option that cannot be used.
    """
    from agrivln.agents import make_agent, require_agent
    from agrivln.protocol import ProtocolConfig

    log = log or sys.stderr
    problems = options.problems()
    if problems:
        raise LiveSetupError("; ".join(problems))
    instruction_given = options.resolved_instruction()
    try:
        protocol = ProtocolConfig.preset(options.protocol)
    except ValueError as exc:
        raise LiveSetupError(str(exc)) from None
    if agent is None:
        models = models or {}
        try:
            agent = make_agent(
                options.method,
                llm=models.get("llm"),
                vlm=models.get("vlm"),
                seed=options.seed,
                options=dict(options.agent_options) or None,
            )
        except ValueError as exc:
            raise LiveSetupError(str(exc)) from None
    agent = require_agent(agent, "run_live's agent")
    try:
        source = make_source(options.source, options.frame_size_px)
    except SourceError as exc:
        raise LiveSetupError(str(exc)) from None
    world = source if isinstance(source, WorldRobot) else None
    if world is not None:
        instruction, info, labels = _world_info(world, instruction_given)
        episode_id, scene = world.plan.episode_id, world.plan.scene
    else:
        if not instruction_given:
            _close_quietly(source)
            raise LiveSetupError(
                "--instruction TEXT (or --instruction-file FILE) is needed with a camera, stream "
                "or video source (only world: has an instruction of its own)"
            )
        instruction, labels = instruction_given, None
        episode_id, scene = "live_1", "live"
        info = {
            "episode_id": episode_id,
            "instruction": instruction,
            "scene": scene,
            "live": {"source": source.description},
        }
    record_dir = options.record or Path("live-runs") / f"{_now_stamp()}-{episode_id}"
    try:
        recorder = LiveRecorder(record_dir, episode_id)
    except Exception as exc:
        _close_quietly(source)
        raise LiveSetupError(str(exc)) from None
    recorder.write_episode(info, labels)
    try:
        user_sink = make_sink(options.sink, options, log)
    except SinkError as exc:
        _close_quietly(source)
        recorder.close()
        raise LiveSetupError(str(exc)) from None
    sinks: list[CommandSink] = [user_sink, *(extra_sinks or [])]
    if world is not None:
        sinks.append(world)  # the world is the robot: the commands move it
    return _run(
        options,
        agent,
        source,
        world,
        sinks,
        recorder,
        instruction,
        info,
        labels,
        episode_id,
        scene,
        protocol,
        dict(model_specs or {}),
        log,
    )


def _close_quietly(thing: Any) -> None:
    with contextlib.suppress(Exception):
        thing.close()


def _run(
    options: LiveOptions,
    agent: Any,
    source: FrameSource | WorldRobot,
    world: WorldRobot | None,
    sinks: list[CommandSink],
    recorder: LiveRecorder,
    instruction: str,
    info: dict[str, Any],
    labels: list | None,
    episode_id: str,
    scene: str,
    protocol: Any,
    model_specs: dict[str, str | None],
    log: IO[str],
) -> LiveSummary:
    loop = _Loop(
        options,
        agent,
        source,
        sinks,
        recorder,
        instruction,
        episode_id,
        scene,
        protocol.step_ms,
        protocol.stop_answers_to_end,
        log,
    )
    store = recorder.open_run(
        _manifest(options, recorder, info, labels, protocol, agent, model_specs)
    )
    old_handlers: dict[int, Any] = {}
    start_error: BaseException | None = None

    def handler(signum: int, _frame: Any) -> None:
        loop.emergency_stop("signal")
        if signum in signals_seen:
            # A second signal: leave now (the stop has gone out again).
            for sink in sinks:
                _flush(sink, 1.0)
            import os

            os._exit(128 + signum)
        signals_seen.add(signum)

    signals_seen: set[int] = set()
    if options.handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, handler)
    print(
        f"live: {source.description} -> {', '.join(s.name for s in sinks)}; record {recorder.root}",
        file=log,
    )
    try:
        # The robot is held still from the first moment; decisions then move it.
        loop.send(Action.STOP, "start")
        first = None
        try:
            source.start()
            waited_until = time.monotonic() + 30.0
            while first is None and not loop.stop_requested.is_set():
                first = source.frames.wait_first(0.1)  # a signal meanwhile ends the wait
                if time.monotonic() > waited_until:
                    break
            if first is None and not loop.stop_requested.is_set():
                start_error = LiveSetupError(f"--source {source.description}: no frame within 30 s")
        except SourceError as exc:
            start_error = LiveSetupError(str(exc))

        def decide() -> None:
            nonlocal start_error
            assert first is not None
            try:
                asyncio.run(_start_and_run(loop, agent, instruction, episode_id, scene, first))
            except BaseException as exc:  # reported in the main thread
                start_error = exc
                loop.stop_requested.set()

        if first is not None:
            thread = threading.Thread(target=decide, name="agrivln-live-decide", daemon=True)
            thread.start()
            while thread.is_alive():
                thread.join(timeout=0.05)
        if start_error is not None:
            loop.error = f"{type(start_error).__name__}: {start_error}"[:2000]
            loop.ended_by = "an error"
    finally:
        loop.watchdog.close()
        if loop.ended_by == "?":
            loop.ended_by = "the end"
        loop.send(Action.STOP, "signal" if loop.ended_by == "signal" else "end")
        for sink in sinks:
            _flush(sink, 5.0)
        for signum, old in old_handlers.items():
            signal.signal(signum, old)
        source_error = None
        try:
            source.close()
        except Exception as exc:  # the record matters more
            source_error = str(exc)
    summary = _finish(loop, store, recorder, world, info, labels, protocol, agent, source)
    for sink in sinks:
        if sink is not world:
            _close_quietly(sink)
    recorder.close()
    if source_error:
        print(f"live: closing the source failed: {source_error}", file=log)
    print(summary.text(), file=log)
    if isinstance(start_error, LiveSetupError):
        raise start_error
    return summary


def _flush(sink: Any, timeout_s: float) -> None:
    from agrivln.live._sinks import ThreadedSink

    if isinstance(sink, ThreadedSink):
        sink.flush(timeout_s)


async def _start_and_run(
    loop: _Loop, agent: Any, instruction: str, episode_id: str, scene: str, first: Frame
) -> None:
    from agrivln.agents import EpisodeStart

    # The agent may look at the first frame before it plans; the loop's first step then
    # decides on the newest frame, taken when the step comes.
    await agent.start(EpisodeStart(instruction, episode_id, scene, loop._observation(0, first)))
    loop.tick0_s = time.monotonic()
    loop.watchdog.start()
    await loop.run()


def _manifest(
    options: LiveOptions,
    recorder: LiveRecorder,
    info: Mapping[str, Any],
    labels: list | None,
    protocol: Any,
    agent: Any,
    model_specs: Mapping[str, str | None],
) -> dict[str, Any]:
    from agrivln.data import Episode, LabelInterval, dataset_fingerprint
    from agrivln.evaluation import build_manifest

    parsed = []
    for item in labels or []:
        start, end = item["time_range"]
        parsed.append(LabelInterval(Action(item["action"]), round(start * 1000), round(end * 1000)))
    episode = Episode(
        id=recorder.episode_id,
        scene=str(info.get("scene", "live")),
        instruction=str(info["instruction"]),
        labels=tuple(parsed),
        length_m=info.get("length"),
    )
    return build_manifest(
        dataset_path=recorder.dataset_dir,
        dataset_fingerprint=dataset_fingerprint([episode]),
        dataset_episodes=1,
        method=options.method,
        models={"llm": model_specs.get("llm"), "vlm": model_specs.get("vlm")},
        protocol=protocol,
        config={
            "live": True,
            "source": options.source,
            "sink": options.sink,
            "budget_ms": options.budget_ms,
            "max_seconds": options.max_seconds,
            "forward_speed_m_s": options.forward_speed_m_s,
            "turn_rate_deg_s": options.turn_rate_deg_s,
            "agent_options": dict(options.agent_options),
            "frame_size": list(options.frame_size_px),
            "seed": options.seed,
        },
        prompt_hashes=dict(agent.prompt_hashes),
        closed_loop=isinstance(options.source, str) and options.source.startswith("world:"),
    )


def _finish(
    loop: _Loop,
    store: Any,
    recorder: LiveRecorder,
    world: WorldRobot | None,
    info: Mapping[str, Any],
    labels: list | None,
    protocol: Any,
    agent: Any,
    source: Any,
) -> LiveSummary:
    """Write the record: padding frames (world), official files, the score, the run record."""
    from agrivln.evaluation import jsonable, subtask_records, write_official_episode
    from agrivln.evaluation._files import write_json_atomic
    from agrivln.protocol import Answer, StateRecord

    steps = loop.steps
    step_ms = loop.step_ms
    if world is not None and labels is not None:
        # The episode must cover the decision loop of its label (agrivln data check):
        # after the run the robot stands still, and its camera sees what it saw last.
        from agrivln.world import frame_times_ms

        plan = world.plan  # the labels are its label_list()
        times = frame_times_ms(plan.t_stop_ms, plan.labels[-1].end_ms)
        needed = [t for t in times if t >= len(steps) * step_ms]
        still = world.render_still(len(needed))
        now = time.time()
        for t, jpeg in zip(needed, still, strict=True):
            recorder.frame(t, jpeg, now)
    answers = [
        Answer(s["time_ms"], None if s.get("action") is None else Action(s["action"]))
        for s in steps
    ]
    subtask_list = subtask_records(agent)
    states: list[StateRecord] = []
    if subtask_list:
        states.append(StateRecord(0, ("pending",) * len(subtask_list)))
    for s in steps:
        if s.get("status") in ("answered", "unreadable") and s.get("subtask_states") is not None:
            states.append(StateRecord(s["time_ms"] + step_ms, tuple(s["subtask_states"])))
    write_official_episode(
        recorder.root / "official" / recorder.episode_id,
        answers,
        states,
        subtask_list or None,
        thoughts=[s.get("thought") or "" for s in steps],
    )
    score = None
    closed = None
    expert = {}
    t_stop_s = None
    if labels is not None:
        from agrivln.data import load_episode
        from agrivln.protocol import judge_answer, score_episode

        episode = load_episode(recorder.episode_dir, config=protocol)
        t_stop_s = episode.t_stop_ms / 1000
        result = score_episode(
            episode.labels, episode.length_m, answers, states, len(subtask_list) or None, protocol
        )
        score = dict(result.to_record())
        for s in steps:
            interval = next((i for i in episode.labels if i.covers(s["time_ms"])), None)
            expert[s["step"]] = interval.action.value if interval else None
            s["expert_action"] = expert[s["step"]]
            s["correct"] = judge_answer(
                episode.labels, s["time_ms"], None if s["action"] is None else Action(s["action"])
            )
    if world is not None:
        from agrivln.world import closed_loop_metrics

        task = world.plan
        trajectory = [tuple(p) for p in loop.trajectory] or [tuple(world.pose)]
        final = tuple(world.pose)
        metrics = closed_loop_metrics(
            [*trajectory, final],
            tuple(tuple(p) for p in task.world()["expert_path"]),
            task.route.goal,
            loop.stop_answers > 0,
            collisions=world.collisions,
            steps=len(steps),
            success_distance_m=world.constants.success_distance_m,
        )
        closed = {**metrics.to_dict(), "final_pose": [round(v, 4) for v in final]}
    watchdog_stops = [s.to_record() for s in loop.watchdog.stops]
    latency = {
        "frame_age": summarize(loop.frame_age_s).to_record(),
        "model": summarize(loop.model_s).to_record(),
        "end_to_end": summarize(loop.end_to_end_s).to_record(),
    }
    sink_stats = [s.stats() for s in loop.sinks if hasattr(s, "stats")]
    summary = LiveSummary(
        record=recorder.root,
        episode_id=recorder.episode_id,
        steps=len(steps),
        answered=sum(1 for s in steps if s.get("status") in ("answered", "unreadable")),
        commands=len(loop.commands),
        watchdog_stops=watchdog_stops,
        latency=latency,
        frames_produced=source.frames.produced,
        frames_dropped=source.frames.dropped,
        ended_by=loop.ended_by,
        sinks=sink_stats,
        score=score,
        closed_loop=closed,
        error=loop.error,
    )
    live_record = {
        **summary.to_record(),
        "source": source.description,
        "budget_ms": loop.options.budget_ms,
        "speeds": {
            "forward_m_s": loop.options.speeds.forward_m_s,
            "turn_rate_deg_s": loop.options.speeds.turn_rate_deg_s,
        },
        "commands_by_cause": _count(c.cause for c in loop.commands),
        "watchdog_causes": sorted(WATCHDOG_CAUSES),
        "mcap": {"file": "live.mcap", "messages": dict(recorder.mcap.counts)},
    }
    if world is not None:
        live_record["world"] = world.record()
    write_json_atomic(recorder.root / "live.json", jsonable(live_record), indent=2)
    start_usage = agent.start_usage  # the decomposition's calls, if any
    usage_in = start_usage.input_tokens + sum(
        (s.get("usage") or {}).get("input_tokens", 0) for s in steps
    )
    usage_out = start_usage.output_tokens + sum(
        (s.get("usage") or {}).get("output_tokens", 0) for s in steps
    )
    record = {
        "episode": recorder.episode_id,
        "scene": info.get("scene"),
        "instruction": info.get("instruction"),
        "instruction_words": len(str(info.get("instruction", "")).split()),
        "subtask_quantity": info.get("subtask_quantity"),
        "method": loop.options.method,
        "error": loop.error,
        "labels": [
            {"action": i["action"], "start_s": i["time_range"][0], "end_s": i["time_range"][1]}
            for i in labels or []
        ],
        "t_stop_s": t_stop_s,
        "subtask_list": subtask_list,
        "agent": dict(jsonable(agent.episode_record())),
        "steps": steps,
        "score": score,
        "usage": {
            "model_calls": start_usage.calls + sum(1 for s in steps if s.get("usage")),
            "decision_calls": sum(1 for s in steps if s.get("usage")),
            "input_tokens": usage_in,
            "output_tokens": usage_out,
            "cost_usd": None,
            "cache_hits": 0,
        },
        "closed_loop": closed,
        "live": live_record,
    }
    store.record_episode(record)
    store.set_status("interrupted" if loop.ended_by == "signal" else "finished")
    return summary


def _count(items) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts
