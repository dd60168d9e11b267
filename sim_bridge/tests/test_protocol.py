"""The bridge's protocol over real DDS: a bridge subprocess and rclpy fake agents, each
test on its own ROS_DOMAIN_ID (its pytest_protocol_* entry of tests/domains.toml plus
$MACFN_DOMAIN_OFFSET, conftest.domain_id)."""

from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import String

from fake_agents import NS, Domain, FakeAgents, start_bridge, start_run, stop
from macfn_bridge.envs.point import NAVIGATION_EXPONENT, destinations, terminal_reward
from macfn_bridge.strict_json import MAX_DEPTH

STEP_NS = 10_000_000
T = 12


def heading(a: float) -> np.ndarray:
    ang = math.radians((a + 1) * 45)
    return np.array([math.cos(ang), math.sin(ang)])


def test_lockstep_events_and_command_done(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_protocol_lockstep")
    log = tmp_path / "bridge.log"
    actions = {0: 0.5, 1: -0.25}

    def policy(i: int, ns: int, obs: list[float]):
        if i == 1:
            time.sleep(0.002)  # a slower agent: the bridge must wait for it
        return [[actions[i]]]

    agents, bridge = start_run(cleanup, ros_domain, 2, policy, log, "--task", "robot-navigation-sparse", "--agents", "2", "--seed", "5")
    info = agents.task[0]
    assert info["task"] == "robot-navigation-sparse" and info["n_agents"] == 2 and info["seed"] == 5
    assert info["obs_dims"] == [3, 3] and info["action_low"] == [[-1.0], [-1.0]] and info["episode_len"] == 12

    # Nested far deeper than strict_json.MAX_DEPTH (json.loads would raise RecursionError):
    # refused unread, logged and counted; the bridge goes on with the commands after them.
    for nested in ("[" * 5000, '{"a":' * 5000):
        agents.pub_cmd.publish(String(data=nested))
    agents.command({"op": "run", "command": 6, "episodes": 1})  # malformed (no mode): ignored, id 6 not taken
    agents.command({"op": "run", "command": 7, "episodes": 2, "mode": "sample"})
    agents.command({"op": "run", "command": 7, "episodes": 5, "mode": "sample"})  # duplicate id: ignored
    agents.command({"op": "run", "command": 8, "episodes": 1, "mode": "greedy"})
    agents.wait_for(lambda: len(agents.done_events()) >= 2, 20, "two command_done events")
    agents.command({"op": "shutdown", "command": 9})
    assert stop(bridge) == 0, log.read_text()

    ev = agents.events
    kinds = [e["event"] for e in ev]
    assert kinds == ["start", "end", "start", "end", "command_done", "start", "end", "command_done"]
    p = np.array([heading(actions[0]) * 12, heading(actions[1]) * 12])
    r = terminal_reward(p, destinations(2), NAVIGATION_EXPONENT)
    starts, ends = [e for e in ev if e["event"] == "start"], [e for e in ev if e["event"] == "end"]
    assert [(s["episode"], s["command"], s["seed"], s["mode"]) for s in starts] == [
        (0, 7, 5, "sample"), (1, 7, 6, "sample"), (2, 8, 7, "greedy")]  # fmt: skip
    for s, e in zip(starts, ends):
        assert e["status"] == "complete" and e["reason"] == "" and e["steps"] == T
        assert e["return"] == pytest.approx(r)
        base = s["stamp"]["sec"] * NS
        assert s["stamp"]["nanosec"] == 0 and e["stamp"] == {"sec": s["stamp"]["sec"], "nanosec": T * STEP_NS}
    timing = ev[4].pop("timing")
    assert ev[4] == {"event": "command_done", "command": 7, "episodes": 2, "aborted": 0, "returns": [pytest.approx(r)] * 2,
                     "rejected": [0, 0], "stale": [0, 0], "duplicate": [0, 0]}  # fmt: skip
    assert timing["steps"] == 2 * T and min(timing["sim_s"], timing["publish_s"], timing["wait_s"]) > 0
    assert ev[7]["command"] == 8 and ev[7]["episodes"] == 1 and ev[7]["aborted"] == 0

    # Stamps: unique, increasing, each episode at a whole second after the previous one.
    step_stamps = [s["stamp"]["sec"] * NS + t * STEP_NS for s in starts for t in range(T + 1)]
    assert all(b > a for a, b in zip(step_stamps, step_stamps[1:]))
    assert agents.clock == step_stamps and agents.states == step_stamps
    assert [ns for ns, _ in agents.rewards] == [ns for ns in step_stamps if (ns % NS) // STEP_NS < T]
    assert [v[1] for _, v in agents.rewards] == ([0.0] * 11 + [1.0]) * 3
    assert [v[0] for _, v in agents.rewards if v[1] == 1.0] == [pytest.approx(r)] * 3
    for i in range(2):
        assert [ns for ns, _, _ in agents.obs[i]] == step_stamps
        assert [len(o) for _, o, _ in agents.obs[i]] == [3] * len(step_stamps)
        # exactly one action per agent per stamp (terminal answers included, ignored by the bridge)
        assert [ns for ns, _ in agents.sent[i]] == step_stamps
    # Lockstep: observation t+1 only after both agents answered step t.
    for i in range(2):
        for k, (ns, _, t_obs) in enumerate(agents.obs[i]):
            if ns % NS == 0:
                continue
            prev = step_stamps[step_stamps.index(ns) - 1]
            for j in range(2):
                t_sent = dict(agents.sent[j])[prev]
                assert t_sent <= t_obs, f"agent {i} saw {ns} before agent {j} answered {prev}"
    text = log.read_text()
    assert "rejected=[0, 0] stale=[0, 0] duplicate=[0, 0]" in text
    assert "ignoring duplicate command id 7" in text
    assert """ignoring malformed command '{"op": "run", "command": 6, "episodes": 1}': Command run: missing field 'mode'""" in text
    deep = [line for line in text.splitlines() if "ignoring malformed command" in line and "nesting too deep" in line]
    assert len(deep) == 2, text
    assert all(f"Command: nesting too deep: more than {MAX_DEPTH} levels of arrays and objects" in line for line in deep)
    assert "ignoring malformed command '[[[[" in deep[0] and "... (5002 characters): " in deep[0]  # the quote clipped


def test_timeout_aborts_and_bad_actions_are_rejected(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_protocol_timeout")
    log = tmp_path / "bridge.log"
    seen_start = []

    def policy(i: int, ns: int, obs: list[float]):
        t = (ns % NS) // STEP_NS
        first_episode = not seen_start or ns // NS == seen_start[0]
        if ns % NS == 0 and not seen_start:
            seen_start.append(ns // NS)
        if first_episode and i == 1 and t == 3:
            return [[0.1, 0.2], [math.nan], [2.0], [-math.inf]]  # all rejected: then silence -> timeout
        if not first_episode and i == 0 and t == 1:
            return [[0.0], [0.0], (123, [0.0])]  # a duplicate and a stale action
        return [[0.0]]

    agents, bridge = start_run(cleanup, ros_domain, 2, policy, log, "--task", "robot-navigation-sparse", "--action-timeout", "0.5")
    agents.command({"op": "run", "command": 1, "episodes": 2, "mode": "sample"})
    agents.wait_for(lambda: len(agents.done_events()) >= 1, 20, "command_done")
    ev = agents.events
    ends = [e for e in ev if e["event"] == "end"]
    assert ends[0]["status"] == "aborted" and ends[0]["steps"] == 3 and ends[0]["return"] == 0.0
    assert "agent(s) 1 at step 3" in ends[0]["reason"]
    assert ends[0]["stamp"] == {"sec": seen_start[0], "nanosec": 3 * STEP_NS}
    assert ends[1]["status"] == "complete" and ends[1]["steps"] == T
    starts = [e for e in ev if e["event"] == "start"]
    assert starts[1]["stamp"]["sec"] > seen_start[0] and starts[1]["stamp"]["nanosec"] == 0
    done = agents.done_events()[0]
    assert done["aborted"] == 1 and done["episodes"] == 2 and len(done["returns"]) == 1
    # the counts of this command, per agent, in the event itself (and so in the bag)
    assert (done["rejected"], done["stale"], done["duplicate"]) == ([0, 4], [1, 0], [1, 0])
    # no reward was published for the aborted step
    assert len(agents.rewards) == 3 + T
    agents.command({"op": "shutdown", "command": 2})
    assert stop(bridge) == 0
    text = log.read_text()
    for why in ("wrong length 2, expected 1", "non-finite value in [nan]", "[2.0] outside the box [[-1.0], [1.0]]", "non-finite value in [-inf]"):
        assert f"rejected action of agent 1 at step 3 (episode 0): {why}" in text
    assert "episode 0 aborted: no valid action from agent(s) 1 at step 3" in text
    assert "rejected=[0, 4] stale=[1, 0] duplicate=[1, 0]" in text


def test_episodes_flag_runs_and_exits(tmp_path: Path, cleanup, domain: Domain) -> None:
    """`--episodes 25`: 25 sample episodes under command id 0 without any command, then a
    clean exit; with `--stamp-origin-ns O` (a robot-like clock) every stamp is O + whole
    seconds + t * step, none a whole second. (Its throughput is a benchmark:
    benches/bridge_lockstep.py.)"""
    ros_domain = domain("pytest_protocol_episodes")
    origin = 1_798_140_000_123_456_789
    log = tmp_path / "bridge.log"
    agents = FakeAgents(ros_domain, 2, lambda i, ns, o: [[0.0]])
    cleanup.append(agents)
    bridge = start_bridge(ros_domain, log, "--task", "robot-navigation-sparse", "--episodes", "25", "--action-timeout", "5",
                          "--stamp-origin-ns", str(origin))  # fmt: skip
    cleanup.append(bridge)
    agents.wait_for(lambda: len(agents.done_events()) >= 1, 40, "command_done")
    assert stop(bridge) == 0, log.read_text()
    done = agents.done_events()[0]
    assert (done["command"], done["episodes"], done["aborted"], len(done["returns"])) == (0, 25, 0, 25)
    # Observations: the bridge starts once they have subscribers, so all 25 x 13 arrive, in
    # 25 episodes of T + 1 stamps each.
    firsts = [origin + k * NS for k in range(1, 26)]
    for i in range(2):
        stamps = [ns for ns, _, _ in agents.obs[i]]
        assert stamps == [f + t * STEP_NS for f in firsts for t in range(T + 1)]
        assert all(ns % NS != 0 for ns in stamps)
    # Events are volatile and the bridge does not wait for their subscriber: the first few
    # may be missed, the ones received are the tail of the whole sequence.
    ev = agents.events
    expected = [x for k in range(25) for x in ((k, "start"), (k, "end"))] + [(None, "command_done")]
    assert [(e.get("episode"), e["event"]) for e in ev] == expected[len(expected) - len(ev) :]
    assert all(e["command"] == 0 and (e["event"] != "start" or (e["seed"], e["mode"]) == (e["episode"], "sample")) for e in ev)
    as_ns = lambda st: st["sec"] * NS + st["nanosec"]  # noqa: E731
    assert all(as_ns(e["stamp"]) == firsts[e["episode"]] + (T * STEP_NS if e["event"] == "end" else 0) for e in ev if "stamp" in e)


def test_sigint_exits_cleanly(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_protocol_sigint")
    log = tmp_path / "bridge.log"
    agents, bridge = start_run(cleanup, ros_domain, 1, lambda i, ns, o: [[0.0]], log, "--task", "point-robot")
    assert agents.task[0]["task"] == "point-robot" and agents.task[0]["obs_labels"] == [["x", "y"]]
    bridge.send_signal(signal.SIGINT)
    assert stop(bridge) == 0, log.read_text()


def test_sigint_while_waiting_for_actions_aborts_and_exits_promptly(tmp_path: Path, cleanup, domain: Domain) -> None:
    """The main thread blocks in rcl_wait for the actions (no executor); SIGINT must still
    end the wait within a slice, abort the episode ("bridge stopping") and exit 0."""
    ros_domain = domain("pytest_protocol_sigint_waiting")
    log = tmp_path / "bridge.log"
    agents, bridge = start_run(cleanup, ros_domain, 1, lambda i, ns, o: [], log, "--task", "point-robot", "--action-timeout", "60")  # never answers
    agents.command({"op": "run", "command": 3, "episodes": 1, "mode": "sample"})
    agents.wait_for(lambda: len(agents.obs[0]) >= 1, 20, "the first observation")
    time.sleep(0.3)  # the bridge is now inside its wait for the action
    t0 = time.monotonic()
    bridge.send_signal(signal.SIGINT)
    assert stop(bridge) == 0, log.read_text()
    assert time.monotonic() - t0 < 5.0
    agents.wait_for(lambda: any(e["event"] == "end" for e in agents.events), 5, "the end event")
    end = next(e for e in agents.events if e["event"] == "end")
    assert end["status"] == "aborted" and end["reason"] == "bridge stopping" and end["steps"] == 0
    assert "episode 0 aborted: bridge stopping" in log.read_text()
