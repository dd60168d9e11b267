"""Lockstep environment steps per second of the rclpy bridge over real DDS, with trivial
rclpy agents that answer every observation at once, next to the bare simulator's steps
per second (their ratio is the overhead of ROS), and the bridge's own per-step breakdown
(simulator, publishing, waiting for actions) from the `timing` field of `command_done`.

    .venv/bin/python benches/bridge_lockstep.py [--task food-collection-sparse] [--agents 2 3 5 10]
                                                [--episodes 40] [--domain 90]

The bridge runs as its own process (`python -m macfn_bridge`), the N agents share one
process (one node, one executor thread), as the cheapest stand-in for N agent nodes on a
2-core machine. Timing starts at the first `start` event, so discovery is excluded.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sim_bridge"))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from macfn_bridge.contract import load_contract  # noqa: E402
from macfn_bridge.envs import make_env  # noqa: E402


def bare_steps_per_s(task: str, n: int, episodes: int) -> float:
    """env.reset / env.step / env.state / observations, as the bridge calls them, no ROS."""
    env = make_env(task, n)
    s = env.spec
    acts = [(np.asarray(lo) + np.asarray(hi)) / 2 for lo, hi in zip(s.action_low, s.action_high)]
    steps, t0 = 0, time.perf_counter()
    for e in range(episodes):
        env.reset(e)
        env.state()
        done = False
        while not done:
            done = env.step(acts).done
            env.state()
            steps += 1
    return steps / (time.perf_counter() - t0)


class TrivialAgents:
    """N agents in one rclpy node: each answers its observation at once with the box centre."""

    def __init__(self, domain: int, task: str, n: int):
        c = load_contract()
        spec = make_env(task, n).spec
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_agents", context=self.ctx)

        def qos(key: str) -> QoSProfile:
            latched = c.is_latched(key)
            return QoSProfile(
                reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                depth=1 if latched else c.depth,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )  # fmt: skip

        self.pubs = [self.node.create_publisher(JointState, c.topic("action", i), qos("action")) for i in range(n)]
        self.msgs = []
        for i in range(n):
            m = JointState()
            m.header.frame_id = f"agent_{i}"
            m.effort = [(lo + hi) / 2 for lo, hi in zip(spec.action_low[i], spec.action_high[i])]
            self.msgs.append(m)
        self.subs = [
            self.node.create_subscription(JointState, c.topic("observation", i), lambda m, i=i: self._on_obs(i, m), qos("observation"))
            for i in range(n)
        ]  # fmt: skip
        self.events: list[tuple[float, dict]] = []
        self.done = threading.Event()
        self.sub_ev = self.node.create_subscription(String, c.topic("episode"), self._on_event, qos("episode"))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_obs(self, i: int, m: JointState) -> None:
        a = self.msgs[i]
        a.header.stamp = m.header.stamp
        self.pubs[i].publish(a)

    def _on_event(self, m: String) -> None:
        ev = json.loads(m.data)
        self.events.append((time.perf_counter(), ev))
        if ev["event"] == "command_done":
            self.done.set()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def lockstep(task: str, n: int, episodes: int, domain: int) -> dict:
    agents = TrivialAgents(domain, task, n)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "sim_bridge"), env.get("PYTHONPATH", "")])
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "macfn_bridge", "--task", task, "--agents", str(n), "--episodes", str(episodes),
             "--action-timeout", "10"],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            if not agents.done.wait(120):
                raise TimeoutError(f"N = {n}: no command_done within 120 s")
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            agents.close()
    evs = agents.events
    t_start = next(t for t, e in evs if e["event"] == "start")
    t_end = next(t for t, e in evs if e["event"] == "command_done")
    ends = [e for _, e in evs if e["event"] == "end"]
    done = next(e for _, e in evs if e["event"] == "command_done")
    steps = sum(e["steps"] for e in ends)
    assert done["aborted"] == 0 and len(ends) == episodes, done
    return {"steps": steps, "steps_per_s": steps / (t_end - t_start), "timing": done.get("timing", {})}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="food-collection-sparse")
    p.add_argument("--agents", type=int, nargs="+", default=[2, 3, 5, 10])
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--domain", type=int, default=90)
    a = p.parse_args()
    print(f"task {a.task}, {a.episodes} episodes per N, trivial agents in one process")
    print("| N | lockstep steps/s | bare sim steps/s | ratio | per step (ms): sim | publish | wait for actions | other |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for k, n in enumerate(a.agents):
        bare = bare_steps_per_s(a.task, n, a.episodes)
        r = lockstep(a.task, n, a.episodes, a.domain + k)
        tm, per = r["timing"], 1e3 / r["steps"]
        sim, pub, wait = (tm.get(x, float("nan")) * per for x in ("sim_s", "publish_s", "wait_s"))
        other = 1e3 / r["steps_per_s"] - sim - pub - wait
        print(f"| {n} | {r['steps_per_s']:.0f} | {bare:.0f} | {bare / r['steps_per_s']:.1f} | "
              f"{sim:.3f} | {pub:.3f} | {wait:.3f} | {other:.3f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
