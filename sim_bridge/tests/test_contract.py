"""The topic contract's namespace: the same rule as the Rust side (msgs/src/contract.rs)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fake_agents import SIM_BRIDGE
from macfn_bridge.contract import load_contract, parse_namespace


def test_namespace_rule() -> None:
    assert parse_namespace("") == "" and parse_namespace("/") == ""
    assert parse_namespace(" /site/team_a ") == "/site/team_a"
    for bad in ["team", "/team/", "//x", "/9lives", "/a-b", "/a b"]:
        with pytest.raises(ValueError, match="not a ROS namespace"):
            parse_namespace(bad)


def test_namespace_moves_every_topic(monkeypatch: pytest.MonkeyPatch) -> None:
    plain = load_contract(namespace="")
    c = load_contract(namespace="/team_a")
    assert c.namespace == "/team_a"
    assert c.topics.keys() == plain.topics.keys()
    assert all(c.topics[k] == "/team_a" + plain.topics[k] for k in plain.topics)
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
