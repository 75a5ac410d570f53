"""The ROS 2 route as far as this machine allows: no ROS 2 here, so the Twist's CDR is checked
with rosbags' ROS 2 type store, and the Zenoh publication (key expression, attachment,
liveliness tokens) with a Zenoh subscriber in the same process."""

from __future__ import annotations

import struct
import threading
import time

from agrivln.actions import Action
from agrivln.live import Speeds
from agrivln.live._commands import command_for
from agrivln.live._ros2 import (
    ZenohTwistSink,
    attachment,
    read_twist,
    rmw_zenoh_topic_key,
    twist_cdr,
    type_hash,
)

# The type hash rmw_zenoh puts in Twist's key expression (Jazzy and later), as published
# with rmw_zenoh examples; rosbags computes it from the type description (REP 2011).
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"


def _command(action: Action, seq: int = 0):
    return command_for(action, Speeds(), seq=seq, time_s=0.0, unix_time_s=time.time())


def test_twist_cdr_round_trips_through_the_ros2_type_store() -> None:
    """Each action's Twist deserializes (rosbags, ROS 2 CDR) to the speeds of the command,
    with the 4-byte little-endian CDR header and 48 bytes of six float64s."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for action, expected in (
        (Action.FORWARD, (1.3, 0.0)),
        (Action.LEFT_ROTATE, (0.0, 0.5235987755982988)),
        (Action.RIGHT_ROTATE, (0.0, -0.5235987755982988)),
        (Action.STOP, (0.0, 0.0)),
    ):
        data = twist_cdr(_command(action))
        assert len(data) == 52 and data[:4] == b"\x00\x01\x00\x00"
        message = store.deserialize_cdr(data, "geometry_msgs/msg/Twist")
        assert (message.linear.x, message.angular.z) == expected
        assert (message.linear.y, message.linear.z, message.angular.x, message.angular.y) == (
            0,
        ) * 4
        assert read_twist(data) == expected


def test_the_key_expression_and_attachment_follow_rmw_zenoh() -> None:
    """Key ``<domain>/<topic>/<dds type>/<type hash>``; attachment 33 bytes (two int64 LE and
    the GID with its varint length)."""
    assert type_hash("geometry_msgs/msg/Twist") == TWIST_HASH
    assert (
        rmw_zenoh_topic_key("/cmd_vel")
        == f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    )
    assert rmw_zenoh_topic_key("/robot1/cmd_vel", 7).startswith("7/robot1/cmd_vel/")
    gid = bytes(range(16))
    data = attachment(5, 1_700_000_000_000_000_000, gid)
    assert len(data) == 33
    assert struct.unpack("<qq", data[:16]) == (5, 1_700_000_000_000_000_000) and data[16] == 16
    assert data[17:] == gid
    import zenoh.ext

    serialized = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(5), zenoh.ext.Int64(1_700_000_000_000_000_000), gid)
    )
    assert serialized.to_bytes() == data  # Zenoh's own serializer agrees


def test_a_zenoh_subscriber_receives_every_twist_in_order_with_liveliness() -> None:
    """The sink publishes on rmw_zenoh's key; a subscriber in this process receives the
    Twists in order with increasing sequence numbers, and sees the node's and publisher's
    liveliness tokens."""
    import zenoh

    session = zenoh.open(zenoh.Config())
    received: list[tuple[str, bytes, bytes]] = []
    tokens: list[str] = []
    got = threading.Event()

    def on_sample(sample) -> None:
        received.append(
            (str(sample.key_expr), sample.payload.to_bytes(), sample.attachment.to_bytes())
        )
        if len(received) == 4:
            got.set()

    subscriber = session.declare_subscriber("0/cmd_vel/**", on_sample)
    watcher = session.liveliness().declare_subscriber(
        "@ros2_lv/0/**", lambda s: tokens.append(str(s.key_expr)), history=True
    )
    sink = ZenohTwistSink("/cmd_vel", domain_id=0, session=session)
    try:
        actions = [Action.FORWARD, Action.LEFT_ROTATE, Action.RIGHT_ROTATE, Action.STOP]
        for seq, action in enumerate(actions):
            sink.send(_command(action, seq))
            assert sink.flush(5.0)
        assert got.wait(5.0)
    finally:
        sink.close()
        subscriber.undeclare()
        watcher.undeclare()
        session.close()
    assert {key for key, _, _ in received} == {rmw_zenoh_topic_key("/cmd_vel")}
    speeds = [read_twist(payload) for _, payload, _ in received]
    assert speeds == [Speeds().velocity(a) for a in actions]
    sequence = [struct.unpack("<q", att[:8])[0] for _, _, att in received]
    assert sequence == [1, 2, 3, 4]
    assert any("/NN/%/%/agrivln_live" in t for t in tokens)
    assert any(
        f"/MP/%/%/agrivln_live/%cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}/" in t
        for t in tokens
    )
