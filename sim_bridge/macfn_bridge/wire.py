"""Messages serialised once: per publish only the stamp and the float64 values are
written into the CDR bytes, which `Publisher.publish(bytes)` sends as they are.

rclpy's `publish(msg)` converts the whole Python message to C on every call, the label
list (`name`, up to 31 strings) included; a `JointState` of the bridge changes only its
stamp and `position` from step to step. The template is made by rclpy's own serializer
(`serialize_message`), and the offsets of the stamp and of the values are found in it
and checked with a second serialisation at construction, so the bytes stay exactly what
rclpy would send (`test_wire.py` compares them with `serialize_message` of the same
message).
"""

from __future__ import annotations

import struct

import numpy as np
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from macfn_bridge.envs import Vec

NS = 1_000_000_000
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time, little-endian CDR
_STAMP_AT = 4  # after the 4-byte encapsulation header; the stamp is the first field of both types
_LE = b"\x00\x01"  # CDR_LE encapsulation


def _check_stamp(raw: bytes, what: str) -> None:
    if raw[:2] != _LE or _STAMP.unpack_from(raw, _STAMP_AT) != (0x01020304, 0x05060708):
        raise RuntimeError(f"unexpected CDR layout of {what}: {raw[:16].hex()}")


class RawJointState:
    """A `JointState` with fixed frame id and labels and `dim` position values."""

    def __init__(self, frame: str, names: list[str], dim: int):
        self.dim = dim
        probes = [np.arange(1.0, dim + 1.0) + 0.25, -np.arange(1.0, dim + 1.0) - 0.5]
        raws = []
        for values in probes:
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = 0x01020304, 0x05060708
            m.header.frame_id = frame
            m.name = list(names)
            m.position = [float(x) for x in values]
            raws.append(serialize_message(m))
        for raw in raws:
            _check_stamp(raw, "JointState")
        at = raws[0].find(probes[0].astype("<f8").tobytes()) if dim else len(raws[0])
        size = 8 * dim
        if at < 0 or raws[1][at : at + size] != probes[1].astype("<f8").tobytes() or len(raws[0]) != len(raws[1]):
            raise RuntimeError(f"cannot locate the position values of a JointState (frame {frame!r})")
        self._buf = bytearray(raws[0])
        self._at, self._end = at, at + size

    def pack(self, ns: int, values: Vec) -> bytes:
        """The serialised message with stamp `ns` and position `values` (length `dim`)."""
        v = np.ascontiguousarray(values, dtype="<f8")
        if v.shape != (self.dim,):
            raise ValueError(f"expected {self.dim} values, got shape {v.shape}")
        b = self._buf
        _STAMP.pack_into(b, _STAMP_AT, ns // NS, ns % NS)
        b[self._at : self._end] = v.tobytes()
        return bytes(b)


class RawClock:
    """A `rosgraph_msgs/Clock`."""

    def __init__(self) -> None:
        m = Clock()
        m.clock.sec, m.clock.nanosec = 0x01020304, 0x05060708
        raw = serialize_message(m)
        _check_stamp(raw, "Clock")
        self._buf = bytearray(raw)

    def pack(self, ns: int) -> bytes:
        _STAMP.pack_into(self._buf, _STAMP_AT, ns // NS, ns % NS)
        return bytes(self._buf)


def stamp_of(raw: bytes) -> int:
    """The header stamp (ns) of a serialised message whose first field is a Time (a
    `JointState` or a `Clock`), without deserialising it."""
    sec, nanosec = _STAMP.unpack_from(raw, _STAMP_AT)
    return int(sec) * NS + int(nanosec)


class Malformed(ValueError):
    pass


_U32 = struct.Struct("<I")


def read_joint_state(raw: bytes) -> tuple[int, tuple[float, ...]]:
    """(header stamp in ns, effort) of a serialised `sensor_msgs/JointState`, read straight
    from little-endian CDR (what Fast DDS and RustDDS send here); other encapsulations go
    through rclpy's deserializer. Raises `Malformed` on bytes that are not a JointState."""
    if raw[:2] != _LE:
        return _read_slow(raw)
    end = len(raw)

    def u32(at: int) -> tuple[int, int]:
        at = 4 + ((at - 4 + 3) & ~3)  # CDR aligns relative to the body, after the 4-byte header
        if at + 4 > end:
            raise Malformed(f"truncated JointState ({end} bytes)")
        return _U32.unpack_from(raw, at)[0], at + 4

    def skip_string(at: int) -> int:
        n, at = u32(at)
        if at + n > end:
            raise Malformed(f"string of {n} bytes past the end of a {end}-byte JointState")
        return at + n

    def doubles(at: int) -> tuple[tuple[float, ...], int]:
        n, at = u32(at)
        if n == 0:
            return (), at
        at = 4 + ((at - 4 + 7) & ~7)
        if at + 8 * n > end:
            raise Malformed(f"{n} doubles past the end of a {end}-byte JointState")
        return struct.unpack_from(f"<{n}d", raw, at), at + 8 * n

    if end < 12:
        raise Malformed(f"truncated JointState ({end} bytes)")
    sec, nanosec = _STAMP.unpack_from(raw, _STAMP_AT)
    at = skip_string(12)  # header.frame_id
    names, at = u32(at)
    if names > end:
        raise Malformed(f"{names} names in a {end}-byte JointState")
    for _ in range(names):
        at = skip_string(at)
    _, at = doubles(at)  # position
    _, at = doubles(at)  # velocity
    effort, _ = doubles(at)
    return sec * NS + nanosec, effort


def _read_slow(raw: bytes) -> tuple[int, tuple[float, ...]]:
    from rclpy.serialization import deserialize_message

    try:
        m = deserialize_message(raw, JointState)
    except Exception as e:  # rclpy raises plain RuntimeError/TypeError here
        raise Malformed(f"not a JointState: {e}") from e
    return m.header.stamp.sec * NS + m.header.stamp.nanosec, tuple(m.effort)
