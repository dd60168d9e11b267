"""`python -m macfn_bridge`: the simulation bridge of macfn.
`python -m macfn_bridge render ...`: one episode offline (no ROS) to a GIF or PNG.

The bridge takes the standard `--ros-args ... [--]` block (launch_ros appends one): rcl parses
it (`rclpy.init(args=...)`: remaps such as `-r __ns:=/sim` or `-r __node:=sim`, `-p`,
`--params-file`, `--log-level`) and refuses what it does not know; the rest goes to argparse.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from macfn_bridge.contract import AGENT_NAMESPACE_ENV, ENV_VAR, NAMESPACE_ENV, load_contract
from macfn_bridge.envs import TASKS, make_env

MARKERS_HZ = 10.0
# Parameters rclpy declares on every node; any other `-p` is accepted by rcl but unused here.
ROS_OWN_PARAMETERS = {"use_sim_time", "start_type_description_service"}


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
    p.add_argument("--namespace", default=None, metavar="NS",
                   help=f"namespace of the run's topics and of the node, e.g. /team_a, for several runs in one domain (default: ${NAMESPACE_ENV}, else none)")  # fmt: skip
    p.add_argument("--agent-namespace", default=None, metavar="PATTERN",
                   help=f"namespace of agent i's topics, with {{i}} for the index, e.g. /robot_{{i}}: one namespace per robot (default: ${AGENT_NAMESPACE_ENV}, else the run's)")  # fmt: skip
    p.add_argument("--render-dir", default=None, metavar="DIR",
                   help="write every episode as DIR/episode_<e>.gif (slower; see render.py)")
    p.add_argument("--render-size", type=int, default=256, metavar="PX", help="frame width in pixels (default 256)")
    p.add_argument("--markers", action="store_true",
                   help="publish the scene as visualization_msgs/MarkerArray and a PoseStamped per agent (frame world; "
                        "point robots and MPE tasks), at most --markers-hz times a second (off by default: training)")  # fmt: skip
    p.add_argument("--markers-hz", type=float, default=MARKERS_HZ, metavar="HZ",
                   help=f"the markers' top rate in wall-clock Hz (default {MARKERS_HZ:g})")
    p.add_argument("--stamp-origin-ns", type=int, default=0, metavar="NS",
                   help="the first episode's first stamp, in ns (default 0: sim time from 1 s, every episode at a whole "
                        "second); e.g. 1798140000123456789 stamps like a robot's clock, no stamp a whole second")  # fmt: skip
    p.epilog = "ROS arguments: append --ros-args ... (remaps, -p, --params-file, --log-level), as launch_ros does."
    a = p.parse_args(argv)
    if a.action_timeout <= 0:
        p.error("--action-timeout must be positive")
    if a.episodes is not None and a.episodes < 0:
        p.error("--episodes must be >= 0")
    if a.render_size < 16:
        p.error("--render-size must be >= 16")
    if not a.markers_hz > 0:
        p.error("--markers-hz must be positive")
    if not 0 <= a.stamp_origin_ns < 2**62:
        p.error("--stamp-origin-ns must be in [0, 2^62)")
    return a


def render_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="python -m macfn_bridge render",
        description="Runs one episode of a task offline (no ROS) with a simple policy and writes it as a "
        "GIF (every step) or a PNG (one frame, the terminal one unless --frame).",
    )
    p.add_argument("--task", required=True, choices=list(TASKS))
    p.add_argument("--agents", type=int, default=None, help="number of agents (default: the task's default)")
    p.add_argument("--seed", type=int, default=0, help="episode seed, and the random policy's (default 0)")
    p.add_argument("--policy", choices=["random", "centre"], default="random",
                   help="random: uniform in the action box; centre: the box centre (default random)")
    p.add_argument("--size", type=int, default=256, metavar="PX", help="frame width in pixels (default 256)")
    p.add_argument("--frame", type=int, default=-1, help="PNG only: which frame (0 = first state, default -1 = terminal)")
    p.add_argument("--fps", type=float, default=8.0, help="GIF frames per second (default 8)")
    p.add_argument("--out", required=True, help="output file, .gif or .png")
    a = p.parse_args(argv)
    if not a.out.lower().endswith((".gif", ".png")):
        p.error("--out must end in .gif or .png")
    if a.size < 16 or a.fps <= 0:
        p.error("--size must be >= 16 and --fps > 0")
    from macfn_bridge import render

    try:
        env = render.make_env_to_render(a.task, a.agents)
        frames, ret = render.episode(env, a.seed, render.policies(env, a.seed)[a.policy], a.size)
        if not -len(frames) <= a.frame < len(frames):
            p.error(f"--frame {a.frame}: the episode has {len(frames)} frames")
        out = render.write(frames, a.out, a.frame, a.fps)
    except render.RenderError as e:
        print(f"render: {e}", file=sys.stderr)
        return 1
    h, w = frames[0].shape[:2]
    print(f"{out}: {len(frames) if out.suffix.lower() == '.gif' else 1} frame(s) of {w}x{h}, "
          f"{a.task} seed {a.seed} policy {a.policy}, return {ret:.4f}")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["render"]:
        return render_main(argv[1:])
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.utilities import remove_ros_args

    ros_argv = ["macfn_bridge", *argv]
    try:
        args = parse_args(remove_ros_args(ros_argv)[1:])
    except _rclpy.UnknownROSArgsError as e:
        print(f"error: --ros-args: unknown ROS argument(s) {e}", file=sys.stderr)
        return 2
    except _rclpy.RCLError as e:  # a rule that does not parse, e.g. `-r bad`
        print(f"error: --ros-args: {e}", file=sys.stderr)
        return 2
    try:
        contract = load_contract(args.topics, args.namespace, args.agent_namespace)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    frames = None
    if args.render_dir is not None:
        from macfn_bridge.render import Frames, RenderError, make_env_to_render

        try:
            env = make_env_to_render(args.task, args.agents)
            frames = Frames(env, args.render_size)
        except RenderError as e:
            print(f"--render-dir: {e}", file=sys.stderr)
            return 2
    else:
        env = make_env(args.task, args.agents)

    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import try_shutdown

    from macfn_bridge.bridge import Bridge

    try:  # remove_ros_args parsed the same arguments: this only fails if rcl itself cannot start
        rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    except (_rclpy.UnknownROSArgsError, _rclpy.RCLError) as e:
        print(f"error: rcl init: {e}", file=sys.stderr)
        return 2
    # No executor spins this node (the bridge takes its subscriptions itself), so it
    # offers no parameter services that nobody would answer. Its topics are fully
    # qualified (the run's and the agents' namespaces): `-r __ns:=/x` moves the node only.
    node = rclpy.create_node("macfn_bridge", namespace=contract.namespace or "/", start_parameter_services=False)
    unused = sorted(set(node._parameter_overrides) - ROS_OWN_PARAMETERS)
    if unused:
        node.get_logger().warning(f"ignoring parameter(s) {', '.join(unused)}: the bridge's settings are its flags (--help)")
    try:
        bridge = Bridge(node, env, contract, args.seed, args.action_timeout, args.markers_hz if args.markers else None,
                        stamp_origin_ns=args.stamp_origin_ns)  # fmt: skip
    except ValueError as e:
        print(f"error: --markers: {e}", file=sys.stderr)
        node.destroy_node()
        try_shutdown()
        return 2
    if frames is not None:
        bridge.record_to(args.render_dir, frames)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        bridge.request_stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        bridge.serve(args.episodes)
        bridge.flush()
    finally:
        node.destroy_node()
        try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
