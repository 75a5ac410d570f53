"""``agrivln live``: a camera in, commands out to a robot, a watchdog, every run recorded."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from agrivln.cli._common import (
    AGENT_OPTION_OPTION,
    BASE_URL_OPTION,
    CACHE_OPTION,
    LLM_OPTION,
    METHOD_OPTION,
    NO_CACHE_OPTION,
    REQUEST_TIMEOUT_OPTION,
    VLM_OPTION,
    model_flags,
    parse_agent_options,
)
from agrivln.protocol import DEFAULT_PRESET, PRESETS

_BUDGET_HELP = (
    "Watchdog budget in MILLISECONDS: the robot is stopped when no decision arrives within it, "
    "or a decision's frame is older (default 1000)."
)


def register(app: typer.Typer) -> None:
    """Add ``live`` to ``app``."""
    app.command("live")(live_command)


def live_command(
    source: str = typer.Option(
        ...,
        "--source",
        help="camera:N, rtsp://..., an MJPEG http:// URL, a video file, or world:SCENE[:SEED].",
    ),
    method: str = METHOD_OPTION,
    sink: str = typer.Option(
        "jsonl",
        "--sink",
        help="jsonl (stdout), jsonl:PATH, http://HOST:PORT/PATH, ws://HOST:PORT/PATH, ros2 or ros2:/TOPIC.",
    ),
    record: Path | None = typer.Option(
        None, "--record", help="New folder for the record (default: live-runs/<time>-<episode>)."
    ),
    instruction: str | None = typer.Option(None, "--instruction", help="The instruction."),
    instruction_file: Path | None = typer.Option(
        None, "--instruction-file", help="Read the instruction from this UTF-8 text file."
    ),
    max_seconds: float | None = typer.Option(
        None, "--max-seconds", help="End after this many SECONDS of the decision loop."
    ),
    budget_ms: int | None = typer.Option(None, "--budget-ms", help=_BUDGET_HELP),
    forward_speed: float | None = typer.Option(
        None, "--forward-speed", help="[FORWARD] speed in m/s (default: the world's walking speed)."
    ),
    turn_rate: float | None = typer.Option(
        None, "--turn-rate", help="Rotation speed in deg/s (default: the world's turn rate)."
    ),
    frame_size: str = typer.Option(
        "640x360",
        "--frame-size",
        help="WIDTHxHEIGHT of the frames the agent gets and the record keeps.",
    ),
    ros_domain_id: int | None = typer.Option(
        None, "--ros-domain-id", help="ROS domain of --sink ros2 (default: ROS_DOMAIN_ID or 0)."
    ),
    zenoh_connect: list[str] = typer.Option(
        [],
        "--zenoh-connect",
        help="Zenoh endpoint of --sink ros2, repeatable (default tcp/localhost:7447, rmw_zenohd).",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the agent (random)."),
    protocol: str = typer.Option(
        DEFAULT_PRESET, "--protocol", help=f"Protocol preset: {' or '.join(PRESETS)}."
    ),
    llm: str | None = LLM_OPTION,
    vlm: str | None = VLM_OPTION,
    base_url: str | None = BASE_URL_OPTION,
    no_cache: bool = NO_CACHE_OPTION,
    cache: Path | None = CACHE_OPTION,
    request_timeout: float | None = REQUEST_TIMEOUT_OPTION,
    agent_option: list[str] = AGENT_OPTION_OPTION,
) -> None:
    """Drive a robot: decide every 0.2 s on the newest frame, send commands, stop it when late.

    Standard output carries only the commands of --sink jsonl; everything else goes to
    standard error. Exit status 0 after a clean end, 1 when the run ended with an error,
    2 for bad arguments, 130 after Ctrl-C or SIGTERM.
    """
    from agrivln.data import parse_size
    from agrivln.evaluation import EvalSetupError, load_method_models
    from agrivln.live import (
        DEFAULT_BUDGET_MS,
        DEFAULT_ZENOH_CONNECT,
        LiveOptions,
        LiveSetupError,
        Speeds,
        run_live,
    )
    from agrivln.models import ModelConfigError

    def fail(message: str) -> None:
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(2)

    flags = model_flags(llm, vlm, base_url, no_cache, cache, request_timeout)
    agent_options = parse_agent_options(agent_option)
    if instruction is not None and instruction_file is not None:
        fail("--instruction and --instruction-file contradict each other: give one")
    if instruction_file is not None:
        try:
            instruction = instruction_file.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            fail(f"--instruction-file {instruction_file}: cannot be read ({exc})")
        if not instruction:
            fail(f"--instruction-file {instruction_file}: the file is empty")
    try:
        size = parse_size(frame_size)
    except ValueError as exc:
        fail(f"--frame-size: {exc}")
    defaults = Speeds()
    try:
        speeds = Speeds(
            forward_speed if forward_speed is not None else defaults.forward_m_s,
            turn_rate if turn_rate is not None else defaults.turn_rate_deg_s,
        )
    except ValueError as exc:
        fail(str(exc))
    options = LiveOptions(
        source=source,
        method=method,
        sink=sink,
        record=record,
        instruction=instruction,
        max_seconds=max_seconds,
        budget_ms=DEFAULT_BUDGET_MS if budget_ms is None else budget_ms,
        speeds=speeds,
        frame_size=size,
        seed=seed,
        protocol=protocol,
        ros_domain_id=ros_domain_id,
        zenoh_connect=tuple(zenoh_connect) or DEFAULT_ZENOH_CONNECT,
    )
    try:
        models = load_method_models(method, flags)
        from agrivln.agents import make_agent

        agent = make_agent(
            method, llm=models["llm"], vlm=models["vlm"], seed=seed, options=agent_options or None
        )
        summary = run_live(
            options,
            agent=agent,
            model_specs={
                "llm": flags.llm if models["llm"] else None,
                "vlm": flags.vlm if models["vlm"] else None,
            },
        )
    except (EvalSetupError, LiveSetupError, ModelConfigError, ValueError) as exc:
        fail(str(exc))
    sys.stderr.flush()
    if summary.ended_by == "signal":
        raise typer.Exit(130)
    raise typer.Exit(1 if summary.error else 0)
