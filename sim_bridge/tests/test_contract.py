"""The topic contract's namespace: the same rule as the Rust side (msgs/src/contract.rs)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fake_agents import SIM_BRIDGE
from macfn_bridge.contract import load_contract, parse_agent_namespace, parse_namespace


def test_namespace_rule() -> None:
    assert parse_namespace("") == "" and parse_namespace("/") == ""
    assert parse_namespace(" /site/team_a ") == "/site/team_a"
    for bad in ["team", "/team/", "//x", "/9lives", "/a-b", "/a b"]:
        with pytest.raises(ValueError, match="not a ROS namespace"):
            parse_namespace(bad)


def test_namespace_moves_every_topic_but_the_global_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MACFN_AGENT_NAMESPACE", raising=False)
    plain = load_contract(namespace="")
    c = load_contract(namespace="/team_a")
    assert c.namespace == "/team_a"
    run_keys = [k for k, v in plain.topics.items() if "{i}" not in v]
    assert all(c.topic(k) == ("" if k == "diagnostics" else "/team_a") + plain.topic(k) for k in run_keys)
    assert c.topic("diagnostics") == "/diagnostics"
    assert c.topic("observation", 2) == "/team_a/agent_2/observation" and c.topic("clock") == "/team_a/clock"
    monkeypatch.setenv("MACFN_NAMESPACE", "/from_env")
    assert load_contract().topic("task") == "/from_env" + plain.topic("task")
    assert load_contract(namespace="/").topic("task") == plain.topic("task")


def test_bridge_refuses_a_bad_namespace() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "macfn_bridge", "--task", "point-robot", "--namespace", "team a"],
        cwd=SIM_BRIDGE, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "not a ROS namespace" in r.stderr, r.stderr


def test_agent_namespaces_move_only_the_agents_topics(monkeypatch: pytest.MonkeyPatch) -> None:
    """The Rust side's agent_namespaces_move_only_the_agents_topics, in Python."""
    c = load_contract(namespace="", agent_namespace="/robot_{i}")
    assert c.topic("observation", 3) == "/robot_3/agent_3/observation" and c.topic("pose", 1) == "/robot_1/agent_1/pose"
    assert (c.topic("task"), c.topic("clock"), c.topic("diagnostics")) == ("/macfn/task", "/clock", "/diagnostics")
    c = load_contract(namespace="/site", agent_namespace="/site/fleet_{i}")
    assert (c.topic("action", 1), c.topic("bag")) == ("/site/fleet_1/agent_1/action", "/site/macfn/bag")
    monkeypatch.setenv("MACFN_AGENT_NAMESPACE", "/robots")
    assert load_contract(namespace="").topic("status", 2) == "/robots/agent_2/status"
    assert parse_agent_namespace(" / ") == ""
    for bad in ["robot_{i}", "/robot-{i}", "/{i}x"]:
        with pytest.raises(ValueError, match="agent namespace pattern"):
            parse_agent_namespace(bad)
