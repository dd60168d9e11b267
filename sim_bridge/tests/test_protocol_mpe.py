"""The protocol over real DDS on MPE tasks (N = 3): lockstep, stamps, bad actions, the
sparse reward; and two bridges at once in two ROS domains (ROS_DOMAIN_ID 66, 67, 69, 60 plus
$MACFN_DOMAIN_OFFSET, conftest.domain_id)."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fake_agents import NS, Domain, FakeAgents, start_bridge, start_run, stop
from macfn_bridge.envs import make_env

STEP_NS = 10_000_000
T = 25


def action(i: int, t: int) -> list[float]:
    """A deterministic action in [0, 1]^5 that differs by agent and step."""
    return [0.5 + 0.45 * math.sin(1.3 * t + 0.7 * i + k) for k in range(5)]


def replay(task: str, seed: int) -> tuple[list[list[np.ndarray]], float]:
    """The episode offline with the same actions: observations per step (T + 1) and the
    terminal reward."""
    env = make_env(task, 3)
    obs = [env.reset(seed)]
    r = None
    for t in range(T):
        res = env.step([np.array(action(i, t)) for i in range(3)])
        obs.append(res.observations)
        r = res.reward
        assert (r > 0) == (t == T - 1)
    return obs, float(r)


def check_episodes(agents: FakeAgents, task: str, seeds: list[int]) -> list[int]:
    """Every episode of `agents` is complete and bit-identical to its offline replay;
    returns the step stamps."""
    ev = agents.events
    starts = [e for e in ev if e["event"] == "start"]
    ends = [e for e in ev if e["event"] == "end"]
    assert [s["seed"] for s in starts] == seeds and len(ends) == len(seeds)
    stamps = [s["stamp"]["sec"] * NS + t * STEP_NS for s in starts for t in range(T + 1)]
    dims = {"food-collection-sparse": 20, "predator-prey-sparse": 17}[task]
    for i in range(3):
        assert [ns for ns, _, _ in agents.obs[i]] == stamps  # nothing else arrived on this domain
        assert {len(o) for _, o, _ in agents.obs[i]} == {dims}
        assert list(dict.fromkeys(ns for ns, _ in agents.sent[i])) == stamps  # answered every stamp, in order
    assert agents.states == stamps and agents.clock == stamps
    for k, (s, e) in enumerate(zip(starts, ends)):
        obs, r = replay(task, s["seed"])
        for i in range(3):
            got = [o for _, o, _ in agents.obs[i][k * (T + 1) : (k + 1) * (T + 1)]]
            assert np.array_equal(np.array(got), np.array([o[i] for o in obs]))  # exact through CDR
        assert e["status"] == "complete" and e["steps"] == T and e["return"] == pytest.approx(r, rel=1e-12)
        rw = agents.rewards[k * T : (k + 1) * T]
        assert [ns for ns, _ in rw] == stamps[k * (T + 1) : (k + 1) * (T + 1) - 1]
        assert [v for _, v in rw[:-1]] == [[0.0, 0.0]] * (T - 1)  # reward only at the end
        assert rw[-1][1] == [pytest.approx(r, rel=1e-12), 1.0] and r > 0
    return stamps


def test_food_collection_lockstep_bad_actions_and_sparse_reward(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_mpe_food_collection")
    log = tmp_path / "bridge.log"

    def policy(i: int, ns: int, obs: list[float]):
        t = (ns % NS) // STEP_NS
        first = ns // NS == starts[0] if starts else True
        if ns % NS == 0 and not starts:
            starts.append(ns // NS)
        if first and i == 2 and t == 4:
            return [action(i, t)[:4], [math.nan] * 5, action(i, t)]  # wrong length, NaN, then valid
        if first and i == 0 and t == 7:
            return [[1.5, 0, 0, 0, 0], action(i, t)]  # outside the box, then valid
        if first and i == 1 and t == 9:
            # not a JointState: a frame_id string longer than the message (16 bytes: DDS pads to 4)
            return [b"\x00\x01\x00\x00" + bytes(8) + b"\xff\xff\xff\xff", action(i, t)]
        return [action(i, t)]

    starts: list[int] = []
    agents, bridge = start_run(cleanup, ros_domain, 3, policy, log, "--task", "food-collection-sparse", "--seed", "11", "--action-timeout", "5")
    info = agents.task[0]
    assert (info["task"], info["n_agents"], info["seed"], info["obs_dims"]) == ("food-collection-sparse", 3, 11, [20] * 3)
    assert info["action_low"] == [[0.0] * 5] * 3 and info["action_high"] == [[1.0] * 5] * 3 and info["episode_len"] == T
    agents.command({"op": "run", "command": 4, "episodes": 2, "mode": "sample"})
    agents.wait_for(lambda: len(agents.done_events()) >= 1, 60, "command_done")
    agents.command({"op": "shutdown", "command": 5})
    assert stop(bridge) == 0, log.read_text()

    stamps = check_episodes(agents, "food-collection-sparse", [11, 12])
    done = agents.done_events()[0]
    assert (done["episodes"], done["aborted"], len(done["returns"])) == (2, 0, 2)
    assert (done["rejected"], done["stale"], done["duplicate"]) == ([1, 1, 2], [0, 0, 0], [0, 0, 0])
    assert done["timing"]["steps"] == 2 * T
    # Lockstep: no agent sees observation t+1 before every agent answered step t.
    sent = [dict(agents.sent[j]) for j in range(3)]
    for i in range(3):
        for ns, _, t_obs in agents.obs[i]:
            if ns % NS:
                prev = stamps[stamps.index(ns) - 1]
                assert all(sent[j][prev] <= t_obs for j in range(3)), f"agent {i} saw {ns} early"
    text = log.read_text()
    assert "rejected action of agent 2 at step 4 (episode 0): wrong length 4, expected 5" in text
    assert "rejected action of agent 2 at step 4 (episode 0): non-finite value in [nan, nan, nan, nan, nan]" in text
    assert "rejected action of agent 0 at step 7 (episode 0): [1.5, 0.0, 0.0, 0.0, 0.0] outside the box" in text
    assert "rejected action of agent 1 at step 9 (episode 0): string of 4294967295 bytes past the end of a 16-byte JointState" in text
    assert "rejected=[1, 1, 2] stale=[0, 0, 0] duplicate=[0, 0, 0]" in text


@pytest.mark.parametrize(
    "places",
    [
        pytest.param({66: ("pytest_mpe_two_domains_a", ""), 67: ("pytest_mpe_two_domains_b", "")}, id="two-domains"),
        pytest.param({66: ("pytest_mpe_namespaces", "/team_a"), 67: ("pytest_mpe_namespaces", "/team_b")}, id="one-domain-two-namespaces"),
    ],
)
def test_two_bridges_run_at_once(tmp_path: Path, cleanup, domain: Domain, places) -> None:
    """Food collection and predator-prey, 8 episodes each, commanded together, either in
    two ROS domains (the table's pytest_mpe_two_domains_a/_b) with the same topic names, or in one domain under the
    namespaces /team_a and /team_b: both complete, their episodes overlap in time, and each
    side receives only its own task, seeds and observations."""
    sides = {66: ("food-collection-sparse", 100), 67: ("predator-prey-sparse", 200)}
    agents, bridges = {}, {}
    for d, (task, seed) in sides.items():
        name, ns = places[d]
        ros_domain = domain(name)
        agents[d] = FakeAgents(ros_domain, 3, lambda i, ns, o: [action(i, (ns % NS) // STEP_NS)], namespace=ns)
        cleanup.append(agents[d])
        bridges[d] = start_bridge(ros_domain, tmp_path / f"bridge{d}.log", "--task", task, "--seed", str(seed), "--namespace", ns or "/")
        cleanup.append(bridges[d])
    for a in agents.values():
        a.wait_for_bridge()
    for d, a in agents.items():
        assert [(x["task"], x["seed"]) for x in a.task] == [sides[d]]
    for a in agents.values():
        a.command({"op": "run", "command": 1, "episodes": 8, "mode": "sample"})
    for a in agents.values():
        a.wait_for(lambda a=a: len(a.done_events()) >= 1, 90, "command_done")
    for d, a in agents.items():
        a.command({"op": "shutdown", "command": 2})
    for d, b in bridges.items():
        assert stop(b) == 0, (tmp_path / f"bridge{d}.log").read_text()

    spans = {}
    for d, a in agents.items():
        task, seed = sides[d]
        check_episodes(a, task, list(range(seed, seed + 8)))
        done = a.done_events()
        assert len(done) == 1 and done[0]["aborted"] == 0 and done[0]["stale"] == [0, 0, 0]
        assert done[0]["rejected"] == [0, 0, 0] and len(a.task) == 1
        spans[d] = (a.obs[0][0][2], a.obs[0][-1][2])
    (a0, a1), (b0, b1) = spans[66], spans[67]
    assert a0 < b1 and b0 < a1, f"the two bridges did not run at the same time: {spans}"
