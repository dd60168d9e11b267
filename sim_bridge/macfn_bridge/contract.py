"""The topic contract (msgs/topics.toml), read at run time so that no topic name is a literal here.

Found through the environment variable MACFN_TOPICS, else at ../msgs/topics.toml relative to
the sim_bridge/ directory of the repository this package lives in. The run's namespace
(MACFN_NAMESPACE, as the Rust nodes read it, or the bridge's --namespace) moves every topic
under it.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile

ENV_VAR = "MACFN_TOPICS"
NAMESPACE_ENV = "MACFN_NAMESPACE"
# Topics of the bridge's visualisation (--markers) that msgs/topics.toml does not name (the
# Rust `Topics` denies unknown keys, so a key in the file needs the Rust side to know it too);
# an entry in the file wins.
EXTRA_TOPICS = {
    "markers": "/macfn/markers",  # visualization_msgs/msg/MarkerArray, frame world (--markers)
    "pose": "/agent_{i}/pose",  # geometry_msgs/msg/PoseStamped, frame world (--markers)
}
_SEGMENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def parse_namespace(ns: str) -> str:
    """A ROS namespace normalised: "" for none ("" or "/"), else "/seg[/seg...]" with
    segments of letters, digits and "_" not starting with a digit (the Rust side's rule)."""
    ns = ns.strip()
    if ns in ("", "/"):
        return ""
    if not ns.startswith("/") or not all(_SEGMENT.fullmatch(s) for s in ns[1:].split("/")):
        raise ValueError(f"namespace {ns!r} is not a ROS namespace (expected e.g. /team_a or /site/robots)")
    return ns


def default_path() -> Path:
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    # macfn_bridge/contract.py -> macfn_bridge -> sim_bridge -> repo root
    return Path(__file__).resolve().parent.parent.parent / "msgs" / "topics.toml"


@dataclass(frozen=True)
class Contract:
    """Topic names, QoS depth, latched topics and the sim-time step of the contract."""

    topics: dict[str, str]
    depth: int
    latched: frozenset[str]
    step_ns: int
    path: Path
    namespace: str = ""

    def topic(self, key: str, agent: int | None = None) -> str:
        """Name of topic `key`; per-agent topics (with `{i}`) need `agent`."""
        try:
            name = self.topics[key]
        except KeyError:
            raise KeyError(f"topic {key!r} is not in the contract {self.path}") from None
        if "{i}" in name:
            if agent is None:
                raise ValueError(f"topic {key!r} ({name}) is per agent; give the agent index")
            return name.replace("{i}", str(agent))
        return name

    def relative(self, key: str, agent: int | None = None) -> str:
        """Name of topic `key` relative to the run's namespace ("macfn/task" for "/macfn/task"):
        what a node created in `namespace` subscribes to, so that a `__ns:=` remap moves it."""
        name = self.topic(key, agent)[len(self.namespace) :]
        return name.lstrip("/")

    def is_latched(self, key: str) -> bool:
        return key in self.latched

    def qos(self, key: str) -> QoSProfile:
        """The QoS of topic `key`: reliable; latched topics transient-local with depth 1,
        the others volatile keep-last `depth`. Imports rclpy only when called."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        latched = self.is_latched(key)
        return QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE,
            history=HistoryPolicy.KEEP_LAST,
            depth=1 if latched else self.depth,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )


def load_contract(path: Path | str | None = None, namespace: str | None = None) -> Contract:
    """The contract at `path` (default: MACFN_TOPICS or the repository's), every topic under
    `namespace` (default: MACFN_NAMESPACE, else none)."""
    p = Path(path) if path is not None else default_path()
    ns = parse_namespace(namespace if namespace is not None else os.environ.get(NAMESPACE_ENV, ""))
    try:
        with open(p, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"topic contract not found at {p} (set {ENV_VAR})") from None
    topics = {str(k): ns + str(v) for k, v in (EXTRA_TOPICS | raw["topics"]).items()}
    qos = raw.get("qos", {})
    depth = int(qos.get("depth", 10))
    latched = frozenset(str(x) for x in qos.get("latched", []))
    unknown = latched - topics.keys()
    if unknown:
        raise ValueError(f"{p}: qos.latched names unknown topics {sorted(unknown)}")
    step_ns = int(raw["time"]["step_ns"])
    if not 0 < step_ns < 1_000_000_000 or depth < 1:
        raise ValueError(f"{p}: need 0 < time.step_ns < 1e9 and qos.depth >= 1, got {step_ns}, {depth}")
    return Contract(topics=topics, depth=depth, latched=latched, step_ns=step_ns, path=p, namespace=ns)
