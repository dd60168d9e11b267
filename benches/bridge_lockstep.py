"""Lockstep environment steps per second of the rclpy bridge over real DDS, with trivial
rclpy agents that answer every observation at once, next to the bare simulator's steps
per second (their ratio is the overhead of ROS), and the bridge's own per-step breakdown
(simulator, publishing, waiting for actions) from the `timing` field of `command_done`.

    .venv/bin/python benches/bridge_lockstep.py [--task food-collection-sparse] [--agents 2 3 5 10]
                                                [--episodes 40] [--domain D]

The bridge runs as its own process (`python -m macfn_bridge`), the N agents share one
process (one node, no executor: the main thread takes the observations from an rcl wait
set and answers at once), as the cheapest stand-in for N agent nodes on a 2-core machine. Timing starts at the first `start` event, so discovery is excluded.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sim_bridge"))
sys.path.insert(0, str(ROOT / "tests" / "py"))
import player  # noqa: E402  (the domain table)

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from macfn_bridge.contract import load_contract  # noqa: E402
from macfn_bridge.envs import make_env  # noqa: E402
from macfn_bridge.inbox import Inbox  # noqa: E402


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
    """N agents in one rclpy node: each answers its observation at once with the box centre.
    No executor: the bench's main thread takes the observations itself (`Inbox`), as the
    bridge takes the actions, so neither side pays an executor's dispatch or a thread hand-off.
    By default the observations are taken as CDR bytes and answered with a pre-serialised
    action whose stamp bytes are copied from the observation (no Python message either way);
    `decode=True` deserialises every observation and publishes a `JointState`, as a plain
    rclpy agent would."""

    def __init__(self, domain: int, task: str, n: int, decode: bool = False):
        c = load_contract()
        spec = make_env(task, n).spec
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_agents", context=self.ctx, start_parameter_services=False)
        self.pubs = [self.node.create_publisher(JointState, c.topic("action", i), c.qos("action")) for i in range(n)]
        self.msgs = []
        for i in range(n):
            m = JointState()
            m.header.frame_id = f"agent_{i}"
            m.effort = [(lo + hi) / 2 for lo, hi in zip(spec.action_low[i], spec.action_high[i])]
            self.msgs.append(m)
        self.raw = [bytearray(serialize_message(m)) for m in self.msgs]
        on_obs = self._on_obs if decode else self._on_obs_raw
        subs = [
            self.node.create_subscription(JointState, c.topic("observation", i), lambda m, i=i: on_obs(i, m),
                                          c.qos("observation"), raw=not decode)
            for i in range(n)
        ]  # fmt: skip
        self.events: list[tuple[float, dict]] = []
        self.done = False
        subs.append(self.node.create_subscription(String, c.topic("episode"), self._on_event, c.qos("episode")))
        self.inbox = Inbox(self.node, subs)

    def _on_obs(self, i: int, m: JointState) -> None:
        a = self.msgs[i]
        a.header.stamp = m.header.stamp
        self.pubs[i].publish(a)

    def _on_obs_raw(self, i: int, m: bytes) -> None:
        a = self.raw[i]
        a[4:12] = m[4:12]  # header.stamp (sec, nanosec) of the observation, both little-endian CDR
        self.pubs[i].publish(bytes(a))

    def _on_event(self, m: String) -> None:
        ev = json.loads(m.data)
        self.events.append((time.perf_counter(), ev))
        if ev["event"] == "command_done":
            self.done = True

    def serve_until_done(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self.done and time.monotonic() < deadline:
            self.inbox.poll(deadline - time.monotonic())
        return self.done

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def lockstep(task: str, n: int, episodes: int, domain: int, decode: bool) -> dict:
    agents = TrivialAgents(domain, task, n, decode)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "sim_bridge"), env.get("PYTHONPATH", "")])
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "macfn_bridge", "--task", task, "--agents", str(n), "--episodes", str(episodes),
             "--action-timeout", "10"],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            if not agents.serve_until_done(120):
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
    p.add_argument("--domain", type=int, help="N number k runs in ROS domain DOMAIN + k (default: the bench_bridge_lockstep block of tests/domains.toml)")
    p.add_argument("--decode", action="store_true",
                   help="agents deserialise each observation and publish a JointState (default: CDR bytes in and out)")
    a = p.parse_args()
    how = "deserialising observations" if a.decode else "CDR bytes in and out"
    print(f"task {a.task}, {a.episodes} episodes per N, trivial agents in one process ({how})")
    print("| N | lockstep steps/s | bare sim steps/s | ratio | per step (ms): sim | publish | wait for actions | other |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for k, n in enumerate(a.agents):
        bare = bare_steps_per_s(a.task, n, a.episodes)
        r = lockstep(a.task, n, a.episodes, a.domain + k if a.domain is not None else player.domain("bench_bridge_lockstep", k), a.decode)
        tm, per = r["timing"], 1e3 / r["steps"]
        sim, pub, wait = (tm.get(x, float("nan")) * per for x in ("sim_s", "publish_s", "wait_s"))
        other = 1e3 / r["steps_per_s"] - sim - pub - wait
        print(f"| {n} | {r['steps_per_s']:.0f} | {bare:.0f} | {bare / r['steps_per_s']:.1f} | "
              f"{sim:.3f} | {pub:.3f} | {wait:.3f} | {other:.3f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
