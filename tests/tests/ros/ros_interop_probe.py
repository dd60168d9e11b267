"""The rclpy side of tests/tests/ros/ros_interop.rs: plays a stock ROS 2 peer of a macfn node.

Usage: probe.py CONFIG.json     prints one `REPORT <json>` line (exit 0), or `ERROR <text>` (exit 1)

Config: {"ns": the run's namespace ("" default), "agent_ns": the agents' namespace pattern
("" default: the run's), "agents": [i, ...] (whose actions to read), "ops": [op, ...]}. Ops,
in order:
  {"op": "pub", "key": k, "agent": i, "data": s}               std_msgs/String on contract key k
  {"op": "obs", "agent": i, "stamp": [s, ns], "position": [...], "best_effort": b}
        a JointState on /agent_i/observation (best effort: a sensor-style publisher)
  {"op": "raw", "key": k, "agent": i, "type": "JointState"|"String", "hex": h}   serialized bytes as they are
  {"op": "match", "key": k, "agent": i, "best_effort": b, "timeout": t}  waits until our writer is matched
  {"op": "action", "agent": i, "stamp": [s, ns], "timeout": t, "label": l}
        waits for agent i's action with that stamp; report["actions"][l] = true/false
  {"op": "params", "node": fqn, "names": [...], "label": l}    report["params"][l] = {name: value}
  {"op": "list_params", "node": fqn, "label": l}               report["lists"][l] = [names]
  {"op": "set_param", "node": fqn, "name": n, "value": v, "label": l}   report["set"][l] = {"successful", "reason"}
  {"op": "diag", "contains": s, "key": k, "at_least": n, "timeout": t, "label": l}
        waits for a /diagnostics status whose name contains s with int(values[k]) >= n;
        report["diag"][l] = {"level", "name", "hardware_id", "values": {k: v}} (or null on timeout)
  {"op": "sleep", "s": t}
"""

from __future__ import annotations

import json
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "sim_bridge"))

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from macfn_bridge.contract import load_contract  # noqa: E402


def main() -> int:
    cfg = json.loads(Path(sys.argv[1]).read_text())
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    c = load_contract(ROOT / "msgs" / "topics.toml", namespace=cfg.get("ns", ""), agent_namespace=cfg.get("agent_ns", ""))
    rclpy.init()
    node = rclpy.create_node("macfn_interop_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    lock = threading.Lock()
    actions: dict[int, set[tuple[int, int]]] = {}
    diags: list[Any] = []
    best_effort = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=50,
                             durability=DurabilityPolicy.VOLATILE)  # fmt: skip

    def on_action(i: int, m: Any) -> None:
        with lock:
            actions.setdefault(i, set()).add((m.header.stamp.sec, m.header.stamp.nanosec))

    subs = [node.create_subscription(JointState, c.topic("action", i), lambda m, i=i: on_action(i, m), c.qos("action"))
            for i in cfg.get("agents", [])]  # fmt: skip
    reader = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    subs.append(node.create_subscription(DiagnosticArray, c.topic("diagnostics"), lambda m: diags.append(m), reader))
    pubs: dict[tuple[str, int | None, bool], Any] = {}

    def pub(key: str, agent: int | None, kind: Any, be: bool = False) -> Any:
        k = (key, agent, be)
        if k not in pubs:
            pubs[k] = node.create_publisher(kind, c.topic(key, agent), best_effort if be else c.qos(key))
        return pubs[k]

    stop = threading.Event()
    spin = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)], daemon=True)
    spin.start()

    def wait(cond: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.02)
        return bool(cond())

    def call(srv: Any, name: str, req: Any) -> Any:
        cli = node.create_client(srv, name)
        if not cli.wait_for_service(timeout_sec=30):
            raise RuntimeError(f"service {name} not found")
        fut = cli.call_async(req)
        if not wait(fut.done, 20):
            raise RuntimeError(f"no answer from {name}")
        return fut.result()

    def value_of(v: Any) -> Any:
        return {ParameterType.PARAMETER_BOOL: lambda: v.bool_value, ParameterType.PARAMETER_INTEGER: lambda: v.integer_value,
                ParameterType.PARAMETER_DOUBLE: lambda: v.double_value, ParameterType.PARAMETER_STRING: lambda: v.string_value,
                }.get(v.type, lambda: None)()  # fmt: skip

    report: dict[str, Any] = {"actions": {}, "params": {}, "lists": {}, "set": {}, "diag": {}}
    for op in cfg["ops"]:
        kind = op["op"]
        if kind == "pub":
            pub(op["key"], op.get("agent"), String).publish(String(data=op["data"]))
        elif kind == "obs":
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = op["stamp"]
            m.header.frame_id = f"agent_{op['agent']}"
            m.position = [float(x) for x in op["position"]]
            pub("observation", op["agent"], JointState, op.get("best_effort", False)).publish(m)
        elif kind == "raw":
            t = JointState if op.get("type", "JointState") == "JointState" else String
            pub(op["key"], op.get("agent"), t).publish(bytes.fromhex(op["hex"]))
        elif kind == "match":
            t = JointState if op["key"] == "observation" else String
            p = pub(op["key"], op.get("agent"), t, op.get("best_effort", False))
            if not wait(lambda: p.get_subscription_count() > 0, op.get("timeout", 30)):
                raise RuntimeError(f"no reader matched our {op['key']} writer")
        elif kind == "action":
            want = tuple(op["stamp"])
            report["actions"][op["label"]] = wait(lambda: want in actions.get(op["agent"], set()), op.get("timeout", 10))
        elif kind == "params":
            r = call(GetParameters, f"{op['node']}/get_parameters", GetParameters.Request(names=op["names"]))
            report["params"][op["label"]] = {n: value_of(v) for n, v in zip(op["names"], r.values)}
        elif kind == "list_params":
            r = call(ListParameters, f"{op['node']}/list_parameters", ListParameters.Request())
            report["lists"][op["label"]] = sorted(r.result.names)
        elif kind == "set_param":
            v = op["value"]
            pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v) if isinstance(v, int) else \
                ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(v))  # fmt: skip
            r = call(SetParameters, f"{op['node']}/set_parameters", SetParameters.Request(parameters=[Parameter(name=op["name"], value=pv)]))
            report["set"][op["label"]] = {"successful": r.results[0].successful, "reason": r.results[0].reason}
        elif kind == "diag":

            def found() -> Any:
                with lock:
                    for arr in reversed(diags):
                        for s in arr.status:
                            vals = {kv.key: kv.value for kv in s.values}
                            if op["contains"] in s.name and int(vals.get(op["key"], "-1") or "-1") >= op.get("at_least", 0):
                                return {"level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                                        "name": s.name, "hardware_id": s.hardware_id, "values": vals}  # fmt: skip
                return None

            wait(lambda: found() is not None, op.get("timeout", 15))
            report["diag"][op["label"]] = found()
        elif kind == "sleep":
            time.sleep(op["s"])
        else:
            raise RuntimeError(f"unknown op {kind}")
    stop.set()
    spin.join()
    print("REPORT " + json.dumps(report), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception:  # noqa: BLE001 - the test prints it
        print("ERROR " + traceback.format_exc().replace("\n", " | "), flush=True)
        sys.exit(1)
