"""The live loop: a camera in, commands out, a watchdog, every run recorded.

``run_live(LiveOptions(source="world:farm", method="random"))`` drives the synthetic robot;
``camera:0``, a stream URL or a video file feed a real agent from a real camera, and the
commands go to a JSON-lines stream, an HTTP or WebSocket endpoint of the robot's controller,
or a ROS 2 topic over Zenoh. See ``docs/live.md``.
"""

from agrivln.live._commands import STOP_CAUSES, Command, Speeds
from agrivln.live._finish import LiveSummary
from agrivln.live._latency import LatencySummary, summarize
from agrivln.live._options import (
    DEFAULT_BUDGET_MS,
    DEFAULT_ZENOH_CONNECT,
    MAX_BUDGET_MS,
    MIN_BUDGET_MS,
    LiveOptions,
    LiveSetupError,
)
from agrivln.live._run import run_live
from agrivln.live._setup import make_source
from agrivln.live._sinks import (
    DEFAULT_COMMAND_HZ,
    MAX_COMMAND_HZ,
    MAX_FAILED_SHARE,
    CommandSink,
    SinkError,
    SinkReport,
    ThreadedSink,
    make_sink,
)
from agrivln.live._sources import Frame, FrameSource, SourceError
from agrivln.live._watchdog import Watchdog, WatchdogStop

__all__ = [
    "DEFAULT_BUDGET_MS",
    "DEFAULT_COMMAND_HZ",
    "DEFAULT_ZENOH_CONNECT",
    "MAX_BUDGET_MS",
    "MAX_COMMAND_HZ",
    "MAX_FAILED_SHARE",
    "MIN_BUDGET_MS",
    "STOP_CAUSES",
    "Command",
    "CommandSink",
    "Frame",
    "FrameSource",
    "LatencySummary",
    "LiveOptions",
    "LiveSetupError",
    "LiveSummary",
    "SinkError",
    "SinkReport",
    "SourceError",
    "Speeds",
    "ThreadedSink",
    "Watchdog",
    "WatchdogStop",
    "make_sink",
    "make_source",
    "run_live",
    "summarize",
]
