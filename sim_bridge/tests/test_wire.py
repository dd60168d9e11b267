"""The pre-serialised messages of the bridge (wire.py) are byte for byte what rclpy's own
serializer makes of the same message, and read back as that message (no DDS)."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from macfn_bridge.envs import make_env
from macfn_bridge.wire import NS, Malformed, RawClock, RawJointState, read_joint_state, stamp_of


def joint(ns: int, frame: str, names: list[str], values: np.ndarray) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = ns // NS, ns % NS
    m.header.frame_id = frame
    m.name = names
    m.position = [float(x) for x in values]
    return m


@pytest.mark.parametrize("task", ["point-robot", "food-collection-sparse", "predator-prey-sparse"])
def test_raw_joint_state_matches_rclpy_serialization(task: str) -> None:
    spec = make_env(task).spec
    rng = np.random.default_rng(3)
    cases = [("world", spec.state_labels, spec.state_dim)] + [
        (f"agent_{i}", spec.obs_labels[i], spec.obs_dims[i]) for i in range(spec.n_agents)]  # fmt: skip
    for frame, names, dim in cases:
        raw = RawJointState(frame, names, dim)
        for ns in (0, 7 * NS + 240_000_000, 2**31 * NS - 1):  # the stamp's full range, sec < 2^31
            values = rng.normal(size=dim)
            values[0] = -0.0
            b = raw.pack(ns, values)
            assert b == serialize_message(joint(ns, frame, names, values))
            back = deserialize_message(b, JointState)
            assert back.header.frame_id == frame and list(back.name) == names
            assert np.array_equal(np.asarray(back.position), values) and stamp_of(b) == ns
            assert len(back.velocity) == 0 and len(back.effort) == 0


def test_raw_joint_state_checks_the_length_and_reward_layout() -> None:
    raw = RawJointState("world", ["reward", "done"], 2)
    with pytest.raises(ValueError, match="expected 2 values"):
        raw.pack(0, np.zeros(3))
    b = raw.pack(5 * NS + 120_000_000, np.array([1.5, 1.0]))
    back = deserialize_message(b, JointState)
    assert list(back.position) == [1.5, 1.0] and (back.header.stamp.sec, back.header.stamp.nanosec) == (5, 120_000_000)


def test_raw_clock_matches_rclpy_serialization() -> None:
    raw = RawClock()
    for ns in (0, 3 * NS + 10_000_000):
        m = Clock()
        m.clock.sec, m.clock.nanosec = ns // NS, ns % NS
        assert raw.pack(ns) == serialize_message(m) and stamp_of(raw.pack(ns)) == ns


def cdr_length(m: JointState) -> int:
    """Bytes of the little-endian CDR of `m`, 4-byte encapsulation header included: the
    fields in .msg order, each aligned to its size relative to the body (after the header)."""

    def align(at: int, n: int) -> int:
        return (at + n - 1) // n * n

    def string(at: int, s: str) -> int:
        return align(at, 4) + 4 + len(s.encode()) + 1  # uint32 length (NUL included), bytes, NUL

    at = string(8, m.header.frame_id)  # after header.stamp: int32 sec, uint32 nanosec
    at = align(at, 4) + 4  # uint32 count of `name`
    for s in m.name:
        at = string(at, s)
    for seq in (m.position, m.velocity, m.effort):
        at = align(at, 4) + 4
        if len(seq):
            at = align(at, 8) + 8 * len(seq)
    return 4 + at


def test_read_joint_state_matches_rclpy_on_random_messages() -> None:
    """Stamp and effort read straight from the CDR bytes, for every padding case (string
    and sequence lengths); every truncation into the CDR content is refused with
    `Malformed`, at the same length where rclpy's own deserializer starts to refuse.

    Truncations that parse exist by construction: `serialize_message` returns a buffer of
    rmw_fastrtps' *estimated* size, 0 to 12 bytes longer than the CDR content (the tail is
    stale memory). Cutting only into that tail leaves the whole message, so exactly the
    lengths >= `cdr_length` parse, each to the same stamp and effort."""
    rng = np.random.default_rng(5)
    tails = set()
    for _ in range(500):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(2**31)), int(rng.integers(NS))
        m.header.frame_id = "f" * int(rng.integers(0, 9))
        m.name = ["n" * int(rng.integers(0, 7)) for _ in range(int(rng.integers(0, 4)))]
        m.position = [float(x) for x in rng.normal(size=int(rng.integers(0, 4)))]
        m.velocity = [float(x) for x in rng.normal(size=int(rng.integers(0, 3)))]
        m.effort = [float(x) for x in rng.normal(size=int(rng.integers(0, 7)))]
        raw = serialize_message(m)
        want = (m.header.stamp.sec * NS + m.header.stamp.nanosec, tuple(m.effort))
        end = cdr_length(m)
        assert 0 <= len(raw) - end <= 12 and (len(raw) - end) % 4 == 0, (len(raw), end)
        tails.add(len(raw) - end)
        for cut in range(len(raw) + 1):
            if cut < end:
                with pytest.raises(Malformed):
                    read_joint_state(raw[:cut])
            else:
                assert read_joint_state(raw[:cut]) == want, cut
        # the same boundary as rclpy's deserializer (which prints its refusal to stderr)
        assert list(deserialize_message(raw[:end], JointState).effort) == list(m.effort)
        with pytest.raises(Exception):
            deserialize_message(raw[: end - 1], JointState)
    assert tails == {0, 4, 8, 12}  # every tail length occurred: the cases above are all exercised


def test_read_joint_state_rejects_garbage() -> None:
    with pytest.raises(Malformed, match="truncated"):
        read_joint_state(b"\x00\x01\x00\x00\x01")
    with pytest.raises(Malformed, match="string of 4294967295 bytes past the end"):
        read_joint_state(b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\xff\xff\xff\xff")
    with pytest.raises(Malformed, match="not a JointState"):
        read_joint_state(b"\x00\x00\x00\x00\x07")  # big-endian encapsulation: rclpy's deserializer, which fails
