"""The bridge's /diagnostics over real DDS, and its bad-input list for /macfn/command: every
malformed command is logged, counted by fault in the diagnostics and ignored, and the
bridge answers the next valid command. Unit tests of diagnostics.Reporter without ROS."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from std_msgs.msg import String

from fake_agents import NS, Domain, start_run, stop
from macfn_bridge.diagnostics import Reporter, Totals
from macfn_bridge.loglimit import LogLimit, clip

STEP_NS = 10_000_000
T = 12


def statuses(msg: Any) -> dict[str, tuple[int, str, dict[str, str]]]:
    """name -> (level, message, values) of one DiagnosticArray."""
    return {s.name: (s.level[0], s.message, {kv.key: kv.value for kv in s.values}) for s in msg.status}


def test_reporter_rates_levels_and_names() -> None:
    r = Reporter("macfn_bridge", "point-robot", 2, period_s=1.0)
    tot = Totals()
    assert r.due(0.0)
    first = statuses(r.report(0.0, 0, tot, [0, 0], [0, 0], [0, 0]))
    assert set(first) == {"macfn_bridge: lockstep", "macfn_bridge: agent_0", "macfn_bridge: agent_1", "macfn_bridge: commands"}
    assert first["macfn_bridge: lockstep"][2]["steps_per_s"] == "0.0"
    assert not r.due(0.5) and r.due(1.0)
    tot.steps, tot.refused["unknown_op"] = 500, 1
    msg = r.report(2.0, 3 * NS + 5, tot, [0, 2], [1, 0], [0, 0])
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 5)
    s = statuses(msg)
    assert s["macfn_bridge: lockstep"][2]["steps_per_s"] == "250.0" and s["macfn_bridge: lockstep"][2]["steps"] == "500"
    assert s["macfn_bridge: agent_0"][:2] == (DiagnosticStatus.WARN[0], "1 stale since the last report")
    assert s["macfn_bridge: agent_1"][:2] == (DiagnosticStatus.WARN[0], "2 rejected since the last report")
    assert s["macfn_bridge: agent_1"][2] == {"rejected": "2", "stale": "0", "duplicate": "0"}
    assert s["macfn_bridge: commands"][0] == DiagnosticStatus.WARN[0] and s["macfn_bridge: commands"][2]["unknown_op"] == "1"
    # nothing new: back to OK, counts kept (they are over the bridge's life)
    s = statuses(r.report(3.0, 0, tot, [0, 2], [1, 0], [0, 0]))
    assert all(v[0] == DiagnosticStatus.OK[0] for v in s.values()) and s["macfn_bridge: agent_1"][2]["rejected"] == "2"
    assert s["macfn_bridge: lockstep"][2]["steps_per_s"] == "0.0"


def test_diagnostics_count_bad_actions_and_bad_commands(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_bridge_diagnostics")
    log = tmp_path / "bridge.log"
    first: list[int] = []

    def policy(i: int, ns: int, obs: list[float]) -> list[Any]:
        t = (ns % NS) // STEP_NS
        if ns % NS == 0 and not first:
            first.append(ns // NS)
        if ns // NS != first[0]:
            return [[0.0]]
        if i == 0 and t == 1:
            return [[0.0], [0.0]]  # a duplicate
        if i == 1 and t == 2:
            return [(123, [0.0]), [0.0]]  # a stale one, then the answer
        if i == 1 and t == 3:
            return [b"\x00\x01\x00\x00" + bytes(8) + b"\xff\xff\xff\xff", [5.0], [0.0]]  # undecodable CDR, outside the box
        if i == 0 and t == 4:
            return [[0.0, 0.0], [0.0]]  # wrong length
        return [[0.0]]

    agents, bridge = start_run(cleanup, ros_domain, 2, policy, log, "--task", "robot-navigation-sparse",
                               listen=[(DiagnosticArray, "diagnostics", None)])  # fmt: skip
    heard = agents.heard["/diagnostics"]

    # Each bad command, then a valid one: the bridge ignores the first and answers the second.
    bad = [
        ('{"op": "run", "command": 1, "episodes": 1, "mode": "sample"', "not_json", "Command: not JSON"),
        ('{"op": "jump", "command": 2}', "unknown_op", "Command: unknown op 'jump'"),
        ('{"op": "run", "command": 3, "episodes": -1, "mode": "sample"}', "bad_field", "field 'episodes' must be an integer in [0, "),
        ('{"op": "run", "command": 10, "episodes": 1, "mode": "greedy"}', "duplicate_id", "ignoring duplicate command id 10"),
    ]
    valid = 10  # the last bad command repeats this id, seen by then
    for k, (text, _, _) in enumerate(bad):
        agents.pub_cmd.publish(String(data=text))
        agents.command({"op": "run", "command": valid + k, "episodes": 1, "mode": "sample"})
        agents.wait_for(lambda k=k: len(agents.done_events()) >= k + 1, 20, f"command_done after bad command {k}")
    # markers are off by default: nobody publishes them (the bridge's other endpoints are known by now)
    assert agents.node.count_publishers("/macfn/markers") == 0 and agents.node.count_publishers("/agent_0/pose") == 0
    assert agents.node.count_publishers("/diagnostics") == 1
    done = agents.done_events()
    assert [d["command"] for d in done] == [10, 11, 12, 13] and all(d["aborted"] == 0 for d in done)
    assert (done[0]["rejected"], done[0]["stale"], done[0]["duplicate"]) == ([1, 2], [0, 1], [1, 0])

    def last() -> dict[str, tuple[int, str, dict[str, str]]]:
        with agents.lock:
            return statuses(heard[-1]) if heard else {}

    want_cmd = {"accepted": "4", "not_json": "1", "unknown_op": "1", "bad_field": "1", "duplicate_id": "1", "undecodable": "0"}
    agents.wait_for(lambda: last().get("macfn_bridge: commands", (0, "", {}))[2] == want_cmd
                    and last()["macfn_bridge: lockstep"][2]["episodes"] == "4", 5, "the diagnostics of all four commands")  # fmt: skip
    s = last()
    assert s["macfn_bridge: agent_0"][2] == {"rejected": "1", "stale": "0", "duplicate": "1"}
    assert s["macfn_bridge: agent_1"][2] == {"rejected": "2", "stale": "1", "duplicate": "0"}
    lock = s["macfn_bridge: lockstep"][2]
    assert (lock["task"], lock["agents"], lock["steps"], lock["episodes"], lock["aborted"], lock["commands_done"]) == (
        "robot-navigation-sparse", "2", str(4 * T), "4", "0", "4")  # fmt: skip
    with agents.lock:
        reports = [statuses(m) for m in heard]
        stamps = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in heard]
        last_state = agents.states[-1]
    # about 1 Hz, each with every status, and the rate shown while steps were run
    assert all(set(r) == set(s) for r in reports)
    assert any(float(r["macfn_bridge: lockstep"][2]["steps_per_s"]) > 0 for r in reports)
    assert any(r["macfn_bridge: agent_1"][0] == DiagnosticStatus.WARN[0] for r in reports)
    assert any(r["macfn_bridge: commands"][0] == DiagnosticStatus.WARN[0] for r in reports)
    assert stamps[-1] == (last_state // NS, last_state % NS)  # the last sim time published
    agents.command({"op": "shutdown", "command": 99})
    assert stop(bridge) == 0, log.read_text()
    text = log.read_text()
    for data, _, why in bad:
        assert why in text, why
        if not why.startswith("ignoring"):
            assert f"ignoring malformed command {data!r}" in text


def test_log_limit_lets_a_burst_through_then_one_line_a_period() -> None:
    lim = LogLimit(burst=3, period_s=1.0)
    assert [lim.line(f"bad {k}", 10.0) for k in range(5)] == ["bad 0", "bad 1", "bad 2", None, None]
    assert lim.line("bad 5", 10.5) is None  # half a line refilled
    assert lim.line("bad 6", 11.0) == "bad 6 (3 similar line(s) before this one not logged)"  # one line a second
    assert lim.line("bad 7", 11.0) is None
    assert [lim.line(f"bad {k}", 100.0) for k in (8, 9, 10, 11)] == [  # refilled, up to the burst
        "bad 8 (1 similar line(s) before this one not logged)", "bad 9", "bad 10", None]  # fmt: skip
    assert clip("x" * 300) == "x" * 300 and clip("x" * 301) == "x" * 300 + "... (301 characters)"
