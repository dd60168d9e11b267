"""Plays the bridge (and the trainer's policy publisher) for the agent-node tests
(tests/tests/agent_node.rs): runs a JSON scenario of ops against real `macfn agent`
processes over real DDS and prints one line `REPORT <json>` on stdout at the end.

Usage: agent_driver.py SCENARIO.json

Scenario: {"domains": [d, ...], "agents": [i, ...], "ops": [op, ...], "timeout": s}.
For every domain the driver has its own rclpy Context with, per agent index in
`agents`, publishers on /agent_i/observation and /agent_i/policy and subscriptions
to /agent_i/action and /agent_i/status, plus /macfn/task and /macfn/episode.
Each op names its domain with "domain" (default: the first). Ops:

  {"op": "task", "task": {...TaskInfo}}            publish TaskInfo (latched)
  {"op": "discover", "agent": i, "obs": true, "policy": false, "status": true}
        wait until the agent's observation reader (and the episode reader) matched our
        publishers, its action writer matched our reader, and (status) its latched
        status arrived: the node has the task and is serving
  {"op": "signal", "label": s}                    print `SIGNAL s` (the Rust test reacts)
  {"op": "start", "episode": e, "stamp": [sec, ns], "mode": "greedy"|"sample"}
  {"op": "end", "episode": e, "stamp": [sec, ns], "steps": n}
  {"op": "obs", "agent": i, "stamp": [sec, ns], "position": [...], "topic_agent": j,
   "frame": "agent_j", "expect": true}
        publish an observation (on /agent_<topic_agent>/observation, default agent);
        position entries may be the strings "nan", "inf", "-inf"; with expect, wait
        until an action with that stamp arrived on /agent_<agent>/action
  {"op": "wait_actions", "agent": i, "count": n}  wait until n actions arrived
  {"op": "policy", "agent": i, "file": path}      publish the file's bytes (latched)
  {"op": "wait_status", "agent": i, "until": {field: value, ...}, "at_least": {...}}
        wait until the newest status matches
  {"op": "snapshot", "label": s, "agent": i}      record the newest status under s
  {"op": "quiet", "s": t}                         let the graph run t seconds (negative checks)

Report: {"ok": bool, "error": str|null, "actions": {"<domain>/<i>": [{"stamp": [s, ns],
"frame": f, "effort": [...], "names": [...], "after": label-of-last-op-index}]},
"statuses": {"<domain>/<i>": [status...]}, "snapshots": {label: status}}.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from macfn_bridge.contract import load_contract
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8MultiArray

ROOT = Path(__file__).resolve().parent.parent.parent
# The contract as the bridge reads it: names (under MACFN_NAMESPACE if set) and the one
# QoS definition.
CONTRACT_QOS = load_contract(ROOT / "msgs" / "topics.toml")
TOPICS: dict[str, str] = CONTRACT_QOS.topics


def topic(key: str, i: int | None = None) -> str:
    t = TOPICS[key]
    return t.replace("{i}", str(i)) if i is not None else t


def qos(key: str) -> QoSProfile:
    return CONTRACT_QOS.qos(key)


class Domain:
    """One rclpy context/node in one ROS domain, playing the bridge and the trainer."""

    def __init__(self, domain: int, agents: list[int], log: list[str]):
        self.domain = domain
        self.lock = threading.Lock()
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(f"agent_driver_{domain}", context=self.ctx)
        nd = self.node
        self.log = log
        self.pub_task = nd.create_publisher(String, topic("task"), qos("task"))
        self.pub_ep = nd.create_publisher(String, topic("episode"), qos("episode"))
        self.pub_obs: dict[int, Any] = {}
        self.pub_pol: dict[int, Any] = {}
        self.sub_act: dict[int, Any] = {}
        self.sub_st: dict[int, Any] = {}
        self.actions: dict[int, list[dict[str, Any]]] = {}
        self.statuses: dict[int, list[dict[str, Any]]] = {}
        self.phase = "init"
        for i in agents:
            self.add_agent(i)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(nd)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def add_agent(self, i: int) -> None:
        nd = self.node
        self.pub_obs[i] = nd.create_publisher(JointState, topic("observation", i), qos("observation"))
        self.pub_pol[i] = nd.create_publisher(UInt8MultiArray, topic("policy", i), qos("policy"))
        self.actions[i], self.statuses[i] = [], []
        self.sub_act[i] = nd.create_subscription(JointState, topic("action", i), lambda m, i=i: self.on_action(i, m), qos("action"))
        self.sub_st[i] = nd.create_subscription(String, topic("status", i), lambda m, i=i: self.on_status(i, m), qos("status"))

    def on_action(self, i: int, m: JointState) -> None:
        with self.lock:
            self.actions[i].append({
                "stamp": [m.header.stamp.sec, m.header.stamp.nanosec],
                "frame": m.header.frame_id,
                "effort": list(m.effort),
                "names": list(m.name),
                "position": list(m.position),
                "after": self.phase,
            })  # fmt: skip

    def on_status(self, i: int, m: String) -> None:
        with self.lock:
            self.statuses[i].append(json.loads(m.data))

    def latest_status(self, i: int) -> dict[str, Any] | None:
        with self.lock:
            return self.statuses[i][-1] if self.statuses[i] else None

    def has_action(self, i: int, stamp: list[int]) -> bool:
        with self.lock:
            return any(a["stamp"] == stamp for a in self.actions[i])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def wait_for(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.003)


def run(scenario: dict[str, Any], report: dict[str, Any]) -> None:
    domains = {d: Domain(d, scenario["agents"], []) for d in scenario["domains"]}
    report["_domains"] = domains
    first = scenario["domains"][0]
    timeout = float(scenario.get("timeout", 10.0))
    for n, op in enumerate(scenario["ops"]):
        d = domains[op.get("domain", first)]
        kind = op["op"]
        for dd in domains.values():
            with dd.lock:
                dd.phase = op.get("phase", dd.phase)
        if kind == "task":
            d.pub_task.publish(String(data=json.dumps(op["task"])))
        elif kind == "discover":
            i = op["agent"]
            conds = [
                ("task reader", lambda: d.pub_task.get_subscription_count() > 0),
                ("episode reader", lambda: d.pub_ep.get_subscription_count() > 0),
            ]
            if op.get("obs", True):
                conds.append((f"agent {i} observation reader", lambda: d.pub_obs[i].get_subscription_count() > 0))
                conds.append((f"agent {i} action writer", lambda: d.sub_act[i].get_publisher_count() > 0))
            if op.get("policy", False):
                conds.append((f"agent {i} policy reader", lambda: d.pub_pol[i].get_subscription_count() > 0))
            if op.get("status", True):
                conds.append((f"agent {i} status", lambda: d.latest_status(i) is not None))
            for what, c in conds:
                wait_for(c, float(op.get("timeout", 20.0)), f"{what} in domain {d.domain}")
        elif kind == "signal":
            print(f"SIGNAL {op['label']}", flush=True)
        elif kind in ("start", "end"):
            sec, ns = op["stamp"]
            ev: dict[str, Any] = {"event": kind, "episode": op.get("episode", 0), "command": op.get("command", 1),
                                  "stamp": {"sec": sec, "nanosec": ns}}  # fmt: skip
            if kind == "start":
                ev.update(seed=op.get("seed", 0), mode=op.get("mode", "sample"))
            else:
                ev.update(status="complete", reason="", steps=op.get("steps", 0), **{"return": 0.0})
            d.pub_ep.publish(String(data=json.dumps(ev)))
        elif kind == "obs":
            i = op["agent"]
            j = op.get("topic_agent", i)
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = op["stamp"]
            m.header.frame_id = op.get("frame", f"agent_{j}")
            m.position = [float(v) for v in op["position"]]
            m.name = [f"o{k}" for k in range(len(m.position))]
            if j not in d.pub_obs:
                raise KeyError(f"op {n}: no publisher for agent {j} (list it in 'agents')")
            d.pub_obs[j].publish(m)
            if op.get("expect", False):
                wait_for(lambda: d.has_action(i, op["stamp"]), timeout, f"op {n}: agent {i}'s action for stamp {op['stamp']}")
        elif kind == "wait_actions":
            i = op["agent"]
            wait_for(lambda: len(d.actions[i]) >= op["count"], timeout, f"op {n}: {op['count']} actions of agent {i}")
        elif kind == "policy":
            data = Path(op["file"]).read_bytes()
            d.pub_pol[op["agent"]].publish(UInt8MultiArray(data=data))
        elif kind == "wait_status":
            i = op["agent"]

            def ok() -> bool:
                s = d.latest_status(i)
                return s is not None and all(s.get(k) == v for k, v in op.get("until", {}).items()) and all(
                    s.get(k, -1) >= v for k, v in op.get("at_least", {}).items()
                )

            wait_for(ok, float(op.get("timeout", timeout)), f"op {n}: agent {i}'s status to match {op} (newest: {d.latest_status(i)})")
        elif kind == "snapshot":
            report["snapshots"][op["label"]] = d.latest_status(op["agent"])
        elif kind == "quiet":
            time.sleep(float(op["s"]))
        else:
            raise ValueError(f"op {n}: unknown op {kind!r}")


def main() -> int:
    scenario = json.loads(Path(sys.argv[1]).read_text())
    report: dict[str, Any] = {"ok": False, "error": None, "actions": {}, "statuses": {}, "snapshots": {}}
    try:
        run(scenario, report)
        report["ok"] = True
    except Exception as e:  # noqa: BLE001 - reported to the Rust test
        report["error"] = f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    domains: dict[int, Domain] = report.pop("_domains", {})
    for dom, d in domains.items():
        with d.lock:
            for i in d.actions:
                report["actions"][f"{dom}/{i}"] = list(d.actions[i])
                report["statuses"][f"{dom}/{i}"] = list(d.statuses[i])
    print("REPORT " + json.dumps(report), flush=True)
    for d in domains.values():
        d.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
