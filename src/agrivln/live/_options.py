"""The settings of ``agrivln live``, each declared once (flag, help, check): the command
line is derived from [`LiveOptions`][]."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agrivln._bounded import FileKindError, FileTooLargeError, read_bytes_bounded
from agrivln._limits import MAX_INSTRUCTION_CHARS, MAX_INSTRUCTION_FILE_BYTES
from agrivln.live._commands import Speeds
from agrivln.live._sinks import (
    DEFAULT_COMMAND_HZ,
    DEFAULT_FINAL_STOP_S,
    MAX_COMMAND_HZ,
    MAX_FINAL_STOP_S,
)
from agrivln.models import seed_problem
from agrivln.options import (
    ModelFlags,
    agent_options_option,
    max_in_flight_option,
    method_option,
    option,
    option_problems,
    options_model,
    positive,
    positive_seconds,
    protocol_option,
)

__all__ = [
    "DEFAULT_BUDGET_MS",
    "DEFAULT_ZENOH_CONNECT",
    "MAX_BUDGET_MS",
    "MIN_BUDGET_MS",
    "LiveOptions",
    "LiveSetupError",
]


DEFAULT_BUDGET_MS = 1000
"""``--budget-ms``: how long a frame's evidence lasts: a motion decided on it expires this long
after the frame's capture (1.3 m of walking at 1.3 m/s), and a decision that comes later is
not sent; the robot is stopped then unless a fresher decision came."""

MIN_BUDGET_MS = 100
"""The smallest ``--budget-ms`` accepted (below it even a camera's own delay uses it up)."""

MAX_BUDGET_MS = 10_000
"""The largest ``--budget-ms`` accepted: ten seconds of motion on one frame (13 m at the
default speed) is already more than a field robot should trust an old image for."""


DEFAULT_ZENOH_CONNECT: tuple[str, ...] = ("tcp/localhost:7447",)
"""``--zenoh-connect``: the Zenoh router ``rmw_zenohd`` listens here on a ROS 2 machine."""


class LiveSetupError(RuntimeError):
    """A live run that cannot start (bad source, sink, flags); the message says what to do."""


def _budget_problem(value: Any) -> str | None:
    if not (isinstance(value, int) and MIN_BUDGET_MS <= value <= MAX_BUDGET_MS):
        return (
            f"must be a whole number of milliseconds from {MIN_BUDGET_MS} to {MAX_BUDGET_MS} "
            f"(got {value})"
        )
    return None


def _command_hz_problem(value: Any) -> str | None:
    if not (
        isinstance(value, int | float) and (value == 0 or 1 <= value <= MAX_COMMAND_HZ)
    ):
        return f"must be 0 (send only on change) or from 1 to {MAX_COMMAND_HZ:g} (got {value})"
    return None


def _final_stop_problem(value: Any) -> str | None:
    if not (isinstance(value, int | float) and 0 < value <= MAX_FINAL_STOP_S):
        return f"must be a number of seconds above 0 and at most {MAX_FINAL_STOP_S:g} (got {value})"
    return None


def _instruction_problem(value: str | None) -> str | None:
    if value is not None and not value.strip():
        return "is empty: give the instruction, or leave the flag out (world: has its own)"
    if value is not None and len(value) > MAX_INSTRUCTION_CHARS:
        return (
            f"is {len(value):,} characters, over the limit of {MAX_INSTRUCTION_CHARS:,} "
            "(docs/hardening.md lists the limits)"
        )
    return None


def _frame_size_record(value: str) -> list[int]:
    """``640x360`` as the manifest records it, ``[640, 360]``."""
    from agrivln.data import parse_size

    return list(parse_size(value))


def _frame_size_problem(value: str) -> str | None:
    from agrivln.data import parse_size

    try:
        parse_size(value)
    except ValueError as exc:
        return f"is refused: {exc}"
    return None


@options_model
class LiveOptions(ModelFlags):
    """The settings of one ``agrivln live`` run: one field per flag, each declared once with
    its flag, help and check (the CLI is derived from them); the model settings, the method,
    the protocol preset, the agent options and the request bound are the shared declarations
    of ``agrivln.options``, as in ``agrivln eval``."""

    source: str = option(
        recorded=True,
        flag="--source",
        help="camera:N, rtsp://..., an MJPEG http:// URL, a video file, or world:SCENE[:SEED].",
    )
    method: str = method_option()
    sink: str = option(
        recorded=True,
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
        check=_instruction_problem,
    )
    instruction_file: Path | None = option(
        default=None,
        flag="--instruction-file",
        help="Read the instruction from this UTF-8 text file.",
    )
    max_seconds: float | None = option(
        recorded=True,
        default=None,
        flag="--max-seconds",
        help="End after this many SECONDS of the decision loop.",
        check=positive_seconds,
    )
    budget_ms: int = option(
        recorded=True,
        default=DEFAULT_BUDGET_MS,
        flag="--budget-ms",
        help="How long a frame's evidence lasts, in MILLISECONDS from its capture: a motion "
        "decided on it expires then and the robot stops unless a fresher decision came "
        f"({MIN_BUDGET_MS} to {MAX_BUDGET_MS}, default {DEFAULT_BUDGET_MS}).",
        check=_budget_problem,
    )
    command_hz: float = option(
        recorded=True,
        default=DEFAULT_COMMAND_HZ,
        flag="--command-hz",
        help="Sends a second of the current command by each sink: the latest motion while "
        f"fresh, a stop while stopped (1 to {MAX_COMMAND_HZ:g}, default "
        f"{DEFAULT_COMMAND_HZ:g}; 0 sends only on change).",
        check=_command_hz_problem,
    )
    final_stop_s: float = option(
        recorded=True,
        default=DEFAULT_FINAL_STOP_S,
        flag="--final-stop-s",
        help="At the end, how many SECONDS each sink keeps sending the final stop until it is "
        f"delivered (default {DEFAULT_FINAL_STOP_S:g}); a sink that has not delivered it by "
        "then fails the run (exit 3).",
        check=_final_stop_problem,
    )
    forward_speed_m_s: float = option(
        recorded=True,
        default=Speeds().forward_m_s,
        flag="--forward-speed",
        help="[FORWARD] speed in m/s (default: the world's walking speed).",
        check=positive("m/s"),
    )
    turn_rate_deg_s: float = option(
        recorded=True,
        default=Speeds().turn_rate_deg_s,
        flag="--turn-rate",
        help="Rotation speed in deg/s (default: the world's turn rate).",
        check=positive("deg/s"),
    )
    frame_size: str = option(
        recorded=True,
        to_record=_frame_size_record,
        default="640x360",
        flag="--frame-size",
        help="WIDTHxHEIGHT of the frames the agent gets and the record keeps.",
        check=_frame_size_problem,
    )
    seed: int = option(
        default=0,
        flag="--seed",
        help="Seed of the agent and of its models' sampling (0 to 2**32 - 1): it reaches the "
        "server and the response cache's key.",
        check=seed_problem,
        recorded=True,
    )
    protocol: str = protocol_option()
    max_in_flight: int | None = max_in_flight_option()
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
    agent_options: Mapping[str, Any] = agent_options_option()
    handle_signals: bool = dataclasses.field(default=True)
    """Stop the robot on Ctrl-C and SIGTERM (main thread only; not a flag)."""

    def __post_init__(self) -> None:
        if not self.zenoh_connect:  # the flag not given
            object.__setattr__(self, "zenoh_connect", DEFAULT_ZENOH_CONNECT)

    @property
    def requests_in_flight(self) -> int:
        """The per-backend request bound: ``max_in_flight``, else one (a live run decides one
        step at a time)."""
        return self.max_in_flight if self.max_in_flight is not None else 1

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
        path = Path(self.instruction_file)
        try:
            # A regular file only (a FIFO would hang the read), of bounded size.
            raw = read_bytes_bounded(path, MAX_INSTRUCTION_FILE_BYTES, what="--instruction-file")
        except FileNotFoundError:
            raise LiveSetupError(f"--instruction-file {path}: no such file") from None
        except (FileKindError, FileTooLargeError) as exc:
            raise LiveSetupError(str(exc)) from None
        except OSError as exc:
            raise LiveSetupError(
                f"--instruction-file {path}: cannot be read ({exc.strerror or exc})"
            ) from None
        try:
            text = raw.decode("utf-8-sig").strip()
        except UnicodeDecodeError as exc:
            raise LiveSetupError(
                f"--instruction-file {path}: not UTF-8 text (byte {exc.start}); save it as UTF-8"
            ) from None
        if not text:
            raise LiveSetupError(f"--instruction-file {path}: the file is empty")
        problem = _instruction_problem(text)
        if problem:
            raise LiveSetupError(f"--instruction-file {path}: the instruction {problem}")
        return text
