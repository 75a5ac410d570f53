"""What a live run is, decided before anything is opened: its checked options, protocol
preset, agent, source (not yet opened), instruction and episode (`LiveSetup`).

Nothing here starts a thread, opens a device or writes a file, so a setting that cannot be
used is refused (`LiveSetupError`) before the robot is touched or a record begun.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from agrivln.agents import Agent, make_agent, require_agent
from agrivln.data import LabelInterval
from agrivln.live._options import LiveOptions, LiveSetupError
from agrivln.live._sources import FrameSource, OpenCVSource, SourceError
from agrivln.live._world import WorldRobot, parse_world_source
from agrivln.models import ChatModel, SeededModel
from agrivln.protocol import ProtocolConfig

__all__ = ["LiveSetup", "make_source", "prepare_live"]


@dataclass(frozen=True)
class LiveSetup:
    """One live run, before it starts.

    Attributes:
        options: its settings, checked.
        protocol: the protocol preset (its step and its rule for the end of the loop).
        agent: the agent, not yet started.
        source: the frame source, not yet opened.
        world: the source again when it is the synthetic world (the robot), else ``None``.
        instruction: what the agent is told.
        episode_id: the recorded episode's id (``farm_1``, ``live_1``).
        scene: its scene.
        info: its ``info.json``.
        labels: the expert's label when it is known (the world's own instruction), else
            ``None``: the recording is an unlabelled episode.
        record_dir: the new folder the run is recorded into.
    """

    options: LiveOptions
    protocol: ProtocolConfig
    agent: Agent
    source: FrameSource
    world: WorldRobot | None
    instruction: str
    episode_id: str
    scene: str
    info: Mapping[str, Any]
    labels: tuple[LabelInterval, ...] | None
    record_dir: Path


def prepare_live(
    options: LiveOptions,
    agent: Agent | None = None,
    models: Mapping[str, ChatModel | None] | None = None,
) -> LiveSetup:
    """Check ``options`` and decide the run (see `LiveSetup`); nothing is opened.

    Args:
        options: the run's settings.
        agent: the agent; made with [`agrivln.agents.make_agent`][] from
            ``options.method`` and ``models`` when ``None``.
        models: ``{"llm": ..., "vlm": ...}`` chat models for ``make_agent``; each call of
            theirs carries ``options.seed``.

    Raises:
        LiveSetupError: a setting, instruction file, protocol, method or source that cannot
            be used, each in one sentence.
    """
    problems = options.problems()
    if problems:
        raise LiveSetupError("; ".join(problems))
    given = options.resolved_instruction()
    try:
        protocol = ProtocolConfig.preset(options.protocol)
    except ValueError as exc:
        raise LiveSetupError(str(exc)) from None
    agent = require_agent(_agent(options, agent, models), "run_live's agent")
    try:
        source = make_source(options.source, options.frame_size_px)
    except SourceError as exc:
        raise LiveSetupError(str(exc)) from None
    world = source if isinstance(source, WorldRobot) else None
    if world is not None:
        instruction, info, labels = _world_episode(world, given)
        episode_id, scene = world.plan.episode_id, world.plan.scene
    elif not given:
        raise LiveSetupError(
            "--instruction TEXT (or --instruction-file FILE) is needed with a camera, stream "
            "or video source (only world: has an instruction of its own)"
        )
    else:
        instruction, labels = given, None
        episode_id, scene = "live_1", "live"
        info = {
            "episode_id": episode_id,
            "instruction": instruction,
            "scene": scene,
            "live": {"source": source.description},
        }
    record_dir = options.record or Path("live-runs") / f"{_now_stamp()}-{episode_id}"
    return LiveSetup(
        options, protocol, agent, source, world, instruction, episode_id, scene, info, labels,
        Path(record_dir),
    )  # fmt: skip


def make_source(text: str, frame_size: tuple[int, int]) -> FrameSource:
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


def _agent(
    options: LiveOptions, agent: Agent | None, models: Mapping[str, ChatModel | None] | None
) -> object:
    if agent is not None:
        return agent
    models = models or {}

    def seeded(role: str) -> ChatModel | None:
        # --seed in every call's settings, outside the response cache: it reaches the server
        # and the cache key (--seed 1 and --seed 2 share no answer), as in eval.
        model = models.get(role)
        return None if model is None else SeededModel(model, options.seed)

    try:
        return make_agent(
            options.method,
            llm=seeded("llm"),
            vlm=seeded("vlm"),
            seed=options.seed,
            options=dict(options.agent_options) or None,
            use_cache=options.use_cache,  # --no-cache: no perception result stored either
        )
    except ValueError as exc:
        raise LiveSetupError(str(exc)) from None


def _world_episode(
    robot: WorldRobot, instruction: str | None
) -> tuple[str, dict[str, Any], tuple[LabelInterval, ...] | None]:
    """The world's episode: its instruction, ``info.json`` and label; another instruction
    given by hand keeps the scene but has no expert label (the world's is for its own)."""
    plan = robot.plan
    info = plan.info()
    if instruction is None or instruction == plan.instruction.text:
        return plan.instruction.text, info, plan.labels
    info["instruction"] = instruction
    info.pop("length", None)
    info.pop("subtask_quantity", None)
    info["live_note"] = (
        "the instruction was given by --instruction, so the world's expert label (for the "
        "world's own instruction) is not written"
    )
    return instruction, info, None


def _now_stamp() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
