"""A stock rclpy peer that listens on /diagnostics (absolute: what the standard aggregator
reads) and watches the ROS graph for as long as it runs: the outside view of the robot
namespaces test (tests/tests/ros/robot_namespaces.rs).

Usage: diagnostics_listener.py DOMAIN     until SIGINT or SIGTERM; then prints one
`REPORT <json>` line: {"statuses": [[name, hardware_id], ...] (each pair once, in arrival
order), "topics": [every topic name seen in the graph], "nodes": [every node's full name],
"publishers": [the full name of every node seen publishing on /diagnostics]}.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from typing import Any


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    os.environ["ROS_DOMAIN_ID"] = argv[1]
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    stop = {"now": False}

    def on_signal(_sig: int, _frame: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("macfn_diagnostics_listener")
    statuses: dict[tuple[str, str], None] = {}

    def on_diag(m: Any) -> None:
        for s in m.status:
            statuses.setdefault((s.name, s.hardware_id), None)

    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    topics: set[str] = set()
    nodes: set[str] = set()
    publishers: set[str] = set()
    next_graph = 0.0
    while not stop["now"]:
        ex.spin_once(timeout_sec=0.05)
        if time.monotonic() >= next_graph:
            topics.update(name for name, _ in node.get_topic_names_and_types())
            nodes.update(f"{ns.rstrip('/')}/{name}" for name, ns in node.get_node_names_and_namespaces())
            publishers.update(f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in node.get_publishers_info_by_topic("/diagnostics"))
            next_graph = time.monotonic() + 0.2
    print("REPORT " + json.dumps({"statuses": list(statuses), "topics": sorted(topics), "nodes": sorted(nodes), "publishers": sorted(publishers)}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
