#!/usr/bin/env python3
"""Cross-check a macfn bag with the reference Python readers.

Usage: check_with_python_mcap.py BAG_DIR [TYPE ...]
BAG_DIR is a rosbag2 bag directory (metadata.yaml and the MCAP files it lists), as the
recorder writes it. Needs `mcap`, `mcap-ros2-support`, `rosbags` and rclpy (requirements.txt).

- Each listed file, with mcap + mcap_ros2: header profile "ros2", summary statistics, the
  `rosbag2` metadata record holding the *bare* BagMetadata node (top-level `version`, as
  rosbag2's MCAP storage plugin decodes it), every message decoded from our schema text.
- The directory, with rosbags' rosbag2 `Reader(BAG_DIR)`: opens it, every message deserialised
  with the Jazzy type store, per-topic counts equal to metadata.yaml's.
- Type hashes: each channel's `topic_type_hash` and rosbags' digest (metadata.yaml's
  `type_description_hash`) equal what rclpy's type support reports for the type (the hash
  rmw announces for a publisher of it); the hashes of the TYPEs given (pkg/msg/Type) are
  printed too.
Prints {"mcap": {topic: count}, "rosbags": {topic: count}, "hashes": {type: hash}} as JSON.
"""
import ctypes
import importlib
import json
import sys
from collections import Counter
from pathlib import Path

import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore


class _TypeHash(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint8), ("value", ctypes.c_uint8 * 32)]


class _MessageTypeSupport(ctypes.Structure):
    # rosidl_message_type_support_t (Jazzy): identifier, data, func, get_type_hash_func, ...
    _fields_ = [("identifier", ctypes.c_char_p), ("data", ctypes.c_void_p), ("func", ctypes.c_void_p), ("get_type_hash", ctypes.c_void_p)]


def rclpy_type_hash(type_name: str) -> str:
    """The RIHS01 hash of `pkg/msg/Type` from the type support rclpy loads for it."""
    from rclpy.type_support import check_for_type_support

    pkg, _, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    check_for_type_support(cls)
    capsule = cls._TYPE_SUPPORT
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_ptr = ctypes.pythonapi.PyCapsule_GetPointer
    get_ptr.restype, get_ptr.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    ptr = get_ptr(capsule, get_name(capsule))
    ts = _MessageTypeSupport.from_address(ptr)
    fn = ctypes.CFUNCTYPE(ctypes.POINTER(_TypeHash), ctypes.c_void_p)(ts.get_type_hash)
    h = fn(ptr).contents
    return f"RIHS{h.version:02d}_{bytes(h.value).hex()}"


def check_file(path: Path, counts: Counter, hashes: dict) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        assert profile == "ros2", f"{path}: profile is {profile!r}, expected 'ros2'"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary statistics"
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 1, f"{path}: {len(records)} rosbag2 metadata records"
        node = yaml.safe_load(records[0].metadata["serialized_metadata"])
        assert "rosbag2_bagfile_information" not in node, f"{path}: wrapped rosbag2 record"
        assert node["version"] == 9 and node["storage_identifier"] == "mcap", f"{path}: {node}"
        assert node["message_count"] == summary.statistics.message_count
        assert node["relative_file_paths"] == [path.name]
        for ch in summary.channels.values():
            want = hashes.setdefault(summary.schemas[ch.schema_id].name, rclpy_type_hash(summary.schemas[ch.schema_id].name))
            assert ch.metadata["topic_type_hash"] == want, f"{path}: {ch.topic}: {ch.metadata['topic_type_hash']} vs rclpy {want}"
    n = 0
    with open(path, "rb") as f:
        for m in read_ros2_messages(f):
            msg = m.ros_msg
            if m.channel.topic.endswith("/observation") or m.channel.topic == "/macfn/state":
                assert len(msg.position) > 0, f"empty position on {m.channel.topic}"
            counts[m.channel.topic] += 1
            n += 1
    assert n == summary.statistics.message_count


def main(bag: str, types: list) -> None:
    bag_dir = Path(bag)
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    mcap_counts: Counter = Counter()
    hashes: dict = {}
    for name in meta["relative_file_paths"]:
        check_file(bag_dir / name, mcap_counts, hashes)

    for t in types:
        hashes.setdefault(t, rclpy_type_hash(t))
    store = get_typestore(Stores.ROS2_JAZZY)
    ros_counts: Counter = Counter()
    with Reader(bag_dir) as reader:
        assert reader.message_count == meta["message_count"], (reader.message_count, meta["message_count"])
        for conn in reader.connections:
            assert conn.digest == hashes[conn.msgtype], f"{conn.topic}: digest {conn.digest} vs rclpy {hashes[conn.msgtype]}"
        for conn, _t, raw in reader.messages():
            store.deserialize_cdr(raw, conn.msgtype)
            ros_counts[conn.topic] += 1
    listed = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert {k: v for k, v in listed.items() if v} == dict(ros_counts), (listed, ros_counts)
    assert mcap_counts == ros_counts
    print(json.dumps({"mcap": dict(sorted(mcap_counts.items())), "rosbags": dict(sorted(ros_counts.items())), "hashes": hashes}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
