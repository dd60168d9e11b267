"""Dumps every message of MCAP bags as decoded by the reference Python readers (`mcap` +
`mcap-ros2-support`), one JSON object per line, for tests/tests/ros/recorder/.

Usage: recorder_dump.py FILE.mcap [...]

Per message: {"file", "topic", "type", "sequence", "log_time", "publish_time", "msg"} with
`msg` in the normalised form recorder_player.py takes, except that JointState's float
arrays are IEEE-754 bit patterns (u64), so that no JSON float parsing can blur them. Asserts the ros2 profile, the
summary statistics and the rosbag2 metadata record of each file.
"""

from __future__ import annotations

import json
import struct
import sys
from typing import Any

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def bits(xs: Any) -> list[int]:
    """IEEE-754 bit patterns: exact through any JSON parser."""
    return [struct.unpack("<Q", struct.pack("<d", float(x)))[0] for x in xs]


def norm(type_name: str, m: Any) -> dict[str, Any]:
    if type_name == "std_msgs/msg/String":
        return {"data": m.data}
    if type_name == "rosgraph_msgs/msg/Clock":
        return {"stamp": [m.clock.sec, m.clock.nanosec]}
    if type_name == "std_msgs/msg/UInt8MultiArray":
        return {"hex": bytes(m.data).hex()}
    if type_name == "sensor_msgs/msg/JointState":
        h = m.header
        return {
            "stamp": [h.stamp.sec, h.stamp.nanosec], "frame": h.frame_id, "name": list(m.name),
            "position": bits(m.position), "velocity": bits(m.velocity), "effort": bits(m.effort),
        }
    raise ValueError(f"unexpected type {type_name}")


def main(paths: list[str]) -> None:
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            profile = reader.get_header().profile
            assert profile == "ros2", f"{path}: profile is {profile!r}"
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None, f"{path}: no summary statistics"
            assert "rosbag2" in [m.name for m in reader.iter_metadata()], f"{path}: no rosbag2 metadata"
            count = 0
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                count += 1
                print(json.dumps({
                    "file": path, "topic": channel.topic, "type": schema.name, "sequence": message.sequence,
                    "log_time": message.log_time, "publish_time": message.publish_time,
                    "msg": norm(schema.name, decoded),
                }))
            assert count == summary.statistics.message_count, f"{path}: {count} != statistics"


if __name__ == "__main__":
    main(sys.argv[1:])
