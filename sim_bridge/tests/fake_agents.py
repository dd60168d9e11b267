"""Fake agents in rclpy for the protocol tests: they answer observations and record every
message of the bridge. Each instance has its own rclpy Context on its own domain id, and
one thread that takes its subscriptions (macfn_bridge.inbox, no executor)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from macfn_bridge.contract import load_contract
from macfn_bridge.inbox import Inbox

SIM_BRIDGE = Path(__file__).resolve().parent.parent
NS = 1_000_000_000

# policy(agent, stamp_ns, observation) -> list of effort vectors to send (each with that
# stamp unless given as (stamp_ns, effort); bytes are published raw); [] means no answer.
Policy = Callable[[int, int, list[float]], list[Any]]
# The `domain` fixture of conftest.py: domain(test name, base id) -> ROS domain id.
Domain = Callable[[str], int]


def stop(proc: subprocess.Popen[bytes], timeout: float = 15.0) -> int:
    """Waits for a process to exit and returns its code; kills it (and raises) after `timeout` s."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def start_bridge(domain: int, log: Path, *args: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env["PYTHONPATH"] = os.pathsep.join([str(SIM_BRIDGE), env.get("PYTHONPATH", "")])
    return subprocess.Popen(
        [sys.executable, "-m", "macfn_bridge", *args], env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT
    )


def start_run(cleanup: list, domain: int, n: int, policy: Policy, log: Path, *bridge_args: str,
              listen: Sequence[tuple[Any, str, int | None]] = (), namespace: str | None = None) -> tuple[FakeAgents, subprocess.Popen[bytes]]:
    """N fake agents (recording `listen` too, under `namespace`) and a bridge started with
    `bridge_args` in `domain`, both handed to `cleanup`; returns once the agents have the
    bridge's task."""
    agents = FakeAgents(domain, n, policy, namespace, listen)
    cleanup.append(agents)
    bridge = start_bridge(domain, log, *bridge_args)
    cleanup.append(bridge)
    agents.wait_for_bridge()
    return agents, bridge


class FakeAgents:
    """`listen`: (message type, contract key, agent or None) of further topics to record, every
    message in `heard[topic name]`."""

    def __init__(self, domain: int, n: int, policy: Policy, namespace: str | None = None,
                 listen: Sequence[tuple[Any, str, int | None]] = ()):  # fmt: skip
        self.c = load_contract(namespace=namespace)
        self.n, self.policy = n, policy
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("fake_agents", context=self.ctx)
        self.lock = threading.Lock()
        self.events: list[dict[str, Any]] = []
        self.task: list[dict[str, Any]] = []
        self.obs: list[list[tuple[int, list[float], float]]] = [[] for _ in range(n)]  # (stamp, obs, time)
        self.sent: list[list[tuple[int, float]]] = [[] for _ in range(n)]  # (stamp, time) of each action sent
        self.rewards: list[tuple[int, list[float]]] = []
        self.states: list[int] = []
        self.state_values: dict[int, list[float]] = {}  # stamp -> s_t
        self.heard: dict[str, list[Any]] = {}
        self.clock: list[int] = []

        qos = self.c.qos

        nd = self.node
        from rosgraph_msgs.msg import Clock

        self.pub_cmd = nd.create_publisher(String, self.c.topic("command"), qos("command"))
        self.pub_act = [nd.create_publisher(JointState, self.c.topic("action", i), qos("action")) for i in range(n)]
        self.subs = [
            nd.create_subscription(JointState, self.c.topic("observation", i), lambda m, i=i: self._on_obs(i, m), qos("observation"))
            for i in range(n)
        ]
        self.subs.append(nd.create_subscription(String, self.c.topic("episode"), self._on_event, qos("episode")))
        self.subs.append(nd.create_subscription(String, self.c.topic("task"), lambda m: self.task.append(json.loads(m.data)), qos("task")))
        self.subs.append(nd.create_subscription(JointState, self.c.topic("reward"), self._on_reward, qos("reward")))
        self.subs.append(nd.create_subscription(JointState, self.c.topic("state"), self._on_state, qos("state")))
        self.subs.append(nd.create_subscription(Clock, self.c.topic("clock"), lambda m: self.clock.append(m.clock.sec * NS + m.clock.nanosec), qos("clock")))
        for msg_type, key, agent in listen:
            topic = self.c.topic(key, agent)
            self.heard[topic] = []
            self.subs.append(nd.create_subscription(msg_type, topic, lambda m, t=topic: self._on_heard(t, m), qos(key)))
        # One thread takes every subscription (no executor), as the bridge does.
        self.inbox = Inbox(nd, self.subs)
        self.closing = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self.closing.is_set():
            self.inbox.poll(0.05)

    @staticmethod
    def _ns(m: JointState) -> int:
        return m.header.stamp.sec * NS + m.header.stamp.nanosec

    def _on_obs(self, i: int, m: JointState) -> None:
        ns = self._ns(m)
        assert m.header.frame_id == f"agent_{i}"
        with self.lock:
            self.obs[i].append((ns, list(m.position), time.monotonic()))
        for item in self.policy(i, ns, list(m.position)):
            if isinstance(item, bytes):  # raw bytes as they are (malformed CDR), counted under this stamp
                with self.lock:
                    self.sent[i].append((ns, time.monotonic()))
                self.pub_act[i].publish(item)
                continue
            stamp, effort = item if isinstance(item, tuple) else (ns, item)
            a = JointState()
            a.header.stamp.sec, a.header.stamp.nanosec = stamp // NS, stamp % NS
            a.header.frame_id = f"agent_{i}"
            a.effort = [float(x) for x in effort]
            with self.lock:
                self.sent[i].append((stamp, time.monotonic()))
            self.pub_act[i].publish(a)

    def _on_state(self, m: JointState) -> None:
        ns = self._ns(m)
        with self.lock:
            self.states.append(ns)
            self.state_values[ns] = list(m.position)

    def _on_heard(self, topic: str, m: Any) -> None:
        with self.lock:
            self.heard[topic].append(m)

    def _on_event(self, m: String) -> None:
        with self.lock:
            self.events.append(json.loads(m.data))

    def _on_reward(self, m: JointState) -> None:
        assert list(m.name) == ["reward", "done"]
        with self.lock:
            self.rewards.append((self._ns(m), list(m.position)))

    def wait_for(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for {what}")
            time.sleep(0.005)

    def wait_for_bridge(self, timeout: float = 15.0) -> None:
        """Discovery: the bridge subscribes to commands and actions and publishes observations."""
        self.wait_for(
            lambda: self.pub_cmd.get_subscription_count() > 0
            and all(p.get_subscription_count() > 0 for p in self.pub_act)
            and all(s.get_publisher_count() > 0 for s in self.subs[: self.n])
            and len(self.task) > 0,
            timeout,
            "discovery of the bridge",
        )

    def command(self, payload: dict[str, Any]) -> None:
        self.pub_cmd.publish(String(data=json.dumps(payload)))

    def done_events(self) -> list[dict[str, Any]]:
        with self.lock:
            return [e for e in self.events if e["event"] == "command_done"]

    def close(self) -> None:
        self.closing.set()
        self.thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
