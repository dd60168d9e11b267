"""`python -m macfn_bridge`: the simulation bridge of macfn."""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from macfn_bridge.contract import ENV_VAR, load_contract
from macfn_bridge.envs import TASKS, make_env


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m macfn_bridge",
        description="Steps a multi-agent task in lockstep with agent nodes over ROS 2 (topics from "
        f"msgs/topics.toml, or ${ENV_VAR}). Waits for JSON commands on the command topic unless "
        "--episodes is given. The DDS domain is ROS_DOMAIN_ID.",
    )
    p.add_argument("--task", required=True, choices=list(TASKS), help="task to simulate")
    p.add_argument("--agents", type=int, default=None, help="number of agents (default: the task's default)")
    p.add_argument("--seed", type=int, default=0, help="base seed; episode e uses seed + e (default 0)")
    p.add_argument("--action-timeout", type=float, default=5.0, metavar="SECONDS",
                   help="abort an episode when an agent has no valid action for a step within this time (default 5)")
    p.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="run N sample-mode episodes at once (command id 0), then exit; no command needed")
    p.add_argument("--topics", default=None, metavar="PATH", help=f"topic contract (default: ${ENV_VAR} or ../msgs/topics.toml)")
    a = p.parse_args(argv)
    if a.action_timeout <= 0:
        p.error("--action-timeout must be positive")
    if a.episodes is not None and a.episodes < 0:
        p.error("--episodes must be >= 0")
    return a


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    contract = load_contract(args.topics)
    env = make_env(args.task, args.agents)

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from macfn_bridge.bridge import Bridge

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    # No executor spins this node (the bridge takes its subscriptions itself), so it
    # offers no parameter services that nobody would answer.
    node = rclpy.create_node("macfn_bridge", start_parameter_services=False)
    bridge = Bridge(node, env, contract, args.seed, args.action_timeout)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        bridge.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        bridge.serve(args.episodes)
        bridge.flush()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
