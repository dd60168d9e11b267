"""An outside participant that publishes only malformed messages on every topic a node of a
run subscribes, for as long as it runs: the fuzzing half of the transport test
(tests/tests/ros/transport.rs), which checks that the run's returns do not change.

Usage: fuzzer.py DOMAIN AGENTS [RATE [ORIGIN_NS]]     publishes about RATE messages per second
(default 80) in ROS domain DOMAIN on the topics of agents 0..AGENTS-1, round-robin over the topics,
until SIGINT or SIGTERM; then prints one `REPORT <json>` line: {"sent": {slot: n},
"matched": {slot: most readers matched}, "seconds": s}.

Every message is malformed for its topic, never a well-formed one from a stranger (that is
what DDS security is for): JSON that does not parse, nests 5,000 deep, or has the wrong
fields and types; JointState vectors with a non-finite value, of no length, or far too
long, some stamped at an episode's first step (the bridge's --stamp-origin-ns ORIGIN_NS, default
0, plus whole seconds); policy bytes that are no
weights file (random, a truncated or lying safetensors header). The clock is not fuzzed:
a Clock message has no malformed form.
"""

from __future__ import annotations

import json
import random
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))
from player import KEY_TYPES, Endpoints, msg_class  # noqa: E402

# Every key some node of a run reads: agents (task, episode, observation, policy), the bridge
# (command, action), the recorder (task, episode, state, reward, observation, action, policy,
# status), the trainer (bag, status).
FUZZED = ["task", "episode", "command", "bag", "state", "reward", "observation", "action", "policy", "status"]

BAD_JSON = [
    "",
    "{",
    "not json at all",
    "[" * 5000,
    '{"a":' * 200,
    "NaN",
    "null",
    "[]",
    '"a string"',
    '{"type": 5}',
    '{"type": "start", "episode": "seven", "stamp": "x"}',
    '{"type": "end", "episode": -1, "return": "high"}',
    '{"op": ["start"], "episodes": -3}',
    '{"kind": null, "command": {"nested": [1, 2, {"deep": true}]}}',
    '{"task": 12, "agents": "two", "obs_dims": [1e400]}',
    '{"event": "ready", "command": "x", "files": 7}',
    '{"agent": "zero", "policy_version": [], "state": {}}',
    "\u0000\u0001\u0002",
    "x" * 100_000,
]


def bad_string(rng: random.Random, _origin_ns: int) -> Any:
    cls = msg_class("String")
    return cls(data=rng.choice(BAD_JSON))


def bad_joint_state(rng: random.Random, origin_ns: int) -> Any:
    m = msg_class("JointState")()
    ns = origin_ns + rng.randrange(0, 100) * 1_000_000_000 + rng.choice([0, 0, rng.randrange(0, 1_000_000_000)])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    n = rng.choice([0, 1, 2, 3, 5, 8, 13, 20, 1000])
    values = [rng.uniform(-1.0, 1.0) for _ in range(n)]
    if 0 < n < 1000:
        # A length some task has: one value non-finite. No task has 0 or 1000 values.
        values[rng.randrange(n)] = rng.choice([float("nan"), float("inf"), float("-inf")])
    m.position = values
    m.effort = list(values)
    m.velocity = [float("nan")] * rng.choice([0, n])
    return m


def bad_bytes(rng: random.Random, _origin_ns: int) -> Any:
    kind = rng.randrange(3)
    if kind == 0:
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 2048)))
    elif kind == 1:
        header = json.dumps({"__metadata__": {"format": "macfn-policy", "kind": "flow"}, "w0": {"dtype": "F32", "shape": [4, 4], "data_offsets": [0, 9999]}}).encode()
        data = len(header).to_bytes(8, "little") + header + b"\x00" * 8
    else:
        data = (10**9).to_bytes(8, "little") + b"{"
    return msg_class("UInt8MultiArray")(data=data)


MAKERS: dict[str, Callable[[random.Random, int], Any]] = {"String": bad_string, "JointState": bad_joint_state, "UInt8MultiArray": bad_bytes}


def main(argv: list[str]) -> int:
    if len(argv) not in (3, 4, 5):
        print(__doc__, file=sys.stderr)
        return 2
    domain_id, agents = int(argv[1]), int(argv[2])
    rate = float(argv[3]) if len(argv) >= 4 else 80.0
    origin_ns = int(argv[4]) if len(argv) == 5 else 0
    stop = {"now": False}

    def on_signal(_sig: int, _frame: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    e = Endpoints(domain_id, list(range(agents)), FUZZED, [], record=False, name="macfn_fuzzer")
    slots = [(slot, KEY_TYPES[key]) for key in FUZZED for slot, _ in e.slots(key)]
    sent = {slot: 0 for slot, _ in slots}
    matched = {slot: 0 for slot, _ in slots}
    rng = random.Random(1)
    t0 = time.monotonic()
    k = 0
    while not stop["now"]:
        slot, type_name = slots[k % len(slots)]
        e.publish(slot, MAKERS[type_name](rng, origin_ns))
        sent[slot] += 1
        if k % len(slots) == 0:
            for s, n in e.counts().items():
                matched[s] = max(matched[s], n)
        k += 1
        time.sleep(1.0 / rate)
    seconds = time.monotonic() - t0
    e.close()
    print("REPORT " + json.dumps({"sent": sent, "matched": matched, "seconds": seconds}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
