"""The standard `--ros-args` block (launch_ros appends one to every node's command line):
rcl parses it, so `__ns`/`__node` remaps move and rename the bridge (its topics are fully
qualified, so `__ns` moves the node and not them, as rclcpp has it), `--log-level` sets its
logger, `-p` is accepted (and named as unused); unknown ROS arguments and bad rules are
refused with a message and exit 2, before anything starts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fake_agents import SIM_BRIDGE, Domain, start_run, stop


def test_remaps_log_level_and_parameters(tmp_path: Path, cleanup, domain: Domain) -> None:
    ros_domain = domain("pytest_bridge_ros_args")
    log = tmp_path / "bridge.log"
    # __ns moves the node to /sim; its topics (absolute names) stay where the fake agents listen
    agents, bridge = start_run(
        cleanup, ros_domain, 1, lambda i, ns, o: [[0.0]], log,
        "--task", "point-robot", "--ros-args", "-r", "__ns:=/sim", "-r", "__node:=sim_bridge", "-p", "speed:=2.0",
        "-p", "use_sim_time:=false", "--log-level", "warn", "--", "--seed", "7",
    )  # fmt: skip
    assert agents.task[0]["seed"] == 7  # argparse saw the flags after the ROS block's "--"
    # Node names are discovered after the topics (ros_discovery_info): wait for the bridge's.
    agents.wait_for(lambda: ("sim_bridge", "/sim") in agents.node.get_node_names_and_namespaces(), 20, "the node sim_bridge in /sim")
    assert agents.node.count_publishers("/macfn/task") == 1 and agents.node.count_publishers("/sim/macfn/task") == 0
    assert agents.node.count_publishers("/diagnostics") == 1
    agents.command({"op": "run", "command": 1, "episodes": 2, "mode": "sample"})
    agents.wait_for(lambda: len(agents.done_events()) >= 1, 20, "command_done")
    assert agents.done_events()[0]["aborted"] == 0
    agents.command({"op": "shutdown", "command": 2})
    assert stop(bridge) == 0, log.read_text()
    text = log.read_text()
    assert "[WARN]" in text and "[sim.sim_bridge]: ignoring parameter(s) speed: the bridge's settings are its flags" in text
    assert "[INFO]" not in text, text  # --log-level warn: "task point-robot ..." and "command 1 done" are not shown


@pytest.mark.parametrize(
    "ros_args, message",
    [
        (["--bogus"], "error: --ros-args: unknown ROS argument(s) ['--bogus']"),
        (["-r", "no_rule"], "error: --ros-args: Failed to parse ROS arguments: Couldn't parse remap rule: '-r no_rule'"),
        (["-p", "x"], "Couldn't parse parameter override rule: '-p x'"),
    ],
)
def test_unknown_ros_arguments_are_refused(ros_args: list[str], message: str) -> None:
    r = subprocess.run([sys.executable, "-m", "macfn_bridge", "--task", "point-robot", "--ros-args", *ros_args],
                       cwd=SIM_BRIDGE, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
