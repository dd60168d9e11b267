#!/usr/bin/env python3
"""Cross-check a macfn bag with the reference Python readers.

Usage: check_with_python_mcap.py FILE.mcap
Needs the `mcap` and `mcap-ros2-support` packages. Asserts the header profile is "ros2",
decodes every message with mcap_ros2 (which parses our schema text), and prints the
message count per topic as JSON.
"""
import json
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages


def main(path: str) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        assert profile == "ros2", f"profile is {profile!r}, expected 'ros2'"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "no summary statistics"
        names = [m.name for m in reader.iter_metadata()]
        assert "rosbag2" in names, f"no rosbag2 metadata record (have {names})"
    counts: Counter = Counter()
    with open(path, "rb") as f:
        for m in read_ros2_messages(f):
            msg = m.ros_msg
            if m.channel.topic.endswith("/observation") or m.channel.topic == "/macfn/state":
                assert len(msg.position) > 0, f"empty position on {m.channel.topic}"
            counts[m.channel.topic] += 1
    assert sum(counts.values()) == summary.statistics.message_count
    print(json.dumps(dict(sorted(counts.items()))))


if __name__ == "__main__":
    main(sys.argv[1])
