"""Plays a run for the recorder tests (tests/tests/recorder.rs): publishes the messages of a
JSON scenario on the contract's topics over real DDS, against a real `macfn record`, and
prints `SIGNAL <label>` lines and one `REPORT <json>` line on stdout.

Usage: recorder_player.py SCENARIO.json

Scenario: {"n_agents": n, "timeout": s, "ops": [op, ...]}. Publishers exist for every
contract topic of n agents (QoS from msgs/topics.toml), plus a subscription to /macfn/bag.
Messages are given in the normalised form that recorder_dump.py prints:
  String {"data": s}; JointState {"stamp": [sec, ns], "frame": f, "name": [..],
  "position": [..], "velocity": [..], "effort": [..]}; Clock {"stamp": [sec, ns]};
  UInt8MultiArray {"hex": "..."}.
Ops:
  {"op": "pub", "topic": t, "type": "String"|"JointState"|"Clock"|"UInt8MultiArray", "msg": {...}}
  {"op": "wait_ready"}       wait for BagEvent ready and for the recorder to match every publisher
  {"op": "wait_closed", "command": c}   wait for BagEvent closed of command c
  {"op": "sleep", "s": t}
  {"op": "signal", "label": s}          print `SIGNAL s` (the Rust test reacts)
Report: {"ok": bool, "error": str|null, "bag_events": [BagEvent...]}.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import tomllib
import traceback
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import SingleThreadedExecutor
from macfn_bridge.contract import load_contract
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8MultiArray

ROOT = Path(__file__).resolve().parent.parent.parent
CONTRACT = tomllib.loads((ROOT / "msgs" / "topics.toml").read_text())
TOPICS: dict[str, str] = CONTRACT["topics"]
# The one QoS definition, shared with the bridge.
CONTRACT_QOS = load_contract(ROOT / "msgs" / "topics.toml")
TYPES = {"String": String, "JointState": JointState, "Clock": Clock, "UInt8MultiArray": UInt8MultiArray}
KEY_TYPES = {
    "task": "String", "episode": "String", "command": "String", "state": "JointState",
    "reward": "JointState", "clock": "Clock", "observation": "JointState",
    "action": "JointState", "policy": "UInt8MultiArray", "status": "String",
}


def qos(key: str) -> QoSProfile:
    return CONTRACT_QOS.qos(key)


def stamp(v: list[int]) -> Time:
    return Time(sec=int(v[0]), nanosec=int(v[1]))


def build(type_name: str, m: dict[str, Any]) -> Any:
    if type_name == "String":
        return String(data=m["data"])
    if type_name == "Clock":
        return Clock(clock=stamp(m["stamp"]))
    if type_name == "UInt8MultiArray":
        return UInt8MultiArray(data=bytes.fromhex(m["hex"]))
    js = JointState()
    js.header.stamp = stamp(m["stamp"])
    js.header.frame_id = m["frame"]
    js.name = list(m["name"])
    js.position = [float(x) for x in m["position"]]
    js.velocity = [float(x) for x in m["velocity"]]
    js.effort = [float(x) for x in m["effort"]]
    return js


def main(path: str) -> None:
    scenario = json.loads(Path(path).read_text())
    n = scenario["n_agents"]
    timeout = float(scenario.get("timeout", 20.0))
    rclpy.init()
    node = rclpy.create_node("recorder_player")
    pubs: dict[str, Any] = {}
    for key, type_name in KEY_TYPES.items():
        names = [TOPICS[key].replace("{i}", str(i)) for i in range(n)] if "{i}" in TOPICS[key] else [TOPICS[key]]
        for name in names:
            pubs[name] = node.create_publisher(TYPES[type_name], name, qos(key))
    events: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_bag(m: String) -> None:
        with lock:
            events.append(json.loads(m.data))

    node.create_subscription(String, TOPICS["bag"], on_bag, qos("bag"))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()

    def wait(what: str, cond: Any) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
            time.sleep(0.01)

    def has_event(pred: Any) -> bool:
        with lock:
            return any(pred(e) for e in events)

    report: dict[str, Any] = {"ok": True, "error": None}
    try:
        for op in scenario["ops"]:
            kind = op["op"]
            if kind == "pub":
                pubs[op["topic"]].publish(build(op["type"], op["msg"]))
            elif kind == "wait_ready":
                wait("BagEvent ready", lambda: has_event(lambda e: e.get("event") == "ready"))
                # The recorder subscribes to the per-agent topics after the task; wait for all.
                wait("the recorder's subscriptions", lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
            elif kind == "wait_closed":
                c = op["command"]
                wait(f"BagEvent closed of command {c}", lambda: has_event(lambda e: e.get("event") == "closed" and e.get("command") == c))
            elif kind == "sleep":
                time.sleep(float(op["s"]))
            elif kind == "signal":
                print(f"SIGNAL {op['label']}", flush=True)
            else:
                raise ValueError(f"unknown op {kind}")
    except Exception as e:  # noqa: BLE001 - reported to the Rust test
        report = {"ok": False, "error": f"{e}\n{traceback.format_exc()}"}
    with lock:
        report["bag_events"] = list(events)
    print("REPORT " + json.dumps(report), flush=True)
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main(sys.argv[1])
