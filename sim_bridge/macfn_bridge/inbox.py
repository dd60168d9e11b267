"""Subscriptions taken in the calling thread from one rcl wait set: no executor, no spin
thread, no hand-off between threads.

rclpy's executors rebuild a wait set, a generator and a task per callback; for the
bridge's lockstep (N actions per step, answered within a millisecond) that dispatch and
the thread switch to the loop that waits for it were most of a step. An `Inbox` owns a
set of subscriptions; `poll(timeout)` blocks in rcl_wait (GIL released) until one of
them has data, takes every message waiting on every ready subscription and calls the
subscription's own callback with it, in the calling thread. This is the pattern of
`rclpy.wait_for_message`, kept alive across calls.

One thread per Inbox. Nothing else may spin the node (its subscriptions would be taken
twice); services, timers and guard conditions of the node are not served.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

from macfn_bridge.loglimit import LogLimit

SLICE_S = 0.1  # longest single rcl_wait: Python signal handlers run between two


class Inbox:
    def __init__(self, node: Node, subscriptions: Sequence[Subscription]):
        self.node = node
        self.subs = list(subscriptions)
        self._by_ptr = {s.handle.pointer: s for s in self.subs}
        self._ws = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, node.context.handle)
        self.taken = 0  # messages taken over the Inbox's life
        self.dropped = 0  # messages that could not be decoded (logged, rate-limited), over the Inbox's life
        self._drop_log = LogLimit()

    def poll(self, timeout: float) -> int:
        """Waits up to `timeout` seconds, but never more than SLICE_S, for a message on any
        subscription, then takes and dispatches everything that is waiting. Returns the
        number of messages dispatched (0 after a timeout). Callers loop, checking their
        own stop conditions between calls: Python runs signal handlers only between them."""
        ws = self._ws
        ws.clear_entities()
        for s in self.subs:
            ws.add_subscription(s.handle)
        ws.wait(int(min(max(timeout, 0.0), SLICE_S) * 1e9))
        ready = ws.get_ready_entities("subscription")
        return self._drain(ready) if ready else 0

    def drain(self) -> int:
        """Takes and dispatches everything already waiting, without blocking."""
        return self.poll(0.0)

    def _drain(self, ready: list[int]) -> int:
        n = 0
        for ptr in ready:
            s = self._by_ptr[ptr]
            while True:
                try:
                    got = s.handle.take_message(s.msg_type, s.raw)
                except Exception as e:  # rclpy raises plain RuntimeErrors for bytes it cannot decode
                    self.dropped += 1
                    line = self._drop_log.line(f"dropping an undecodable message on {s.topic_name}: {e}", time.monotonic())
                    if line is not None:
                        self.node.get_logger().error(line)
                    break
                if got is None:
                    break
                n += 1
                s.callback(got[0])
        self.taken += n
        return n
