"""``agrivln live`` as a library call: a camera in, commands out, a watchdog, a record.

One decision every 0.2 s (the protocol's step) on the newest frame. A decision that is still
being made when the next step comes is not queued behind: that step goes unanswered and the
next decision starts on the newest frame once the model is free. Every step is recorded,
answered or not, so the record is an A2A episode whose decision loop ran in real time.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from agrivln.actions import Action
from agrivln.data import Observation
from agrivln.evaluation import StepRecord, new_step, take_decision
from agrivln.live._commands import STOP_CAUSES, Command, command_for
from agrivln.live._finish import LiveSummary, finish_record, live_manifest
from agrivln.live._options import LiveOptions, LiveSetupError
from agrivln.live._record import LiveRecorder
from agrivln.live._sinks import CommandSink, HttpSink, JsonlSink, SinkError, WebSocketSink
from agrivln.live._sources import Frame, FrameSource, OpenCVSource, SourceError
from agrivln.live._watchdog import Watchdog, WatchdogStop
from agrivln.live._world import WorldRobot, parse_world_source
from agrivln.protocol import ProtocolConfig

__all__ = ["make_sink", "make_source", "run_live"]


# --------------------------------------------------------------------------- parsing
def make_source(text: str, frame_size: tuple[int, int]) -> FrameSource | WorldRobot:
    """The source ``--source`` names (see `agrivln.live._sources`), not yet opened: a
    camera, stream or file is opened by its ``start``, after the loop's first stop went out.

    Raises:
        SourceError: an unknown spelling, or a file that is missing or not a regular file.
    """
    if text.startswith("file:"):
        path = text.partition(":")[2]
        if not path:
            raise SourceError("--source file:PATH needs a video file's path after the colon")
        return OpenCVSource(path, size=frame_size)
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
    """The sink ``--sink`` names (see `agrivln.live._sinks`).

    Raises:
        SinkError: an unknown spelling, or a missing optional package.
    """
    hz = options.command_hz
    if text == "jsonl":
        return JsonlSink(None, log, command_hz=hz)
    if text.startswith("jsonl:"):
        path = text.partition(":")[2]
        if not path:
            raise SinkError("--sink jsonl:PATH needs a file path after the colon")
        _check_jsonl_path(text, Path(path))
        return JsonlSink(path, log, command_hz=hz)
    if text.startswith(("http://", "https://")):
        return HttpSink(text, log=log, command_hz=hz)
    if text.startswith(("ws://", "wss://")):
        return WebSocketSink(text, log=log, command_hz=hz)
    if text == "ros2" or text.startswith("ros2:"):
        from agrivln.live._ros2 import DEFAULT_TOPIC, ZenohTwistSink

        topic = text.partition(":")[2] or DEFAULT_TOPIC
        return ZenohTwistSink(
            topic,
            domain_id=options.ros_domain_id,
            connect=options.zenoh_connect,
            log=log,
            command_hz=hz,
        )
    raise SinkError(
        f"--sink {text!r}: use jsonl, jsonl:PATH, http://HOST:PORT/PATH, ws://HOST:PORT/PATH, "
        "ros2 or ros2:/TOPIC"
    )


def _check_jsonl_path(text: str, path: Path) -> None:
    """Refuse, before the run, a ``jsonl:PATH`` whose folder is missing or that is a folder
    (a file that fails later, such as ``/dev/full``, fails the run at its end)."""
    if path.is_dir():
        raise SinkError(f"--sink {text}: {path} is a folder; name a file to append to")
    if not path.parent.is_dir():
        raise SinkError(
            f"--sink {text}: the folder {path.parent} does not exist; create it or name "
            "another file"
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
        protocol: ProtocolConfig,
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
        self.protocol = protocol
        self.step_ms = protocol.step_ms
        self.step_s = protocol.step_ms / 1000
        self.budget_s = options.budget_ms / 1000
        self.log = log
        # One re-entrant lock for every command and the watchdog's state: a decision's
        # command and its feeding of the watchdog happen at once, as does a budget stop.
        self._send_lock = threading.RLock()
        self.commands: list[Command] = []
        self.origin_s = time.monotonic()
        self.unix_origin_s = time.time()
        self.tick0_s = self.origin_s
        self.watchdog = Watchdog(
            self.budget_s, self._watchdog_stop, self.origin_s, lock=self._send_lock
        )
        self.steps: list[StepRecord] = []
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
        self,
        action: Action,
        cause: str,
        step: int | None = None,
        detail: str = "",
        evidence_s: float | None = None,
    ) -> Command | None:
        """Issue one command to every sink (thread-safe; commands keep their order).

        Args:
            evidence_s: for a decision, the ``time.monotonic()`` capture time of its frame: a
                motion then expires a budget after it, the watchdog is fed with it in the same
                locked moment, and nothing is sent (``None`` returned) when that moment is
                already past the expiry.
        """
        with self._send_lock:
            now = time.monotonic()
            expires_in = None
            if evidence_s is not None:
                expires_in = evidence_s + self.budget_s - now
                if expires_in <= 0:
                    return None
            command = command_for(
                action,
                self.options.speeds,
                seq=len(self.commands),
                time_s=now - self.origin_s,
                unix_time_s=self.unix(now),
                cause=cause,
                step=step,
                detail=detail,
                expires_in_s=expires_in,
                now_monotonic_s=now,
            )
            if evidence_s is not None:
                self.watchdog.fed(evidence_s)
            self.commands.append(command)
            for sink in self.sinks:
                sink.send(command)
            self.recorder.command(command)
        return command

    def stop(self, cause: str, step: int | None = None, detail: str = "") -> Command:
        """Issue a stop (never refused)."""
        command = self.send(Action.STOP, cause, step, detail)
        assert command is not None  # only an expired decision is refused
        return command

    def _watchdog_stop(self, stop: WatchdogStop) -> None:
        self.stop(stop.cause, detail=stop.detail)
        print(
            f"live: watchdog stop ({stop.cause}: {STOP_CAUSES.get(stop.cause, '')}"
            f"{'; ' + stop.detail if stop.detail else ''}) at {stop.time_s:.2f} s",
            file=self.log,
        )

    def emergency_stop(self, cause: str = "signal") -> None:
        """Stop the robot now and end the loop (a signal handler calls this)."""
        self.stop(cause)
        self.ended_by = cause if self.ended_by == "?" else self.ended_by
        self.stop_requested.set()

    # ------------------------------------------------------------------ decisions
    def _observation(self, step: int, frame: Frame) -> Observation:
        return Observation(
            episode_id=self.episode_id,
            time_ms=step * self.step_ms,
            step=step,
            image_jpeg=frame.jpeg,
            extra={"live": True, "frame_index": frame.index},
        )

    async def _decide(self, record: StepRecord, frame: Frame) -> None:
        step = record.step
        observation = self._observation(step, frame)
        began = time.monotonic()
        try:
            decision = await self.agent.act(observation)
        except asyncio.CancelledError:
            record.status = "cancelled"
            raise
        except Exception as exc:
            text = f"{type(exc).__name__}: {exc}"[:500]
            record.status, record.error = "error", text
            self.watchdog.trip("model_error", text)
            return
        done = time.monotonic()
        age_s, model_s = began - frame.captured_s, done - began
        take_decision(record, decision, live=True)
        record.latency = {"frame_age_s": round(age_s, 4), "model_s": round(model_s, 4)}
        record.decided_at_s = round(done - self.origin_s, 4)
        self.frame_age_s.append(age_s)
        self.model_s.append(model_s)
        action = decision.action
        readable = action is not None and action is not Action.WAIT
        # No answer is a stop (an unreadable reply, a policy output that names no action).
        command = self.send(
            action if readable and action is not None else Action.STOP,
            "decision" if readable else "unreadable",
            step,
            evidence_s=frame.captured_s,
        )
        if command is None:
            # Too old to act on: the robot stays stopped (the watchdog has stopped it).
            record.status = "late"
            record.notes.append(
                f"decision made on a frame {1000 * (time.monotonic() - frame.captured_s):.0f} "
                f"ms old, over the budget of {self.options.budget_ms} ms: not sent"
            )
            return
        if readable and action is not None:
            record.status = "answered"
            record.action = action
        else:
            record.status = "unreadable"
        end_to_end = command.time_s - (frame.captured_s - self.origin_s)
        self.end_to_end_s.append(end_to_end)
        record.latency["end_to_end_s"] = round(end_to_end, 4)
        record.command_seq = command.seq
        self.recorder.decision(record.to_json(), command.unix_time_s)
        if action is Action.STOP:
            self.stop_answers += 1
            if self.protocol.stops_end_loop(self.stop_answers):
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
                record = new_step(
                    step,
                    time_ms,
                    self.recorder.frame(time_ms, frame.jpeg, self.unix(frame.captured_s)),
                    tick_s=round(now - self.origin_s, 4),
                    frame_index=frame.index,
                    status="pending",
                )
                if isinstance(self.source, WorldRobot):
                    record.pose = [round(v, 4) for v in self.source.pose]
                    self.trajectory.append(record.pose)
                self.steps.append(record)
                if now - frame.captured_s > self.budget_s:
                    record.status = "stale_source"
                    record.notes.append(
                        f"newest frame {1000 * (now - frame.captured_s):.0f} ms old: no decision"
                    )
                    self.watchdog.trip(
                        "source", f"newest frame {1000 * (now - frame.captured_s):.0f} ms old"
                    )
                elif in_flight is not None and not in_flight.done():
                    record.status = "busy"
                    record.notes.append("the previous decision was still being made")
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
        agent: the agent to use; made with [`agrivln.agents.make_agent`][] from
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
    recorder.write_episode(info, world.plan.labels if world is not None and labels else None)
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
    protocol: ProtocolConfig,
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
        protocol,
        log,
    )
    store = recorder.open_run(
        live_manifest(options, recorder, info, labels, protocol, agent, model_specs)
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
        # The robot is held still from the first moment, before the source opens; decisions
        # then move it.
        loop.stop("start")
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
        loop.stop("signal" if loop.ended_by == "signal" else "end")
        # Each sink delivers the final stop (retrying for a few seconds) and lets go, before
        # its report is read for the record.
        for sink in sinks:
            if sink is not world:
                _close_quietly(sink)
        for signum, old in old_handlers.items():
            signal.signal(signum, old)
        source_error = None
        try:
            source.close()
        except Exception as exc:  # the record matters more
            source_error = str(exc)
    summary = finish_record(loop, store, recorder, world, info, labels, protocol, agent, source)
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
