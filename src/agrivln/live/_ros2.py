"""ROS 2 messages and the ROS 2 sink: ``geometry_msgs/msg/Twist`` over Zenoh, as ``rmw_zenoh``
carries it.

Why this route: a ROS 2 user (Jazzy or newer, or Humble with the ``rmw_zenoh`` package) runs
their robot with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` and the Zenoh router
(``ros2 run rmw_zenoh_cpp rmw_zenohd``); agrivln then publishes straight into their ROS 2
graph from plain Python (``eclipse-zenoh`` and ``rosbags`` from PyPI), with no ROS 2
installation, no rosbridge server and no build of agrivln's code on the robot. rclpy is not
on PyPI, and rosbridge needs an extra server node on the robot.

What goes on the wire, as ``rmw_zenoh_cpp`` does it (its ``docs/design.md`` and
``liveliness_utils.cpp``, ``attachment_helpers.cpp``):

- the key expression ``<domain>/<topic without its leading slash>/geometry_msgs::msg::dds_::Twist_/<type hash>``,
  the type hash being ``RIHS01_`` and the SHA-256 of the type description (REP 2011);
- the payload: the message in CDR (little-endian, with its 4-byte encapsulation header);
- an attachment on every sample: the sequence number (int64), the source timestamp (int64
  nanoseconds since the Unix epoch) and the publisher's 16-byte GID, in Zenoh's serialization;
- liveliness tokens for the node (``NN``) and the publisher (``MP``) under ``@ros2_lv``, so
  that ``ros2 topic list`` and ``ros2 topic info`` see the publisher.
"""

from __future__ import annotations

import os
import sys
import time
from functools import lru_cache
from typing import IO, Any

from agrivln.live._commands import Command
from agrivln.live._sinks import (
    DEFAULT_COMMAND_HZ,
    DEFAULT_FINAL_STOP_S,
    SinkError,
    ThreadedSink,
    missing_extra,
)

__all__ = [
    "DEFAULT_TOPIC",
    "TWIST_TYPE",
    "ZenohTwistSink",
    "message_definition",
    "rmw_zenoh_topic_key",
    "twist_cdr",
    "type_hash",
]

DEFAULT_TOPIC = "/cmd_vel"
"""The ROS 2 topic of the commands unless ``--sink ros2:/TOPIC`` names another."""

TWIST_TYPE = "geometry_msgs/msg/Twist"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"

_QOS_DEFAULT = "::,:,:,:,,"
"""``rmw_zenoh``'s spelling of the default QoS (reliable, volatile, keep last 10): every
field equal to the default is left empty."""


@lru_cache(maxsize=1)
def _typestore() -> Any:
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise missing_extra("rosbags", "ROS 2 messages (the ros2 sink, MCAP recording)") from None
    # Humble's definitions of Twist, CompressedImage and Header are those of every later
    # release (their type hashes agree).
    return get_typestore(Stores.ROS2_HUMBLE)


def message_definition(type_name: str) -> str:
    """The ROS 2 ``.msg`` text of ``type_name`` with its dependencies (MCAP's ``ros2msg``)."""
    return _typestore().generate_msgdef(type_name, ros_version=2)[0]


def type_hash(type_name: str) -> str:
    """The REP 2011 type hash ``RIHS01_<sha256>`` of ``type_name``."""
    return _typestore().hash_rihs01(type_name)


def _stamp(unix_time_s: float) -> dict[str, int]:
    sec = int(unix_time_s)
    return {"sec": sec, "nanosec": round((unix_time_s - sec) * 1e9) % 1_000_000_000}


def twist_cdr(command: Command) -> bytes:
    """The command as a CDR ``geometry_msgs/msg/Twist`` (linear.x forward, angular.z left)."""
    store = _typestore()
    vector = store.types["geometry_msgs/msg/Vector3"]
    twist = store.types[TWIST_TYPE](
        linear=vector(x=float(command.linear_m_s), y=0.0, z=0.0),
        angular=vector(x=0.0, y=0.0, z=float(command.angular_rad_s)),
    )
    return bytes(store.serialize_cdr(twist, TWIST_TYPE))


def read_twist(data: bytes) -> tuple[float, float]:
    """``(linear.x, angular.z)`` of a CDR Twist (for tests and tools)."""
    message = _typestore().deserialize_cdr(data, TWIST_TYPE)
    return float(message.linear.x), float(message.angular.z)


def compressed_image_cdr(jpeg: bytes, unix_time_s: float, frame_id: str = "camera") -> bytes:
    """A CDR ``sensor_msgs/msg/CompressedImage`` holding ``jpeg``."""
    import numpy as np

    store = _typestore()
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](**_stamp(unix_time_s)),
        frame_id=frame_id,
    )
    message = store.types[COMPRESSED_IMAGE_TYPE](
        header=header, format="jpeg", data=np.frombuffer(jpeg, dtype=np.uint8)
    )
    return bytes(store.serialize_cdr(message, COMPRESSED_IMAGE_TYPE))


def dds_type_name(type_name: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (rmw's type name)."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def _check_topic(topic: str) -> str:
    if not topic.startswith("/") or topic.endswith("/") or "//" in topic or len(topic) < 2:
        raise SinkError(
            f"--sink ros2:{topic}: a ROS 2 topic is a fully qualified name such as /cmd_vel"
        )
    return topic


def rmw_zenoh_topic_key(topic: str, domain_id: int = 0, type_name: str = TWIST_TYPE) -> str:
    """The Zenoh key expression ``rmw_zenoh`` uses for ``topic`` of ``type_name``."""
    topic = _check_topic(topic)
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(type_name)}/{type_hash(type_name)}"


def attachment(sequence_number: int, unix_time_ns: int, gid: bytes) -> bytes:
    """The per-sample attachment of ``rmw_zenoh`` (sequence number, source time, GID).

    Zenoh's serialization of ``(int64, int64, [u8; 16])``: two little-endian integers, then
    the GID's length as a varint (16) and its bytes; 33 bytes in all.
    """
    if len(gid) != 16:
        raise ValueError("a ROS 2 GID has 16 bytes")
    import struct

    return struct.pack("<qq", sequence_number, unix_time_ns) + bytes([16]) + gid


def _mangle(name: str) -> str:
    return name.replace("/", "%")


class ZenohTwistSink(ThreadedSink):
    """``geometry_msgs/msg/Twist`` on a ROS 2 topic through Zenoh, in ``rmw_zenoh``'s layout.

    Args:
        topic: the fully qualified topic (``/cmd_vel``).
        domain_id: the ROS domain (``ROS_DOMAIN_ID``, 0 by default).
        connect: Zenoh endpoints to connect to (``tcp/localhost:7447`` is the router
            ``rmw_zenohd`` opens); empty to rely on Zenoh's own discovery only.
        node_name: the node name the liveliness tokens announce.
        session: an open ``zenoh.Session`` to use instead of opening one (tests).
        command_hz: sends a second of the current command (``--command-hz``).

    A Zenoh publication cannot tell whether anyone received it: "delivered" here means handed
    to Zenoh, so the run's delivery rules catch a broken session, not a silent robot.
    """

    def __init__(
        self,
        topic: str = DEFAULT_TOPIC,
        *,
        domain_id: int | None = None,
        connect: tuple[str, ...] = ("tcp/localhost:7447",),
        node_name: str = "agrivln_live",
        session: Any = None,
        log: IO[str] | None = None,
        command_hz: float = DEFAULT_COMMAND_HZ,
        final_stop_s: float = DEFAULT_FINAL_STOP_S,
    ) -> None:
        try:
            import zenoh
        except ImportError:
            raise missing_extra("eclipse-zenoh", "--sink ros2") from None
        self.topic = _check_topic(topic)
        self.domain_id = (
            int(os.environ.get("ROS_DOMAIN_ID", "0")) if domain_id is None else domain_id
        )
        self.key = rmw_zenoh_topic_key(self.topic, self.domain_id)
        self.name = f"ros2:{self.topic}"
        self._owns_session = session is None
        if session is None:
            config = zenoh.Config()
            if connect:
                import json

                config.insert_json5("connect/endpoints", json.dumps(list(connect)))
            session = zenoh.open(config)
            self._warn_without_router(session, connect, log or sys.stderr)
        self._session = session
        zid = str(session.info.zid())
        node_key = f"@ros2_lv/{self.domain_id}/{zid}/0/0/NN/%/%/{node_name}"
        self.liveliness_keys = (
            node_key,
            f"@ros2_lv/{self.domain_id}/{zid}/0/1/MP/%/%/{node_name}/{_mangle(self.topic)}/"
            f"{dds_type_name(TWIST_TYPE)}/{type_hash(TWIST_TYPE)}/{_QOS_DEFAULT}",
        )
        self._tokens = [session.liveliness().declare_token(k) for k in self.liveliness_keys]
        self._publisher = session.declare_publisher(self.key)
        import hashlib

        self.gid = hashlib.sha256(self.liveliness_keys[1].encode()).digest()[:16]
        self._sequence = 0
        super().__init__(log or sys.stderr, command_hz, final_stop_s)

    @staticmethod
    def _warn_without_router(session: Any, connect: tuple[str, ...], log: IO[str]) -> None:
        """Say so when no Zenoh router answers: commands would then reach no ROS 2 node."""
        if not connect:
            return
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            if list(session.info.routers_zid()) or list(session.info.peers_zid()):
                return
            time.sleep(0.05)
        print(
            f"live: ros2 sink: no Zenoh router or peer answers at {', '.join(connect)}; "
            "commands reach no ROS 2 node until one does (start it with `ros2 run "
            "rmw_zenoh_cpp rmw_zenohd`, or pass --zenoh-connect tcp/ROBOT:7447)",
            file=log,
        )

    def _deliver(self, command: Command) -> None:
        self._sequence += 1
        self._publisher.put(
            twist_cdr(command),
            attachment=attachment(self._sequence, time.time_ns(), self.gid),
        )

    def close(self, timeout_s: float | None = None) -> None:
        """Deliver what is pending (for at most ``timeout_s``, by default ``final_stop_s``),
        withdraw the tokens and close the session."""
        super().close(timeout_s)
        try:
            self._publisher.undeclare()
            for token in self._tokens:
                token.undeclare()
        finally:
            if self._owns_session:
                self._session.close()
