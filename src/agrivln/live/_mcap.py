"""The MCAP file of a live run: camera images, commands and decisions, with ROS 2 schemas.

Channels (Foxglove opens the file as it is):

| topic | schema | encoding |
| --- | --- | --- |
| ``/camera/image/compressed`` | ``sensor_msgs/msg/CompressedImage`` (``ros2msg``) | ``cdr`` |
| ``/cmd_vel`` | ``geometry_msgs/msg/Twist`` (``ros2msg``) | ``cdr`` |
| ``/agrivln/command`` | the command with its cause (``jsonschema``) | ``json`` |
| ``/agrivln/decision`` | one decision step (``jsonschema``) | ``json`` |

Every message's log time is the Unix time in nanoseconds of when it happened (a frame's
capture, a command's issue, a decision's arrival).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from agrivln.live._commands import Command
from agrivln.live._ros2 import (
    COMPRESSED_IMAGE_TYPE,
    TWIST_TYPE,
    compressed_image_cdr,
    message_definition,
    twist_cdr,
)
from agrivln.live._sinks import missing_extra

__all__ = ["CAMERA_TOPIC", "COMMAND_TOPIC", "DECISION_TOPIC", "TWIST_TOPIC", "McapRecorder"]

CAMERA_TOPIC = "/camera/image/compressed"
TWIST_TOPIC = "/cmd_vel"
COMMAND_TOPIC = "/agrivln/command"
DECISION_TOPIC = "/agrivln/decision"

_OBJECT_SCHEMA = {"type": "object"}


class McapRecorder:
    """Writes the MCAP file of one run (thread-safe: commands come from several threads).

    Args:
        path: the file to write (``live.mcap`` in the record folder).
    """

    def __init__(self, path: Path) -> None:
        try:
            from mcap.well_known import MessageEncoding, SchemaEncoding
            from mcap.writer import Writer
        except ImportError:
            raise missing_extra("mcap", "recording the MCAP file") from None
        self.path = Path(path)
        self._lock = threading.Lock()
        self._file = self.path.open("wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="ros2", library="agrivln live")
        self.counts = {CAMERA_TOPIC: 0, TWIST_TOPIC: 0, COMMAND_TOPIC: 0, DECISION_TOPIC: 0}
        self._sequence = dict.fromkeys(self.counts, 0)

        def ros(topic: str, type_name: str) -> int:
            schema = self._writer.register_schema(
                name=type_name,
                encoding=SchemaEncoding.ROS2,
                data=message_definition(type_name).encode("utf-8"),
            )
            return self._writer.register_channel(topic, MessageEncoding.CDR, schema)

        def json_channel(topic: str, title: str) -> int:
            schema = self._writer.register_schema(
                name=title,
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps({**_OBJECT_SCHEMA, "title": title}).encode("utf-8"),
            )
            return self._writer.register_channel(topic, MessageEncoding.JSON, schema)

        self._channels = {
            CAMERA_TOPIC: ros(CAMERA_TOPIC, COMPRESSED_IMAGE_TYPE),
            TWIST_TOPIC: ros(TWIST_TOPIC, TWIST_TYPE),
            COMMAND_TOPIC: json_channel(COMMAND_TOPIC, "agrivln.live.Command"),
            DECISION_TOPIC: json_channel(DECISION_TOPIC, "agrivln.live.Decision"),
        }
        self._closed = False

    def _add(self, topic: str, data: bytes, unix_time_s: float) -> None:
        time_ns = int(unix_time_s * 1e9)
        with self._lock:
            if self._closed:
                return
            self._writer.add_message(
                self._channels[topic],
                log_time=time_ns,
                data=data,
                publish_time=time_ns,
                sequence=self._sequence[topic],
            )
            self._sequence[topic] += 1
            self.counts[topic] += 1

    def frame(self, jpeg: bytes, unix_time_s: float) -> None:
        """One camera image (JPEG)."""
        self._add(CAMERA_TOPIC, compressed_image_cdr(jpeg, unix_time_s), unix_time_s)

    def command(self, command: Command) -> None:
        """One command, as a Twist and as JSON with its cause."""
        self._add(TWIST_TOPIC, twist_cdr(command), command.unix_time_s)
        data = json.dumps(command.to_record(), ensure_ascii=False).encode("utf-8")
        self._add(COMMAND_TOPIC, data, command.unix_time_s)

    def decision(self, step: dict[str, Any], unix_time_s: float) -> None:
        """One decision step (the record's step object)."""
        data = json.dumps(step, ensure_ascii=False, default=str).encode("utf-8")
        self._add(DECISION_TOPIC, data, unix_time_s)

    def close(self) -> None:
        """Write the summary and close the file."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()
