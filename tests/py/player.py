"""The scenario player: the Python half of the one cross-process harness (tests/README.md).

As a program it plays a JSON scenario of ops on the contract's topics over real DDS against
real macfn processes, for the Rust tests (tests/src/player.rs writes the scenario and reads
the report); as a module it gives the benches the same pieces (the domain table, endpoints
on the contract's topics, process start and stop).

Usage: player.py SCENARIO.json      prints `SIGNAL <label>` lines and one `REPORT <json>` line

Scenario: {"domains": [d, ...], "agents": [i, ...], "publish": [key, ...], "subscribe":
[key, ...], "timeout": s, "ops": [op, ...]}. Keys are the contract's (msgs/topics.toml):
per-agent keys get one topic per index in `agents`. Every domain has its own rclpy context
with those publishers and subscriptions (QoS from the contract; readers of latched topics
keep 100 messages, so that no status or bag event is lost on our side). Topic names follow
MACFN_NAMESPACE. Each op names its domain with "domain" (default: the first) and may set
"phase", the label that every message received from then on carries. Ops:

  {"op": "pub", "topic": name, "type": "String"|"JointState"|"Clock"|"UInt8MultiArray", "msg": {...}}
        messages in the normalised form: String {"data": s}; JointState {"stamp": [sec, ns],
        "frame": f, "name": [..], "position": [..], "velocity": [..], "effort": [..]}
        (floats may be "nan", "inf", "-inf"); Clock {"stamp": [sec, ns]}; UInt8MultiArray {"hex": ".."}
  {"op": "task", "task": {...}}                      TaskInfo on the task topic (latched)
  {"op": "start"|"end", "episode": e, "stamp": [sec, ns], "mode": m, "steps": n}   episode events
  {"op": "obs", "agent": i, "stamp": [sec, ns], "position": [...], "topic_agent": j, "frame": f,
   "expect": true}  an observation on /agent_<topic_agent>/observation; with expect, waits for
        agent i's action with that stamp
  {"op": "policy", "agent": i, "file": path}         the file's bytes on agent i's policy topic
  {"op": "discover", "agent": i, "obs": true, "policy": false, "status": true}
        waits until agent i's readers (task, episode, observation, policy) matched our
        writers, its action writer matched our reader, and its latched status arrived
  {"op": "wait_ready"}      waits for BagEvent ready and for every publisher of ours to be matched
  {"op": "wait_closed", "command": c}                waits for BagEvent closed of command c
  {"op": "wait_actions", "agent": i, "count": n}     waits until n actions of agent i arrived
  {"op": "wait_status", "agent": i, "until": {field: value}, "at_least": {field: value}}
        waits until agent i's newest status matches
  {"op": "snapshot", "label": s, "agent": i}         records agent i's newest status under s
  {"op": "acked", "timeout": s}   waits until every reader acknowledged every message we published
  {"op": "counts", "label": s}    records the matched readers (writers) of each of our writers (readers)
  {"op": "signal", "label": s, "wait": false}        prints `SIGNAL s`; with wait, reads a line
        from stdin before going on (the Rust test answers once it has acted)
  {"op": "sleep", "s": t}         lets the graph run t seconds (pacing, or a window for a negative check)

Report: {"ok": bool, "error": str|null, "received": {"<domain>/<key>[/<i>]": [message...]},
"snapshots": {label: status}, "counts": {label: {"<key>[/<i>]": n}}}; each received message
is in the normalised form (UInt8MultiArray: {"len": n}) plus "phase".
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parent.parent.parent
if str(ROOT / "sim_bridge") not in sys.path:
    sys.path.insert(0, str(ROOT / "sim_bridge"))  # this checkout's contract reader

from macfn_bridge.contract import Contract, load_contract  # noqa: E402

TOPICS_TOML = ROOT / "msgs" / "topics.toml"
DOMAINS_TOML = ROOT / "tests" / "domains.toml"
OFFSET_VAR = "MACFN_DOMAIN_OFFSET"
MAX_DOMAIN = 101
# ROS type of each contract key, by the short names the scenarios use.
KEY_TYPES = {
    "task": "String", "episode": "String", "command": "String", "bag": "String", "state": "JointState",
    "reward": "JointState", "clock": "Clock", "observation": "JointState", "action": "JointState",
    "policy": "UInt8MultiArray", "status": "String",
}  # fmt: skip
# Who plays what: the bridge and trainer for agent nodes; every writer of a run for the recorder.
BRIDGE_SIDE = (["task", "episode", "observation", "policy"], ["action", "status"])
RUN_SIDE = (["task", "episode", "command", "state", "reward", "clock", "observation", "action", "policy", "status"], ["bag"])


# ---------------------------------------------------------------- the domain table


def domain(name: str, k: int = 0) -> int:
    """Id `k` of entry `name` of tests/domains.toml, plus MACFN_DOMAIN_OFFSET; a clear error
    outside 0..=101 or for a name the table lacks."""
    table = tomllib.loads(DOMAINS_TOML.read_text())["domains"]
    if name not in table:
        raise KeyError(f"no domain named {name!r} in {DOMAINS_TOML}: add it there (each test and bench has its own entry)")
    e = table[name]
    base, count = (e, 1) if isinstance(e, int) else (int(e["base"]), int(e["count"]))
    if not 0 <= k < count:
        raise IndexError(f"domain {name!r} has {count} id(s); index {k} is out of range")
    raw = os.environ.get(OFFSET_VAR, "").strip()
    try:
        offset = int(raw) if raw else 0
    except ValueError:
        raise ValueError(f"{OFFSET_VAR}={raw!r} is not an integer") from None
    d = base + k + offset
    if not 0 <= d <= MAX_DOMAIN:
        raise ValueError(f"domain {name!r}: base {base} + index {k} + {OFFSET_VAR} {offset} = {d} is outside the ROS domain ids 0..={MAX_DOMAIN}")
    return d


def domain_count(name: str) -> int:
    e = tomllib.loads(DOMAINS_TOML.read_text())["domains"][name]
    return 1 if isinstance(e, int) else int(e["count"])


# ---------------------------------------------------------------- messages


def wait_for(cond: Callable[[], bool], timeout: float, what: str, poll: float = 0.003) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def _float(v: Any) -> float:
    return float(v)  # float("nan"), float("inf") and float("-inf") parse as such


def msg_class(type_name: str) -> Any:
    if type_name == "String":
        from std_msgs.msg import String

        return String
    if type_name == "JointState":
        from sensor_msgs.msg import JointState

        return JointState
    if type_name == "Clock":
        from rosgraph_msgs.msg import Clock

        return Clock
    if type_name == "UInt8MultiArray":
        from std_msgs.msg import UInt8MultiArray

        return UInt8MultiArray
    raise ValueError(f"unknown message type {type_name!r}")


def build(type_name: str, m: dict[str, Any]) -> Any:
    """A ROS message from its normalised form."""
    cls = msg_class(type_name)
    if type_name == "String":
        return cls(data=m["data"])
    if type_name == "Clock":
        c = cls()
        c.clock.sec, c.clock.nanosec = int(m["stamp"][0]), int(m["stamp"][1])
        return c
    if type_name == "UInt8MultiArray":
        return cls(data=bytes.fromhex(m["hex"]) if "hex" in m else Path(m["file"]).read_bytes())
    js = cls()
    js.header.stamp.sec, js.header.stamp.nanosec = int(m["stamp"][0]), int(m["stamp"][1])
    js.header.frame_id = m.get("frame", "")
    js.name = list(m.get("name", []))
    js.position = [_float(x) for x in m.get("position", [])]
    js.velocity = [_float(x) for x in m.get("velocity", [])]
    js.effort = [_float(x) for x in m.get("effort", [])]
    return js


def normalise(type_name: str, m: Any) -> dict[str, Any]:
    """The normalised form of a received message (a weights file only by its length)."""
    if type_name == "String":
        return {"data": m.data}
    if type_name == "Clock":
        return {"stamp": [m.clock.sec, m.clock.nanosec]}
    if type_name == "UInt8MultiArray":
        return {"len": len(m.data)}
    h = m.header
    return {"stamp": [h.stamp.sec, h.stamp.nanosec], "frame": h.frame_id, "name": list(m.name),
            "position": list(m.position), "velocity": list(m.velocity), "effort": list(m.effort)}  # fmt: skip


# ---------------------------------------------------------------- endpoints


class Endpoints:
    """One rclpy context and node in one ROS domain with writers on the `publish` keys and
    readers on the `subscribe` keys of the contract, for the agents in `agents`. Readers keep
    what they receive (`record`) and call `hooks[slot]` first, with the receive time."""

    def __init__(self, domain_id: int, agents: list[int], publish: list[str], subscribe: list[str],
                 namespace: str | None = None, record: bool = True, name: str = "macfn_player") -> None:  # fmt: skip
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.domain = domain_id
        self.agents = list(agents)
        self.contract: Contract = load_contract(TOPICS_TOML, namespace)
        self.lock = threading.Lock()
        self.phase = "init"
        self.record = record
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node(f"{name}_{domain_id}", context=self.ctx)
        self.pubs: dict[str, Any] = {}  # slot ("key" or "key/i") -> publisher
        self.by_name: dict[str, Any] = {}  # topic name -> publisher
        self.subs: dict[str, Any] = {}
        self.received: dict[str, list[dict[str, Any]]] = {}
        self.hooks: dict[str, Callable[[Any, int], None]] = {}
        for key in publish:
            for slot, topic in self.slots(key):
                p = self.node.create_publisher(msg_class(KEY_TYPES[key]), topic, self.contract.qos(key))
                self.pubs[slot] = self.by_name[topic] = p
        for key in subscribe:
            for slot, topic in self.slots(key):
                self.received[slot] = []
                cb = (lambda m, s=slot, t=KEY_TYPES[key]: self._on(s, t, m))  # fmt: skip
                self.subs[slot] = self.node.create_subscription(msg_class(KEY_TYPES[key]), topic, cb, self.reader_qos(key))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def slots(self, key: str) -> list[tuple[str, str]]:
        if "{i}" in self.contract.topics[key]:
            return [(f"{key}/{i}", self.contract.topic(key, i)) for i in self.agents]
        return [(key, self.contract.topic(key))]

    def reader_qos(self, key: str) -> Any:
        q = self.contract.qos(key)
        q.depth = max(q.depth, 100)  # a latched writer keeps 1; our reader keeps every message it got
        return q

    def _on(self, slot: str, type_name: str, m: Any) -> None:
        t = time.perf_counter_ns()
        hook = self.hooks.get(slot)
        if hook is not None:
            hook(m, t)
        if self.record:
            rec = normalise(type_name, m)
            with self.lock:
                rec["phase"] = self.phase
                self.received[slot].append(rec)

    def set_phase(self, phase: str) -> None:
        with self.lock:
            self.phase = phase

    def messages(self, slot: str) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.received[slot])

    def last_json(self, slot: str) -> dict[str, Any] | None:
        """The newest String message of `slot`, parsed."""
        with self.lock:
            got = self.received[slot]
            return json.loads(got[-1]["data"]) if got else None

    def publish(self, slot: str, msg: Any) -> None:
        if slot not in self.pubs:
            raise KeyError(f"no writer for {slot} in domain {self.domain} (publish the key, list the agent)")
        self.pubs[slot].publish(msg)

    def counts(self) -> dict[str, int]:
        out = {s: p.get_subscription_count() for s, p in self.pubs.items()}
        out.update({s: r.get_publisher_count() for s, r in self.subs.items()})
        return out

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


# ---------------------------------------------------------------- processes


@dataclass
class Processes:
    """macfn processes of one run in one domain, each with its log file; `stop` ends them
    (SIGINT, then SIGKILL after a grace period)."""

    macfn: Path
    domain: int
    logdir: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    started_ns: list[int] = field(default_factory=list)

    def env(self) -> dict[str, str]:
        e = dict(os.environ)
        e.update(ROS_DOMAIN_ID=str(self.domain), ROS_DISTRO="jazzy", MACFN_TOPICS=str(TOPICS_TOML))
        return e

    def start(self, args: list[str], log_name: str) -> subprocess.Popen[bytes]:
        log = open(self.logdir / log_name, "wb")
        self.started_ns.append(time.perf_counter_ns())
        p = subprocess.Popen([str(self.macfn), *args], cwd=ROOT, env=self.env(), stdin=subprocess.DEVNULL, stdout=log, stderr=log)
        log.close()
        self.procs.append(p)
        return p

    def stop(self, grace: float = 5.0) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()

    def check_alive(self) -> None:
        for i, p in enumerate(self.procs):
            if p.poll() is not None:
                raise RuntimeError(f"process {i} (pid {p.pid}) exited with {p.returncode}; logs in {self.logdir}")


# ---------------------------------------------------------------- the player


class Player:
    def __init__(self, scenario: dict[str, Any]) -> None:
        self.scenario = scenario
        self.timeout = float(scenario.get("timeout", 10.0))
        pub, sub = scenario.get("publish", BRIDGE_SIDE[0]), scenario.get("subscribe", BRIDGE_SIDE[1])
        ns = scenario.get("namespace")
        self.domains = {int(d): Endpoints(int(d), scenario["agents"], pub, sub, ns) for d in scenario["domains"]}
        self.first = int(scenario["domains"][0])
        self.report: dict[str, Any] = {"ok": False, "error": None, "received": {}, "snapshots": {}, "counts": {}}

    def status_ok(self, e: Endpoints, i: int, op: dict[str, Any]) -> bool:
        s = e.last_json(f"status/{i}")
        return (s is not None and all(s.get(k) == v for k, v in op.get("until", {}).items())
                and all(s.get(k, -1) >= v for k, v in op.get("at_least", {}).items()))  # fmt: skip

    def bag_event(self, e: Endpoints, pred: Callable[[dict[str, Any]], bool]) -> bool:
        return any(pred(json.loads(m["data"])) for m in e.messages("bag"))

    def run(self) -> None:
        for n, op in enumerate(self.scenario["ops"]):
            e = self.domains[int(op.get("domain", self.first))]
            if "phase" in op:
                for d in self.domains.values():
                    d.set_phase(op["phase"])
            timeout = float(op.get("timeout", self.timeout))
            self.op(n, op, e, timeout)

    def op(self, n: int, op: dict[str, Any], e: Endpoints, timeout: float) -> None:
        kind = op["op"]
        String = msg_class("String")
        if kind == "pub":
            p = e.by_name.get(op["topic"])
            if p is None:
                raise KeyError(f"op {n}: no writer on {op['topic']} (publish its key)")
            p.publish(build(op["type"], op["msg"]))
        elif kind == "task":
            e.publish("task", String(data=json.dumps(op["task"])))
        elif kind in ("start", "end"):
            sec, ns = op["stamp"]
            ev: dict[str, Any] = {"event": kind, "episode": op.get("episode", 0), "command": op.get("command", 1),
                                  "stamp": {"sec": sec, "nanosec": ns}}  # fmt: skip
            if kind == "start":
                ev.update(seed=op.get("seed", 0), mode=op.get("mode", "sample"))
            else:
                ev.update(status="complete", reason="", steps=op.get("steps", 0), **{"return": 0.0})
            e.publish("episode", String(data=json.dumps(ev)))
        elif kind == "obs":
            i = op["agent"]
            j = op.get("topic_agent", i)
            pos = op["position"]
            msg = {"stamp": op["stamp"], "frame": op.get("frame", f"agent_{j}"), "name": [f"o{k}" for k in range(len(pos))], "position": pos}
            e.publish(f"observation/{j}", build("JointState", msg))
            if op.get("expect", False):
                stamp = list(op["stamp"])
                wait_for(lambda: any(a["stamp"] == stamp for a in e.messages(f"action/{i}")), timeout, f"op {n}: agent {i}'s action for stamp {stamp}")
        elif kind == "policy":
            e.publish(f"policy/{op['agent']}", build("UInt8MultiArray", {"file": op["file"]}))
        elif kind == "discover":
            i = op["agent"]
            conds = [("task reader", lambda: e.pubs["task"].get_subscription_count() > 0),
                     ("episode reader", lambda: e.pubs["episode"].get_subscription_count() > 0)]  # fmt: skip
            if op.get("obs", True):
                conds.append((f"agent {i} observation reader", lambda: e.pubs[f"observation/{i}"].get_subscription_count() > 0))
                conds.append((f"agent {i} action writer", lambda: e.subs[f"action/{i}"].get_publisher_count() > 0))
            if op.get("policy", False):
                conds.append((f"agent {i} policy reader", lambda: e.pubs[f"policy/{i}"].get_subscription_count() > 0))
            if op.get("status", True):
                conds.append((f"agent {i} status", lambda: e.last_json(f"status/{i}") is not None))
            for what, c in conds:
                wait_for(c, float(op.get("timeout", 20.0)), f"{what} in domain {e.domain}")
        elif kind == "wait_ready":
            wait_for(lambda: self.bag_event(e, lambda ev: ev.get("event") == "ready"), timeout, "BagEvent ready", 0.01)
            # The recorder subscribes to the per-agent topics after the task; wait for all.
            wait_for(lambda: all(p.get_subscription_count() > 0 for p in e.pubs.values()), timeout, f"the recorder's readers {e.counts()}", 0.01)
        elif kind == "wait_closed":
            c = op["command"]
            wait_for(lambda: self.bag_event(e, lambda ev: ev.get("event") == "closed" and ev.get("command") == c), timeout, f"BagEvent closed of command {c}", 0.01)
        elif kind == "wait_actions":
            i = op["agent"]
            wait_for(lambda: len(e.messages(f"action/{i}")) >= op["count"], timeout, f"op {n}: {op['count']} actions of agent {i}")
        elif kind == "wait_status":
            i = op["agent"]
            wait_for(lambda: self.status_ok(e, i, op), timeout, f"op {n}: agent {i}'s status to match {op} (newest: {e.last_json(f'status/{i}')})")
        elif kind == "snapshot":
            self.report["snapshots"][op["label"]] = e.last_json(f"status/{op['agent']}")
        elif kind == "acked":
            from rclpy.duration import Duration

            for slot, p in e.pubs.items():
                if not p.wait_for_all_acked(Duration(seconds=timeout)):
                    raise TimeoutError(f"op {n}: the readers of {slot} did not acknowledge every message within {timeout} s")
        elif kind == "counts":
            self.report["counts"][op["label"]] = e.counts()
        elif kind == "signal":
            print(f"SIGNAL {op['label']}", flush=True)
            if op.get("wait", False) and not sys.stdin.readline():
                raise EOFError(f"op {n}: stdin closed while waiting for the answer to signal {op['label']}")
        elif kind in ("sleep", "quiet"):
            time.sleep(float(op["s"]))
        else:
            raise ValueError(f"op {n}: unknown op {kind!r}")

    def finish(self) -> None:
        for d, e in self.domains.items():
            with e.lock:
                for slot, msgs in e.received.items():
                    self.report["received"][f"{d}/{slot}"] = list(msgs)

    def close(self) -> None:
        for e in self.domains.values():
            e.close()


def main(path: str) -> int:
    scenario = json.loads(Path(path).read_text())
    player = Player(scenario)
    try:
        player.run()
        player.report["ok"] = True
    except Exception as e:  # noqa: BLE001 - reported to the Rust test
        player.report["error"] = f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
    player.finish()
    print("REPORT " + json.dumps(player.report), flush=True)
    player.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
